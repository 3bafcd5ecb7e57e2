//! The best activity any policy could emit through a fixed decoder (docs/method.md, section
//! 7): gamma >= 0 that
//! minimises the proposed model's training loss, mean squared position error + alpha *
//! mean activity, with the LSTM replaced by a free activity at every step. It is the floor
//! of that loss for given synergies (what the synergies let a policy write at best), where
//! an extraction's own encodings are only one sparse choice of activity.
//!
//! The positions are linear in gamma, so the problem is convex: projected gradient with
//! Nesterov's momentum (FISTA), restarted whenever the momentum points uphill
//! (O'Donoghue and Candes' gradient rule), its step from a power-iteration bound of the
//! operator's norm.

use crate::SynergyDecoder;

/// The minimiser found and the loss it reaches.
#[derive(Clone, Debug, PartialEq)]
pub struct ActivityFit {
    /// `T x N` row-major, every value >= 0.
    pub gamma: Vec<f64>,
    /// Mean over the T x M position entries of the squared error.
    pub mse: f64,
    /// Mean over the T x N entries of gamma.
    pub mean_activity: f64,
    /// mse + alpha * mean_activity.
    pub loss: f64,
}

/// The decoder's position map without the start position, its adjoint, and the
/// displacement kernels phi^-1(W_n[tau]) both use.
struct PositionMap {
    n: usize,
    k: usize,
    m: usize,
    samples: usize,
    /// `N x K x M`: the real displacement one unit of synergy n gives at lag tau.
    kernels: Vec<f64>,
}

/// Entries of one output computed together, held in registers while every term is added.
const BLOCK: usize = 32;

/// The map's working space, zero past the samples so that every block of `BLOCK` entries
/// reads inside it: the activity by synergy with K - 1 zeros in front (`N x (K - 1 + T')`),
/// and the position weights by channel (`M x (T' + K - 1)`), T' the samples rounded up to
/// whole blocks.
struct Buffers {
    activity: Vec<f64>,
    weights: Vec<f64>,
}

impl PositionMap {
    fn new(decoder: &SynergyDecoder, samples: usize) -> Self {
        let syn = decoder.synergies();
        let (n, k, c, m) = (syn.n(), syn.k(), syn.channels(), decoder.m());
        let mut kernels = Vec::with_capacity(n * k * m);
        for i in 0..n {
            for w in syn.get(i).chunks_exact(c) {
                kernels.extend((0..m).map(|d| w[d] - w[m + d]));
            }
        }
        PositionMap { n, k, m, samples, kernels }
    }

    /// The samples rounded up to whole blocks.
    fn padded(&self) -> usize {
        self.samples.div_ceil(BLOCK) * BLOCK
    }

    fn activity_width(&self) -> usize {
        self.k - 1 + self.padded()
    }

    fn weights_width(&self) -> usize {
        self.padded() + self.k - 1
    }

    fn buffers(&self) -> Buffers {
        Buffers {
            activity: vec![0.0; self.n * self.activity_width()],
            weights: vec![0.0; self.m * self.weights_width()],
        }
    }

    #[inline(always)]
    fn kernel(&self, i: usize, tau: usize, d: usize) -> f64 {
        self.kernels[(i * self.k + tau) * self.m + d]
    }

    /// Positions p[1..=T] - p[0] of activity `gamma` (`T x N`) into `out` (`T x M`): the
    /// displacements ([`Self::displacements`]), `BLOCK` at a time, then their running sum.
    #[inline(always)]
    fn apply(&self, gamma: &[f64], out: &mut [f64], buffers: &mut Buffers) {
        let (n, k, m, t_len) = (self.n, self.k, self.m, self.samples);
        for (i, row) in buffers.activity.chunks_exact_mut(self.activity_width()).enumerate() {
            for (a, g) in row[k - 1..].iter_mut().zip(gamma.iter().skip(i).step_by(n)) {
                *a = *g;
            }
        }
        for d in 0..m {
            for s0 in (0..t_len).step_by(BLOCK) {
                let sums = self.displacements(&buffers.activity, s0, d);
                for (j, sum) in sums.into_iter().take(t_len - s0).enumerate() {
                    out[(s0 + j) * m + d] = sum;
                }
            }
        }
        for t in 1..t_len {
            for d in 0..m {
                out[t * m + d] += out[(t - 1) * m + d];
            }
        }
    }

