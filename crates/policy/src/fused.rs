//! The LSTM recurrence as one candle op with a hand-written backward through time.
//!
//! candle's autograd over per-step ops stores every step's graph and allocates a fresh
//! weight gradient per step. Here the input projections of all steps stay one candle
//! matmul (outside this op), and this op runs only the recurrent part: forward step by
//! step, saving the activated gates and cell states; backward step by step for the
//! gate gradients, then the recurrent weight gradient in one matmul over all steps.
//! It computes in the model's dtype (f32 for training, f64 for the gradient tests).

use std::sync::Mutex;

use candle_core::{CpuStorage, CustomOp3, Layout, Shape, Tensor, WithDType};
use faer::linalg::matmul::matmul;
use faer::traits::ComplexField;
use faer::{Accum, MatMut, MatRef, Par};

/// The two element types the op runs in.
pub trait Real: WithDType + ComplexField + Copy + Send + Sync + 'static {
    fn sigmoid(self) -> Self;
    fn tanh(self) -> Self;
}

impl Real for f32 {
    fn sigmoid(self) -> f32 {
        1.0 / (1.0 + (-self).exp())
    }
    fn tanh(self) -> f32 {
        f32::tanh(self)
    }
}

impl Real for f64 {
    fn sigmoid(self) -> f64 {
        1.0 / (1.0 + (-self).exp())
    }
    fn tanh(self) -> f64 {
        f64::tanh(self)
    }
}

/// What the forward pass keeps for the backward pass.
struct Saved<T> {
    /// Activated gates (i, f, g, o) per step: T x B x 4H.
    gates: Vec<T>,
    /// Hidden and cell states, the initial one first: (T + 1) x B x H.
    h: Vec<T>,
    c: Vec<T>,
}

enum SavedAny {
    F32(Saved<f32>),
    F64(Saved<f64>),
}

/// inputs: P (T, B, 4H) the input projections with both biases, W_hh (H, 4H), and the
/// initial state (2, B, H); output: the hidden states (T, B, H).
pub struct Recurrence {
    saved: Mutex<Option<SavedAny>>,
}

impl Recurrence {
    pub fn new() -> Self {
        Recurrence { saved: Mutex::new(None) }
    }
}

fn slice<'a, T: WithDType>(v: &'a [T], layout: &Layout) -> candle_core::Result<&'a [T]> {
    let (start, end) = layout
        .contiguous_offsets()
        .ok_or_else(|| candle_core::Error::Msg("lstm recurrence: inputs must be contiguous".into()))?;
    Ok(&v[start..end])
}

fn rows<T: Real>(data: &[T], nrows: usize, ncols: usize) -> MatRef<'_, T> {
    MatRef::from_row_major_slice(data, nrows, ncols)
}

fn rows_mut<T: Real>(data: &mut [T], nrows: usize, ncols: usize) -> MatMut<'_, T> {
    MatMut::from_row_major_slice_mut(data, nrows, ncols)
}

fn forward<T: Real>(p: &[T], w: &[T], init: &[T], t_len: usize, b: usize, hd: usize) -> (Vec<T>, Saved<T>) {
    let (bh, four_h) = (b * hd, 4 * hd);
    let mut gates = p.to_vec();
    let mut h = vec![T::zero(); (t_len + 1) * bh];
    let mut c = vec![T::zero(); (t_len + 1) * bh];
    h[..bh].copy_from_slice(&init[..bh]);
    c[..bh].copy_from_slice(&init[bh..]);
    for t in 0..t_len {
        let g = &mut gates[t * b * four_h..(t + 1) * b * four_h];
        matmul(
            rows_mut(g, b, four_h),
            Accum::Add,
            rows(&h[t * bh..(t + 1) * bh], b, hd),
            rows(w, hd, four_h),
            T::from_f64(1.0),
            Par::Seq,
        );
        let (before, after) = c.split_at_mut((t + 1) * bh);
        let (c_prev, c_next) = (&before[t * bh..], &mut after[..bh]);
        let h_next = &mut h[(t + 1) * bh..(t + 2) * bh];
        for r in 0..b {
            let row = &mut g[r * four_h..(r + 1) * four_h];
            for j in 0..hd {
                let (i, f, gg, o) =
                    (row[j].sigmoid(), row[hd + j].sigmoid(), Real::tanh(row[2 * hd + j]), row[3 * hd + j].sigmoid());
                let cell = f * c_prev[r * hd + j] + i * gg;
                c_next[r * hd + j] = cell;
                h_next[r * hd + j] = o * Real::tanh(cell);
                (row[j], row[hd + j], row[2 * hd + j], row[3 * hd + j]) = (i, f, gg, o);
            }
        }
    }
    (h[bh..].to_vec(), Saved { gates, h, c })
}

