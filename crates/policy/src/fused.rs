//! The LSTM recurrence as one candle op with a hand-written backward through time.
//!
//! candle's autograd over per-step ops stores every step's graph and allocates a fresh
//! weight gradient per step. Here the input projections of all steps stay one candle
//! matmul (outside this op), and this op runs only the recurrent part: forward step by
//! step, saving the activated gates and cell states; backward step by step for the
//! gate gradients, then the recurrent weight gradient in one matmul over all steps.
//! It computes in the model's dtype (f32 for training, f64 for the gradient tests).

use std::sync::Mutex;

use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Shape, Tensor, WithDType};
use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

use crate::kernels::{gemm_acc, sigmoid, tanh, with_simd, Real};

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

/// Forward through time; returns the hidden states (T x B x H) and what backward needs.
fn forward<T: Real>(p: &[T], w: &[T], init: &[T], t_len: usize, b: usize, hd: usize) -> (Vec<T>, Saved<T>) {
    let (bh, four_h) = (b * hd, 4 * hd);
    let mut gates = p.to_vec();
    let mut h = vec![T::ZERO; (t_len + 1) * bh];
    let mut c = vec![T::ZERO; (t_len + 1) * bh];
    h[..bh].copy_from_slice(&init[..bh]);
    c[..bh].copy_from_slice(&init[bh..]);
    with_simd!(|TILE| {
        for t in 0..t_len {
            let g = &mut gates[t * b * four_h..(t + 1) * b * four_h];
            let (h_before, h_after) = h.split_at_mut((t + 1) * bh);
            gemm_acc::<T, TILE>(g, &h_before[t * bh..], w, b, hd, four_h);
            let (c_before, c_after) = c.split_at_mut((t + 1) * bh);
            let (c_prev, c_next, h_next) = (&c_before[t * bh..], &mut c_after[..bh], &mut h_after[..bh]);
            for r in 0..b {
                let range = r * hd..(r + 1) * hd;
                let (c_prev, c_next, h_next) = (&c_prev[range.clone()], &mut c_next[range.clone()], &mut h_next[range]);
                cell_forward(&mut g[r * four_h..(r + 1) * four_h], c_prev, c_next, h_next);
            }
        }
    });
    (h[bh..].to_vec(), Saved { gates, h, c })
}

/// One row of one step: pre-activations `gates` (i, f, g, o, each H) become activations,
/// and the cell and hidden states follow. A function of its own so the compiler knows
/// the slices are disjoint and vectorises the loop.
#[inline(always)]
fn cell_forward<T: Real>(gates: &mut [T], c_prev: &[T], c_next: &mut [T], h_next: &mut [T]) {
    let hd = c_prev.len();
    let (input_forget, rest) = gates.split_at_mut(2 * hd);
    let (cand, output) = rest.split_at_mut(hd);
    // One plain loop per activation: each vectorises on its own (iterator adapters
    // would leave calls outside the SIMD-compiled function).
    for x in input_forget.iter_mut() {
        *x = sigmoid(*x);
    }
    for x in output.iter_mut() {
        *x = sigmoid(*x);
    }
    for x in cand.iter_mut() {
        *x = tanh(*x);
    }
    let (gi, gf) = input_forget.split_at(hd);
    for j in 0..hd {
        c_next[j] = gf[j].mul_add(c_prev[j], gi[j] * cand[j]);
    }
    for j in 0..hd {
        h_next[j] = output[j] * tanh(c_next[j]);
    }
}

