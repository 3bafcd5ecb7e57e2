//! Non-negative least-squares refit of the amplitudes of one signal's picks, with the
//! onsets held: min ||X - sum c_i W_i at s_i||^2 over c >= 0, by cyclic coordinate
//! descent on the Gram matrix of the placed synergies (exact per coordinate, monotone).

use crate::matching_pursuit::{dot, MatchingPursuit};
use crate::Event;

const SWEEPS: usize = 200;

pub(crate) fn refit_amplitudes(mp: &MatchingPursuit, signal: &[f64], events: &mut Vec<Event>, residual: &mut Vec<f64>) {
    if events.is_empty() {
        return;
    }
    let synergies = mp.synergies();
    let (k, c) = (synergies.k(), synergies.channels());
    let n = events.len();
    let mut gram = vec![0.0; n * n];
    let mut target = vec![0.0; n];
    for (i, e) in events.iter().enumerate() {
        target[i] = dot(&signal[e.onset * c..(e.onset + k) * c], synergies.get(e.synergy));
        for (j, f) in events.iter().enumerate() {
            gram[i * n + j] = mp.overlap(e.synergy, f.synergy, f.onset as isize - e.onset as isize);
        }
    }
    let mut amp: Vec<f64> = events.iter().map(|e| e.amplitude).collect();
    let largest = amp.iter().copied().fold(0.0, f64::max);
    for _ in 0..SWEEPS {
        let mut change: f64 = 0.0;
        for i in 0..n {
            let g: f64 = (0..n).map(|j| gram[i * n + j] * amp[j]).sum();
            let next = (amp[i] + (target[i] - g) / gram[i * n + i]).max(0.0);
            change = change.max((next - amp[i]).abs());
            amp[i] = next;
        }
        if change <= 1e-12 * largest {
            break;
        }
    }
    for (e, a) in events.iter_mut().zip(amp) {
        e.amplitude = a;
    }
    events.retain(|e| e.amplitude > 0.0);
    residual.clear();
    residual.extend_from_slice(signal);
    for e in events.iter() {
        let w = synergies.get(e.synergy);
        for (r, v) in residual[e.onset * c..(e.onset + k) * c].iter_mut().zip(w) {
            *r -= e.amplitude * v;
        }
    }
}
