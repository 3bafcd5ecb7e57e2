//! The fixed synergy decoder of the paper (eqs. 10-11; docs/method.md, sections 4 and 7):
//! synergy activities gamma
//! (T x N) are convolved causally with the synergies into the non-negative
//! displacement x~[t] = sum_n sum_tau W_n[tau] gamma_n[t - tau], turned back into a
//! real displacement dp = phi^-1(x~), and summed from the start position:
//! p[t+1] = p[0] + sum_{tau <= t} dp[tau].
//!
//! Two forms with the same numbers: [`SynergyDecoder::decode`] over a whole series,
//! and [`StreamingDecoder`] one step at a time with a ring buffer of the last K
//! activities and no allocation per step, for control loops. And the inverse question,
//! [`SynergyDecoder::fit_activity`]: the best non-negative activity for given positions.
//!
//! Boundary: plain f64 arithmetic. Never candle (the robot uses this crate); the
//! differentiable batched decoder for training lives in the policy crate and is tested
//! against this one.

mod fit;

pub use fit::ActivityFit;
use tvsyn_synergy::Synergies;

/// Why synergies cannot make a decoder.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum Error {
    /// The non-negative form holds a positive and a negative part per position dimension.
    #[error("synergies have {0} channels: the non-negative form has an even number")]
    OddChannels(usize),
}

/// The synergies a decoder holds, with M = channels / 2 position dimensions.
#[derive(Clone, Debug, PartialEq)]
pub struct SynergyDecoder {
    synergies: Synergies,
    m: usize,
}

impl SynergyDecoder {
    /// Synergies over the non-negative form of M-dimensional displacements (2M channels).
    pub fn new(synergies: Synergies) -> Result<Self, Error> {
        if !synergies.channels().is_multiple_of(2) {
            return Err(Error::OddChannels(synergies.channels()));
        }
        let m = synergies.channels() / 2;
        Ok(SynergyDecoder { synergies, m })
    }

    pub fn synergies(&self) -> &Synergies {
        &self.synergies
    }

    /// Position dimensions.
    pub fn m(&self) -> usize {
        self.m
    }

    /// Decodes activities `gamma` (`T x N` row-major) from start position `p0` (M values)
    /// into the T positions p[1..=T] (`T x M` row-major).
    pub fn decode(&self, gamma: &[f64], p0: &[f64]) -> Vec<f64> {
        let (n, k, c, m) = (self.synergies.n(), self.synergies.k(), self.synergies.channels(), self.m);
        assert_eq!(gamma.len() % n, 0, "gamma is not T x N");
        assert_eq!(p0.len(), m, "start position has {} values, expected {m}", p0.len());
        let samples = gamma.len() / n;
        let mut x = vec![0.0; samples * c];
        for (t, row) in gamma.chunks_exact(n).enumerate() {
            for (i, &g) in row.iter().enumerate() {
                if g == 0.0 {
                    continue;
                }
                let w = self.synergies.get(i);
                let end = (t + k).min(samples);
                for (xs, ws) in x[t * c..end * c].iter_mut().zip(w) {
                    *xs += g * ws;
                }
            }
        }
        let mut p = p0.to_vec();
        let mut out = Vec::with_capacity(samples * m);
        for row in x.chunks_exact(c) {
            for d in 0..m {
                p[d] += row[d] - row[m + d];
            }
            out.extend_from_slice(&p);
        }
        out
    }
}

/// The decoder one step at a time: feed gamma[t], get p[t+1].
#[derive(Clone, Debug)]
pub struct StreamingDecoder {
    decoder: SynergyDecoder,
    /// The last K activity vectors, `K x N`, oldest overwritten first.
    ring: Vec<f64>,
    head: usize,
    position: Vec<f64>,
    displacement: Vec<f64>,
}

impl StreamingDecoder {
    pub fn new(decoder: SynergyDecoder, p0: &[f64]) -> Self {
        let (n, k, m) = (decoder.synergies.n(), decoder.synergies.k(), decoder.m);
        assert_eq!(p0.len(), m, "start position has {} values, expected {m}", p0.len());
        StreamingDecoder { ring: vec![0.0; k * n], head: 0, position: p0.to_vec(), displacement: vec![0.0; m], decoder }
    }

    /// Forgets the activity history and restarts at `p0`.
    pub fn reset(&mut self, p0: &[f64]) {
        self.ring.iter_mut().for_each(|v| *v = 0.0);
        self.head = 0;
        self.position.copy_from_slice(p0);
    }

    /// Takes gamma[t] (N values) and returns p[t+1].
    pub fn step(&mut self, gamma: &[f64]) -> &[f64] {
        let syn = &self.decoder.synergies;
        let (n, k, c, m) = (syn.n(), syn.k(), syn.channels(), self.decoder.m);
        assert_eq!(gamma.len(), n, "gamma has {} values, expected {n}", gamma.len());
        self.ring[self.head * n..(self.head + 1) * n].copy_from_slice(gamma);
        self.displacement.iter_mut().for_each(|v| *v = 0.0);
        // Row `head` holds gamma[t], the row before it gamma[t - 1], and so on: lag tau.
        for tau in 0..k {
            let row = (self.head + k - tau) % k;
            for i in 0..n {
                let g = self.ring[row * n + i];
                if g == 0.0 {
                    continue;
                }
                let w = &syn.get(i)[tau * c..(tau + 1) * c];
                for d in 0..m {
                    self.displacement[d] += g * (w[d] - w[m + d]);
                }
            }
        }
        for d in 0..m {
            self.position[d] += self.displacement[d];
        }
        self.head = (self.head + 1) % k;
        &self.position
    }

