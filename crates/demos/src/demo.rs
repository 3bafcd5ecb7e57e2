//! The demonstration data model: one written word, and a corpus of them.

use std::collections::HashSet;

use serde::{Deserialize, Serialize};

use crate::{Error, Pattern, Positions, Split, TaskEncoding, Vocabulary};

/// The paper's sample period: 20 Hz.
pub const SAMPLE_PERIOD: f64 = 0.05;

/// Fewer samples than this cannot be a demonstration: the synergies, the policy and
/// the success rule all need some length to work with.
pub const MIN_SAMPLES: usize = 5;

/// Where a demonstration came from, kept for the record.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
pub struct Provenance {
    /// Free text: "synthetic seed=… ", a CSV path, a capture session.
    pub source: String,
    /// Rate of the raw capture before resampling, if known.
    pub capture_hz: Option<f64>,
    /// Frames in the raw capture, and how many of them had no pen marker.
    pub raw_frames: Option<usize>,
    pub dropped_frames: Option<usize>,
}

/// One trial of one pattern: positions (pen on the paper, or any D channels), sampled
/// every `dt` seconds.
#[derive(Clone, Debug, PartialEq)]
pub struct Demonstration {
    pub pattern: Pattern,
    pub trial: u32,
    pub split: Split,
    /// Sample period in seconds.
    pub dt: f64,
    /// Positions, one row per sample: for the paper's task the pen tip (x, y) in metres,
    /// relative to the paper.
    pub positions: Positions,
    pub provenance: Option<Provenance>,
}

impl Demonstration {
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// Time from the first sample to the last, in seconds.
    pub fn duration(&self) -> f64 {
        self.len().saturating_sub(1) as f64 * self.dt
    }

    /// A short name for messages and file names: `jqk#2`.
    pub fn label(&self) -> String {
        format!("{}#{}", self.pattern, self.trial)
    }

    /// Checks the invariants every consumer relies on.
    pub fn validate(&self) -> Result<(), Error> {
        if !(self.dt.is_finite() && self.dt > 0.0) {
            return Err(self.invalid(format!("sample period {} is not positive", self.dt)));
        }
        if self.len() < MIN_SAMPLES {
            return Err(
                self.invalid(format!("{} samples, fewer than the {MIN_SAMPLES} a demonstration needs", self.len()))
            );
        }
        if let Some(i) = self.positions.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
            return Err(self.invalid(format!("sample {i} is not finite")));
        }
        Ok(())
    }

    fn invalid(&self, problem: String) -> Error {
        Error::Demonstration { demo: self.label(), problem }
    }
}

/// Demonstrations with their split, and the vocabulary their patterns are written in.
/// Built through [`Corpus::new`] (the paper's vocabulary) or [`Corpus::with_vocabulary`],
/// which check them.
#[derive(Clone, Debug, PartialEq)]
pub struct Corpus {
    demos: Vec<Demonstration>,
    vocabulary: Vocabulary,
    /// Symbols in the longest pattern: the task signal has a slot for each.
    positions: usize,
}

impl Corpus {
    /// A corpus in the paper's vocabulary (j, q, k): see [`Corpus::with_vocabulary`].
    pub fn new(demos: Vec<Demonstration>) -> Result<Self, Error> {
        Corpus::with_vocabulary(demos, Vocabulary::paper())
    }

