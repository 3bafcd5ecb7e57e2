//! Adam (Kingma and Ba) as a `candle_nn::Optimizer`, with its state in plain tensors, so
//! that a checkpoint holds it and a resumed run continues exactly (candle_nn's AdamW
//! keeps its moments private).
//!
//! The update runs in place, one pass over each of the moments and the parameter (as
//! candle ops it was about ten temporary tensors per variable and step), each pass split
//! among the team when the variable is large.

use candle_core::backprop::GradStore;
use candle_core::{CpuStorage, InplaceOp2, InplaceOp3, Layout, Tensor, Var};
use candle_nn::Optimizer;

use std::ops::Range;

use tvsyn_team::{self as team, Shared};

use crate::kernels::{dispatch_with, simd, Real, Simd};
use crate::{contiguous, contiguous_mut};

/// Adam's settings (PyTorch's defaults but for the rate).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamConfig {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
}

impl AdamConfig {
    /// The rate `lr` with beta1 0.9, beta2 0.999 and eps 1e-8.
    pub fn new(lr: f64) -> Self {
        AdamConfig { lr, beta1: 0.9, beta2: 0.999, eps: 1e-8 }
    }
}

pub struct Adam {
    vars: Vec<Var>,
    pub config: AdamConfig,
    /// Updates taken so far (Adam's t).
    pub steps: u64,
    /// First and second moments, one per variable, in the variables' order.
    pub m: Vec<Tensor>,
    pub v: Vec<Tensor>,
}

impl Adam {
    /// The variables it updates, in the moments' order.
    pub fn vars(&self) -> &[Var] {
        &self.vars
    }
}

impl Optimizer for Adam {
    type Config = AdamConfig;

    fn new(vars: Vec<Var>, config: AdamConfig) -> candle_core::Result<Self> {
        let zeros = |v: &Var| v.as_tensor().zeros_like();
        let m = vars.iter().map(zeros).collect::<candle_core::Result<_>>()?;
        let v = vars.iter().map(zeros).collect::<candle_core::Result<_>>()?;
        Ok(Adam { vars, config, steps: 0, m, v })
    }

    /// One update from `grads`. Variables without a gradient are left.
    fn step(&mut self, grads: &GradStore) -> candle_core::Result<()> {
        self.steps += 1;
        let c = self.config;
        let t = self.steps as i32;
        let (c1, c2) = (1.0 - c.beta1.powi(t), 1.0 - c.beta2.powi(t));
        for (i, var) in self.vars.iter().enumerate() {
            let Some(g) = grads.get(var.as_tensor()) else { continue };
            self.m[i].inplace_op2(g, &Moment { decay: c.beta1, square: false })?;
            self.v[i].inplace_op2(g, &Moment { decay: c.beta2, square: true })?;
            let update = Update { lr: c.lr, c1, c2, eps: c.eps };
            var.as_tensor().inplace_op3(&self.m[i], &self.v[i], &update)?;
        }
        Ok(())
    }

    fn learning_rate(&self) -> f64 {
        self.config.lr
    }

    fn set_learning_rate(&mut self, lr: f64) {
        self.config.lr = lr;
    }
}

/// A moment's running average: m = decay m + (1 - decay) g, or of g^2 with `square`.
struct Moment {
    decay: f64,
    square: bool,
}

impl Moment {
    fn apply<T: Real>(&self, m: &mut [T], g: &[T], members: usize) {
        in_parts(m, members, |m, range| dispatch_with(simd().isa, MomentPart { op: self, m, g: &g[range] }));
    }
}

struct MomentPart<'a, T> {
    op: &'a Moment,
    m: &'a mut [T],
    g: &'a [T],
}

impl<T: Real> Simd for MomentPart<'_, T> {
    type Output = ();

    #[inline(always)]
    fn run<const TILE: usize>(self) {
        let (decay, rest) = (T::from_f64(self.op.decay), T::from_f64(1.0 - self.op.decay));
        for (m, &g) in self.m.iter_mut().zip(self.g) {
            let x = if self.op.square { g * g } else { g };
            *m = decay * *m + rest * x;
        }
    }
}