    /// Channel `d`'s displacements at samples `s0..s0 + BLOCK`, each the sum over (t, n), t
    /// ascending, of gamma[t][n] * kernel[n][s - t][d], from +0.0; the sums grow together,
    /// lag by lag (`activity`'s zeros in front stand for t < 0 and add nothing; a sample
    /// reads no activity after its own, so the zeros past the samples never enter).
    #[inline(always)]
    fn displacements(&self, activity: &[f64], s0: usize, d: usize) -> [f64; BLOCK] {
        let (n, k, width) = (self.n, self.k, self.activity_width());
        let mut sums = [0.0; BLOCK];
        for tau in (0..k).rev() {
            for i in 0..n {
                let w = self.kernel(i, tau, d);
                for (sum, a) in sums.iter_mut().zip(&activity[i * width + k - 1 + s0 - tau..][..BLOCK]) {
                    *sum += w * a;
                }
            }
        }
        sums
    }

    /// The adjoint: gradient `out` (`T x N`) of <r, positions> for position weights `r`.
    /// `r` is overwritten with its reversed running sum (the adjoint of the summation); the
    /// gradient is [`Self::gradient_sums`], `BLOCK` entries at a time.
    #[inline(always)]
    fn adjoint(&self, r: &mut [f64], out: &mut [f64], buffers: &mut Buffers) {
        let (n, m, t_len) = (self.n, self.m, self.samples);
        for t in (0..t_len - 1).rev() {
            for d in 0..m {
                r[t * m + d] += r[(t + 1) * m + d];
            }
        }
        let width = self.weights_width();
        for (t, row) in r.chunks_exact(m).enumerate() {
            for (d, v) in row.iter().enumerate() {
                buffers.weights[d * width + t] = *v;
            }
        }
        for i in 0..n {
            for t0 in (0..t_len).step_by(BLOCK) {
                let sums = self.gradient_sums(&buffers.weights, t0, i);
                for (j, sum) in sums.into_iter().take(t_len - t0).enumerate() {
                    out[(t0 + j) * n + i] = sum;
                }
            }
        }
    }

    /// Synergy `i`'s gradient entries at `t0..t0 + BLOCK`, each the sum over tau < K, then
    /// d, of kernel[i][tau][d] * r[t + tau][d], from -0.0 (the identity of addition); the
    /// sums grow together. Lags past the last sample read the weights' zeros: they come last
    /// and add a zero, which leaves a sum as it was (a zero sum may change sign, which no
    /// step of the fit can see: it adds the penalty's +0.0 or more).
    #[inline(always)]
    fn gradient_sums(&self, weights: &[f64], t0: usize, i: usize) -> [f64; BLOCK] {
        let width = self.weights_width();
        let mut sums = [-0.0; BLOCK];
        for tau in 0..self.k {
            for d in 0..self.m {
                let w = self.kernel(i, tau, d);
                for (sum, q) in sums.iter_mut().zip(&weights[d * width + t0 + tau..][..BLOCK]) {
                    *sum += w * q;
                }
            }
        }
        sums
    }
}

