//! Matching pursuit (docs/method.md, section 3, step 1), computed incrementally.
//!
//! The correlation of the residual with every synergy at every onset is computed
//! once per signal. A pick of synergy n at onset s with amplitude c lowers the
//! correlation of synergy n' at onset s' by c <W_n at s, W_n' at s'>, which is
//! non-zero only for |s' - s| < K and depends only on (n, n', s' - s): that table is
//! built once per set of synergies, so a pick costs O(N K) instead of O(N T K C).

use crate::{Event, OnsetRange, Synergies};

/// Reusable buffers for one signal: no allocation once they have grown to its size.
#[derive(Clone, Debug, Default)]
pub struct Workspace {
    /// The signal minus the reconstruction from the picks so far.
    pub residual: Vec<f64>,
    /// corr[n * onsets + s]; minus infinity where synergy n may not start at s.
    corr: Vec<f64>,
}

/// Matching pursuit against fixed synergies.
pub struct MatchingPursuit<'a> {
    synergies: &'a Synergies,
    norms2: Vec<f64>,
    /// cross[(a * N + b) * (2K - 1) + d + K - 1] = <W_a at 0, W_b at d>.
    cross: Vec<f64>,
    max_events: usize,
    threshold: f64,
    refractory: usize,
    onset_range: OnsetRange,
}

/// Dot product with four accumulators so that the compiler can vectorise it.
#[inline]
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0; 4];
    let mut chunks_a = a.chunks_exact(4);
    let mut chunks_b = b.chunks_exact(4);
    for (x, y) in (&mut chunks_a).zip(&mut chunks_b) {
        for i in 0..4 {
            acc[i] += x[i] * y[i];
        }
    }
    let tail: f64 = chunks_a.remainder().iter().zip(chunks_b.remainder()).map(|(x, y)| x * y).sum();
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

impl<'a> MatchingPursuit<'a> {
    /// `threshold` is absolute (the caller makes it relative to the data); `refractory`
    /// blocks onsets [s - r, s + r) of a synergy after it is picked at s.
    pub fn new(
        synergies: &'a Synergies,
        max_events: usize,
        threshold: f64,
        refractory: usize,
        onset_range: OnsetRange,
    ) -> Self {
        let (n, k, c) = (synergies.n(), synergies.k(), synergies.channels());
        let norms2 = (0..n).map(|i| dot(synergies.get(i), synergies.get(i))).collect();
        let lags = 2 * k - 1;
        let mut cross = vec![0.0; n * n * lags];
        for a in 0..n {
            for b in 0..n {
                let (wa, wb) = (synergies.get(a), synergies.get(b));
                for d in -(k as isize - 1)..k as isize {
                    // <W_a at 0, W_b at d> = sum over tau of W_a[tau] . W_b[tau - d].
                    let value = if d >= 0 {
                        let d = d as usize;
                        dot(&wa[d * c..], &wb[..(k - d) * c])
                    } else {
                        let d = (-d) as usize;
                        dot(&wa[..(k - d) * c], &wb[d * c..])
                    };
                    cross[(a * n + b) * lags + (d + k as isize - 1) as usize] = value;
                }
            }
        }
        MatchingPursuit { synergies, norms2, cross, max_events, threshold, refractory, onset_range }
    }

    pub fn synergies(&self) -> &Synergies {
        self.synergies
    }

    /// <W_a at 0, W_b at d>: zero once the windows no longer overlap.
    pub fn overlap(&self, a: usize, b: usize, d: isize) -> f64 {
        let (n, k) = (self.synergies.n(), self.synergies.k() as isize);
        if d.abs() >= k {
            return 0.0;
        }
        self.cross[(a * n + b) * (2 * k as usize - 1) + (d + k - 1) as usize]
    }

    /// Number of onsets a synergy may take in a signal of `samples` samples.
    pub fn onsets(&self, samples: usize) -> usize {
        self.onset_range.count(samples, self.synergies.k())
    }