/// The team for an update of `n` elements: an element takes about as long as 30 of the
/// fused kernels' multiply-adds (memory accesses, a division); 16 is on the safe side.
fn members(n: usize) -> usize {
    team::members_for(16 * n, n)
}

/// Runs `part` on `members` near-equal parts of `values` (each with its range of indices).
/// Every element is computed alone, by separate multiplies and adds (never fused), so
/// neither the split nor the instruction set changes a bit.
fn in_parts<T: Real>(values: &mut [T], members: usize, part: impl Fn(&mut [T], Range<usize>) + Sync) {
    let n = values.len();
    let shared = Shared::new(values);
    team::run(members, |m| {
        let range = m.share(n);
        // SAFETY: the members' ranges are disjoint.
        part(unsafe { shared.part_mut(range.clone()) }, range)
    });
}

impl InplaceOp2 for Moment {
    fn name(&self) -> &'static str {
        "adam-moment"
    }

    fn cpu_fwd(&self, s1: &mut CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> candle_core::Result<()> {
        let members = members(l1.shape().elem_count());
        match (s1, s2) {
            (CpuStorage::F32(m), CpuStorage::F32(g)) => self.apply(contiguous_mut(m, l1)?, contiguous(g, l2)?, members),
            (CpuStorage::F64(m), CpuStorage::F64(g)) => self.apply(contiguous_mut(m, l1)?, contiguous(g, l2)?, members),
            _ => candle_core::bail!("adam: f32 or f64, both alike"),
        }
        Ok(())
    }
}

/// The parameter's step: p -= lr (m / c1) / (sqrt(v / c2) + eps).
struct Update {
    lr: f64,
    c1: f64,
    c2: f64,
    eps: f64,
}

impl Update {
    fn apply<T: Real>(&self, p: &mut [T], m: &[T], v: &[T], members: usize) {
        in_parts(p, members, |p, range| {
            dispatch_with(simd().isa, UpdatePart { op: self, p, m: &m[range.clone()], v: &v[range] })
        });
    }
}

struct UpdatePart<'a, T> {
    op: &'a Update,
    p: &'a mut [T],
    m: &'a [T],
    v: &'a [T],
}

impl<T: Real> Simd for UpdatePart<'_, T> {
    type Output = ();

    #[inline(always)]
    fn run<const TILE: usize>(self) {
        let op = self.op;
        let (lr, c1, c2, eps) = (T::from_f64(op.lr), T::from_f64(op.c1), T::from_f64(op.c2), T::from_f64(op.eps));
        for ((p, &m), &v) in self.p.iter_mut().zip(self.m).zip(self.v) {
            *p -= lr * (m / c1) / ((v / c2).sqrt() + eps);
        }
    }
}