impl SynergyDecoder {
    /// The activity gamma >= 0 (`T x N`) whose decoded positions from `p0` come closest
    /// to `targets` (p[1..=T], `T x M` row-major), with `alpha` times the mean activity
    /// added, after `iterations` steps (the result is never worse than gamma = 0).
    pub fn fit_activity(&self, targets: &[f64], p0: &[f64], alpha: f64, iterations: usize) -> ActivityFit {
        // The same arithmetic in wider registers: no fused multiply-add, so the same bits.
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            #[target_feature(enable = "avx2")]
            unsafe fn avx2(
                d: &SynergyDecoder,
                targets: &[f64],
                p0: &[f64],
                alpha: f64,
                iterations: usize,
            ) -> ActivityFit {
                d.fit(targets, p0, alpha, iterations)
            }
            // SAFETY: the CPU has AVX2 (checked above).
            return unsafe { avx2(self, targets, p0, alpha, iterations) };
        }
        self.fit(targets, p0, alpha, iterations)
    }

    /// [`Self::fit_activity`]'s work, inlined into each instruction set's copy.
    #[inline(always)]
    fn fit(&self, targets: &[f64], p0: &[f64], alpha: f64, iterations: usize) -> ActivityFit {
        let (n, m) = (self.synergies().n(), self.m());
        assert_eq!(targets.len() % m, 0, "targets are not T x M");
        assert_eq!(p0.len(), m, "start position has {} values, expected {m}", p0.len());
        assert!(alpha >= 0.0 && alpha.is_finite(), "alpha must be finite and >= 0, got {alpha}");
        let samples = targets.len() / m;
        if samples == 0 {
            return ActivityFit { gamma: Vec::new(), mse: 0.0, mean_activity: 0.0, loss: 0.0 };
        }
        let map = PositionMap::new(self, samples);
        let offsets: Vec<f64> =
            targets.chunks_exact(m).flat_map(|row| row.iter().zip(p0).map(|(y, p)| y - p)).collect();
        let (error_scale, activity_scale) = (1.0 / (samples * m) as f64, 1.0 / (samples * n) as f64);
        let step = 1.0 / (2.0 * error_scale * operator_norm_squared(&map));

        let mut positions = vec![0.0; samples * m];
        let mut gradient = vec![0.0; samples * n];
        let mut x = vec![0.0; samples * n];
        let mut y = x.clone();
        let mut next = x.clone();
        let mut buffers = map.buffers();
        let mut momentum = 1.0f64;
        for _ in 0..iterations {
            map.apply(&y, &mut positions, &mut buffers);
            for (p, b) in positions.iter_mut().zip(&offsets) {
                *p = 2.0 * error_scale * (*p - b);
            }
            map.adjoint(&mut positions, &mut gradient, &mut buffers);
            for ((nx, v), g) in next.iter_mut().zip(&y).zip(&gradient) {
                *nx = (v - step * (g + alpha * activity_scale)).max(0.0);
            }
            let uphill: f64 = y.iter().zip(&next).zip(&x).map(|((y, nx), x)| (y - nx) * (nx - x)).sum();
            if uphill > 0.0 {
                momentum = 1.0;
            }
            let following = (1.0 + (1.0 + 4.0 * momentum * momentum).sqrt()) / 2.0;
            let beta = (momentum - 1.0) / following;
            for ((yv, nx), xv) in y.iter_mut().zip(&next).zip(&x) {
                *yv = nx + beta * (nx - xv);
            }
            momentum = following;
            std::mem::swap(&mut x, &mut next);
        }
        map.apply(&x, &mut positions, &mut buffers);
        let mse = positions.iter().zip(&offsets).map(|(p, b)| (p - b).powi(2)).sum::<f64>() * error_scale;
        let mean_activity = x.iter().sum::<f64>() * activity_scale;
        let loss = mse + alpha * mean_activity;
        assert!(loss.is_finite(), "the activity fit diverged: loss {loss}");
        // FISTA is not monotone: keep gamma = 0 where the iterate ended worse.
        let still = offsets.iter().map(|b| b * b).sum::<f64>() * error_scale;
        if still < loss {
            return ActivityFit { gamma: vec![0.0; samples * n], mse: still, mean_activity: 0.0, loss: still };
        }
        ActivityFit { mse, mean_activity, loss, gamma: x }
    }
}