/// The gate gradients of one row of one step, from the gradient reaching its hidden
/// state (`dh_t` from the output plus `dh_next` from the next step) and its cell state;
/// leaves the cell gradient for the step before in `dc_next` and zeroes `dh_next`.
#[inline(always)]
fn cell_backward<T: Real>(
    gates: &[T],
    c_prev: &[T],
    c_now: &[T],
    dh_t: &[T],
    d_gates: &mut [T],
    dh_next: &mut [T],
    dc_next: &mut [T],
) {
    let hd = c_prev.len();
    let (gi, gf, gg, go) = (&gates[..hd], &gates[hd..2 * hd], &gates[2 * hd..3 * hd], &gates[3 * hd..4 * hd]);
    let (di, rest) = d_gates.split_at_mut(hd);
    let (df, rest) = rest.split_at_mut(hd);
    let (dgg, dgo) = rest.split_at_mut(hd);
    let (c_now, dh_t, dgo, dh_next, dc_next) =
        (&c_now[..hd], &dh_t[..hd], &mut dgo[..hd], &mut dh_next[..hd], &mut dc_next[..hd]);
    for j in 0..hd {
        let (i, f, g, o) = (gi[j], gf[j], gg[j], go[j]);
        let dh = dh_t[j] + dh_next[j];
        let tc = tanh(c_now[j]);
        let dc = (dh * o).mul_add(T::ONE - tc * tc, dc_next[j]);
        di[j] = dc * g * i * (T::ONE - i);
        df[j] = dc * c_prev[j] * f * (T::ONE - f);
        dgg[j] = dc * i * (T::ONE - g * g);
        dgo[j] = dh * tc * o * (T::ONE - o);
        dc_next[j] = dc * f;
        dh_next[j] = T::ZERO;
    }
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
    // W_hh^T, so that dh_{t-1} = dGates_t W_hh^T is the same few-row product as forward.
    let mut w_t = vec![T::ZERO; four_h * hd];
    for k in 0..hd {
        for j in 0..four_h {
            w_t[j * hd + k] = w[k * four_h + j];
        }
    }
    let mut d_gates = vec![T::ZERO; t_len * b * four_h];
    let mut dh_next = vec![T::ZERO; bh];
    let mut dc_next = vec![T::ZERO; bh];
    with_simd!(|TILE| {
        for t in (0..t_len).rev() {
            let g = &saved.gates[t * b * four_h..(t + 1) * b * four_h];
            let (c_prev, c_now) = (&saved.c[t * bh..(t + 1) * bh], &saved.c[(t + 1) * bh..(t + 2) * bh]);
            let dh_t = &dh_out[t * bh..(t + 1) * bh];
            let dg = &mut d_gates[t * b * four_h..(t + 1) * b * four_h];
            for r in 0..b {
                let range = r * hd..(r + 1) * hd;
                cell_backward(
                    &g[r * four_h..(r + 1) * four_h],
                    &c_prev[range.clone()],
                    &c_now[range.clone()],
                    &dh_t[range.clone()],
                    &mut dg[r * four_h..(r + 1) * four_h],
                    &mut dh_next[range.clone()],
                    &mut dc_next[range],
                );
            }
            gemm_acc::<T, TILE>(&mut dh_next, dg, &w_t, b, four_h, hd);
        }
    });
    // dW_hh = sum_t h_{t-1}^T dGates_t: one (H x TB) (TB x 4H) product.
    let mut dw = vec![T::ZERO; hd * four_h];
    matmul(
        MatMut::from_row_major_slice_mut(&mut dw, hd, four_h),
        Accum::Replace,
        MatRef::from_row_major_slice(&saved.h[..t_len * bh], t_len * b, hd).transpose(),
        MatRef::from_row_major_slice(&d_gates, t_len * b, four_h),
        T::ONE,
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

/// One step of the cell without autograd, for generation: inputs the pre-activations
/// (B, 4H) (both projections and biases added) and the cell state (B, H); output
/// [h | c] (B, 2H). The same arithmetic as the recurrence's forward, in one op instead of
/// a dozen candle ops per layer and step.
pub struct CellStep;

fn cell_step<T: Real>(gates: &[T], c: &[T], b: usize, hd: usize) -> Vec<T> {
    let mut gates = gates.to_vec();
    let mut out = vec![T::ZERO; b * 2 * hd];
    with_simd!(|_TILE| {
        for r in 0..b {
            let (h_next, c_next) = out[r * 2 * hd..(r + 1) * 2 * hd].split_at_mut(hd);
            cell_forward(&mut gates[r * 4 * hd..(r + 1) * 4 * hd], &c[r * hd..(r + 1) * hd], c_next, h_next);
        }
    });
    out
}

impl CustomOp2 for CellStep {
    fn name(&self) -> &'static str {
        "lstm-cell-step"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (b, four_h) = l1.shape().dims2()?;
        let hd = four_h / 4;
        let out = match (s1, s2) {
            (CpuStorage::F32(g), CpuStorage::F32(c)) => CpuStorage::F32(cell_step(slice(g, l1)?, slice(c, l2)?, b, hd)),
            (CpuStorage::F64(g), CpuStorage::F64(c)) => CpuStorage::F64(cell_step(slice(g, l1)?, slice(c, l2)?, b, hd)),
            _ => return Err(candle_core::Error::Msg("lstm cell step: f32 or f64, both alike".into())),
        };
        Ok((out, Shape::from((b, 2 * hd))))
    }
}
