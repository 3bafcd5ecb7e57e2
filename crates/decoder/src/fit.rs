//! The best activity any policy could emit through a fixed decoder: gamma >= 0 that
//! minimises the proposed model's training loss, mean squared position error + alpha *
//! mean activity, with the LSTM replaced by a free activity at every step. It is the floor
//! of that loss for given synergies (what the synergies let a policy write at best), where
//! an extraction's own encodings are only one sparse choice of activity.
//!
//! The positions are linear in gamma, so the problem is convex. It is solved in the
//! cumulative activity G[t] = gamma[0] + ... + gamma[t]: the positions are the synergies
//! convolved with G (the decoder's running sum moved inside the convolution), so the
//! operator is a short convolution, not the convolution times a T x T running sum whose
//! singular values spread by T^2 (the ill-conditioning that made a fit in gamma need
//! thousands of steps), and gamma >= 0 becomes G non-decreasing and non-negative, whose
//! projection is pool-adjacent-violators. Projected gradient with Nesterov's momentum
//! (FISTA), restarted whenever the momentum points uphill (O'Donoghue and Candes'
//! gradient rule), its step from a power-iteration bound of the operator's norm.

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
    /// The iterations run.
    pub iterations: usize,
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
const BLOCK: usize = 16;

/// The map's working space: the activity by synergy with K - 1 zeros in front (`N x (K - 1 +
/// T)`), and the position weights by channel (`M x T`).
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

    fn buffers(&self) -> Buffers {
        Buffers { activity: vec![0.0; self.n * (self.k - 1 + self.samples)], weights: vec![0.0; self.m * self.samples] }
    }

    fn kernel(&self, i: usize, tau: usize, d: usize) -> f64 {
        self.kernels[(i * self.k + tau) * self.m + d]
    }

    /// Positions p[1..=T] - p[0] of the cumulative activity `cumulative` (`T x N`, G[t] =
    /// gamma[0] + ... + gamma[t]) into `out` (`T x M`): the synergies convolved with it,
    /// [`Self::displacements`] `BLOCK` at a time. The running sum of the displacements of
    /// gamma and the convolution of its running sum are the same positions (both maps are
    /// causal and shift-invariant in time, so they commute).
    fn apply(&self, cumulative: &[f64], out: &mut [f64], buffers: &mut Buffers) {
        let (n, k, m, t_len) = (self.n, self.k, self.m, self.samples);
        for (i, row) in buffers.activity.chunks_exact_mut(k - 1 + t_len).enumerate() {
            for (a, g) in row[k - 1..].iter_mut().zip(cumulative.iter().skip(i).step_by(n)) {
                *a = *g;
            }
        }
        let blocked = t_len - t_len % BLOCK;
        for d in 0..m {
            for s0 in (0..blocked).step_by(BLOCK) {
                let sums = self.displacements::<BLOCK>(&buffers.activity, s0, d);
                for (j, sum) in sums.into_iter().enumerate() {
                    out[(s0 + j) * m + d] = sum;
                }
            }
            for s in blocked..t_len {
                out[s * m + d] = self.displacements::<1>(&buffers.activity, s, d)[0];
            }
        }
    }

    /// Channel `d`'s displacements at samples `s0..s0 + B`, each the sum over (t, n), t
    /// ascending, of gamma[t][n] * kernel[n][s - t][d], from +0.0; the B sums grow
    /// together, lag by lag (`activity`'s zeros in front stand for t < 0 and add nothing).
    fn displacements<const B: usize>(&self, activity: &[f64], s0: usize, d: usize) -> [f64; B] {
        let (n, k, width) = (self.n, self.k, self.k - 1 + self.samples);
        let mut sums = [0.0; B];
        for tau in (0..k).rev() {
            for i in 0..n {
                let w = self.kernel(i, tau, d);
                for (sum, a) in sums.iter_mut().zip(&activity[i * width + k - 1 + s0 - tau..][..B]) {
                    *sum += w * a;
                }
            }
        }
        sums
    }

    /// The adjoint: gradient `out` (`T x N`) of <r, positions> with respect to the
    /// cumulative activity, for position weights `r` (`T x M`): [`Self::gradient_sums`],
    /// `BLOCK` entries at a time where all K lags are inside the samples.
    fn adjoint(&self, r: &[f64], out: &mut [f64], buffers: &mut Buffers) {
        let (n, k, m, t_len) = (self.n, self.k, self.m, self.samples);
        for (t, row) in r.chunks_exact(m).enumerate() {
            for (d, v) in row.iter().enumerate() {
                buffers.weights[d * t_len + t] = *v;
            }
        }
        let full = (t_len + 1).saturating_sub(k);
        let blocked = full - full % BLOCK;
        for i in 0..n {
            for t0 in (0..blocked).step_by(BLOCK) {
                let sums = self.gradient_sums::<BLOCK>(&buffers.weights, t0, i, k);
                for (j, sum) in sums.into_iter().enumerate() {
                    out[(t0 + j) * n + i] = sum;
                }
            }
            for t in blocked..t_len {
                out[t * n + i] = self.gradient_sums::<1>(&buffers.weights, t, i, k.min(t_len - t))[0];
            }
        }
    }

    /// Synergy `i`'s gradient entries at `t0..t0 + B`, each the sum over tau < `lags`, then
    /// d, of kernel[i][tau][d] * r[t + tau][d], from -0.0 (the identity of addition); the B
    /// sums grow together.
    fn gradient_sums<const B: usize>(&self, weights: &[f64], t0: usize, i: usize, lags: usize) -> [f64; B] {
        let t_len = self.samples;
        let mut sums = [-0.0; B];
        for tau in 0..lags {
            for d in 0..self.m {
                let w = self.kernel(i, tau, d);
                for (sum, q) in sums.iter_mut().zip(&weights[d * t_len + t0 + tau..][..B]) {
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
    /// added ([`ActivityFitter::fit`]; a fitter serves every target of one length).
    pub fn fit_activity(&self, targets: &[f64], p0: &[f64], alpha: f64, stop: FitStop) -> ActivityFit {
        assert_eq!(targets.len() % self.m(), 0, "targets are not T x M");
        self.activity_fitter(targets.len() / self.m()).fit(targets, p0, alpha, stop)
    }

    /// The fit for targets of `samples` positions: the operator and its step, computed once.
    pub fn activity_fitter(&self, samples: usize) -> ActivityFitter {
        let map = PositionMap::new(self, samples);
        let norm_squared = if samples == 0 { 1.0 } else { operator_norm_squared(&map) };
        ActivityFitter { map, norm_squared }
    }
}

/// The best-activity fit for one decoder and one target length ([`SynergyDecoder::activity_fitter`]).
pub struct ActivityFitter {
    map: PositionMap,
    /// An upper bound of the largest eigenvalue of C^T C: the step is its inverse.
    norm_squared: f64,
}

impl ActivityFitter {
    /// The activity gamma >= 0 (`T x N`) whose decoded positions from `p0` come closest
    /// to `targets` (p[1..=T], `T x M` row-major), with `alpha` times the mean activity
    /// added: the iteration stops once `CHECK_EVERY` iterations lower the loss by at most
    /// `stop.tolerance` of it, or after `stop.max_iterations` (the result is never worse
    /// than gamma = 0).
    pub fn fit(&self, targets: &[f64], p0: &[f64], alpha: f64, stop: FitStop) -> ActivityFit {
        let map = &self.map;
        let (n, m, samples) = (map.n, map.m, map.samples);
        assert_eq!(targets.len(), samples * m, "targets are not {samples} x {m}");
        assert_eq!(p0.len(), m, "start position has {} values, expected {m}", p0.len());
        assert!(alpha >= 0.0 && alpha.is_finite(), "alpha must be finite and >= 0, got {alpha}");
        if samples == 0 {
            return ActivityFit { gamma: Vec::new(), mse: 0.0, mean_activity: 0.0, loss: 0.0, iterations: 0 };
        }
        let offsets: Vec<f64> =
            targets.chunks_exact(m).flat_map(|row| row.iter().zip(p0).map(|(y, p)| y - p)).collect();
        let (error_scale, activity_scale) = (1.0 / (samples * m) as f64, 1.0 / (samples * n) as f64);
        let step = 1.0 / (2.0 * error_scale * self.norm_squared);
        // The activity's sum is the cumulative activity's last sample: the penalty's gradient.
        let penalty = alpha * activity_scale;
        let last_row = (samples - 1) * n;
        let mut buffers = map.buffers();
        let mut positions = vec![0.0; samples * m];
        let mut loss_at = |cumulative: &[f64], positions: &mut [f64]| {
            map.apply(cumulative, positions, &mut buffers);
            let mse = positions.iter().zip(&offsets).map(|(p, b)| (p - b).powi(2)).sum::<f64>() * error_scale;
            let mean_activity = cumulative[last_row..].iter().sum::<f64>() * activity_scale;
            (mse, mean_activity)
        };
        let mut gradient = vec![0.0; samples * n];
        let mut x = vec![0.0; samples * n];
        let mut y = x.clone();
        let mut next = x.clone();
        let mut blocks = Vec::with_capacity(samples);
        let mut work = map.buffers();
        let mut momentum = 1.0f64;
        let (mut checked, mut iterations) = (f64::INFINITY, 0);
        while iterations < stop.max_iterations {
            iterations += 1;
            map.apply(&y, &mut positions, &mut work);
            for (p, b) in positions.iter_mut().zip(&offsets) {
                *p = 2.0 * error_scale * (*p - b);
            }
            map.adjoint(&positions, &mut gradient, &mut work);
            for g in &mut gradient[last_row..] {
                *g += penalty;
            }
            for ((nx, v), g) in next.iter_mut().zip(&y).zip(&gradient) {
                *nx = v - step * g;
            }
            project_cumulative(&mut next, n, &mut blocks);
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
            if iterations.is_multiple_of(CHECK_EVERY) {
                let (mse, mean_activity) = loss_at(&x, &mut positions);
                let loss = mse + alpha * mean_activity;
                // A rise (FISTA is not monotone) is no sign of convergence.
                if (0.0..=stop.tolerance * loss).contains(&(checked - loss)) {
                    break;
                }
                checked = loss;
            }
        }
        let (mse, mean_activity) = loss_at(&x, &mut positions);
        let loss = mse + alpha * mean_activity;
        assert!(loss.is_finite(), "the activity fit diverged: loss {loss}");
        // FISTA is not monotone: keep gamma = 0 where the iterate ended worse.
        let still = offsets.iter().map(|b| b * b).sum::<f64>() * error_scale;
        if still < loss {
            return ActivityFit {
                gamma: vec![0.0; samples * n],
                mse: still,
                mean_activity: 0.0,
                loss: still,
                iterations,
            };
        }
        // gamma[t] = G[t] - G[t - 1], non-negative since G is non-decreasing from G[-1] = 0.
        let mut gamma = x.clone();
        for (j, g) in gamma.iter_mut().enumerate().skip(n) {
            *g = (x[j] - x[j - n]).max(0.0);
        }
        ActivityFit { mse, mean_activity, loss, gamma, iterations }
    }
}

/// How often the iteration measures its loss for [`FitStop`]'s test (one more map per check).
const CHECK_EVERY: usize = 25;

/// When the activity fit stops.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FitStop {
    /// The loss changed by at most this fraction over the last check's `CHECK_EVERY` iterations.
    pub tolerance: f64,
    pub max_iterations: usize,
}

/// The nearest cumulative activity (`T x N`, each synergy a column) that some gamma >= 0
/// makes: each column non-decreasing and non-negative. Pool-adjacent-violators gives the
/// nearest non-decreasing column (runs that fall are replaced by their mean); clipping it
/// at 0 then gives the nearest one that is also non-negative. `blocks` is working space.
fn project_cumulative(cumulative: &mut [f64], n: usize, blocks: &mut Vec<(f64, usize)>) {
    let samples = cumulative.len() / n;
    for i in 0..n {
        blocks.clear();
        for t in 0..samples {
            let (mut sum, mut count) = (cumulative[t * n + i], 1usize);
            while let Some(&(before, before_count)) = blocks.last() {
                if before * count as f64 <= sum * before_count as f64 {
                    break;
                }
                blocks.pop();
                (sum, count) = (sum + before, count + before_count);
            }
            blocks.push((sum, count));
        }
        let mut t = 0;
        for &(sum, count) in blocks.iter() {
            let value = (sum / count as f64).max(0.0);
            for _ in 0..count {
                cumulative[t * n + i] = value;
                t += 1;
            }
        }
    }
}

/// An upper bound of the largest eigenvalue of C^T C: power iteration, with a margin for
/// the iteration's underestimate (a step past 1/L diverges, one under it only slows).
/// Where the iteration finds nothing (its start in C's null space), the rigorous bound
/// ||C||^2 <= (sum_{n,tau} |k_n[tau]|)^2 (each lag is a shift, of norm 1, times a kernel).
fn operator_norm_squared(map: &PositionMap) -> f64 {
    let kernels: f64 = map.kernels.chunks_exact(map.m).map(|k| k.iter().map(|v| v * v).sum::<f64>().sqrt()).sum();
    let bound = kernels.powi(2);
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
        map.adjoint(&positions, &mut image, &mut buffers);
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

    /// A fixed number of iterations.
    fn iterations(max_iterations: usize) -> FitStop {
        FitStop { tolerance: 0.0, max_iterations }
    }

    /// The running sum over time of a `T x N` activity: its cumulative activity.
    fn cumulative(gamma: &[f64], n: usize) -> Vec<f64> {
        let mut g = gamma.to_vec();
        for j in n..g.len() {
            g[j] += g[j - n];
        }
        g
    }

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
        map.adjoint(&r, &mut atr, &mut map.buffers());
        let lhs: f64 = ag.iter().zip(&r).map(|(a, b)| a * b).sum();
        let rhs: f64 = g.iter().zip(&atr).map(|(a, b)| a * b).sum();
        assert!((lhs - rhs).abs() < 1e-12 * lhs.abs().max(1.0), "{lhs} vs {rhs}");
        // And the map of the cumulative activity is the decoder's of the activity, less the start.
        let gamma = g.clone();
        map.apply(&cumulative(&gamma, 3), &mut ag, &mut map.buffers());
        let decoded = decoder.decode(&gamma, &[0.5, -1.0]);
        for (t, (p, a)) in decoded.chunks_exact(2).zip(ag.chunks_exact(2)).enumerate() {
            assert!((p[0] - 0.5 - a[0]).abs() < 1e-12 && (p[1] + 1.0 - a[1]).abs() < 1e-12, "t={t}");
        }
    }

    #[test]
    fn each_position_adds_its_terms_in_time_then_synergy_order() {
        // The convolution summed over t ascending, then n, from +0.0, written plainly, for a
        // sparse input with negative zeros: the blocked map gives it bit for bit (20
        // samples: a block and a remainder).
        let mut rng = Rng::new(4);
        let decoder = SynergyDecoder::new(Synergies::random(3, 6, 4, 2).unwrap()).unwrap();
        let (t_len, n, m) = (20, 3, 2);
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
                plain[s * m + d] = sum;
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
        let (t_len, n, m) = (30, 3, 2);
        let map = PositionMap::new(&decoder, t_len);
        let r: Vec<f64> = (0..t_len * m).map(|_| rng.uniform_in(-1.0, 1.0)).collect();
        let mut fast = vec![0.0; t_len * n];
        map.adjoint(&r, &mut fast, &mut map.buffers());
        for t in 0..t_len {
            for i in 0..n {
                let later = &r[t * m..];
                let terms = (0..map.k.min(t_len - t)).flat_map(|tau| (0..m).map(move |d| (tau, d)));
                let plain: f64 =
                    terms.map(|(tau, d)| map.kernels[(i * map.k + tau) * m + d] * later[tau * m + d]).sum();
                assert_eq!(fast[t * n + i].to_bits(), plain.to_bits(), "t={t} n={i}");
            }
        }
    }

    #[test]
    fn a_reachable_path_is_reached_and_an_unreachable_one_stays_at_zero_activity() {
        // A ramp 2, 4, 6, ... in x: activity 2 at every step writes it exactly.
        let ramp: Vec<f64> = (1..=30).flat_map(|t| [2.0 * t as f64, 0.0]).collect();
        let fit = rightward().fit_activity(&ramp, &[0.0, 0.0], 0.0, iterations(2000));
        assert!(fit.mse < 1e-10, "{}", fit.mse);
        assert!(fit.gamma.iter().all(|g| (g - 2.0).abs() < 1e-4), "{:?}", &fit.gamma[..5]);
        // Leftward cannot be written with a rightward synergy and gamma >= 0: the best is to
        // stay, and the error is the targets' own mean square.
        let left: Vec<f64> = (1..=30).flat_map(|t| [-(t as f64), 0.0]).collect();
        let fit = rightward().fit_activity(&left, &[0.0, 0.0], 0.0, iterations(500));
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
        let fit = decoder.fit_activity(&ramp, &[0.0, 0.0], 0.0, iterations(3000));
        assert!(fit.mse < 1e-8, "{}", fit.mse);
    }

    #[test]
    fn the_activity_penalty_trades_error_for_activity_as_the_closed_form_says() {
        // One step, target x = 1: loss (1 - g)^2 / 2 + alpha * g, minimum at g = 1 - alpha.
        let fit = rightward().fit_activity(&[1.0, 0.0], &[0.0, 0.0], 0.3, iterations(500));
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
        let fit = decoder.fit_activity(&noisy, &[0.0, 0.0], alpha, iterations(3000));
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

    #[test]
    fn the_projection_is_the_nearest_non_decreasing_non_negative_column() {
        // The nearest non-decreasing sequence has, at i, max over j <= i of min over
        // k >= i of mean(v[j..=k]) (the min-max formula of isotonic regression); the
        // nearest one that is also >= 0 clips it at 0. Two synergies, interleaved.
        let mut rng = Rng::new(11);
        let (samples, n) = (40, 2);
        let values: Vec<f64> = (0..samples * n).map(|_| rng.uniform_in(-1.0, 1.0)).collect();
        let mut projected = values.clone();
        project_cumulative(&mut projected, n, &mut Vec::new());
        for i in 0..n {
            let column: Vec<f64> = values.iter().skip(i).step_by(n).copied().collect();
            let mean = |j: usize, k: usize| column[j..=k].iter().sum::<f64>() / (k - j + 1) as f64;
            for t in 0..samples {
                let expected = (0..=t)
                    .map(|j| (t..samples).map(|k| mean(j, k)).fold(f64::INFINITY, f64::min))
                    .fold(f64::NEG_INFINITY, f64::max)
                    .max(0.0);
                assert!((projected[t * n + i] - expected).abs() < 1e-12, "synergy {i}, t={t}");
            }
        }
        // A column that already is one stays as it is.
        let mut rising: Vec<f64> = (0..10).map(|t| t as f64 * 0.5).collect();
        project_cumulative(&mut rising, 1, &mut Vec::new());
        assert_eq!(rising, (0..10).map(|t| t as f64 * 0.5).collect::<Vec<_>>());
    }

    #[test]
    fn the_fit_stops_once_the_loss_stops_falling_near_where_a_long_fit_ends() {
        let mut rng = Rng::new(12);
        let decoder = SynergyDecoder::new(Synergies::random(3, 10, 4, 3).unwrap()).unwrap();
        let truth: Vec<f64> =
            (0..120 * 3).map(|_| if rng.uniform() < 0.1 { rng.uniform_in(0.0, 1.0) } else { 0.0 }).collect();
        let targets: Vec<f64> =
            decoder.decode(&truth, &[0.0, 0.0]).iter().map(|v| v + rng.uniform_in(-0.05, 0.05)).collect();
        let stop = FitStop { tolerance: 1e-2, max_iterations: 4000 };
        let stopped = decoder.fit_activity(&targets, &[0.0, 0.0], 0.0, stop);
        let at = stopped.iterations;
        assert!(at < 4000 && at.is_multiple_of(CHECK_EVERY) && at >= 2 * CHECK_EVERY, "{at}");
        // The same iterates run for a fixed count: the last check lowered the loss by at
        // most 1 %, the one before by more.
        let loss_after = |count| decoder.fit_activity(&targets, &[0.0, 0.0], 0.0, iterations(count)).loss;
        assert_eq!(loss_after(at).to_bits(), stopped.loss.to_bits());
        let (before, earlier) = (loss_after(at - CHECK_EVERY), loss_after(at - 2 * CHECK_EVERY));
        assert!((0.0..=0.01 * stopped.loss).contains(&(before - stopped.loss)), "{before} -> {}", stopped.loss);
        assert!(!(0.0..=0.01 * before).contains(&(earlier - before)), "{earlier} -> {before}: it could have stopped");
        // A longer fit goes lower; both positions are within sqrt(loss) RMS of the
        // optimum's (the loss at the optimum is >= 0), so within the sum of those of each other.
        let long = decoder.fit_activity(&targets, &[0.0, 0.0], 0.0, iterations(4000));
        assert!(long.loss <= stopped.loss, "{} vs {}", long.loss, stopped.loss);
        let (a, b) = (decoder.decode(&stopped.gamma, &[0.0, 0.0]), decoder.decode(&long.gamma, &[0.0, 0.0]));
        let rms = (a.iter().zip(&b).map(|(x, y)| (x - y).powi(2)).sum::<f64>() / a.len() as f64).sqrt();
        assert!(rms <= stopped.loss.sqrt() + long.loss.sqrt(), "{rms}");
        // A tolerance of 0 runs every iteration.
        assert_eq!(decoder.fit_activity(&targets, &[0.0, 0.0], 0.0, iterations(300)).iterations, 300);
    }
}
