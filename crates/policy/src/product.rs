//! The head's matrix product as one candle op whose sums run in a fixed order, so that
//! a training gives the same bits on every x86-64 CPU. candle's matmul goes to the
//! `gemm` crate, which picks its kernel and its blocking of the inner dimension from
//! the CPU it finds (AVX2 or AVX-512, the L1 size): the head's weight gradient, a sum
//! over the batch's thousand rows, then rounds differently on an AMD and an Intel
//! machine, and a training of a few hundred epochs drifts apart by several words of
//! success. The fused LSTM's kernels already sum in the same order on every
//! instruction set; this op closes the last gap of the training step. It is small
//! (rows x hidden x outputs, outputs at most 6), so plain loops cost little.

use std::ops::Range;

use candle_core::{CpuStorage, CustomOp2, Layout, Shape, Tensor};
use tvsyn_team as team;

use crate::contiguous;
use crate::kernels::{dispatch_with, simd, Real, Simd};

/// `a` (R, K) times `b` (K, C), row-major; `out[r][c]` sums `a[r][k] b[k][c]` for k
/// in increasing order (each step one multiply and one add, never fused). The rows are
/// split among `members`: each entry is one member's, with the same sum.
fn product<T: Real>(a: &[T], b: &[T], (rows, inner, cols): (usize, usize, usize), members: usize) -> Vec<T> {
    let job = |m: &team::Member| {
        dispatch_with(simd().isa, Rows { a, b, dims: (rows, inner, cols), rows: m.share(rows), transposed: false })
    };
    team::run(members, job).concat()
}

/// `a^T b` for `a` (R, K) and `b` (R, C), row-major: the same sums as [`product`] of `a`'s
/// transpose (over r in increasing order, one multiply and one add each), without
/// copying it: the loops run along a's rows, summed into the result's transpose. The
/// result's rows (a's columns) are split among `members`.
fn transposed_product<T: Real>(a: &[T], b: &[T], dims: (usize, usize, usize), members: usize) -> Vec<T> {
    let job =
        |m: &team::Member| dispatch_with(simd().isa, Rows { a, b, dims, rows: m.share(dims.1), transposed: true });
    team::run(members, job).concat()
}

/// The result's `rows` of [`product`] (`dims` its rows, inner and columns) or, with
/// `transposed`, of [`transposed_product`] (`dims` a's rows and columns and b's columns).
struct Rows<'a, T> {
    a: &'a [T],
    b: &'a [T],
    dims: (usize, usize, usize),
    rows: Range<usize>,
    transposed: bool,
}

impl<T: Real> Simd for Rows<'_, T> {
    type Output = Vec<T>;

    #[inline(always)]
    fn run<const TILE: usize>(self) -> Vec<T> {
        if self.transposed {
            self.of_transposed()
        } else {
            self.of_product()
        }
    }
}

impl<T: Real> Rows<'_, T> {
    #[inline(always)]
    fn of_product(self) -> Vec<T> {
        let Rows { a, b, dims: (_, inner, cols), rows, .. } = self;
        let mut out = vec![T::ZERO; rows.len() * cols];
        for (a_row, out_row) in
            a[rows.start * inner..rows.end * inner].chunks_exact(inner).zip(out.chunks_exact_mut(cols))
        {
            for (&a_rk, b_row) in a_row.iter().zip(b.chunks_exact(cols)) {
                for (o, &b_kc) in out_row.iter_mut().zip(b_row) {
                    *o += a_rk * b_kc;
                }
            }
        }
        out
    }

    #[inline(always)]
    fn of_transposed(self) -> Vec<T> {
        let Rows { a, b, dims: (a_rows, a_cols, cols), rows: ks, .. } = self;
        let width = ks.len();
        let mut out_t = vec![T::ZERO; cols * width];
        for (a_row, b_row) in a.chunks_exact(a_cols).zip(b.chunks_exact(cols)).take(a_rows) {
            for (&b_rc, out_row) in b_row.iter().zip(out_t.chunks_exact_mut(width)) {
                for (o, &a_rk) in out_row.iter_mut().zip(&a_row[ks.clone()]) {
                    *o += a_rk * b_rc;
                }
            }
        }
        let mut out = vec![T::ZERO; width * cols];
        for (c, out_row) in out_t.chunks_exact(width).enumerate() {
            for (k, &v) in out_row.iter().enumerate() {
                out[k * cols + c] = v;
            }
        }
        out
    }
}

