//! Which instruction set the hot loops run with: each compiled for AVX-512, for AVX2 +
//! FMA and for the baseline, the fastest on this CPU chosen once at run time.

use super::*;

/// A computation to compile for several instruction sets and run with the best one
/// this CPU has ([`dispatch_with`]). `run` must be `#[inline(always)]`, and so must what it
/// calls in its hot loops: inlined, they are compiled with the target features of
/// `dispatch_with`'s wrappers. (A closure would do as well only when the compiler chooses
/// to inline it; it did not for the team members, which then ran scalar code calling
/// libm's fmaf.)
pub(crate) trait Simd {
    type Output;
    /// Runs with `TILE`, the column tile of [`gemm_acc`] for the instruction set.
    fn run<const TILE: usize>(self) -> Self::Output;
}

/// The instruction sets the hot loops are compiled for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Isa {
    /// AVX-512F (with AVX2 and FMA): column tiles of 32 f32.
    Avx512,
    /// AVX2 and FMA: tiles of 24 f32 (three registers; blocks of four rows, [`tall_block`]).
    Avx2,
    /// Baseline x86-64 (SSE2), or any other architecture: tiles of 8.
    Baseline,
}

impl Isa {
    /// Those this CPU has, best first.
    pub fn available() -> Vec<Isa> {
        let mut out = Vec::new();
        #[cfg(target_arch = "x86_64")]
        {
            let (avx2, fma) = (std::arch::is_x86_feature_detected!("avx2"), std::arch::is_x86_feature_detected!("fma"));
            if std::arch::is_x86_feature_detected!("avx512f") && avx2 && fma {
                out.push(Isa::Avx512);
            }
            if avx2 && fma {
                out.push(Isa::Avx2);
            }
        }
        out.push(Isa::Baseline);
        out
    }

    fn name(self) -> &'static str {
        match self {
            Isa::Avx512 => "avx512",
            Isa::Avx2 => "avx2",
            Isa::Baseline => "baseline",
        }
    }
}

/// Which instruction set the fused ops use, and why.
#[derive(Clone, Debug, serde::Serialize)]
pub struct SimdChoice {
    pub isa: Isa,
    /// Microseconds of the calibration product per instruction set tried (empty when
    /// TVSYN_SIMD chose, or when only one is available).
    pub calibration_us: Vec<(Isa, f64)>,
}

/// The instruction set the fused ops run with ([`dispatch_with`]), chosen once per process: `TVSYN_SIMD` (avx512,
/// avx2 or baseline) when set and available, else the cheapest of those this CPU has on
/// the two kinds of product a training step is made of, timed here (a few ms): a
/// recurrent step's (4 x 256 by 256 x 512, bound by the cache's bandwidth: it counts
/// twice, as the forward and backward passes each have one per time step) and a
/// projection's (64 rows, bound by the multiply-adds). A narrower set must be 5 %
/// cheaper to be chosen: one calibration product is noisy on a shared machine. The widest is not
/// always the fastest (some CPUs slow down or split 512-bit work), and every path
/// computes the same bits, so the choice changes speed, never a number.
pub fn simd() -> &'static SimdChoice {
    static CHOICE: std::sync::OnceLock<SimdChoice> = std::sync::OnceLock::new();
    CHOICE.get_or_init(|| {
        let available = Isa::available();
        if let Ok(wanted) = std::env::var("TVSYN_SIMD") {
            if let Some(&isa) = available.iter().find(|i| i.name() == wanted) {
                return SimdChoice { isa, calibration_us: Vec::new() };
            }
            eprintln!(
                "TVSYN_SIMD={wanted}: not one of this CPU's {:?}; choosing by measurement",
                available.iter().map(|i| i.name()).collect::<Vec<_>>()
            );
        }
        let vector: Vec<Isa> = available.into_iter().filter(|&i| i != Isa::Baseline).collect();
        match vector.as_slice() {
            [] => SimdChoice { isa: Isa::Baseline, calibration_us: Vec::new() },
            [one] => SimdChoice { isa: *one, calibration_us: Vec::new() },
            several => {
                // Widest first; a later one replaces the choice only when 5 % cheaper.
                let calibration_us: Vec<(Isa, f64)> = several.iter().map(|&isa| (isa, calibrate(isa))).collect();
                let mut best = calibration_us[0];
                for &c in &calibration_us[1..] {
                    if c.1 < 0.95 * best.1 {
                        best = c;
                    }
                }
                SimdChoice { isa: best.0, calibration_us }
            }
        }
    })
}

/// The calibration's cost of `isa` in microseconds: twice the recurrent step's product
/// plus the projection's scaled to the same multiply-adds, each the best of 7 runs.
fn calibrate(isa: Isa) -> f64 {
    struct Product<'a> {
        a: &'a [f32],
        w: &'a [f32],
        out: &'a mut [f32],
        rows: usize,
    }
    impl Simd for Product<'_> {
        type Output = f64;
        #[inline(always)]
        fn run<const TILE: usize>(self) -> f64 {
            let (inner, cols) = (256, 512);
            let whole = 0..cols;
            let panel = pack_columns::<f32, TILE>(self.w, cols, inner, std::slice::from_ref(&whole));
            let mut best = f64::INFINITY;
            for _ in 0..7 {
                let started = std::time::Instant::now();
                gemm_acc::<f32, TILE>(self.out, cols, Lhs::RowMajor(self.a, inner), &panel, self.rows, inner, cols);
                best = best.min(started.elapsed().as_secs_f64());
            }
            std::hint::black_box(&self.out);
            best * 1e6
        }
    }
    let a: Vec<f32> = (0..64 * 256).map(|i| (i as f32 * 0.37).sin()).collect();
    let w: Vec<f32> = (0..256 * 512).map(|i| (i as f32 * 0.11).cos()).collect();
    let mut out = vec![0.0f32; 64 * 512];
    let mut time = |rows| dispatch_with(isa, Product { a: &a, w: &w, out: &mut out, rows });
    2.0 * time(4) + time(64) / 16.0
}

/// Runs `job` compiled for `isa`, which must be one of [`Isa::available`].
pub(crate) fn dispatch_with<S: Simd>(isa: Isa, job: S) -> S::Output {
    assert!(Isa::available().contains(&isa), "this CPU has no {isa:?}");
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx512f,avx2,fma")]
        unsafe fn avx512<S: Simd>(job: S) -> S::Output {
            job.run::<32>()
        }
        #[target_feature(enable = "avx2,fma")]
        unsafe fn avx2<S: Simd>(job: S) -> S::Output {
            job.run::<24>()
        }
        match isa {
            // SAFETY: the CPU has the features the function is compiled for (asserted).
            Isa::Avx512 => return unsafe { avx512(job) },
            // SAFETY: as above.
            Isa::Avx2 => return unsafe { avx2(job) },
            Isa::Baseline => {}
        }
    }
    job.run::<8>()
}