    /// Runs matching pursuit on `signal` (`T x C`), appending the picks to `events`
    /// (cleared first) in the order they were made; leaves the residual in `ws`.
    pub fn run(&self, signal: &[f64], ws: &mut Workspace, events: &mut Vec<Event>) {
        let (n, k, c) = (self.synergies.n(), self.synergies.k(), self.synergies.channels());
        let samples = signal.len() / c;
        let onsets = self.onsets(samples);
        events.clear();
        ws.residual.clear();
        ws.residual.extend_from_slice(signal);
        ws.corr.clear();
        ws.corr.resize(n * onsets, 0.0);
        for i in 0..n {
            let w = self.synergies.get(i);
            for s in 0..onsets {
                ws.corr[i * onsets + s] = dot(&signal[s * c..(s + k) * c], w);
            }
        }
        let lags = 2 * k - 1;
        for _ in 0..self.max_events {
            let mut best = (usize::MAX, 0usize, f64::NEG_INFINITY);
            for i in 0..n {
                for (s, &v) in ws.corr[i * onsets..(i + 1) * onsets].iter().enumerate() {
                    if v > best.2 {
                        best = (i, s, v);
                    }
                }
            }
            let (i, s, corr) = best;
            if i == usize::MAX || self.norms2[i] == 0.0 {
                break;
            }
            let amplitude = corr / self.norms2[i];
            if amplitude < self.threshold {
                break;
            }
            events.push(Event { synergy: i, onset: s, amplitude });
            let w = self.synergies.get(i);
            for (r, v) in ws.residual[s * c..(s + k) * c].iter_mut().zip(w) {
                *r -= amplitude * v;
            }
            // Correlations of every synergy at onsets whose window overlaps this one.
            let lo = s.saturating_sub(k - 1);
            let hi = (s + k).min(onsets);
            for j in 0..n {
                let table = &self.cross[(i * n + j) * lags..(i * n + j + 1) * lags];
                let row = &mut ws.corr[j * onsets..(j + 1) * onsets];
                for (t, value) in row[lo..hi].iter_mut().enumerate() {
                    let d = (lo + t) as isize - s as isize;
                    *value -= amplitude * table[(d + k as isize - 1) as usize];
                }
            }
            // The refractory period: synergy i may not start again this close.
            let block_lo = s.saturating_sub(self.refractory);
            let block_hi = (s + self.refractory.max(1)).min(onsets);
            ws.corr[i * onsets + block_lo..i * onsets + block_hi].fill(f64::NEG_INFINITY);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tvsyn_rng::Rng;

    /// The obviously correct version: recompute every correlation from the residual
    /// before every pick, keep an explicit availability table.
    fn reference(
        synergies: &Synergies,
        signal: &[f64],
        max_events: usize,
        threshold: f64,
        refractory: usize,
        range: OnsetRange,
    ) -> Vec<Event> {
        let (n, k, c) = (synergies.n(), synergies.k(), synergies.channels());
        let samples = signal.len() / c;
        let onsets = range.count(samples, k);
        let mut residual = signal.to_vec();
        let mut available = vec![vec![true; onsets]; n];
        let mut events = Vec::new();
        for _ in 0..max_events {
            let mut best: Option<(usize, usize, f64)> = None;
            for (i, free) in available.iter().enumerate() {
                for s in 0..onsets {
                    if !free[s] {
                        continue;
                    }
                    let mut corr = 0.0;
                    for tau in 0..k {
                        for ch in 0..c {
                            corr += residual[(s + tau) * c + ch] * synergies.get(i)[tau * c + ch];
                        }
                    }
                    if best.is_none_or(|b| corr > b.2) {
                        best = Some((i, s, corr));
                    }
                }
            }
            let Some((i, s, corr)) = best else { break };
            let w = synergies.get(i);
            let amplitude = corr / w.iter().map(|v| v * v).sum::<f64>();
            if amplitude < threshold {
                break;
            }
            events.push(Event { synergy: i, onset: s, amplitude });
            for tau in 0..k {
                for ch in 0..c {
                    residual[(s + tau) * c + ch] -= amplitude * w[tau * c + ch];
                }
            }
            for (t, a) in available[i].iter_mut().enumerate() {
                if t + refractory >= s && t < s + refractory.max(1) {
                    *a = false;
                }
            }
        }
        events
    }

    fn random_signal(rng: &mut Rng, samples: usize, c: usize) -> Vec<f64> {
        (0..samples * c).map(|_| rng.uniform()).collect()
    }

    #[test]
    fn incremental_matches_the_reference_on_random_data() {
        let mut rng = Rng::new(11);
        for (n, k, samples) in [(4, 25, 190), (6, 10, 150), (3, 80, 260), (2, 3, 20)] {
            let synergies = Synergies::random(n, k, 4, rng.next_u64()).unwrap();
            for range in [OnsetRange::Implementation, OnsetRange::Full] {
                let signal = random_signal(&mut rng, samples, 4);
                let mp = MatchingPursuit::new(&synergies, 70, 0.0, k / 2, range);
                let (mut ws, mut events) = (Workspace::default(), Vec::new());
                mp.run(&signal, &mut ws, &mut events);
                let expected = reference(&synergies, &signal, 70, 0.0, k / 2, range);
                assert_eq!(events.len(), expected.len(), "N={n} K={k}");
                for (a, b) in events.iter().zip(&expected) {
                    assert_eq!((a.synergy, a.onset), (b.synergy, b.onset), "N={n} K={k} {range:?}");
                    assert!((a.amplitude - b.amplitude).abs() < 1e-9 * b.amplitude.abs().max(1.0));
                }
                // The residual left behind is the signal minus the reconstruction.
                let recon = crate::Encoding { samples, events: events.clone() }.reconstruct(&synergies);
                for (r, (x, y)) in ws.residual.iter().zip(signal.iter().zip(&recon)) {
                    assert!((r - (x - y)).abs() < 1e-9);
                }
            }
        }
    }

    #[test]
    fn refractory_period_and_cap_hold() {
        let mut rng = Rng::new(5);
        let synergies = Synergies::random(2, 10, 2, 1).unwrap();
        let signal = random_signal(&mut rng, 300, 2);
        let mp = MatchingPursuit::new(&synergies, 25, 0.0, 5, OnsetRange::Implementation);
        let (mut ws, mut events) = (Workspace::default(), Vec::new());
        mp.run(&signal, &mut ws, &mut events);
        assert_eq!(events.len(), 25, "the n_use cap");
        for (i, a) in events.iter().enumerate() {
            for b in &events[i + 1..] {
                if a.synergy == b.synergy {
                    assert!(a.onset.abs_diff(b.onset) >= 5, "{a:?} and {b:?} closer than the refractory period");
                }
            }
            assert!(a.onset < 300 - 10, "onset {} runs past the end", a.onset);
        }
    }

    #[test]
    fn threshold_stops_the_pursuit_and_onsets_follow_the_range() {
        let synergies = Synergies::new(1, 3, 1, vec![1.0, 0.0, 0.0]).unwrap();
        // Spikes of 5, 2 and 0.5 at samples 2, 6 and 9 (of 12): T - K = 9 onsets under the
        // implementation's range, so the spike at 9 is out of reach; the threshold 1 stops
        // before 0.5 under the full range.
        let mut signal = vec![0.0; 12];
        signal[2] = 5.0;
        signal[6] = 2.0;
        signal[9] = 0.5;
        let (mut ws, mut events) = (Workspace::default(), Vec::new());
        MatchingPursuit::new(&synergies, 70, 1.0, 1, OnsetRange::Full).run(&signal, &mut ws, &mut events);
        assert_eq!(events.iter().map(|e| (e.onset, e.amplitude)).collect::<Vec<_>>(), vec![(2, 5.0), (6, 2.0)]);
        MatchingPursuit::new(&synergies, 70, 0.1, 1, OnsetRange::Full).run(&signal, &mut ws, &mut events);
        assert_eq!(events.len(), 3);
        MatchingPursuit::new(&synergies, 70, 0.1, 1, OnsetRange::Implementation).run(&signal, &mut ws, &mut events);
        assert_eq!(events.iter().map(|e| e.onset).collect::<Vec<_>>(), vec![2, 6]);
    }
}
