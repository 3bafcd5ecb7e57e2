//! From the head's output to positions, as one candle op with its own backward: a
//! direct causal convolution with a fixed kernel, then a running sum over time.
//!
//! For the proposed model the kernel is the synergies with phi^-1 folded in
//! (D[tau][n][m] = w_n(tau)[m] - w_n(tau)[M + m]), so the op maps activities to
//! positions relative to the anchor; for the baselines it is the identity at lag 0, a
//! plain running sum of displacements. Candle's own forms (a matmul per lag, cumsum as
//! a T x T matmul) cost O(T^2) and dozens of graph nodes per step.

use std::ops::Range;

use candle_core::{CpuStorage, CustomOp1, Layout, Shape, Tensor};
use tvsyn_synergy::Synergies;
use tvsyn_team as team;

use crate::contiguous;
use crate::kernels::{dispatch_with, simd, Real, Simd};

/// The op: (B, T, N) -> (B, T, M).
#[derive(Clone, Debug)]
pub struct CausalIntegral {
    /// K x N x M, lag-major.
    kernel: Vec<f64>,
    k: usize,
    n: usize,
    m: usize,
}

impl CausalIntegral {
    /// The proposed model's decoder and integration, in the synergies' units.
    pub fn of_synergies(s: &Synergies) -> Self {
        let (k, n, c) = (s.k(), s.n(), s.channels());
        let m = c / 2;
        let mut kernel = vec![0.0; k * n * m];
        for i in 0..n {
            let w = s.get(i);
            for tau in 0..k {
                for d in 0..m {
                    kernel[(tau * n + i) * m + d] = w[tau * c + d] - w[tau * c + m + d];
                }
            }
        }
        CausalIntegral { kernel, k, n, m }
    }

    /// A running sum of M-dimensional displacements.
    pub fn running_sum(m: usize) -> Self {
        let mut kernel = vec![0.0; m * m];
        for d in 0..m {
            kernel[d * m + d] = 1.0;
        }
        CausalIntegral { kernel, k: 1, n: m, m }
    }

    /// Applies the op to `x` (B, T, N).
    pub fn apply(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        x.contiguous()?.apply_op1(self.clone())
    }

    fn kernel_as<T: Real>(&self) -> Vec<T> {
        self.kernel.iter().map(|&v| T::from_f64(v)).collect()
    }

    /// out[b][t] = sum_{s <= t} sum_{tau, i} x[b][s - tau][i] D[tau][i], the sequences
    /// split among `members` (each sequence one member's, with the same sums).
    fn forward<T: Real>(&self, x: &[T], b: usize, t_len: usize, members: usize) -> Vec<T> {
        self.on_team(x, b, t_len, members, false)
    }

    /// The adjoint: the gradient g of the outputs summed backwards in time (G), then
    /// dx[b][s][i] = sum_{tau, m} G[b][s + tau][m] D[tau][i][m], split as the forward is.
    fn backward<T: Real>(&self, g: &[T], b: usize, t_len: usize, members: usize) -> Vec<T> {
        self.on_team(g, b, t_len, members, true)
    }

    fn on_team<T: Real>(&self, input: &[T], b: usize, t_len: usize, members: usize, adjoint: bool) -> Vec<T> {
        let d = self.kernel_as::<T>();
        let job = |m: &team::Member| {
            let part = Sequences { op: self, d: &d, input, batches: m.share(b), t_len, adjoint };
            dispatch_with(simd().isa, part)
        };
        team::run(members, job).concat()
    }

    /// The team for `b` sequences of `t_len` steps: the loops run along the M <= 3
    /// channels, at a small fraction of the fused kernels' rate per multiply-add.
    fn members(&self, b: usize, t_len: usize) -> usize {
        team::members_for(40 * b * t_len * self.k * self.n * self.m, b)
    }
}

/// The sequences `batches` of the op's forward pass (`input` x) or, with `adjoint`, of
/// its backward pass (`input` the outputs' gradient).
struct Sequences<'a, T> {
    op: &'a CausalIntegral,
    d: &'a [T],
    input: &'a [T],
    batches: Range<usize>,
    t_len: usize,
    adjoint: bool,
}

impl<T: Real> Simd for Sequences<'_, T> {
    type Output = Vec<T>;

    #[inline(always)]
    fn run<const TILE: usize>(self) -> Vec<T> {
        if self.adjoint {
            self.backward()
        } else {
            self.forward()
        }
    }
}