    /// The displacement of the last step.
    pub fn last_displacement(&self) -> &[f64] {
        &self.displacement
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tvsyn_rng::Rng;
    use tvsyn_synergy::{Encoding, Event};

    fn sparse_activity(rng: &mut Rng, samples: usize, n: usize) -> Vec<f64> {
        (0..samples * n).map(|_| if rng.uniform() < 0.1 { rng.uniform_in(0.0, 2.0) } else { 0.0 }).collect()
    }

    #[test]
    fn streaming_equals_batch() {
        let mut rng = Rng::new(1);
        for (n, k) in [(4, 25), (6, 10), (3, 80), (1, 1)] {
            let decoder = SynergyDecoder::new(Synergies::random(n, k, 4, 7).unwrap()).unwrap();
            let gamma = sparse_activity(&mut rng, 200, n);
            let p0 = [0.01, -0.02];
            let batch = decoder.decode(&gamma, &p0);
            let mut stream = StreamingDecoder::new(decoder.clone(), &p0);
            for (t, row) in gamma.chunks_exact(n).enumerate() {
                let p = stream.step(row);
                for d in 0..2 {
                    assert!((p[d] - batch[t * 2 + d]).abs() < 1e-12, "N={n} K={k} t={t}");
                }
            }
            stream.reset(&p0);
            let p = stream.step(&gamma[..n]);
            assert!((p[0] - batch[0]).abs() < 1e-12 && (p[1] - batch[1]).abs() < 1e-12, "reset restarts");
        }
    }

    #[test]
    fn decoding_an_encoding_gives_the_integrated_reconstruction() {
        let synergies = Synergies::random(3, 10, 4, 2).unwrap();
        let events = vec![
            Event { synergy: 0, onset: 0, amplitude: 1.5 },
            Event { synergy: 2, onset: 4, amplitude: 0.7 },
            Event { synergy: 1, onset: 30, amplitude: 2.0 },
        ];
        let enc = Encoding { samples: 50, events };
        let recon = enc.reconstruct(&synergies);
        let decoder = SynergyDecoder::new(synergies).unwrap();
        let p = decoder.decode(&enc.activity(3), &[1.0, 2.0]);
        let mut expected = [1.0, 2.0];
        for (t, row) in recon.chunks_exact(4).enumerate() {
            expected[0] += row[0] - row[2];
            expected[1] += row[1] - row[3];
            assert!((p[2 * t] - expected[0]).abs() < 1e-12 && (p[2 * t + 1] - expected[1]).abs() < 1e-12);
        }
    }

    #[test]
    fn synergies_of_an_odd_channel_count_are_refused() {
        let odd = Synergies::new(1, 2, 3, vec![1.0; 6]).unwrap();
        assert_eq!(SynergyDecoder::new(odd).unwrap_err(), Error::OddChannels(3));
    }

    #[test]
    fn one_unit_activation_draws_the_synergy_path() {
        // A single synergy pulse at t = 0 moves the pen by phi^-1(W[tau]) at step tau.
        let w = vec![1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 2.0];
        let decoder = SynergyDecoder::new(Synergies::new(1, 2, 4, w).unwrap()).unwrap();
        let p = decoder.decode(&[1.0, 0.0, 0.0], &[0.0, 0.0]);
        assert_eq!(p, vec![1.0, 0.0, 1.0, -2.0, 1.0, -2.0]);
    }

    #[test]
    fn three_position_channels_decode_each_from_its_own_pair() {
        // M = 3 (C = 6: x, y, z positive, then negative). One synergy of K = 2: +x at lag 0,
        // +3 z and -2 y at lag 1; activity 2 at t = 0 from (1, 1, 1).
        let w = vec![1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 3.0, 0.0, 2.0, 0.0];
        let decoder = SynergyDecoder::new(Synergies::new(1, 2, 6, w).unwrap()).unwrap();
        assert_eq!(decoder.m(), 3);
        let p = decoder.decode(&[2.0, 0.0, 0.0], &[1.0, 1.0, 1.0]);
        assert_eq!(p, vec![3.0, 1.0, 1.0, 3.0, -3.0, 7.0, 3.0, -3.0, 7.0]);
        let mut streaming = StreamingDecoder::new(decoder, &[1.0, 1.0, 1.0]);
        let stepped: Vec<f64> = [2.0, 0.0, 0.0].iter().flat_map(|&g| streaming.step(&[g]).to_vec()).collect();
        assert_eq!(stepped, p, "the streaming decoder writes the same three channels");
    }
}
