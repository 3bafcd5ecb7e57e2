//! The hot loops of the fused LSTM: a register-tiled matrix product and branch-free
//! sigmoid and tanh, written so the compiler vectorises them.
//!
//! The workspace builds for baseline x86-64, where the compiler may use SSE2 only, so
//! each hot loop runs through [`dispatch_with`]: the same code compiled for AVX-512, for
//! AVX2 + FMA and for the baseline, the fastest on this CPU measured once at run time
//! ([`simd`]).

use std::ops::{Add, AddAssign, Div, Mul, Neg, Range, Sub, SubAssign};

mod isa;
pub(crate) use isa::{dispatch_with, Simd};
pub use isa::{simd, Isa, SimdChoice};

/// The two element types the fused LSTM runs in (f32 to train, f64 for gradient tests).
pub trait Real:
    candle_core::WithDType
    + Copy
    + Send
    + Sync
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + AddAssign
    + SubAssign
    + 'static
{
    const ZERO: Self;
    const ONE: Self;
    /// e^x; for f32 a polynomial within 2 ulp that vectorises (no libm call).
    fn exp(self) -> Self;
    fn mul_add(self, a: Self, b: Self) -> Self;
    fn sqrt(self) -> Self;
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

    #[inline(always)]
    fn sqrt(self) -> f32 {
        f32::sqrt(self)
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

    #[inline(always)]
    fn sqrt(self) -> f64 {
        f64::sqrt(self)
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

/// The left-hand operand of [`gemm_acc`], (rows x inner), its slice starting at element
/// (0, 0).
#[derive(Clone, Copy)]
pub enum Lhs<'a, T> {
    /// Row-major with leading dimension `ld`.
    RowMajor(&'a [T], usize),
    /// Packed by [`pack_row_groups`]: groups of [`ROW_GROUP`] rows, each group's columns
    /// one after the other, so a row block reads one run of memory. The weight gradients
    /// take their (steps x units) inputs this way: read transposed in place, each step
    /// of a row block was a new cache line 1 KiB from the last, and the product ran at a
    /// fraction of the others' rate.
    RowGroups(&'a [T]),
}

/// How many inner steps ahead a block of four rows or fewer prefetches its packed w
/// (see [`tile`]).
const PREFETCH_K: usize = 16;

/// Rows per group of [`Lhs::RowGroups`]: the tallest row block of [`gemm_acc`].
pub const ROW_GROUP: usize = 8;

/// Packs the (rows x inner) matrix stored as its transpose in `src` (element (r, k) at
/// `k * ld + r`) into row groups ([`Lhs::RowGroups`]): element (r, k) at
/// `(r / ROW_GROUP) * ROW_GROUP * inner + k * ROW_GROUP + r % ROW_GROUP`, the last group
/// padded with zeros.
pub fn pack_row_groups<T: Real>(src: &[T], ld: usize, rows: usize, inner: usize) -> Vec<T> {
    let mut out = vec![T::ZERO; rows.div_ceil(ROW_GROUP) * ROW_GROUP * inner];
    for (g, group) in out.chunks_exact_mut(ROW_GROUP * inner).enumerate() {
        let (r0, width) = (g * ROW_GROUP, (rows - g * ROW_GROUP).min(ROW_GROUP));
        for (k, column) in group.chunks_exact_mut(ROW_GROUP).enumerate() {
            column[..width].copy_from_slice(&src[k * ld + r0..k * ld + r0 + width]);
        }
    }
    out
}

/// Where element (k, j) of a packed matrix of `inner` rows lies: column tiles of
/// `TILE`, the last padded with zeros, each `inner` rows of `TILE` contiguous (one tile
/// is one run of memory, which the hardware prefetches and the TLB covers: a column
/// tile of a row-major 4H-wide matrix touches a new page every row).
#[inline(always)]
pub fn packed_index<const TILE: usize>(inner: usize, k: usize, j: usize) -> usize {
    (j / TILE) * inner * TILE + k * TILE + j % TILE
}

/// Packs the (inner x cols) matrix whose element (k, j) is `at(k, j)` (see
/// [`packed_index`]) one element at a time: the reference of the packers below, which
/// copy runs.
#[cfg(test)]
pub fn pack<T: Real, const TILE: usize>(inner: usize, cols: usize, at: impl Fn(usize, usize) -> T) -> Vec<T> {
    let mut out = vec![T::ZERO; cols.div_ceil(TILE) * TILE * inner];
    for k in 0..inner {
        for j in 0..cols {
            out[packed_index::<TILE>(inner, k, j)] = at(k, j);
        }
    }
    out
}

/// Packs (see [`packed_index`]) the columns `ranges` (one after the other) of the row-major matrix `src`
/// of `inner` rows and leading dimension `ld`, copied run by run.
#[inline(always)]
pub fn pack_columns<T: Real, const TILE: usize>(src: &[T], ld: usize, inner: usize, ranges: &[Range<usize>]) -> Vec<T> {
    let cols: usize = ranges.iter().map(|r| r.len()).sum();
    let mut out = vec![T::ZERO; cols.div_ceil(TILE) * TILE * inner];
    for k in 0..inner {
        let mut j = 0;
        for range in ranges {
            let mut row = &src[k * ld + range.start..k * ld + range.end];
            while !row.is_empty() {
                // Up to the end of output column j's tile.
                let run = row.len().min(TILE - j % TILE);
                let at = packed_index::<TILE>(inner, k, j);
                out[at..at + run].copy_from_slice(&row[..run]);
                (row, j) = (&row[run..], j + run);
            }
        }
    }
    out
}

/// Packs (see [`packed_index`]) the transpose of rows `rows` of the row-major matrix `src` (leading
/// dimension and row length `inner`): element (k, j) is `src[(rows.start + j) * inner + k]`.
#[inline(always)]
pub fn pack_transposed<T: Real, const TILE: usize>(src: &[T], inner: usize, rows: Range<usize>) -> Vec<T> {
    let cols = rows.len();
    let mut out = vec![T::ZERO; cols.div_ceil(TILE) * TILE * inner];
    for (j, r) in rows.enumerate() {
        let tile = &mut out[(j / TILE) * inner * TILE + j % TILE..];
        for (k, &v) in src[r * inner..(r + 1) * inner].iter().enumerate() {
            tile[k * TILE] = v;
        }
    }
    out
}

/// `out` (rows x cols) += `a` (rows x inner) `w` (inner x cols), `out` row-major with
/// leading dimension `ldo` (its slice starting at element (0, 0)), `w` packed (see [`packed_index`]).
/// Blocks of [`tall_block`] rows (four or fewer at the end, and for the batch of a
/// recurrent step) times `TILE` columns accumulate in registers over the whole inner
/// dimension; the column tiles are the outer loop, so one tile of `w` (inner x TILE)
/// stays in cache while every row block passes over it. The last, narrower tile is
/// computed whole (the packing pads it with zeros) and only its columns are stored.
/// Each output element is the same chain of fused multiply-adds over `k = 0..inner` in
/// every path (any block, tile or width, any instruction set), so splitting a product
/// by rows or columns between threads does not change a bit of it.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub fn gemm_acc<T: Real, const TILE: usize>(
    out: &mut [T],
    ldo: usize,
    a: Lhs<T>,
    w: &[T],
    rows: usize,
    inner: usize,
    cols: usize,
) {
    if rows == 0 || cols == 0 {
        return;
    }
    assert!(out.len() >= (rows - 1) * ldo + cols, "gemm: out too short");
    match a {
        Lhs::RowMajor(a, ld) => assert!(inner == 0 || a.len() > (rows - 1) * ld + inner - 1, "gemm: a too short"),
        Lhs::RowGroups(a) => assert!(a.len() >= rows.div_ceil(ROW_GROUP) * ROW_GROUP * inner, "gemm: a too short"),
    }
    assert!(w.len() >= cols.div_ceil(TILE) * TILE * inner, "gemm: packed w too short");
    let tall = tall_block(TILE);
    let mut j0 = 0;
    while j0 < cols {
        let width = (cols - j0).min(TILE);
        let (w, ldw) = (&w[j0 * inner..], TILE);
        let mut r0 = 0;
        while r0 < rows {
            let block = if rows - r0 >= tall { tall } else { (rows - r0).min(4) };
            // A block never crosses a row group: blocks of `tall` (8 or 4) from row 0, then
            // of 4 or fewer. Element (r0 + r, k) of a at a[r * ars + k * acs].
            let a = match a {
                Lhs::RowMajor(a, ld) => (&a[r0 * ld..], ld, 1),
                Lhs::RowGroups(a) => (&a[(r0 / ROW_GROUP) * ROW_GROUP * inner + r0 % ROW_GROUP..], 1, ROW_GROUP),
            };
            let out = &mut out[r0 * ldo + j0..];
            if width == TILE {
                block_product::<T, TILE>(out, ldo, a, w, ldw, inner, block);
            } else {
                // The narrower last tile, computed whole in a buffer of full tiles: the
                // tile's accumulators stay in registers only if every copy has a fixed
                // length (copied by a run-time width, they lived in memory: 9 x slower).
                let mut buffer = [[T::ZERO; TILE]; ROW_GROUP];
                for (r, row) in buffer.iter_mut().take(block).enumerate() {
                    row[..width].copy_from_slice(&out[r * ldo..r * ldo + width]);
                }
                block_product::<T, TILE>(buffer.as_flattened_mut(), TILE, a, w, ldw, inner, block);
                for (r, row) in buffer.iter().take(block).enumerate() {
                    out[r * ldo..r * ldo + width].copy_from_slice(&row[..width]);
                }
            }
            r0 += block;
        }
        j0 += width;
    }
}

/// One block of `block` rows by a whole tile.
#[inline(always)]
fn block_product<T: Real, const TILE: usize>(
    out: &mut [T],
    ldo: usize,
    a: (&[T], usize, usize),
    w: &[T],
    ldw: usize,
    inner: usize,
    block: usize,
) {
    match block {
        8 => tile::<T, 8, TILE>(out, ldo, a, w, ldw, inner),
        4 => tile::<T, 4, TILE>(out, ldo, a, w, ldw, inner),
        3 => tile::<T, 3, TILE>(out, ldo, a, w, ldw, inner),
        2 => tile::<T, 2, TILE>(out, ldo, a, w, ldw, inner),
        _ => tile::<T, 1, TILE>(out, ldo, a, w, ldw, inner),
    }
}

/// The rows of [`gemm_acc`]'s tallest block for a column tile of `tile` f32: its
/// `rows x tile` accumulators must stay in the vector registers with a row of `w` and a
/// broadcast beside them. Eight rows of 32 are 16 of AVX-512's 32 registers; eight rows
/// of AVX2's 16 were all of its 16 registers and spilled, so narrower tiles take blocks
/// of four.
pub const fn tall_block(tile: usize) -> usize {
    if tile >= 32 {
        8
    } else {
        4
    }
}

#[inline(always)]
fn tile<T: Real, const R: usize, const TILE: usize>(
    out: &mut [T],
    ldo: usize,
    (a, ars, acs): (&[T], usize, usize),
    w: &[T],
    ldw: usize,
    inner: usize,
) {
    let mut acc = [[T::ZERO; TILE]; R];
    for (r, acc) in acc.iter_mut().enumerate() {
        acc.copy_from_slice(&out[r * ldo..r * ldo + TILE]);
    }
    if inner == 0 {
        return;
    }
    // Checked once here, not per multiply-add: an index check per row and step was a
    // large share of the hot loop's instructions.
    assert!(
        (R - 1) * ars + (inner - 1) * acs < a.len() && (inner - 1) * ldw + TILE <= w.len(),
        "gemm tile: operands too short"
    );
    let (a, w) = (a.as_ptr(), w.as_ptr());
    for k in 0..inner {
        // A recurrent step's product (the batch's four rows or fewer) uses each line of
        // w once per time step, read from L2: asking for it ahead hides the wait; taller
        // blocks reuse each line and do not need it.
        #[cfg(target_arch = "x86_64")]
        if R <= 4 {
            let ahead = w.wrapping_add((k + PREFETCH_K) * ldw) as *const i8;
            let line = 64 / std::mem::size_of::<T>();
            for l in (0..TILE).step_by(line) {
                // SAFETY: prefetching is a hint; it may name any address.
                unsafe {
                    std::arch::x86_64::_mm_prefetch(
                        ahead.wrapping_add(l * std::mem::size_of::<T>()),
                        std::arch::x86_64::_MM_HINT_T0,
                    )
                };
            }
        }
        // SAFETY: k < inner and r < R: within the bounds asserted above.
        let wk = unsafe { &*w.add(k * ldw).cast::<[T; TILE]>() };
        for (r, acc) in acc.iter_mut().enumerate() {
            // SAFETY: as above.
            let s = unsafe { *a.add(r * ars + k * acs) };
            for (acc, &wv) in acc.iter_mut().zip(wk) {
                *acc = s.mul_add(wv, *acc);
            }
        }
    }
    for (r, acc) in acc.iter().enumerate() {
        out[r * ldo..r * ldo + TILE].copy_from_slice(acc);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// gemm_acc as a dispatched job, as the fused ops run it, w row-major.
    struct Gemm<'a, T> {
        out: &'a mut [T],
        ldo: usize,
        a: Lhs<'a, T>,
        w: &'a [T],
        ldw: usize,
        shape: (usize, usize, usize),
    }

    impl<T: Real> Simd for Gemm<'_, T> {
        type Output = ();
        #[inline(always)]
        fn run<const TILE: usize>(self) {
            let (rows, inner, cols) = self.shape;
            let panel = pack::<T, TILE>(inner, cols, |k, j| self.w[k * self.ldw + j]);
            gemm_acc::<T, TILE>(self.out, self.ldo, self.a, &panel, rows, inner, cols);
        }
    }

    #[test]
    fn packing_runs_and_transposes_equal_packing_element_by_element() {
        // 9 rows x 70 columns, leading dimension 75: runs cross tile boundaries at every
        // tile width, and the last tile is padded.
        let (inner, ld) = (9, 75);
        let src: Vec<f64> = (0..inner * ld).map(|i| i as f64).collect();
        let ranges = [3..20, 30..31, 40..70];
        let columns: Vec<usize> = ranges.iter().flat_map(|r| r.clone()).collect();
        fn both<const TILE: usize>(src: &[f64], inner: usize, ld: usize, ranges: &[Range<usize>], columns: &[usize]) {
            let expected = pack::<f64, TILE>(inner, columns.len(), |k, j| src[k * ld + columns[j]]);
            assert_eq!(pack_columns::<f64, TILE>(src, ld, inner, ranges), expected, "columns, tile {TILE}");
            // The transpose of rows 2..72 of src read as 75 rows of length `inner`: several
            // tiles, the last padded.
            let expected = pack::<f64, TILE>(inner, 70, |k, j| src[(2 + j) * inner + k]);
            assert_eq!(pack_transposed::<f64, TILE>(src, inner, 2..72), expected, "transposed, tile {TILE}");
        }
        both::<8>(&src, inner, ld, &ranges, &columns);
        both::<16>(&src, inner, ld, &ranges, &columns);
        both::<24>(&src, inner, ld, &ranges, &columns);
        both::<32>(&src, inner, ld, &ranges, &columns);
    }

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
        // 1..=6 rows cover the 4-row block and each remainder; 137 columns two or more
        // tiles and a narrower last one at every tile width; the leading dimensions exceed the
        // widths (sub-matrices of larger ones); a stored row-major, and transposed then
        // packed into row groups (11 rows: a padded second group).
        let (inner, cols, pad) = (7, 137, 3);
        for (rows, transposed) in [1, 2, 3, 4, 5, 6, 11].into_iter().flat_map(|r| [(r, false), (r, true)]) {
            let (lda, ldw, ldo) = (inner + pad, cols + pad, cols + 2 * pad);
            let a: Vec<f64> = (0..rows * lda).map(|i| (i as f64 * 0.37).sin()).collect();
            // a's transpose with leading dimension rows + pad; NaN where nothing may be read.
            let ld_t = rows + pad;
            let a_t: Vec<f64> = (0..inner * ld_t)
                .map(|i| if i % ld_t < rows { a[(i % ld_t) * lda + i / ld_t] } else { f64::NAN })
                .collect();
            let w: Vec<f64> = (0..inner * ldw).map(|i| (i as f64 * 0.11).cos()).collect();
            let start: Vec<f64> = (0..rows * ldo).map(|i| i as f64).collect();
            let groups = pack_row_groups(&a_t, ld_t, rows, inner);
            let lhs = if transposed { Lhs::RowGroups(&groups) } else { Lhs::RowMajor(&a, lda) };
            for isa in Isa::available() {
                let mut out = start.clone();
                dispatch_with(isa, Gemm { out: &mut out, ldo, a: lhs, w: &w, ldw, shape: (rows, inner, cols) });
                for r in 0..rows {
                    for j in 0..ldo {
                        let expected = start[r * ldo + j]
                            + if j < cols {
                                (0..inner).map(|k| a[r * lda + k] * w[k * ldw + j]).sum::<f64>()
                            } else {
                                0.0
                            };
                        assert!(
                            (out[r * ldo + j] - expected).abs() < 1e-12,
                            "{isa:?}, rows {rows} transposed {transposed}: ({r}, {j})"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn gemm_gives_the_same_bits_however_the_product_is_split() {
        // The team splits products by rows and by columns; the parts must equal the whole.
        let (rows, inner, cols) = (9, 50, 150);
        let a: Vec<f32> = (0..rows * inner).map(|i| (i as f32 * 0.37).sin()).collect();
        let w: Vec<f32> = (0..inner * cols).map(|i| (i as f32 * 0.11).cos()).collect();
        let mut whole = vec![0.5f32; rows * cols];
        let shape = (rows, inner, cols);
        let a_rows = Lhs::RowMajor(&a, inner);
        dispatch_with(simd().isa, Gemm { out: &mut whole, ldo: cols, a: a_rows, w: &w, ldw: cols, shape });
        let mut parts = vec![0.5f32; rows * cols];
        for (r0, r1, j0, j1) in [(0, 5, 0, 77), (5, 9, 0, 77), (0, 2, 77, 150), (2, 9, 77, 150)] {
            dispatch_with(
                simd().isa,
                Gemm {
                    out: &mut parts[r0 * cols + j0..],
                    ldo: cols,
                    a: Lhs::RowMajor(&a[r0 * inner..], inner),
                    w: &w[j0..],
                    ldw: cols,
                    shape: (r1 - r0, inner, j1 - j0),
                },
            );
        }
        assert_eq!(whole, parts);
        // And every instruction set gives the same bits as the one chosen.
        for isa in Isa::available() {
            let mut other = vec![0.5f32; rows * cols];
            dispatch_with(isa, Gemm { out: &mut other, ldo: cols, a: a_rows, w: &w, ldw: cols, shape });
            assert_eq!(whole, other, "{isa:?}");
        }
    }

    #[test]
    fn the_choice_is_one_this_cpu_has() {
        let choice = simd();
        assert!(Isa::available().contains(&choice.isa));
        assert!(choice.calibration_us.iter().all(|(isa, us)| Isa::available().contains(isa) && *us > 0.0));
    }
}