/// The team for a product of `macs` multiply-adds split `parts` ways. Its loops run along
/// rows of at most a few hundred entries, at a fraction of the fused kernels' rate per
/// multiply-add, so a product is worth splitting at a tenth of their work.
fn members(macs: usize, parts: usize) -> usize {
    team::members_for(10 * macs, parts)
}

/// `a b`, or with `transposed_lhs` `a^T b`, summed in a fixed order.
struct OrderedProduct {
    transposed_lhs: bool,
}

impl CustomOp2 for OrderedProduct {
    fn name(&self) -> &'static str {
        "ordered-product"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let ((a_rows, a_cols), (inner2, cols)) = (l1.shape().dims2()?, l2.shape().dims2()?);
        // (rows, inner) of the left factor as it enters the product.
        let (rows, inner) = if self.transposed_lhs { (a_cols, a_rows) } else { (a_rows, a_cols) };
        if inner != inner2 {
            candle_core::bail!("ordered product: ({rows}, {inner}) times ({inner2}, {cols})");
        }
        // Both forms take a's stored shape and b's columns.
        fn run<T: Real>(transposed: bool, a: &[T], b: &[T], dims: (usize, usize, usize)) -> Vec<T> {
            let (a_rows, a_cols, cols) = dims;
            if transposed {
                transposed_product(a, b, dims, members(a_rows * a_cols * cols, a_cols))
            } else {
                product(a, b, dims, members(a_rows * a_cols * cols, a_rows))
            }
        }
        let dims = (a_rows, a_cols, cols);
        let out = match (s1, s2) {
            (CpuStorage::F32(a), CpuStorage::F32(b)) => {
                CpuStorage::F32(run(self.transposed_lhs, contiguous(a, l1)?, contiguous(b, l2)?, dims))
            }
            (CpuStorage::F64(a), CpuStorage::F64(b)) => {
                CpuStorage::F64(run(self.transposed_lhs, contiguous(a, l1)?, contiguous(b, l2)?, dims))
            }
            _ => candle_core::bail!("ordered product: two f32 or two f64 tensors"),
        };
        Ok((out, Shape::from((rows, cols))))
    }

    fn bwd(
        &self,
        a: &Tensor,
        b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        if self.transposed_lhs {
            candle_core::bail!("ordered product: the transposed form is the backward pass's, not differentiated");
        }
        // d a = grad b^T and d b = a^T grad, in the same fixed order.
        let da = ordered_matmul(grad, &b.t()?)?;
        let db = a.contiguous()?.apply_op2(&grad.contiguous()?, OrderedProduct { transposed_lhs: true })?;
        Ok((Some(da), Some(db)))
    }
}

