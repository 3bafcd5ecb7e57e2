//! The policy card: what a trained policy records of itself in its checkpoint, so that
//! every consumer (generation, the simulated arm, `tvsyn serve`, Python) feeds it the
//! task signal it was trained on, in the channels, units and tick it was trained in, and
//! guards it with limits derived from its own demonstrations. Written by every training
//! (`tvsyn train`, the pipeline), read by [`load_policy`], which refuses a checkpoint
//! without one.

use std::path::Path;

use serde::{Deserialize, Serialize};
use tvsyn_demos::{Corpus, Demonstration, Pattern, Split, Vocabulary};
use tvsyn_policy::{Loaded, Model, ModelConfig, Resume, TrainConfig, TrainState};
use tvsyn_robot::guard::{Envelope, SafetyLimits};

use crate::hash::{corpus_hash, Hash};
use crate::{Error, Result};

/// The card's own version (inside the checkpoint's, `tvsyn_policy::CHECKPOINT_FORMAT`).
pub const CARD_FORMAT: &str = "tvsyn-policy-card/1";

/// The unit of positions in tvsyn's files (and so of a policy trained on them), unless
/// the trainer names another.
pub const DEFAULT_UNITS: &str = "m";

/// A policy's description of itself.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyCard {
    pub format: String,
    /// The tvsyn version that trained it.
    pub tvsyn_version: String,
    /// The symbols its patterns are written in and how a pattern becomes its task signal.
    pub vocabulary: Vocabulary,
    /// The most symbols a pattern may have (the task signal's slots: the longest
    /// pattern of its corpus).
    pub pattern_positions: usize,
    /// The task signal's width (the model's input besides positions).
    pub task_width: usize,
    /// The position channels, in the order of the model's inputs and outputs.
    pub channels: Vec<String>,
    pub units: String,
    /// Where positions are measured from.
    pub frame: String,
    /// Seconds between samples: the policy's tick (1 / dt Hz).
    pub dt: f64,
    /// Policy steps of a word: its corpus's longest demonstration less its start.
    pub steps: usize,
    /// Positions are multiplied by this before the model sees them.
    pub position_scale: f64,
    /// The proposed model's synergies (embedded in the checkpoint as a tensor).
    pub synergies: Option<SynergyCard>,
    pub corpus: CorpusCard,
    /// What the training demonstrations did: the safety guard's defaults derive from it.
    pub envelope: Envelope,
}

/// Which synergies a proposed policy decodes through.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SynergyCard {
    pub n: usize,
    pub k: usize,
    /// The synergy file they were read from, and the FNV-1a hash of its bytes.
    pub file: String,
    pub file_hash: String,
}

/// The demonstrations a policy was trained on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CorpusCard {
    pub source: String,
    /// `tvsyn_experiment::corpus_hash` of the whole corpus.
    pub hash: String,
    pub demonstrations: usize,
    /// The patterns trained on and those held out, as written in the vocabulary.
    pub learned: Vec<String>,
    pub unlearned: Vec<String>,
}

impl SynergyCard {
    /// The card of a synergy file: its path, N and K, and the hash of its bytes.
    pub fn of_file(path: &Path, n: usize, k: usize) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(Error::io(path))?;
        Ok(SynergyCard { n, k, file: path.display().to_string(), file_hash: Hash::new().bytes(&bytes).hex() })
    }
}

fn patterns_of(corpus: &Corpus, split: Split) -> Vec<String> {
    let mut patterns: Vec<Pattern> = corpus.with_split(split).map(|d| d.pattern.clone()).collect();
    patterns.sort();
    patterns.dedup();
    patterns.iter().map(Pattern::to_string).collect()
}

impl PolicyCard {
    /// The card of a model of `config` trained on the learned demonstrations of `corpus`
    /// (read from `source`), in `units`.
    pub fn new(
        corpus: &Corpus,
        source: &str,
        config: &ModelConfig,
        synergies: Option<SynergyCard>,
        units: &str,
    ) -> Result<Self> {
        let learned: Vec<&Demonstration> = corpus.with_split(Split::Learned).collect();
        let envelope =
            Envelope::of_paths(corpus.channels().to_vec(), corpus.dt(), learned.iter().map(|d| d.positions.values()))
                .ok_or_else(|| Error::NoLearnedDemos { demos: source.to_string() })?;
        let vocabulary = corpus.vocabulary().clone();
        Ok(PolicyCard {
            format: CARD_FORMAT.to_string(),
            tvsyn_version: env!("CARGO_PKG_VERSION").to_string(),
            pattern_positions: vocabulary.positions(corpus.task_width()),
            task_width: corpus.task_width(),
            vocabulary,
            channels: corpus.channels().to_vec(),
            units: units.to_string(),
            frame: "the demonstrations' frame".to_string(),
            dt: corpus.dt(),
            steps: corpus.max_len() - 1,
            position_scale: config.position_scale,
            synergies,
            corpus: CorpusCard {
                source: source.to_string(),
                hash: corpus_hash(corpus),
                demonstrations: corpus.len(),
                learned: patterns_of(corpus, Split::Learned),
                unlearned: patterns_of(corpus, Split::Unlearned),
            },
            envelope,
        })
    }

    pub fn to_json(&self) -> serde_json::Value {
        serde_json::to_value(self).expect("a card serialises")
    }

