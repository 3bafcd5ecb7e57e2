//! softplus(x) = log(1 + e^x) as one candle op with its own backward (candle has no
//! softplus and no log1p): max(x, 0) + log1p(e^-|x|), exact for every x. Built from
//! candle's ops as relu(x) + log(1 + e^-|x|), the activities near zero (softplus of
//! about -6 and below, where the proposed model starts) lost their low digits in f32:
//! 1 + e^-6 rounds away 5e-5 of the activity (measured against PyTorch's reference).

use candle_core::{CpuStorage, CustomOp1, Layout, Shape, Tensor};

use crate::contiguous;
use crate::kernels::Real;

pub(crate) struct Softplus;

/// Computed in f64 with libm's exp (the fast exp of the LSTM gates stops at e^-87, and
/// the activities of f32 go below that).
fn forward<T: Real>(x: &[T]) -> Vec<T> {
    x.iter()
        .map(|&v| {
            let v = v.to_f64();
            T::from_f64(v.max(0.0) + (-v.abs()).exp().ln_1p())
        })
        .collect()
}

/// d softplus / dx = sigmoid(x), times the gradient of the output.
fn backward<T: Real>(x: &[T], grad: &[T]) -> Vec<T> {
    x.iter()
        .zip(grad)
        .map(|(&v, &g)| {
            let v = v.to_f64();
            let e = (-v.abs()).exp();
            let sigmoid = if v >= 0.0 { 1.0 / (1.0 + e) } else { e / (1.0 + e) };
            T::from_f64(g.to_f64() * sigmoid)
        })
        .collect()
}

impl CustomOp1 for Softplus {
    fn name(&self) -> &'static str {
        "softplus"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let out = match storage {
            CpuStorage::F32(x) => CpuStorage::F32(forward(contiguous(x, layout)?)),
            CpuStorage::F64(x) => CpuStorage::F64(forward(contiguous(x, layout)?)),
            _ => candle_core::bail!("softplus: f32 or f64"),
        };
        Ok((out, layout.shape().clone()))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad: &Tensor) -> candle_core::Result<Option<Tensor>> {
        let (arg_flat, grad_flat) = (arg.contiguous()?.flatten_all()?, grad.contiguous()?.flatten_all()?);
        let dx = match arg.dtype() {
            candle_core::DType::F32 => Tensor::from_vec(
                backward(&arg_flat.to_vec1::<f32>()?, &grad_flat.to_vec1::<f32>()?),
                arg.shape(),
                arg.device(),
            )?,
            _ => Tensor::from_vec(
                backward(&arg_flat.to_vec1::<f64>()?, &grad_flat.to_vec1::<f64>()?),
                arg.shape(),
                arg.device(),
            )?,
        };
        Ok(Some(dx))
    }
}

/// softplus of every element of `x`.
pub fn softplus(x: &Tensor) -> crate::Result<Tensor> {
    Ok(x.contiguous()?.apply_op1(Softplus)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn softplus_is_exact_where_the_sum_of_candle_ops_was_not() {
        // log(1 + e^x) in f64 by its series where e^x is tiny, by the formula elsewhere.
        let exact = |x: f64| if x < -30.0 { x.exp() } else { x.max(0.0) + (-x.abs()).exp().ln_1p() };
        for x in [-90.0f32, -20.0, -10.0, -6.0, -1.0, 0.0, 0.5, 3.0, 30.0] {
            // Correctly rounded to f32 (below 1.2e-38, subnormal: to its coarser grid).
            let (got, want) = (forward(&[x])[0], exact(x as f64) as f32);
            assert!((got - want).abs() <= f32::EPSILON * want, "softplus({x}) = {got}, not {want}");
        }
        assert_eq!(forward(&[-200.0f64])[0], 0.0f64.max(-200.0) + (-200.0f64).exp().ln_1p());
    }

    #[test]
    fn the_gradient_is_the_sigmoid() {
        for x in [-40.0f64, -3.0, -0.1, 0.0, 0.2, 5.0, 40.0] {
            let h = 1e-6;
            let numeric = (forward(&[x + h])[0] - forward(&[x - h])[0]) / (2.0 * h);
            let analytic = backward(&[x], &[1.0])[0];
            assert!((numeric - analytic).abs() < 1e-8, "softplus'({x}): {numeric} vs {analytic}");
            assert!((analytic - 1.0 / (1.0 + (-x).exp())).abs() < 1e-15);
        }
        assert_eq!(backward(&[1.0f64, -2.0], &[2.0, 0.0]), vec![2.0 / (1.0 + (-1.0f64).exp()), 0.0]);
    }
}
