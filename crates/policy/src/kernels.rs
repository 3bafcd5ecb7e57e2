//! The hot loops of the fused LSTM: a matrix product for few rows (the batch) and
//! branch-free sigmoid and tanh, written so the compiler vectorises them.
//!
//! The workspace builds for baseline x86-64, where the compiler may use SSE2 only, so
//! each caller wraps its whole loop in [`with_simd!`]: the same code compiled for
//! AVX-512, for AVX2 + FMA and for the baseline, the best one picked at run time.

use std::ops::{Add, AddAssign, Div, Mul, Neg, Sub};

/// The two element types the fused LSTM runs in (f32 to train, f64 for gradient tests).
pub trait Real:
    candle_core::WithDType
    + faer::traits::ComplexField
    + Copy
    + Send
    + Sync
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + AddAssign
    + 'static
{
    const ZERO: Self;
    const ONE: Self;
    /// e^x; for f32 a polynomial within 2 ulp that vectorises (no libm call).
    fn exp(self) -> Self;
    fn mul_add(self, a: Self, b: Self) -> Self;
}

impl Real for f32 {
    const ZERO: f32 = 0.0;
    const ONE: f32 = 1.0;

    #[inline(always)]
    fn exp(self) -> f32 {
        // e^x = 2^n e^r with n = round(x / ln 2), |r| <= ln 2 / 2; e^r by its Taylor
        // polynomial to degree 7 (error below 2e-8 relative on that range).
        const SHIFTER: f32 = 12_582_912.0; // 1.5 * 2^23: adding it rounds to an integer.
        let x = self.clamp(-87.0, 88.0);
        let shifted = x.mul_add(std::f32::consts::LOG2_E, SHIFTER);
        let n = shifted - SHIFTER;
        let r = n.mul_add(-0.693_359_4, x); // ln 2 in two parts: 0.693359375 is exact.
        let r = n.mul_add(2.121_944_4e-4, r);
        let mut p = 1.0 / 5040.0;
        for c in [1.0 / 720.0, 1.0 / 120.0, 1.0 / 24.0, 1.0 / 6.0, 0.5, 1.0, 1.0] {
            p = p.mul_add(r, c);
        }
        // The low mantissa bits of `shifted` hold n; move it into the exponent field.
        let two_n =
            f32::from_bits((shifted.to_bits().wrapping_sub(SHIFTER.to_bits()) as i32 + 127).wrapping_shl(23) as u32);
        p * two_n
    }

    #[inline(always)]
    fn mul_add(self, a: f32, b: f32) -> f32 {
        f32::mul_add(self, a, b)
    }
}

impl Real for f64 {
    const ZERO: f64 = 0.0;
    const ONE: f64 = 1.0;

    #[inline(always)]
    fn exp(self) -> f64 {
        f64::exp(self)
    }

    #[inline(always)]
    fn mul_add(self, a: f64, b: f64) -> f64 {
        f64::mul_add(self, a, b)
    }
}

#[inline(always)]
pub fn sigmoid<T: Real>(x: T) -> T {
    T::ONE / (T::ONE + (-x).exp())
}

/// tanh(x) = 1 - 2 / (1 + e^(2x)): saturates to +-1 without a branch.
#[inline(always)]
pub fn tanh<T: Real>(x: T) -> T {
    let two = T::ONE + T::ONE;
    T::ONE - two / (T::ONE + (two * x).exp())
}

/// `out` (rows x cols) += `a` (rows x inner) `w` (inner x cols), all row-major. Made for
/// few rows (the batch): blocks of up to four rows times `TILE` columns accumulate in
/// registers over the whole inner dimension, with no packing of `w`.
#[inline(always)]
pub fn gemm_acc<T: Real, const TILE: usize>(out: &mut [T], a: &[T], w: &[T], rows: usize, inner: usize, cols: usize) {
    assert!(out.len() == rows * cols && a.len() == rows * inner && w.len() == inner * cols);
    if rows > 8 {
        // Each block of four rows streams all of `w` again; past a few blocks faer's
        // packed product wins (batch 48: 295 -> see docs/policy.md).
        faer::linalg::matmul::matmul(
            faer::MatMut::from_row_major_slice_mut(out, rows, cols),
            faer::Accum::Add,
            faer::MatRef::from_row_major_slice(a, rows, inner),
            faer::MatRef::from_row_major_slice(w, inner, cols),
            T::ONE,
            faer::Par::Seq,
        );
        return;
    }
    let mut r0 = 0;
    while r0 < rows {
        let block = (rows - r0).min(4);
        let out = &mut out[r0 * cols..(r0 + block) * cols];
        let a = &a[r0 * inner..(r0 + block) * inner];
        match block {
            4 => row_block::<T, 4, TILE>(out, a, w, inner, cols),
            3 => row_block::<T, 3, TILE>(out, a, w, inner, cols),
            2 => row_block::<T, 2, TILE>(out, a, w, inner, cols),
            _ => row_block::<T, 1, TILE>(out, a, w, inner, cols),
        }
        r0 += block;
    }
}

