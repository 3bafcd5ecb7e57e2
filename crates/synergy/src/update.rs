//! Synergy updates (docs/method.md, section 3, step 3, and two better-conditioned ones).
//!
//! Each takes, per signal, (signal X, residual E = X - X^, picks) and updates the
//! synergies in place; the caller then rescales them to unit norm. Sums run over
//! signals in order, so results do not depend on how matching pursuit was threaded.

use faer::prelude::*;
use faer::{Mat, Side};

use crate::{Event, Synergies};

pub(crate) type Picks<'a> = (&'a [f64], &'a [f64], &'a [Event]);

/// dL/dW for L = sum of squared residuals: -2 sum over picks of c E[onset..onset+K].
pub(crate) fn gradient(synergies: &Synergies, picks: &[Picks]) -> Vec<f64> {
    let size = synergies.k() * synergies.channels();
    let c = synergies.channels();
    let mut grad = vec![0.0; synergies.as_slice().len()];
    for (_, residual, events) in picks {
        for e in *events {
            let window = &residual[e.onset * c..e.onset * c + size];
            for (g, r) in grad[e.synergy * size..(e.synergy + 1) * size].iter_mut().zip(window) {
                *g -= 2.0 * e.amplitude * r;
            }
        }
    }
    grad
}

/// The paper's projected gradient step with absolute step `eta`.
pub(crate) fn gradient_step(synergies: &mut Synergies, picks: &[Picks], eta: f64) {
    let grad = gradient(synergies, picks);
    for (w, g) in synergies.as_mut_slice().iter_mut().zip(grad) {
        *w = (*w - eta * g).max(0.0);
    }
}

/// The paper's projected gradient step with a step of its own for each synergy:
/// `fraction` of the Newton step of W_k's own picks, eta_k = fraction / (2 sum c^2)
/// over the picks of synergy k (the curvature of the loss along W_k, overlaps between
/// picks left out). With one step for all, a synergy that matching pursuit picks only
/// at small amplitudes gets a gradient as small as its amplitudes and stays where it
/// started (measured: 3 of 5 seeds of N = 4, K = 25 kept one synergy at a cosine of
/// 0.98 with its random start). Unit-free: the curvature grows with the data as the
/// gradient does.
pub(crate) fn scaled_gradient_step(synergies: &mut Synergies, picks: &[Picks], fraction: f64) {
    let size = synergies.k() * synergies.channels();
    let mut curvature = vec![0.0; synergies.n()];
    for (_, _, events) in picks {
        for e in *events {
            curvature[e.synergy] += 2.0 * e.amplitude * e.amplitude;
        }
    }
    let grad = gradient(synergies, picks);
    for ((w, g), &c) in synergies.as_mut_slice().chunks_exact_mut(size).zip(grad.chunks_exact(size)).zip(&curvature) {
        if c > 0.0 {
            for (w, g) in w.iter_mut().zip(g) {
                *w = (*w - fraction / c * g).max(0.0);
            }
        }
    }
}

/// The multiplicative update of convolutive non-negative factorisation:
/// W <- W * (sum c X[window]) / (sum c X^[window]); X^ = X - E.
pub(crate) fn multiplicative(synergies: &mut Synergies, picks: &[Picks], scale: f64) {
    let size = synergies.k() * synergies.channels();
    let c = synergies.channels();
    let mut numerator = vec![0.0; synergies.as_slice().len()];
    let mut denominator = vec![0.0; synergies.as_slice().len()];
    for (signal, residual, events) in picks {
        for e in *events {
            let range = e.onset * c..e.onset * c + size;
            let block = e.synergy * size..(e.synergy + 1) * size;
            for ((num, den), (x, r)) in numerator[block.clone()]
                .iter_mut()
                .zip(&mut denominator[block])
                .zip(signal[range.clone()].iter().zip(&residual[range]))
            {
                *num += e.amplitude * x;
                *den += e.amplitude * (x - r);
            }
        }
    }
    // A floor far below any real value keeps 0/0 (unused entries) at their value.
    let floor = 1e-12 * scale * scale;
    for ((w, num), den) in synergies.as_mut_slice().iter_mut().zip(numerator).zip(denominator) {
        if den > floor {
            *w *= num.max(0.0) / den;
        }
    }
}

