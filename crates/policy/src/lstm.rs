//! A multi-layer LSTM written with candle's differentiable ops (PyTorch's gate order
//! i, f, g, o and parameter layout, weights stored pre-transposed so no transposed
//! view reaches a matmul: candle 0.11 gets some of those wrong).

use candle_core::{DType, Device, Tensor, Var};
use tvsyn_rng::Rng;

use crate::fused::{LstmSequence, LstmStep, Order};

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

    /// The initial state as the fused ops take it: (2, B, H), h0 then c0.
    pub fn initial_state_stacked(&self, b: usize, dtype: DType, device: &Device) -> Result<Tensor> {
        let (h0, c0) = self.initial_state(b, dtype, device)?;
        Ok(Tensor::stack(&[h0, c0], 0)?)
    }

    /// The parameters packed as the fused ops take them: (I + H + 2, 4H), the rows of
    /// w_ih, of w_hh, then b_ih and b_hh. Differentiable: the gradient flows back to
    /// each variable.
    pub fn packed(&self) -> Result<Tensor> {
        let (b_ih, b_hh) = (self.b_ih.as_tensor().unsqueeze(0)?, self.b_hh.as_tensor().unsqueeze(0)?);
        Ok(Tensor::cat(&[self.w_ih.as_tensor(), self.w_hh.as_tensor(), &b_ih, &b_hh], 0)?)
    }

    /// One step for generation, in one op without autograd: input x (B, I), `packed`
    /// from [`LstmLayer::packed`], state (2, B, H); returns the next state. `op` keeps
    /// the parameters as its first call packed them: one op per generation run.
    pub fn step(&self, op: &LstmStep, packed: &Tensor, x: &Tensor, state: &Tensor) -> Result<Tensor> {
        Ok(x.contiguous()?.apply_op3_no_bwd(packed, state, op)?)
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

    /// The whole sequence, time-major (T, B, I) -> (T, B, H), or (B, T, H) with
    /// `order` [`Order::BatchMajor`], in one op with its own backward ([`LstmSequence`]).
    /// `input_grad`: whether the input needs a gradient (it does when it comes from
    /// another layer). The op's backward reads `x` and the packed parameters from the
    /// tensors candle keeps for it: nothing may write them in place before the backward
    /// (the parameters are a fresh concatenation; Adam writes the variables, after it).
    pub fn forward_sequence(&self, x: &Tensor, input_grad: bool, order: Order) -> Result<Tensor> {
        let b = x.dims3()?.1;
        let init = self.initial_state_stacked(b, x.dtype(), x.device())?;
        Ok(x.contiguous()?.apply_op3(&self.packed()?, &init, LstmSequence::new(input_grad, order))?)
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