#[inline(always)]
fn row_block<T: Real, const R: usize, const TILE: usize>(out: &mut [T], a: &[T], w: &[T], inner: usize, cols: usize) {
    let mut j0 = 0;
    while j0 + TILE <= cols {
        let mut acc = [[T::ZERO; TILE]; R];
        for (r, acc) in acc.iter_mut().enumerate() {
            acc.copy_from_slice(&out[r * cols + j0..r * cols + j0 + TILE]);
        }
        for k in 0..inner {
            let wk: &[T; TILE] = w[k * cols + j0..k * cols + j0 + TILE].try_into().expect("tile");
            for (r, acc) in acc.iter_mut().enumerate() {
                let s = a[r * inner + k];
                for (acc, &wv) in acc.iter_mut().zip(wk) {
                    *acc = s.mul_add(wv, *acc);
                }
            }
        }
        for (r, acc) in acc.iter().enumerate() {
            out[r * cols + j0..r * cols + j0 + TILE].copy_from_slice(acc);
        }
        j0 += TILE;
    }
    for r in 0..R {
        for j in j0..cols {
            let mut s = out[r * cols + j];
            for k in 0..inner {
                s = a[r * inner + k].mul_add(w[k * cols + j], s);
            }
            out[r * cols + j] = s;
        }
    }
}

/// Runs `$body` (an expression using the const `TILE`, the column tile of
/// [`gemm_acc`]) compiled for the best instruction set this CPU has.
macro_rules! with_simd {
    (|$tile:ident| $body:expr) => {{
        #[cfg(target_arch = "x86_64")]
        {
            #[target_feature(enable = "avx512f,avx2,fma")]
            unsafe fn avx512<R>(f: impl FnOnce() -> R) -> R {
                f()
            }
            #[target_feature(enable = "avx2,fma")]
            unsafe fn avx2<R>(f: impl FnOnce() -> R) -> R {
                f()
            }
            if std::arch::is_x86_feature_detected!("avx512f") {
                const $tile: usize = 32;
                // SAFETY: the CPU has the features the function is compiled for.
                unsafe { avx512(|| $body) }
            } else if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                const $tile: usize = 16;
                // SAFETY: as above.
                unsafe { avx2(|| $body) }
            } else {
                const $tile: usize = 8;
                $body
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            const $tile: usize = 8;
            $body
        }
    }};
}
pub(crate) use with_simd;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_exp_is_within_a_few_ulp_of_libm() {
        // Down to e^-80: below about e^-87.3 the true result is subnormal.
        let mut worst: f32 = 0.0;
        for i in -80_000..88_000 {
            let x = i as f32 * 1e-3;
            let (fast, exact) = (Real::exp(x), (x as f64).exp());
            worst = worst.max(((fast as f64 - exact) / exact).abs() as f32);
        }
        assert!(worst < 2.0 * f32::EPSILON, "worst relative error {worst}");
        assert_eq!(Real::exp(-200.0f32), Real::exp(-87.0f32), "clamped below");
        assert!(Real::exp(200.0f32).is_finite());
    }

    #[test]
    fn sigmoid_and_tanh_match_their_definitions() {
        for i in -2000..=2000 {
            let x = i as f32 * 0.01;
            let xd = x as f64;
            assert!((sigmoid(x) as f64 - 1.0 / (1.0 + (-xd).exp())).abs() < 2e-7, "sigmoid({x})");
            assert!((tanh(x) as f64 - xd.tanh()).abs() < 3e-7, "tanh({x})");
        }
        assert_eq!((tanh(50.0f32), tanh(-50.0f32)), (1.0, -1.0));
    }

    #[test]
    fn gemm_matches_the_textbook_product_for_every_block_shape() {
        // 1..=6 rows cover the 4-row block and each remainder, 11 the hand-over to faer;
        // 37 columns a tile and a tail.
        let (inner, cols) = (7, 37);
        for rows in [1, 2, 3, 4, 5, 6, 11] {
            let a: Vec<f64> = (0..rows * inner).map(|i| (i as f64 * 0.37).sin()).collect();
            let w: Vec<f64> = (0..inner * cols).map(|i| (i as f64 * 0.11).cos()).collect();
            let start: Vec<f64> = (0..rows * cols).map(|i| i as f64).collect();
            let mut out = start.clone();
            with_simd!(|TILE| gemm_acc::<f64, TILE>(&mut out, &a, &w, rows, inner, cols));
            for r in 0..rows {
                for j in 0..cols {
                    let expected =
                        start[r * cols + j] + (0..inner).map(|k| a[r * inner + k] * w[k * cols + j]).sum::<f64>();
                    assert!((out[r * cols + j] - expected).abs() < 1e-12, "rows {rows}: ({r}, {j})");
                }
            }
        }
    }
}