    /// Checks every demonstration, that (pattern, trial) pairs are unique, that all
    /// share one sample period and one set of position channels, and that every pattern is written in `vocabulary` (of one
    /// length, under the scalar task code). Keeps the given order.
    pub fn with_vocabulary(demos: Vec<Demonstration>, vocabulary: Vocabulary) -> Result<Self, Error> {
        vocabulary.validate()?;
        if demos.is_empty() {
            return Err(Error::EmptyCorpus);
        }
        let mut seen = HashSet::new();
        for d in &demos {
            d.validate()?;
            if !seen.insert((d.pattern.clone(), d.trial)) {
                return Err(Error::Duplicate { demo: d.label() });
            }
            if (d.dt - demos[0].dt).abs() > 1e-12 {
                return Err(Error::MixedSamplePeriods {
                    demo: d.label(),
                    dt: d.dt,
                    first: demos[0].label(),
                    first_dt: demos[0].dt,
                });
            }
            if d.positions.channels() != demos[0].positions.channels() {
                return Err(Error::MixedChannels {
                    demo: d.label(),
                    channels: d.positions.channels().join(","),
                    first: demos[0].label(),
                    first_channels: demos[0].positions.channels().join(","),
                });
            }
            vocabulary.check(&d.pattern)?;
        }
        let positions = demos.iter().map(|d| d.pattern.len()).max().unwrap_or(0);
        if vocabulary.encoding == TaskEncoding::Scalar {
            if let Some(d) = demos.iter().find(|d| d.pattern.len() != positions) {
                return Err(Error::Vocabulary {
                    problem: format!(
                        "the scalar task code needs patterns of one length, but {} has {} symbols and the longest {positions} (declare the one-hot code)",
                        d.pattern,
                        d.pattern.len()
                    ),
                });
            }
        }
        Ok(Corpus { demos, vocabulary, positions })
    }

    /// Other demonstrations of the same task (words a policy wrote, a split): the same
    /// vocabulary.
    pub fn derived(&self, demos: Vec<Demonstration>) -> Result<Self, Error> {
        Corpus::with_vocabulary(demos, self.vocabulary.clone())
    }

    pub fn vocabulary(&self) -> &Vocabulary {
        &self.vocabulary
    }

    /// The policy's task signal for `pattern` (a pattern of this corpus's vocabulary).
    pub fn task_signal(&self, pattern: &Pattern) -> Vec<f64> {
        self.vocabulary.task_signal(pattern, self.positions)
    }

    /// The task signal's length.
    pub fn task_width(&self) -> usize {
        self.vocabulary.task_width(self.positions)
    }

    pub fn demos(&self) -> &[Demonstration] {
        &self.demos
    }

    pub fn into_demos(self) -> Vec<Demonstration> {
        self.demos
    }

    pub fn len(&self) -> usize {
        self.demos.len()
    }

    pub fn is_empty(&self) -> bool {
        self.demos.is_empty()
    }

    pub fn dt(&self) -> f64 {
        self.demos[0].dt
    }

    pub fn with_split(&self, split: Split) -> impl Iterator<Item = &Demonstration> {
        self.demos.iter().filter(move |d| d.split == split)
    }

    /// Distinct patterns in order of first appearance.
    pub fn patterns(&self) -> Vec<Pattern> {
        let mut out: Vec<Pattern> = Vec::new();
        for d in &self.demos {
            if !out.contains(&d.pattern) {
                out.push(d.pattern.clone());
            }
        }
        out
    }

    /// Distinct patterns in the vocabulary's order: by their symbols' places in it, a
    /// shorter pattern before the longer ones it begins (for the paper's corpus, the 27
    /// words jjj, jjq, jjk, jqj, ... of [`Pattern::all_three_letter`]).
    pub fn pattern_set(&self) -> Vec<Pattern> {
        let place = |p: &Pattern| -> Vec<usize> {
            p.symbols().iter().map(|s| self.vocabulary.symbols.iter().position(|v| v == s).expect("checked")).collect()
        };
        let mut patterns = self.patterns();
        patterns.sort_by_key(place);
        patterns
    }

    /// The position channels every demonstration has.
    pub fn channels(&self) -> &[String] {
        self.demos[0].positions.channels()
    }

    /// D, the number of position channels.
    pub fn dims(&self) -> usize {
        self.demos[0].positions.dims()
    }

    /// Whether the positions are a pen's (x, y) on paper: the figures and the simulated
    /// arm work on those only.
    pub fn is_planar(&self) -> bool {
        self.demos[0].positions.is_planar()
    }

    /// Length in samples of the longest demonstration.
    pub fn max_len(&self) -> usize {
        self.demos.iter().map(|d| d.len()).max().unwrap_or(0)
    }
}
