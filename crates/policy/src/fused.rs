//! The LSTM recurrence as one candle op with a hand-written backward through time.
//!
//! candle's autograd over per-step ops stores every step's graph and allocates a fresh
//! weight gradient per step. Here the input projections of all steps stay one candle
//! matmul (outside this op), and this op runs only the recurrent part: forward step by
//! step, saving the activated gates and cell states; backward step by step for the
//! gate gradients, then the recurrent weight gradient in one matmul over all steps.
//! Arithmetic is f64 inside whatever the model's dtype.

use std::sync::Mutex;

use candle_core::{CpuStorage, CustomOp3, Layout, Shape, Tensor};
use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

/// What the forward pass keeps for the backward pass.
struct Saved {
    /// Activated gates (i, f, g, o) per step: T x B x 4H.
    gates: Vec<f64>,
    /// Hidden and cell states, the initial one first: (T + 1) x B x H.
    h: Vec<f64>,
    c: Vec<f64>,
}

/// inputs: P (T, B, 4H) the input projections with both biases, W_hh (H, 4H), and the
/// initial state (2, B, H); output: the hidden states (T, B, H).
pub struct Recurrence {
    saved: Mutex<Option<Saved>>,
}

impl Recurrence {
    pub fn new() -> Self {
        Recurrence { saved: Mutex::new(None) }
    }
}

fn to_f64(storage: &CpuStorage, layout: &Layout) -> candle_core::Result<Vec<f64>> {
    let (start, end) = layout
        .contiguous_offsets()
        .ok_or_else(|| candle_core::Error::Msg("lstm recurrence: inputs must be contiguous".into()))?;
    Ok(match storage {
        CpuStorage::F32(v) => v[start..end].iter().map(|&x| x as f64).collect(),
        CpuStorage::F64(v) => v[start..end].to_vec(),
        _ => return Err(candle_core::Error::Msg("lstm recurrence: f32 or f64 only".into())),
    })
}

fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

fn rows<'a>(data: &'a [f64], nrows: usize, ncols: usize) -> MatRef<'a, f64> {
    MatRef::from_row_major_slice(data, nrows, ncols)
}

fn rows_mut<'a>(data: &'a mut [f64], nrows: usize, ncols: usize) -> MatMut<'a, f64> {
    MatMut::from_row_major_slice_mut(data, nrows, ncols)
}

