//! A multi-layer LSTM written with candle's differentiable ops (PyTorch's gate order
//! i, f, g, o and parameter layout, weights stored pre-transposed so no transposed
//! view reaches a matmul: candle 0.11 gets some of those wrong).

use candle_core::{DType, Device, Tensor, Var};
use tvsyn_rng::Rng;

use crate::fused::{CellStep, Recurrence};

use crate::Result;

/// One layer's parameters: w_ih (I x 4H), w_hh (H x 4H), b_ih and b_hh (4H), and the
/// learnable initial state h0, c0 (H) when the model has one.
pub struct LstmLayer {
    pub w_ih: Var,
    pub w_hh: Var,
    pub b_ih: Var,
    pub b_hh: Var,
    pub h0: Option<Var>,
    pub c0: Option<Var>,
    pub hidden: usize,
}

/// Uniform in (-bound, bound) from `rng`, as PyTorch initialises LSTM and Linear layers.
pub(crate) fn uniform_var(rng: &mut Rng, shape: &[usize], bound: f64, dtype: DType, device: &Device) -> Result<Var> {
    let count: usize = shape.iter().product();
    let values: Vec<f64> = (0..count).map(|_| rng.uniform_in(-bound, bound)).collect();
    Ok(Var::from_tensor(&Tensor::from_vec(values, shape, device)?.to_dtype(dtype)?)?)
}

#[cfg(test)]
pub(crate) fn sigmoid(x: &Tensor) -> Result<Tensor> {
    Ok((x.neg()?.exp()? + 1.0)?.recip()?)
}

impl LstmLayer {
    pub fn new(
        rng: &mut Rng,
        input: usize,
        hidden: usize,
        learnable_state: bool,
        dtype: DType,
        device: &Device,
    ) -> Result<Self> {
        let bound = 1.0 / (hidden as f64).sqrt();
        let zeros = || -> Result<Var> { Ok(Var::from_tensor(&Tensor::zeros(hidden, dtype, device)?)?) };
        Ok(LstmLayer {
            w_ih: uniform_var(rng, &[input, 4 * hidden], bound, dtype, device)?,
            w_hh: uniform_var(rng, &[hidden, 4 * hidden], bound, dtype, device)?,
            b_ih: uniform_var(rng, &[4 * hidden], bound, dtype, device)?,
            b_hh: uniform_var(rng, &[4 * hidden], bound, dtype, device)?,
            h0: if learnable_state { Some(zeros()?) } else { None },
            c0: if learnable_state { Some(zeros()?) } else { None },
            hidden,
        })
    }

    /// The initial state broadcast over a batch of `b`.
    pub fn initial_state(&self, b: usize, dtype: DType, device: &Device) -> Result<(Tensor, Tensor)> {
        let state = |v: &Option<Var>| -> Result<Tensor> {
            Ok(match v {
                Some(v) => v.as_tensor().unsqueeze(0)?.broadcast_as((b, self.hidden))?.contiguous()?,
                None => Tensor::zeros((b, self.hidden), dtype, device)?,
            })
        };
        Ok((state(&self.h0)?, state(&self.c0)?))
    }

    /// One step for generation: gates from a precomputed input projection `x_proj`
    /// (B x 4H), the cell in one op ([`CellStep`]; no autograd).
    pub fn step(&self, x_proj: &Tensor, h: &Tensor, c: &Tensor) -> Result<(Tensor, Tensor)> {
        let hd = self.hidden;
        let gates = (x_proj + h.matmul(self.w_hh.as_tensor())?)?.broadcast_add(self.b_hh.as_tensor())?;
        let hc = gates.contiguous()?.apply_op2_no_bwd(&c.contiguous()?, &CellStep)?;
        Ok((hc.narrow(1, 0, hd)?.contiguous()?, hc.narrow(1, hd, hd)?.contiguous()?))
    }

