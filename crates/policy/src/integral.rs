//! From the head's output to positions, as one candle op with its own backward: a
//! direct causal convolution with a fixed kernel, then a running sum over time.
//!
//! For the proposed model the kernel is the synergies with phi^-1 folded in
//! (D[tau][n][m] = w_n(tau)[m] - w_n(tau)[M + m]), so the op maps activities to
//! positions relative to the anchor; for the baselines it is the identity at lag 0, a
//! plain running sum of displacements. Candle's own forms (a matmul per lag, cumsum as
//! a T x T matmul) cost O(T^2) and dozens of graph nodes per step.

use candle_core::{CpuStorage, CustomOp1, Layout, Shape, Tensor};
use tvsyn_synergy::Synergies;

use crate::contiguous;
use crate::kernels::Real;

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

    /// out[b][t] = sum_{s <= t} sum_{tau, i} x[b][s - tau][i] D[tau][i].
    fn forward<T: Real>(&self, x: &[T], b: usize, t_len: usize) -> Vec<T> {
        let (n, m, d) = (self.n, self.m, self.kernel_as::<T>());
        let mut out = vec![T::ZERO; b * t_len * m];
        for batch in 0..b {
            let x = &x[batch * t_len * n..(batch + 1) * t_len * n];
            let out = &mut out[batch * t_len * m..(batch + 1) * t_len * m];
            let mut sum = vec![T::ZERO; m];
            for t in 0..t_len {
                for tau in 0..self.k.min(t + 1) {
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

    /// The adjoint: the gradient g of the outputs summed backwards in time (G), then
    /// dx[b][s][i] = sum_{tau, m} G[b][s + tau][m] D[tau][i][m].
    fn backward<T: Real>(&self, g: &[T], b: usize, t_len: usize) -> Vec<T> {
        let (n, m, d) = (self.n, self.m, self.kernel_as::<T>());
        let mut dx = vec![T::ZERO; b * t_len * n];
        let mut suffix = vec![T::ZERO; t_len * m];
        for batch in 0..b {
            let g = &g[batch * t_len * m..(batch + 1) * t_len * m];
            let mut sum = vec![T::ZERO; m];
            for t in (0..t_len).rev() {
                for (s, &v) in sum.iter_mut().zip(&g[t * m..(t + 1) * m]) {
                    *s += v;
                }
                suffix[t * m..(t + 1) * m].copy_from_slice(&sum);
            }
            let dx = &mut dx[batch * t_len * n..(batch + 1) * t_len * n];
            for s in 0..t_len {
                for tau in 0..self.k.min(t_len - s) {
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
            CpuStorage::F32(x) => CpuStorage::F32(self.forward(contiguous(x, layout)?, b, t)),
            CpuStorage::F64(x) => CpuStorage::F64(self.forward(contiguous(x, layout)?, b, t)),
            _ => candle_core::bail!("causal integral: f32 or f64"),
        };
        Ok((out, Shape::from((b, t, self.m))))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad: &Tensor) -> candle_core::Result<Option<Tensor>> {
        let (b, t, n) = arg.dims3()?;
        let grad = grad.contiguous()?.flatten_all()?;
        let dx = match arg.dtype() {
            candle_core::DType::F32 => {
                Tensor::from_vec(self.backward(&grad.to_vec1::<f32>()?, b, t), (b, t, n), arg.device())?
            }
            _ => Tensor::from_vec(self.backward(&grad.to_vec1::<f64>()?, b, t), (b, t, n), arg.device())?,
        };
        Ok(Some(dx))
    }
}