/// An upper bound of the largest eigenvalue of A^T A: power iteration, with a margin for
/// the iteration's underestimate (a step past 1/L diverges, one under it only slows).
/// Where the iteration finds nothing (its start in A's null space), the rigorous bound
/// ||A||^2 <= (T sum_{n,tau} |k_n[tau]|)^2 (the summation's norm is at most T, the
/// convolution's at most the sum of its kernels' norms).
#[inline(always)]
fn operator_norm_squared(map: &PositionMap) -> f64 {
    let kernels: f64 = map.kernels.chunks_exact(map.m).map(|k| k.iter().map(|v| v * v).sum::<f64>().sqrt()).sum();
    let bound = (map.samples as f64 * kernels).powi(2);
    if bound == 0.0 {
        return 1.0; // A = 0: any step finds gamma = 0.
    }
    let mut v = vec![1.0; map.samples * map.n];
    let mut positions = vec![0.0; map.samples * map.m];
    let mut buffers = map.buffers();
    let mut estimate = 0.0;
    for _ in 0..100 {
        let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        if norm == 0.0 {
            return bound;
        }
        v.iter_mut().for_each(|x| *x /= norm);
        map.apply(&v, &mut positions, &mut buffers);
        let mut image = vec![0.0; v.len()];
        map.adjoint(&mut positions, &mut image, &mut buffers);
        estimate = v.iter().zip(&image).map(|(a, b)| a * b).sum();
        v = image;
    }
    if estimate > 0.0 && estimate.is_finite() {
        1.1 * estimate
    } else {
        bound
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tvsyn_rng::Rng;
    use tvsyn_synergy::Synergies;

    /// One synergy of one sample, moving (+1, 0) per unit of activity.
    fn rightward() -> SynergyDecoder {
        SynergyDecoder::new(Synergies::new(1, 1, 4, vec![1.0, 0.0, 0.0, 0.0]).unwrap()).unwrap()
    }

    #[test]
    fn the_adjoint_is_the_transpose_of_the_position_map() {
        let mut rng = Rng::new(3);
        let decoder = SynergyDecoder::new(Synergies::random(3, 7, 4, 5).unwrap()).unwrap();
        let map = PositionMap::new(&decoder, 20);
        let g: Vec<f64> = (0..60).map(|_| rng.uniform_in(-1.0, 1.0)).collect();
        let r: Vec<f64> = (0..40).map(|_| rng.uniform_in(-1.0, 1.0)).collect();
        let mut ag = vec![0.0; 40];
        map.apply(&g, &mut ag, &mut map.buffers());
        let mut atr = vec![0.0; 60];
        map.adjoint(&mut r.clone(), &mut atr, &mut map.buffers());
        let lhs: f64 = ag.iter().zip(&r).map(|(a, b)| a * b).sum();
        let rhs: f64 = g.iter().zip(&atr).map(|(a, b)| a * b).sum();
        assert!((lhs - rhs).abs() < 1e-12 * lhs.abs().max(1.0), "{lhs} vs {rhs}");
        // And the map is the decoder's, less the start.
        let decoded = decoder.decode(&g, &[0.5, -1.0]);
        for (t, (p, a)) in decoded.chunks_exact(2).zip(ag.chunks_exact(2)).enumerate() {
            assert!((p[0] - 0.5 - a[0]).abs() < 1e-12 && (p[1] + 1.0 - a[1]).abs() < 1e-12, "t={t}");
        }
    }

    #[test]
    fn each_position_adds_its_terms_in_time_then_synergy_order() {
        // Displacements summed over t ascending, then n, from +0.0, then their running sum,
        // written plainly, for a sparse activity with negative zeros: the blocked map gives
        // them bit for bit (45 samples: a whole block and a part).
        let mut rng = Rng::new(4);
        let decoder = SynergyDecoder::new(Synergies::random(3, 6, 4, 2).unwrap()).unwrap();
        let (t_len, n, m) = (45, 3, 2);
        let map = PositionMap::new(&decoder, t_len);
        let gamma: Vec<f64> = (0..t_len * n)
            .map(|j| match j % 3 {
                0 => rng.uniform_in(0.0, 2.0),
                1 => -0.0,
                _ => 0.0,
            })
            .collect();
        let mut fast = vec![0.0; t_len * m];
        map.apply(&gamma, &mut fast, &mut map.buffers());
        let mut plain = vec![0.0; t_len * m];
        for s in 0..t_len {
            for d in 0..m {
                let terms = (s.saturating_sub(map.k - 1)..=s).flat_map(|t| (0..n).map(move |i| (t, i)));
                let mut sum = 0.0;
                for (t, i) in terms {
                    sum += gamma[t * n + i] * map.kernels[(i * map.k + s - t) * m + d];
                }
                plain[s * m + d] = sum + if s > 0 { plain[(s - 1) * m + d] } else { 0.0 };
            }
        }
        for (j, (a, b)) in fast.iter().zip(&plain).enumerate() {
            assert_eq!(a.to_bits(), b.to_bits(), "entry {j}");
        }
    }

    #[test]
    fn each_adjoint_entry_adds_its_terms_in_lag_then_channel_order() {
        // The sum of kernel[n][tau][d] * r[t + tau][d] over tau, then d, from -0.0, written
        // plainly: the vectorised adjoint gives it bit for bit, fits included.
        let mut rng = Rng::new(5);
        let decoder = SynergyDecoder::new(Synergies::random(3, 6, 4, 2).unwrap()).unwrap();
        let (t_len, n, m) = (50, 3, 2);
        let map = PositionMap::new(&decoder, t_len);
        let r: Vec<f64> = (0..t_len * m).map(|_| rng.uniform_in(-1.0, 1.0)).collect();
        let mut summed = r.clone();
        let mut fast = vec![0.0; t_len * n];
        map.adjoint(&mut summed, &mut fast, &mut map.buffers());
        for t in 0..t_len {
            for i in 0..n {
                let later = &summed[t * m..];
                let terms = (0..map.k.min(t_len - t)).flat_map(|tau| (0..m).map(move |d| (tau, d)));
                let plain: f64 =
                    terms.map(|(tau, d)| map.kernels[(i * map.k + tau) * m + d] * later[tau * m + d]).sum();
                assert_eq!(fast[t * n + i].to_bits(), plain.to_bits(), "t={t} n={i}");
            }
        }
    }

    #[test]
    fn every_instruction_set_fits_the_same_bits() {
        // fit_activity runs the AVX2 copy where the CPU has one; the portable copy must give
        // the same activity and loss bit for bit (45 samples: a block and a part).
        let mut rng = Rng::new(6);
        let decoder = SynergyDecoder::new(Synergies::random(4, 25, 4, 3).unwrap()).unwrap();
        let truth: Vec<f64> =
            (0..45 * 4).map(|_| if rng.uniform() < 0.1 { rng.uniform_in(0.0, 1.0) } else { 0.0 }).collect();
        let targets: Vec<f64> =
            decoder.decode(&truth, &[0.1, 0.2]).iter().map(|v| v + rng.uniform_in(-0.1, 0.1)).collect();
        let dispatched = decoder.fit_activity(&targets, &[0.1, 0.2], 0.01, 300);
        let portable = decoder.fit(&targets, &[0.1, 0.2], 0.01, 300);
        assert_eq!(dispatched.loss.to_bits(), portable.loss.to_bits());
        let bits = |f: &ActivityFit| f.gamma.iter().map(|g| g.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&dispatched), bits(&portable));
    }

    #[test]
    fn a_reachable_path_is_reached_and_an_unreachable_one_stays_at_zero_activity() {
        // A ramp 2, 4, 6, ... in x: activity 2 at every step writes it exactly.
        let ramp: Vec<f64> = (1..=30).flat_map(|t| [2.0 * t as f64, 0.0]).collect();
        let fit = rightward().fit_activity(&ramp, &[0.0, 0.0], 0.0, 2000);
        assert!(fit.mse < 1e-10, "{}", fit.mse);
        assert!(fit.gamma.iter().all(|g| (g - 2.0).abs() < 1e-4), "{:?}", &fit.gamma[..5]);
        // Leftward cannot be written with a rightward synergy and gamma >= 0: the best is to
        // stay, and the error is the targets' own mean square.
        let left: Vec<f64> = (1..=30).flat_map(|t| [-(t as f64), 0.0]).collect();
        let fit = rightward().fit_activity(&left, &[0.0, 0.0], 0.0, 500);
        assert!(fit.gamma.iter().all(|&g| g == 0.0));
        let expected = left.iter().map(|v| v * v).sum::<f64>() / 60.0;
        assert!((fit.mse - expected).abs() < 1e-12 * expected);
    }

    #[test]
    fn synergies_whose_sum_writes_nothing_still_get_a_safe_step() {
        // +x and -x: the all-ones start of the power iteration writes nothing; the fit must
        // still converge (here to the ramp, with the +x synergy alone) and stay finite.
        let decoder =
            SynergyDecoder::new(Synergies::new(2, 1, 4, vec![1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0]).unwrap())
                .unwrap();
        let ramp: Vec<f64> = (1..=20).flat_map(|t| [t as f64, 0.0]).collect();
        let fit = decoder.fit_activity(&ramp, &[0.0, 0.0], 0.0, 3000);
        assert!(fit.mse < 1e-8, "{}", fit.mse);
    }

    #[test]
    fn the_activity_penalty_trades_error_for_activity_as_the_closed_form_says() {
        // One step, target x = 1: loss (1 - g)^2 / 2 + alpha * g, minimum at g = 1 - alpha.
        let fit = rightward().fit_activity(&[1.0, 0.0], &[0.0, 0.0], 0.3, 500);
        assert!((fit.gamma[0] - 0.7).abs() < 1e-9, "{}", fit.gamma[0]);
        assert!((fit.loss - (0.09 / 2.0 + 0.3 * 0.7)).abs() < 1e-9, "{}", fit.loss);
    }

    #[test]
    fn the_floor_is_below_any_other_activity_and_zero_activity() {
        let mut rng = Rng::new(9);
        let decoder = SynergyDecoder::new(Synergies::random(3, 10, 4, 1).unwrap()).unwrap();
        let truth: Vec<f64> =
            (0..80 * 3).map(|_| if rng.uniform() < 0.1 { rng.uniform_in(0.0, 1.0) } else { 0.0 }).collect();
        let targets = decoder.decode(&truth, &[0.0, 0.0]);
        let noisy: Vec<f64> = targets.iter().map(|v| v + rng.uniform_in(-0.3, 0.3)).collect();
        let alpha = 0.01;
        let loss_of = |gamma: &[f64]| {
            let p = decoder.decode(gamma, &[0.0, 0.0]);
            let mse = p.iter().zip(&noisy).map(|(a, b)| (a - b).powi(2)).sum::<f64>() / noisy.len() as f64;
            mse + alpha * gamma.iter().sum::<f64>() / gamma.len() as f64
        };
        let fit = decoder.fit_activity(&noisy, &[0.0, 0.0], alpha, 3000);
        assert!(fit.gamma.iter().all(|&g| g >= 0.0));
        assert!((fit.loss - loss_of(&fit.gamma)).abs() < 1e-12);
        assert!(fit.loss <= loss_of(&truth) && fit.loss < loss_of(&vec![0.0; truth.len()]));
        // No small non-negative move of any coordinate lowers it (first-order optimality).
        for i in (0..fit.gamma.len()).step_by(7) {
            let mut moved = fit.gamma.clone();
            moved[i] += 1e-3;
            assert!(loss_of(&moved) >= fit.loss - 1e-9, "coordinate {i}");
        }
    }
}