impl<T: Real> Sequences<'_, T> {
    #[inline(always)]
    fn forward(self) -> Vec<T> {
        let Sequences { op, d, input: x, batches, t_len, .. } = self;
        let (n, m) = (op.n, op.m);
        let mut out = vec![T::ZERO; batches.len() * t_len * m];
        for (x, out) in x[batches.start * t_len * n..batches.end * t_len * n]
            .chunks_exact(t_len * n)
            .zip(out.chunks_exact_mut(t_len * m))
        {
            let mut sum = vec![T::ZERO; m];
            for t in 0..t_len {
                for tau in 0..op.k.min(t + 1) {
                    for i in 0..n {
                        let a = x[(t - tau) * n + i];
                        for (s, &w) in sum.iter_mut().zip(&d[(tau * n + i) * m..(tau * n + i + 1) * m]) {
                            *s = a.mul_add(w, *s);
                        }
                    }
                }
                out[t * m..(t + 1) * m].copy_from_slice(&sum);
            }
        }
        out
    }

    #[inline(always)]
    fn backward(self) -> Vec<T> {
        let Sequences { op, d, input: g, batches, t_len, .. } = self;
        let (n, m) = (op.n, op.m);
        let mut dx = vec![T::ZERO; batches.len() * t_len * n];
        let mut suffix = vec![T::ZERO; t_len * m];
        for (g, dx) in g[batches.start * t_len * m..batches.end * t_len * m]
            .chunks_exact(t_len * m)
            .zip(dx.chunks_exact_mut(t_len * n))
        {
            let mut sum = vec![T::ZERO; m];
            for t in (0..t_len).rev() {
                for (s, &v) in sum.iter_mut().zip(&g[t * m..(t + 1) * m]) {
                    *s += v;
                }
                suffix[t * m..(t + 1) * m].copy_from_slice(&sum);
            }
            for s in 0..t_len {
                for tau in 0..op.k.min(t_len - s) {
                    let gs = &suffix[(s + tau) * m..(s + tau + 1) * m];
                    for i in 0..n {
                        let w = &d[(tau * n + i) * m..(tau * n + i + 1) * m];
                        dx[s * n + i] += gs.iter().zip(w).fold(T::ZERO, |acc, (&a, &b)| a.mul_add(b, acc));
                    }
                }
            }
        }
        dx
    }
}

impl CustomOp1 for CausalIntegral {
    fn name(&self) -> &'static str {
        "causal-integral"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let (b, t, n) = layout.shape().dims3()?;
        if n != self.n {
            candle_core::bail!("causal integral: {n} input channels, the kernel has {}", self.n);
        }
        let out = match storage {
            CpuStorage::F32(x) => CpuStorage::F32(self.forward(contiguous(x, layout)?, b, t, self.members(b, t))),
            CpuStorage::F64(x) => CpuStorage::F64(self.forward(contiguous(x, layout)?, b, t, self.members(b, t))),
            _ => candle_core::bail!("causal integral: f32 or f64"),
        };
        Ok((out, Shape::from((b, t, self.m))))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad: &Tensor) -> candle_core::Result<Option<Tensor>> {
        let (b, t, n) = arg.dims3()?;
        let grad = grad.contiguous()?.flatten_all()?;
        let dx = match arg.dtype() {
            candle_core::DType::F32 => Tensor::from_vec(
                self.backward(&grad.to_vec1::<f32>()?, b, t, self.members(b, t)),
                (b, t, n),
                arg.device(),
            )?,
            _ => Tensor::from_vec(
                self.backward(&grad.to_vec1::<f64>()?, b, t, self.members(b, t)),
                (b, t, n),
                arg.device(),
            )?,
        };
        Ok(Some(dx))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn op() -> CausalIntegral {
        // K = 3 lags, N = 2 inputs, M = 2 outputs.
        let kernel = (0..3 * 2 * 2).map(|k| ((k as f64) * 0.37).sin()).collect();
        CausalIntegral { kernel, k: 3, n: 2, m: 2 }
    }

    #[test]
    fn a_hand_checked_running_sum_and_its_adjoint() {
        // One sequence of 1-D displacements [1, 2, 3]: positions [1, 3, 6]; for the
        // gradient [1, 10, 100] of the positions, each displacement's is the sum of those
        // at and after it: [111, 110, 100].
        let sum = CausalIntegral::running_sum(1);
        assert_eq!(sum.forward(&[1f64, 2., 3.], 1, 3, 1), [1., 3., 6.]);
        assert_eq!(sum.backward(&[1f64, 10., 100.], 1, 3, 1), [111., 110., 100.]);
    }

    #[test]
    fn backward_is_the_adjoint_and_the_bits_do_not_depend_on_the_member_count() {
        let (op, b, t) = (op(), 5, 11);
        let x: Vec<f64> = (0..b * t * op.n).map(|k| (k as f64 * 0.618).cos()).collect();
        let g: Vec<f64> = (0..b * t * op.m).map(|k| (k as f64 * 0.271).sin()).collect();
        let (y, dx) = (op.forward(&x, b, t, 1), op.backward(&g, b, t, 1));
        // <forward(x), g> = <x, backward(g)>.
        let dot = |u: &[f64], v: &[f64]| u.iter().zip(v).map(|(a, b)| a * b).sum::<f64>();
        assert!((dot(&y, &g) - dot(&x, &dx)).abs() < 1e-12 * dot(&y, &g).abs().max(1.0));
        // The first output is x[0] D[0] alone (no earlier step, no earlier lag).
        let first: Vec<f64> = (0..op.m).map(|d| (0..op.n).map(|i| x[i] * op.kernel[i * op.m + d]).sum()).collect();
        assert!(y[..op.m].iter().zip(&first).all(|(a, b)| (a - b).abs() < 1e-15));
        let x32: Vec<f32> = x.iter().map(|&v| v as f32).collect();
        let g32: Vec<f32> = g.iter().map(|&v| v as f32).collect();
        let one32 = (op.forward(&x32, b, t, 1), op.backward(&g32, b, t, 1));
        for members in [2, 3, 5] {
            assert!(op.forward(&x, b, t, members) == y && op.backward(&g, b, t, members) == dx, "f64, {members}");
            assert!((op.forward(&x32, b, t, members), op.backward(&g32, b, t, members)) == one32, "f32, {members}");
        }
    }
}