/// Returns (dP, dW_hh, d_init) for the gradient `dh_out` of the outputs.
fn backward<T: Real>(
    saved: &Saved<T>,
    w: &[T],
    dh_out: &[T],
    t_len: usize,
    b: usize,
    hd: usize,
) -> (Vec<T>, Vec<T>, Vec<T>) {
    let (bh, four_h) = (b * hd, 4 * hd);
    let one = T::from_f64(1.0);
    let mut d_gates = vec![T::zero(); t_len * b * four_h];
    let mut dh_next = vec![T::zero(); bh];
    let mut dc_next = vec![T::zero(); bh];
    for t in (0..t_len).rev() {
        let g = &saved.gates[t * b * four_h..(t + 1) * b * four_h];
        let (c_prev, c_now) = (&saved.c[t * bh..(t + 1) * bh], &saved.c[(t + 1) * bh..(t + 2) * bh]);
        let dg = &mut d_gates[t * b * four_h..(t + 1) * b * four_h];
        for r in 0..b {
            for j in 0..hd {
                let k = r * hd + j;
                let base = r * four_h;
                let (i, f, gg, o) = (g[base + j], g[base + hd + j], g[base + 2 * hd + j], g[base + 3 * hd + j]);
                let dh = dh_out[t * bh + k] + dh_next[k];
                let tc = Real::tanh(c_now[k]);
                let dc = dc_next[k] + dh * o * (one - tc * tc);
                dg[base + j] = dc * gg * i * (one - i);
                dg[base + hd + j] = dc * c_prev[k] * f * (one - f);
                dg[base + 2 * hd + j] = dc * i * (one - gg * gg);
                dg[base + 3 * hd + j] = dh * tc * o * (one - o);
                dc_next[k] = dc * f;
            }
        }
        // dh_{t-1} = dGates_t W_hh^T.
        matmul(
            rows_mut(&mut dh_next, b, hd),
            Accum::Replace,
            rows(dg, b, four_h),
            rows(w, hd, four_h).transpose(),
            one,
            Par::Seq,
        );
    }
    // dW_hh = sum_t h_{t-1}^T dGates_t: one (H x TB) (TB x 4H) product.
    let mut dw = vec![T::zero(); hd * four_h];
    matmul(
        rows_mut(&mut dw, hd, four_h),
        Accum::Replace,
        rows(&saved.h[..t_len * bh], t_len * b, hd).transpose(),
        rows(&d_gates, t_len * b, four_h),
        one,
        Par::Seq,
    );
    let mut d_init = dh_next;
    d_init.extend_from_slice(&dc_next);
    (d_gates, dw, d_init)
}

impl CustomOp3 for Recurrence {
    fn name(&self) -> &'static str {
        "lstm-recurrence"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (t_len, b, four_h) = l1.shape().dims3()?;
        let hd = four_h / 4;
        let shape = Shape::from((t_len, b, hd));
        let mut saved = self.saved.lock().expect("not poisoned");
        let out = match (s1, s2, s3) {
            (CpuStorage::F32(p), CpuStorage::F32(w), CpuStorage::F32(i)) => {
                let (out, s) = forward(slice(p, l1)?, slice(w, l2)?, slice(i, l3)?, t_len, b, hd);
                *saved = Some(SavedAny::F32(s));
                CpuStorage::F32(out)
            }
            (CpuStorage::F64(p), CpuStorage::F64(w), CpuStorage::F64(i)) => {
                let (out, s) = forward(slice(p, l1)?, slice(w, l2)?, slice(i, l3)?, t_len, b, hd);
                *saved = Some(SavedAny::F64(s));
                CpuStorage::F64(out)
            }
            _ => return Err(candle_core::Error::Msg("lstm recurrence: f32 or f64, all alike".into())),
        };
        Ok((out, shape))
    }

    fn bwd(
        &self,
        p: &Tensor,
        w: &Tensor,
        _init: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let guard = self.saved.lock().expect("not poisoned");
        let (t_len, b, four_h) = p.dims3()?;
        let hd = four_h / 4;
        let device = p.device();
        macro_rules! run {
            ($saved:expr, $t:ty) => {{
                let wv: Vec<$t> = w.flatten_all()?.to_vec1()?;
                let dh: Vec<$t> = grad.contiguous()?.flatten_all()?.to_vec1()?;
                let (dp, dw, di) = backward($saved, &wv, &dh, t_len, b, hd);
                (
                    Tensor::from_vec(dp, (t_len, b, four_h), device)?,
                    Tensor::from_vec(dw, (hd, four_h), device)?,
                    Tensor::from_vec(di, (2, b, hd), device)?,
                )
            }};
        }
        let (dp, dw, di) = match guard.as_ref() {
            Some(SavedAny::F32(s)) => run!(s, f32),
            Some(SavedAny::F64(s)) => run!(s, f64),
            None => return Err(candle_core::Error::Msg("lstm recurrence: backward before forward".into())),
        };
        Ok((Some(dp), Some(dw), Some(di)))
    }
}