/// The least-squares synergies for fixed picks, projected onto W >= 0. One system
/// (N K unknowns) serves every channel. Synergies no pick used keep their values.
pub(crate) fn least_squares(synergies: &mut Synergies, picks: &[Picks]) {
    let (n, k, c) = (synergies.n(), synergies.k(), synergies.channels());
    let size = n * k;
    let mut a = Mat::<f64>::zeros(size, size);
    let mut b = Mat::<f64>::zeros(size, c);
    for (signal, _, events) in picks {
        for e in *events {
            for tau in 0..k {
                let row = e.synergy * k + tau;
                for ch in 0..c {
                    b[(row, ch)] += e.amplitude * signal[(e.onset + tau) * c + ch];
                }
            }
            for f in *events {
                let d = f.onset as isize - e.onset as isize;
                if d.unsigned_abs() >= k {
                    continue;
                }
                // Sample onset_e + tau_a = onset_f + tau_b.
                let cc = e.amplitude * f.amplitude;
                for tau_a in 0..k {
                    let tau_b = tau_a as isize - d;
                    if (0..k as isize).contains(&tau_b) {
                        a[(e.synergy * k + tau_a, f.synergy * k + tau_b as usize)] += cc;
                    }
                }
            }
        }
    }
    let trace: f64 = (0..size).map(|i| a[(i, i)]).sum();
    let ridge = 1e-10 * trace / size as f64;
    let w = synergies.as_slice().to_vec();
    for i in 0..size {
        if a[(i, i)] == 0.0 {
            // Unused: pin the value.
            a[(i, i)] = 1.0;
            for ch in 0..c {
                b[(i, ch)] = w[i * c + ch];
            }
        } else {
            a[(i, i)] += ridge;
        }
    }
    let Ok(llt) = a.llt(Side::Lower) else {
        // Not positive definite despite the ridge: keep the synergies for this iteration.
        return;
    };
    llt.solve_in_place(b.as_mut());
    for (i, w) in synergies.as_mut_slice().chunks_exact_mut(c).enumerate() {
        for (ch, v) in w.iter_mut().enumerate() {
            *v = b[(i, ch)].max(0.0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Encoding;
    use tvsyn_rng::Rng;

    fn loss(synergies: &Synergies, signals: &[Vec<f64>], events: &[Vec<Event>]) -> f64 {
        signals
            .iter()
            .zip(events)
            .map(|(x, e)| {
                let recon =
                    Encoding { samples: x.len() / synergies.channels(), events: e.clone() }.reconstruct(synergies);
                x.iter().zip(recon).map(|(a, b)| (a - b).powi(2)).sum::<f64>()
            })
            .sum()
    }

    #[test]
    fn gradient_matches_finite_differences() {
        let mut rng = Rng::new(3);
        let synergies = Synergies::random(3, 6, 4, 9).unwrap();
        let signals: Vec<Vec<f64>> = (0..2).map(|_| (0..40 * 4).map(|_| rng.uniform()).collect()).collect();
        let events: Vec<Vec<Event>> = (0..2)
            .map(|_| {
                (0..8)
                    .map(|_| Event { synergy: rng.below(3), onset: rng.below(34), amplitude: rng.uniform_in(0.2, 2.0) })
                    .collect()
            })
            .collect();
        let residuals: Vec<Vec<f64>> = signals
            .iter()
            .zip(&events)
            .map(|(x, e)| {
                let r = Encoding { samples: 40, events: e.clone() }.reconstruct(&synergies);
                x.iter().zip(r).map(|(a, b)| a - b).collect()
            })
            .collect();
        let picks: Vec<Picks> =
            (0..2).map(|m| (signals[m].as_slice(), residuals[m].as_slice(), events[m].as_slice())).collect();
        let grad = gradient(&synergies, &picks);
        let h = 1e-6;
        for i in (0..grad.len()).step_by(7) {
            let mut plus = synergies.clone();
            plus.as_mut_slice()[i] += h;
            let mut minus = synergies.clone();
            minus.as_mut_slice()[i] -= h;
            let numeric = (loss(&plus, &signals, &events) - loss(&minus, &signals, &events)) / (2.0 * h);
            assert!((numeric - grad[i]).abs() < 1e-6 * (1.0 + numeric.abs()), "entry {i}: {numeric} vs {}", grad[i]);
        }
    }

    #[test]
    fn least_squares_recovers_synergies_from_known_picks() {
        let truth = Synergies::random(2, 5, 2, 4).unwrap();
        let mut rng = Rng::new(8);
        let mut signals = Vec::new();
        let mut events = Vec::new();
        for _ in 0..3 {
            let e: Vec<Event> = (0..12)
                .map(|_| Event { synergy: rng.below(2), onset: rng.below(55), amplitude: rng.uniform_in(0.5, 2.0) })
                .collect();
            signals.push(Encoding { samples: 60, events: e.clone() }.reconstruct(&truth));
            events.push(e);
        }
        let mut guess = Synergies::random(2, 5, 2, 99).unwrap();
        let residuals: Vec<Vec<f64>> = vec![vec![0.0; 120]; 3];
        let picks: Vec<Picks> =
            (0..3).map(|m| (signals[m].as_slice(), residuals[m].as_slice(), events[m].as_slice())).collect();
        least_squares(&mut guess, &picks);
        for (a, b) in guess.as_slice().iter().zip(truth.as_slice()) {
            assert!((a - b).abs() < 1e-8, "{a} vs {b}");
        }
    }
}