impl InplaceOp3 for Update {
    fn name(&self) -> &'static str {
        "adam-update"
    }

    fn cpu_fwd(
        &self,
        s1: &mut CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<()> {
        let members = members(l1.shape().elem_count());
        match (s1, s2, s3) {
            (CpuStorage::F32(p), CpuStorage::F32(m), CpuStorage::F32(v)) => {
                self.apply(contiguous_mut(p, l1)?, contiguous(m, l2)?, contiguous(v, l3)?, members)
            }
            (CpuStorage::F64(p), CpuStorage::F64(m), CpuStorage::F64(v)) => {
                self.apply(contiguous_mut(p, l1)?, contiguous(m, l2)?, contiguous(v, l3)?, members)
            }
            _ => candle_core::bail!("adam: f32 or f64, all alike"),
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use candle_core::{DType, Device};

    use super::*;

    #[test]
    fn three_steps_follow_the_textbook_update() {
        // loss = sum(w * p): the gradient is w, whatever p is; the textbook's recursion
        // in f64 beside it.
        let p0 = [0.5, -1.0, 2.0, 0.0];
        let weights = [[1.0, -2.0, 0.5, 0.0], [0.5, -2.0, 1.0, 3.0], [-1.0, 1.0, 0.25, 3.0]];
        let var = Var::from_tensor(&Tensor::new(&p0, &Device::Cpu).unwrap()).unwrap();
        let mut adam = Adam::new(vec![var.clone()], AdamConfig::new(0.01)).unwrap();
        let (mut p, mut m, mut v) = (p0, [0.0; 4], [0.0; 4]);
        for (t, w) in weights.iter().enumerate() {
            let loss = (var.as_tensor() * Tensor::new(w, &Device::Cpu).unwrap()).unwrap().sum_all().unwrap();
            adam.backward_step(&loss).unwrap();
            let t = t as i32 + 1;
            for j in 0..4 {
                m[j] = 0.9 * m[j] + 0.1 * w[j];
                v[j] = 0.999 * v[j] + 0.001 * w[j] * w[j];
                let (m_hat, v_hat) = (m[j] / (1.0 - 0.9f64.powi(t)), v[j] / (1.0 - 0.999f64.powi(t)));
                p[j] -= 0.01 * m_hat / (v_hat.sqrt() + 1e-8);
            }
            let got: Vec<f64> = var.as_tensor().to_vec1().unwrap();
            for (g, e) in got.iter().zip(&p) {
                assert!((g - e).abs() < 1e-15, "step {t}: {g} vs {e}");
            }
        }
        assert_eq!(adam.steps, 3);
    }

    #[test]
    fn the_first_step_moves_each_parameter_by_lr_against_its_gradient() {
        // m_hat / sqrt(v_hat) = g / |g| after one step; no gradient, no move.
        let var = Var::from_tensor(&Tensor::new(&[1.0f32, 1.0, 1.0], &Device::Cpu).unwrap()).unwrap();
        let mut adam = Adam::new(vec![var.clone()], AdamConfig::new(0.1)).unwrap();
        let w = Tensor::new(&[3.0f32, -0.5, 0.0], &Device::Cpu).unwrap();
        adam.backward_step(&(var.as_tensor() * w).unwrap().sum_all().unwrap()).unwrap();
        let got: Vec<f32> = var.as_tensor().to_vec1().unwrap();
        assert!((got[0] - 0.9).abs() < 1e-6 && (got[1] - 1.1).abs() < 1e-6 && got[2] == 1.0, "{got:?}");
        assert_eq!(adam.m[0].dtype(), DType::F32);
    }

    #[test]
    fn the_bits_do_not_depend_on_the_member_count() {
        // 1001 elements split 1, 2, 3 and 5 ways, in f32 and f64.
        fn run<T: Real>(members: usize) -> [Vec<T>; 3] {
            let values =
                |seed: f64| -> Vec<T> { (0..1001).map(|k| T::from_f64((k as f64 * 0.618 + seed).sin())).collect() };
            let (g, mut m, mut v, mut p) = (values(0.1), values(0.2), values(0.3), values(0.4));
            for x in v.iter_mut() {
                *x = *x * *x;
            }
            Moment { decay: 0.9, square: false }.apply(&mut m, &g, members);
            Moment { decay: 0.999, square: true }.apply(&mut v, &g, members);
            Update { lr: 0.01, c1: 0.19, c2: 0.002, eps: 1e-8 }.apply(&mut p, &m, &v, members);
            [m, v, p]
        }
        let (one, one64) = (run::<f32>(1), run::<f64>(1));
        assert!(one[2].iter().all(|x| x.is_finite()));
        for members in [2, 3, 5] {
            assert!(run::<f32>(members) == one, "f32, {members} members differ from one");
            assert!(run::<f64>(members) == one64, "f64, {members} members differ from one");
        }
    }
}