/// `a` (R, K) times `b` (K, C) with sums in a fixed order (see the module doc).
pub(crate) fn ordered_matmul(a: &Tensor, b: &Tensor) -> candle_core::Result<Tensor> {
    a.contiguous()?.apply_op2(&b.contiguous()?, OrderedProduct { transposed_lhs: false })
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Var};

    #[test]
    fn a_hand_checked_product_and_its_gradients() {
        // [[1, 2], [3, 4]] [[5], [6]] = [[17], [39]]; for the loss sum(out * [1, 10]):
        // d a = [[5, 6], [50, 60]], d b = a^T [1, 10] = [[31], [42]].
        let a = Var::from_vec(vec![1f32, 2., 3., 4.], (2, 2), &Device::Cpu).unwrap();
        let b = Var::from_vec(vec![5f32, 6.], (2, 1), &Device::Cpu).unwrap();
        let out = ordered_matmul(a.as_tensor(), b.as_tensor()).unwrap();
        assert_eq!(out.to_vec2::<f32>().unwrap(), [[17.], [39.]]);
        let weights = Tensor::from_vec(vec![1f32, 10.], (2, 1), &Device::Cpu).unwrap();
        let grads = (out * weights).unwrap().sum_all().unwrap().backward().unwrap();
        assert_eq!(grads.get(a.as_tensor()).unwrap().to_vec2::<f32>().unwrap(), [[5., 6.], [50., 60.]]);
        assert_eq!(grads.get(b.as_tensor()).unwrap().to_vec2::<f32>().unwrap(), [[31.], [42.]]);
    }

    #[test]
    fn it_agrees_with_candles_product_and_gradients_and_sums_in_order() {
        let values = |n: usize, seed: f64| -> Vec<f64> { (0..n).map(|k| (k as f64 * 0.618 + seed).sin()).collect() };
        // `a` is a view 3 rows into a larger tensor: contiguous, at an offset.
        let whole = Var::from_vec(values(40 * 29, 0.1), (40, 29), &Device::Cpu).unwrap();
        let a = whole.as_tensor().narrow(0, 3, 37).unwrap();
        let b = Var::from_vec(values(29 * 5, 0.2), (29, 5), &Device::Cpu).unwrap();
        let weights = Tensor::from_vec(values(37 * 5, 0.3), (37, 5), &Device::Cpu).unwrap();
        let ours_out = ordered_matmul(&a, b.as_tensor()).unwrap();
        let candle_out = a.matmul(b.as_tensor()).unwrap();
        let ours_grads = (&ours_out * &weights).unwrap().sum_all().unwrap().backward().unwrap();
        let candle_grads = (&candle_out * &weights).unwrap().sum_all().unwrap().backward().unwrap();
        let close = |what: &str, x: &Tensor, y: &Tensor| {
            let (x, y) = (
                x.flatten_all().unwrap().to_vec1::<f64>().unwrap(),
                y.flatten_all().unwrap().to_vec1::<f64>().unwrap(),
            );
            assert_eq!(x.len(), y.len(), "{what}");
            for (i, (x, y)) in x.iter().zip(&y).enumerate() {
                assert!((x - y).abs() <= 1e-13 * (1.0 + y.abs()), "{what}[{i}]: {x} against {y}");
            }
        };
        close("product", &ours_out, &candle_out);
        for (name, var) in [("d whole", whole.as_tensor()), ("d b", b.as_tensor())] {
            close(name, ours_grads.get(var).unwrap(), candle_grads.get(var).unwrap());
        }
        // The order is the textbook one: each entry equals its own left-to-right sum.
        let (ours, av, bv) =
            (ours_out.to_vec2::<f64>().unwrap(), a.to_vec2::<f64>().unwrap(), b.as_tensor().to_vec2::<f64>().unwrap());
        let entry = |r: usize, c: usize| (0..29).fold(0.0, |s, k| s + av[r][k] * bv[k][c]);
        assert!(ours.iter().enumerate().all(|(r, row)| row.iter().enumerate().all(|(c, &v)| v == entry(r, c))));
        // A transposed (strided) input is taken too; a mismatched shape or dtype is refused.
        let at = a.t().unwrap().contiguous().unwrap().t().unwrap();
        assert!(!at.is_contiguous());
        assert_eq!(ordered_matmul(&at, b.as_tensor()).unwrap().to_vec2::<f64>().unwrap(), ours);
        assert!(ordered_matmul(b.as_tensor(), b.as_tensor()).is_err());
        assert!(ordered_matmul(&a.to_dtype(DType::F32).unwrap(), b.as_tensor()).is_err());
        // The weight's gradient a^T grad: each entry its own sum over rows in order.
        let (ga, gw) =
            (ours_grads.get(b.as_tensor()).unwrap().to_vec2::<f64>().unwrap(), weights.to_vec2::<f64>().unwrap());
        let entry = |k: usize, c: usize| (0..37).fold(0.0, |s, r| s + av[r][k] * gw[r][c]);
        assert!(ga.iter().enumerate().all(|(k, row)| row.iter().enumerate().all(|(c, &v)| v == entry(k, c))));
    }

    #[test]
    fn the_bits_do_not_depend_on_the_member_count() {
        // 37 x 29 by 29 x 5, and a^T of 37 x 29 by 37 x 5: rows split 1, 2, 3 and 5 ways.
        let values = |n: usize, seed: f32| -> Vec<f32> { (0..n).map(|k| (k as f32 * 0.618 + seed).sin()).collect() };
        let (a, b, g) = (values(37 * 29, 0.1), values(29 * 5, 0.2), values(37 * 5, 0.3));
        let one = (product(&a, &b, (37, 29, 5), 1), transposed_product(&a, &g, (37, 29, 5), 1));
        assert_eq!((one.0.len(), one.1.len()), (37 * 5, 29 * 5));
        for members in [2, 3, 5] {
            assert!(product(&a, &b, (37, 29, 5), members) == one.0, "{members} members: the product differs");
            assert!(transposed_product(&a, &g, (37, 29, 5), members) == one.1, "{members} members: a^T b differs");
        }
    }
}