/// A tensor of `dims` in `like`'s dtype and device from f64 values.
fn tensor(values: Vec<f64>, dims: &[usize], like: &Tensor) -> candle_core::Result<Tensor> {
    Tensor::from_vec(values, dims, like.device())?.to_dtype(like.dtype())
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
        let (p, w, init) = (to_f64(s1, l1)?, to_f64(s2, l2)?, to_f64(s3, l3)?);
        let bh = b * hd;
        let mut gates = vec![0.0; t_len * b * four_h];
        let mut h = vec![0.0; (t_len + 1) * bh];
        let mut c = vec![0.0; (t_len + 1) * bh];
        h[..bh].copy_from_slice(&init[..bh]);
        c[..bh].copy_from_slice(&init[bh..]);
        for t in 0..t_len {
            let g = &mut gates[t * b * four_h..(t + 1) * b * four_h];
            g.copy_from_slice(&p[t * b * four_h..(t + 1) * b * four_h]);
            matmul(
                rows_mut(g, b, four_h),
                Accum::Add,
                rows(&h[t * bh..(t + 1) * bh], b, hd),
                rows(&w, hd, four_h),
                1.0,
                Par::Seq,
            );
            let (before, after) = c.split_at_mut((t + 1) * bh);
            let (c_prev, c_next) = (&before[t * bh..], &mut after[..bh]);
            let h_next = &mut h[(t + 1) * bh..(t + 2) * bh];
            for r in 0..b {
                let row = &mut g[r * four_h..(r + 1) * four_h];
                for j in 0..hd {
                    let (i, f, gg, o) =
                        (sigmoid(row[j]), sigmoid(row[hd + j]), row[2 * hd + j].tanh(), sigmoid(row[3 * hd + j]));
                    let cell = f * c_prev[r * hd + j] + i * gg;
                    c_next[r * hd + j] = cell;
                    h_next[r * hd + j] = o * cell.tanh();
                    (row[j], row[hd + j], row[2 * hd + j], row[3 * hd + j]) = (i, f, gg, o);
                }
            }
        }
        let out: Vec<f64> = h[bh..].to_vec();
        *self.saved.lock().expect("not poisoned") = Some(Saved { gates, h, c });
        let shape = Shape::from((t_len, b, hd));
        Ok((
            match s1 {
                CpuStorage::F32(_) => CpuStorage::F32(out.into_iter().map(|x| x as f32).collect()),
                _ => CpuStorage::F64(out),
            },
            shape,
        ))
    }

    fn bwd(
        &self,
        p: &Tensor,
        w: &Tensor,
        init: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let guard = self.saved.lock().expect("not poisoned");
        let saved =
            guard.as_ref().ok_or_else(|| candle_core::Error::Msg("lstm recurrence: backward before forward".into()))?;
        let (t_len, b, four_h) = p.dims3()?;
        let hd = four_h / 4;
        let bh = b * hd;
        let dh_out: Vec<f64> = grad.to_dtype(candle_core::DType::F64)?.flatten_all()?.to_vec1()?;
        let wv: Vec<f64> = w.to_dtype(candle_core::DType::F64)?.flatten_all()?.to_vec1()?;
        let mut d_gates = vec![0.0; t_len * b * four_h];
        let mut dh_next = vec![0.0; bh];
        let mut dc_next = vec![0.0; bh];
        for t in (0..t_len).rev() {
            let g = &saved.gates[t * b * four_h..(t + 1) * b * four_h];
            let (c_prev, c_now) = (&saved.c[t * bh..(t + 1) * bh], &saved.c[(t + 1) * bh..(t + 2) * bh]);
            let dg = &mut d_gates[t * b * four_h..(t + 1) * b * four_h];
            for r in 0..b {
                for j in 0..hd {
                    let k = r * hd + j;
                    let (i, f, gg, o) = (
                        g[r * four_h + j],
                        g[r * four_h + hd + j],
                        g[r * four_h + 2 * hd + j],
                        g[r * four_h + 3 * hd + j],
                    );
                    let dh = dh_out[t * bh + k] + dh_next[k];
                    let tc = c_now[k].tanh();
                    let dc = dc_next[k] + dh * o * (1.0 - tc * tc);
                    dg[r * four_h + j] = dc * gg * i * (1.0 - i);
                    dg[r * four_h + hd + j] = dc * c_prev[k] * f * (1.0 - f);
                    dg[r * four_h + 2 * hd + j] = dc * i * (1.0 - gg * gg);
                    dg[r * four_h + 3 * hd + j] = dh * tc * o * (1.0 - o);
                    dc_next[k] = dc * f;
                }
            }
            // dh_{t-1} = dGates_t W_hh^T.
            matmul(
                rows_mut(&mut dh_next, b, hd),
                Accum::Replace,
                rows(dg, b, four_h),
                rows(&wv, hd, four_h).transpose(),
                1.0,
                Par::Seq,
            );
        }
        // dW_hh = sum_t h_{t-1}^T dGates_t: one (H x TB) (TB x 4H) product.
        let mut dw = vec![0.0; hd * four_h];
        matmul(
            rows_mut(&mut dw, hd, four_h),
            Accum::Replace,
            rows(&saved.h[..t_len * bh], t_len * b, hd).transpose(),
            rows(&d_gates, t_len * b, four_h),
            1.0,
            Par::Seq,
        );
        let mut d_init = dh_next;
        d_init.extend_from_slice(&dc_next);
        Ok((
            Some(tensor(d_gates, &[t_len, b, four_h], p)?),
            Some(tensor(dw, &[hd, four_h], w)?),
            Some(tensor(d_init, &[2, b, hd], init)?),
        ))
    }
}