    /// The card a checkpoint at `path` holds, checked against its model.
    fn of_checkpoint(path: &Path, loaded: &Loaded) -> Result<Self> {
        let bad = |message: String| Error::PolicyCard { path: path.to_path_buf(), message };
        let format = loaded.card.get("format").and_then(|f| f.as_str());
        if format != Some(CARD_FORMAT) {
            return Err(bad(format!("its card is of format {format:?}, this version reads {CARD_FORMAT}")));
        }
        let card: PolicyCard = serde_json::from_value(loaded.card.clone()).map_err(|e| bad(e.to_string()))?;
        let config = &loaded.model.config;
        if card.channels.len() != config.m
            || card.task_width != config.task
            || card.position_scale != config.position_scale
        {
            return Err(bad(format!(
                "its card (channels {}, task signal of {}, scale {}) does not describe its model (M = {}, task signal of {}, scale {})",
                card.channels.join(","),
                card.task_width,
                card.position_scale,
                config.m,
                config.task,
                config.position_scale
            )));
        }
        Ok(card)
    }

    /// The policy's tick rate (Hz).
    pub fn policy_hz(&self) -> f64 {
        1.0 / self.dt
    }

    /// Reads a pattern in the policy's vocabulary, refusing one it has no task signal for.
    pub fn pattern(&self, text: &str) -> Result<Pattern> {
        let pattern = self.vocabulary.parse(text)?;
        if pattern.len() > self.pattern_positions {
            return Err(Error::PatternTooLong {
                pattern: pattern.to_string(),
                symbols: pattern.len(),
                positions: self.pattern_positions,
            });
        }
        Ok(pattern)
    }

    /// The task signal of a pattern read by [`PolicyCard::pattern`].
    pub fn task_signal(&self, pattern: &Pattern) -> Vec<f64> {
        self.vocabulary.task_signal(pattern, self.pattern_positions)
    }

    /// The safety guard's default limits: the training demonstrations' envelope with the
    /// guard's margins (`tvsyn_robot::guard::margins`).
    pub fn safety_limits(&self) -> SafetyLimits {
        SafetyLimits::from_envelope(&self.envelope, &self.units)
    }

    /// Refuses a corpus the policy cannot be evaluated on: another vocabulary or task
    /// encoding, other channels, another sample period (`given` names the corpus).
    pub fn check_corpus(&self, corpus: &Corpus, given: &str) -> Result<()> {
        let mismatch = |what: &'static str, card: String, other: String| {
            Err(Error::CardMismatch { what, card, given: given.to_string(), other })
        };
        let vocabulary = |v: &Vocabulary| format!("{} ({:?})", v.symbols.join(", "), v.encoding);
        if corpus.vocabulary() != &self.vocabulary {
            return mismatch("vocabulary", vocabulary(&self.vocabulary), vocabulary(corpus.vocabulary()));
        }
        if corpus.task_width() > self.task_width {
            return mismatch(
                "longest pattern",
                format!("{} symbols", self.pattern_positions),
                format!("{} symbols", self.vocabulary.positions(corpus.task_width())),
            );
        }
        if corpus.channels() != self.channels {
            return mismatch("channels", self.channels.join(","), corpus.channels().join(","));
        }
        if corpus.dt() != self.dt {
            return mismatch("sample period", format!("{} s", self.dt), format!("{} s", corpus.dt()));
        }
        Ok(())
    }

    /// The card as people read it (`tvsyn policy info`).
    pub fn describe(&self) -> String {
        let mut lines = vec![
            format!("trained by tvsyn {} ({})", self.tvsyn_version, self.format),
            format!(
                "task signal: {} encoding of the symbols {}; patterns of at most {} symbols ({} values)",
                match self.vocabulary.encoding {
                    tvsyn_demos::TaskEncoding::Scalar => "scalar",
                    tvsyn_demos::TaskEncoding::OneHot => "one-hot",
                    tvsyn_demos::TaskEncoding::OneHotLength => "one-hot with the length",
                },
                self.vocabulary.symbols.join(", "),
                self.pattern_positions,
                self.task_width
            ),
            format!(
                "channels: {} in {}, {}; positions x {} for the model",
                self.channels.join(", "),
                self.units,
                self.frame,
                self.position_scale
            ),
            format!("tick: {} s ({} Hz); a word is {} steps", self.dt, self.policy_hz(), self.steps),
        ];
        if let Some(s) = &self.synergies {
            lines.push(format!("synergies: N = {}, K = {} from {} (hash {})", s.n, s.k, s.file, s.file_hash));
        }
        let c = &self.corpus;
        lines.push(format!("corpus: {} ({} demonstrations, hash {})", c.source, c.demonstrations, c.hash));
        lines.push(format!("  learned: {}", c.learned.join(" ")));
        if !c.unlearned.is_empty() {
            lines.push(format!("  unlearned: {}", c.unlearned.join(" ")));
        }
        let e = &self.envelope;
        let extent: Vec<String> =
            e.channels.iter().enumerate().map(|(i, c)| format!("{c} [{:.4}, {:.4}]", e.lower[i], e.upper[i])).collect();
        lines.push(format!(
            "training demonstrations: {} {u}; top speed {:.4} {u}/s, top acceleration {:.4} {u}/s^2",
            extent.join(", "),
            e.max_speed,
            e.max_acceleration,
            u = self.units
        ));
        lines.join("\n")
    }
}

/// A trained policy: its model, how it was trained, and its card.
pub struct LoadedPolicy {
    pub model: Model,
    pub train: TrainConfig,
    pub state: TrainState,
    pub resume: Resume,
    pub card: PolicyCard,
}

/// Loads a checkpoint folder (or file) with its card, in f32 on the CPU (what every
/// consumer runs): refuses a checkpoint of an older format, or one whose card does not
/// describe its model.
pub fn load_policy(path: &Path) -> Result<LoadedPolicy> {
    let loaded = tvsyn_policy::load_checkpoint(path, candle_core::DType::F32, &candle_core::Device::Cpu)?;
    let card = PolicyCard::of_checkpoint(path, &loaded)?;
    Ok(LoadedPolicy { model: loaded.model, train: loaded.train, state: loaded.state, resume: loaded.resume, card })
}
