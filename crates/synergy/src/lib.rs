//! Time-varying synergy extraction (d'Avella's matching pursuit and synergy update, as
//! the paper and docs/method.md section 3 describe it, with the project's scale-invariant
//! constants and better-conditioned options).
//!
//! A signal is `T x C` non-negative samples, row-major (C = 2M channels of the
//! non-negative form). N synergies of K samples, each `K x C` with unit Frobenius
//! norm, are placed at onsets with amplitudes; their sum reconstructs the signal.
//!
//! Boundary: pure computation on arrays. No file I/O, no demonstrations crate, no
//! candle; anyone can use it on any non-negative multichannel signal.

mod config;
mod extract;
mod matching_pursuit;
mod refit;
mod update;

pub use config::{
    Algorithm, ExtractionConfig, OnsetRange, R2Definition, SynergyUpdate, DEFAULT_AMPLITUDE_THRESHOLD,
    DEFAULT_GRADIENT_STEP, DEFAULT_STEP_FRACTION,
};
pub use extract::{encode, extract, r2, Extraction, IterationRecord};
pub use matching_pursuit::MatchingPursuit;

use tvsyn_rng::Rng;

/// Everything that can be wrong with the input of an extraction.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum Error {
    /// Signals that are not a non-empty set of finite, non-negative `T x C` arrays.
    #[error("{0}")]
    Signals(String),
    /// Synergies of a zero size, the wrong number of values, or negative values.
    #[error("{0}")]
    Synergies(String),
    /// An extraction's configuration that cannot work on these signals.
    #[error("{0}")]
    Config(String),
    /// A signal shorter than the synergies: no onset of a synergy fits in it.
    #[error("K = {k} is too long for signal {signal} of {samples} samples: no onset fits")]
    TooShort { signal: usize, samples: usize, k: usize },
    /// Synergies and signals of different channel counts.
    #[error("the synergies have {synergies} channels but the signals have {signals}")]
    Channels { synergies: usize, signals: usize },
    #[error("every signal is all zeros: nothing to extract")]
    AllZero,
}

/// Non-negative signals with a common channel count, checked once.
#[derive(Clone, Debug, PartialEq)]
pub struct Signals {
    channels: usize,
    data: Vec<Vec<f64>>,
}

impl Signals {
    /// `data[m]` is signal m, `T_m x channels` row-major. Every value must be finite and
    /// non-negative, every signal non-empty, and there must be at least one.
    pub fn new(channels: usize, data: Vec<Vec<f64>>) -> Result<Self, Error> {
        if channels == 0 {
            return Err(Error::Signals("signals need at least one channel".into()));
        }
        if data.is_empty() {
            return Err(Error::Signals("no signals: the corpus is empty".into()));
        }
        for (m, s) in data.iter().enumerate() {
            if s.is_empty() || !s.len().is_multiple_of(channels) {
                return Err(Error::Signals(format!(
                    "signal {m} has {} values, not a whole number of {channels}-channel samples",
                    s.len()
                )));
            }
            if let Some(i) = s.iter().position(|v| !v.is_finite()) {
                return Err(Error::Signals(format!(
                    "signal {m} sample {} channel {} is {} (values must be finite)",
                    i / channels,
                    i % channels,
                    s[i]
                )));
            }
            if let Some(i) = s.iter().position(|&v| v < 0.0) {
                return Err(Error::Signals(format!(
                    "signal {m} sample {} channel {} is {} (values must be non-negative: use the non-negative form)",
                    i / channels,
                    i % channels,
                    s[i]
                )));
            }
        }
        Ok(Signals { channels, data })
    }

    pub fn channels(&self) -> usize {
        self.channels
    }

    pub fn len(&self) -> usize {
        self.data.len()
    }

    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    pub fn get(&self, m: usize) -> &[f64] {
        &self.data[m]
    }

    /// Samples of signal m.
    pub fn samples(&self, m: usize) -> usize {
        self.data[m].len() / self.channels
    }

    pub fn iter(&self) -> impl Iterator<Item = &[f64]> {
        self.data.iter().map(Vec::as_slice)
    }

    /// Root mean square over every value of every signal: the unit the extraction's
    /// constants are relative to.
    pub fn rms(&self) -> f64 {
        let (sum, count) =
            self.iter().fold((0.0, 0usize), |(s, n), x| (s + x.iter().map(|v| v * v).sum::<f64>(), n + x.len()));
        (sum / count as f64).sqrt()
    }
}

/// N synergies of K samples and C channels, `N x K x C` row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Synergies {
    n: usize,
    k: usize,
    channels: usize,
    data: Vec<f64>,
}