    /// The same step in candle's differentiable ops: the test oracle's form.
    #[cfg(test)]
    pub fn step_plain(&self, x_proj: &Tensor, h: &Tensor, c: &Tensor) -> Result<(Tensor, Tensor)> {
        let hd = self.hidden;
        let gates = (x_proj + h.matmul(self.w_hh.as_tensor())?)?.broadcast_add(self.b_hh.as_tensor())?;
        let i = sigmoid(&gates.narrow(1, 0, hd)?)?;
        let f = sigmoid(&gates.narrow(1, hd, hd)?)?;
        let g = gates.narrow(1, 2 * hd, hd)?.tanh()?;
        let o = sigmoid(&gates.narrow(1, 3 * hd, hd)?)?;
        let c = ((f * c)? + (i * g)?)?;
        let h = (o * c.tanh()?)?;
        Ok((h, c))
    }

    /// The input projection of every step at once: (B, T, I) -> (B, T, 4H), b_ih included.
    pub fn project(&self, x: &Tensor) -> Result<Tensor> {
        let (b, t, i) = x.dims3()?;
        let flat = x.contiguous()?.reshape((b * t, i))?;
        Ok(flat.matmul(self.w_ih.as_tensor())?.broadcast_add(self.b_ih.as_tensor())?.reshape((
            b,
            t,
            4 * self.hidden,
        ))?)
    }

    /// The whole sequence, (B, T, I) -> (B, T, H): the input projections of all steps in
    /// one matmul, the recurrence in one op with its own backward ([`Recurrence`]).
    pub fn forward_sequence(&self, x: &Tensor) -> Result<Tensor> {
        let (b, t, i) = x.dims3()?;
        let time_major = x.transpose(0, 1)?.contiguous()?.reshape((t * b, i))?;
        let bias = (self.b_ih.as_tensor() + self.b_hh.as_tensor())?;
        let p = time_major.matmul(self.w_ih.as_tensor())?.broadcast_add(&bias)?.reshape((t, b, 4 * self.hidden))?;
        let (h0, c0) = self.initial_state(b, x.dtype(), x.device())?;
        let init = Tensor::stack(&[h0, c0], 0)?;
        let hs = p.contiguous()?.apply_op3(self.w_hh.as_tensor(), &init.contiguous()?, Recurrence::new())?;
        Ok(hs.transpose(0, 1)?.contiguous()?)
    }

    /// The plain form, kept as the test oracle of [`LstmLayer::forward_sequence`]: one
    /// (B, I) input per step, one (B, H) output per step, candle's autograd throughout. Each step projects its own input: slicing one projection of all
    /// steps would make candle's backward build a zero-filled gradient of the whole
    /// projection for every step (a gigabyte per training step at the paper's sizes).
    #[cfg(test)]
    pub fn forward_steps(&self, inputs: &[Tensor]) -> Result<Vec<Tensor>> {
        let b = inputs.first().map_or(0, |x| x.dims()[0]);
        let (dtype, device) = (self.w_ih.as_tensor().dtype(), self.w_ih.as_tensor().device().clone());
        let (mut h, mut c) = self.initial_state(b, dtype, &device)?;
        let mut outputs = Vec::with_capacity(inputs.len());
        for x in inputs {
            let proj = x.matmul(self.w_ih.as_tensor())?.broadcast_add(self.b_ih.as_tensor())?;
            (h, c) = self.step_plain(&proj, &h, &c)?;
            outputs.push(h.clone());
        }
        Ok(outputs)
    }

    pub fn vars(&self) -> Vec<(&'static str, &Var)> {
        let mut v = vec![("w_ih", &self.w_ih), ("w_hh", &self.w_hh), ("b_ih", &self.b_ih), ("b_hh", &self.b_hh)];
        if let (Some(h0), Some(c0)) = (&self.h0, &self.c0) {
            v.push(("h0", h0));
            v.push(("c0", c0));
        }
        v
    }
}