impl Synergies {
    pub fn new(n: usize, k: usize, channels: usize, data: Vec<f64>) -> Result<Self, Error> {
        if n == 0 || k == 0 || channels == 0 {
            return Err(Error::Synergies(format!(
                "synergies need N, K and channels above zero (got N={n}, K={k}, C={channels})"
            )));
        }
        if data.len() != n * k * channels {
            return Err(Error::Synergies(format!("{} values for {n} x {k} x {channels} synergies", data.len())));
        }
        if data.iter().any(|v| !v.is_finite() || *v < 0.0) {
            return Err(Error::Synergies("synergy values must be finite and non-negative".into()));
        }
        Ok(Synergies { n, k, channels, data })
    }

    /// The paper's initialisation: every value uniform in [0, 1) from `seed`, then each
    /// synergy scaled to unit norm.
    pub fn random(n: usize, k: usize, channels: usize, seed: u64) -> Result<Self, Error> {
        let mut rng = Rng::new(seed);
        let data = (0..n * k * channels).map(|_| rng.uniform()).collect();
        let mut s = Synergies::new(n, k, channels, data)?;
        s.normalise();
        Ok(s)
    }

    pub fn n(&self) -> usize {
        self.n
    }

    pub fn k(&self) -> usize {
        self.k
    }

    pub fn channels(&self) -> usize {
        self.channels
    }

    /// Synergy i as `K x C` row-major.
    pub fn get(&self, i: usize) -> &[f64] {
        let size = self.k * self.channels;
        &self.data[i * size..(i + 1) * size]
    }

    pub fn as_slice(&self) -> &[f64] {
        &self.data
    }

    pub(crate) fn as_mut_slice(&mut self) -> &mut [f64] {
        &mut self.data
    }

    /// Cosine similarity of synergy `i` here and synergy `i` of `other` (same shape):
    /// 1 when it has not changed direction.
    pub fn cosine(&self, other: &Synergies, i: usize) -> f64 {
        let (a, b) = (self.get(i), other.get(i));
        let dot = |x: &[f64], y: &[f64]| x.iter().zip(y).map(|(p, q)| p * q).sum::<f64>();
        let norms = (dot(a, a) * dot(b, b)).sqrt();
        if norms > 0.0 {
            dot(a, b) / norms
        } else {
            0.0
        }
    }

    /// Scales every synergy to unit Frobenius norm. A synergy that became all zeros is
    /// left as it is (matching pursuit never picks it).
    pub fn normalise(&mut self) {
        let size = self.k * self.channels;
        for w in self.data.chunks_exact_mut(size) {
            let norm = w.iter().map(|v| v * v).sum::<f64>().sqrt();
            if norm > 0.0 {
                w.iter_mut().for_each(|v| *v /= norm);
            }
        }
    }
}

/// One activation: synergy `synergy` starts at sample `onset` with amplitude `amplitude`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Event {
    pub synergy: usize,
    pub onset: usize,
    pub amplitude: f64,
}

/// How much one synergy is used by a set of encodings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SynergyUse {
    /// Activations of the synergy over every signal.
    pub events: usize,
    /// Its share of the reconstruction energy, the sum of c^2 over its activations
    /// (each synergy has unit norm) over the same sum for all synergies.
    pub share: f64,
}

/// The use of each of `n` synergies in `encodings`.
pub fn usage(encodings: &[Encoding], n: usize) -> Vec<SynergyUse> {
    let mut events = vec![0usize; n];
    let mut energy = vec![0.0; n];
    for e in encodings.iter().flat_map(|enc| &enc.events) {
        events[e.synergy] += 1;
        energy[e.synergy] += e.amplitude * e.amplitude;
    }
    let total: f64 = energy.iter().sum();
    (0..n).map(|i| SynergyUse { events: events[i], share: if total > 0.0 { energy[i] / total } else { 0.0 } }).collect()
}

/// The activations found in one signal.
#[derive(Clone, Debug, PartialEq)]
pub struct Encoding {
    /// Length of the signal in samples.
    pub samples: usize,
    pub events: Vec<Event>,
}

impl Encoding {
    /// The activity series gamma: `T x N` row-major, gamma[t][n] = c at each onset t of
    /// synergy n, else 0.
    pub fn activity(&self, n: usize) -> Vec<f64> {
        let mut gamma = vec![0.0; self.samples * n];
        for e in &self.events {
            gamma[e.onset * n + e.synergy] += e.amplitude;
        }
        gamma
    }

    /// The residual `signal` minus this encoding's reconstruction, `T x C`.
    pub fn residual(&self, signal: &[f64], synergies: &Synergies) -> Vec<f64> {
        signal.iter().zip(self.reconstruct(synergies)).map(|(x, y)| x - y).collect()
    }

    /// The reconstruction sum of c * W placed at its onset, `T x C`.
    pub fn reconstruct(&self, synergies: &Synergies) -> Vec<f64> {
        let c = synergies.channels();
        let mut out = vec![0.0; self.samples * c];
        for e in &self.events {
            let w = synergies.get(e.synergy);
            let window = &mut out[e.onset * c..(e.onset * c + w.len()).min(self.samples * c)];
            for (o, v) in window.iter_mut().zip(w) {
                *o += e.amplitude * v;
            }
        }
        out
    }
}
