//! The configurations of a model and of its training, and a training's progress: plain
//! data, which the policy crate trains with and every other reader (reports, the
//! experiment, xtask, Python) reads without candle.

use serde::{Deserialize, Serialize};

/// A configuration field that cannot work, and why.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{field}: {message}")]
pub struct ConfigError {
    pub field: &'static str,
    pub message: String,
}

/// Refuses `field` unless `ok`.
fn require(ok: bool, field: &'static str, message: &str) -> Result<(), ConfigError> {
    if ok {
        Ok(())
    } else {
        Err(ConfigError { field, message: message.to_string() })
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ModelKind {
    /// LSTM -> Linear(N) -> softplus(. + offset) = synergy activity -> fixed decoder.
    Proposed,
    /// LSTM (1 x 256 in the paper) -> Linear(M) = displacement.
    BaselineA,
    /// LSTM (3 x 256 in the paper) -> Linear(M) = displacement.
    BaselineB,
}

impl ModelKind {
    pub const ALL: [ModelKind; 3] = [ModelKind::Proposed, ModelKind::BaselineA, ModelKind::BaselineB];

    /// Its name in configurations and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            ModelKind::Proposed => "proposed",
            ModelKind::BaselineA => "baseline-a",
            ModelKind::BaselineB => "baseline-b",
        }
    }
}

impl std::str::FromStr for ModelKind {
    type Err = crate::UnknownName;
    fn from_str(name: &str) -> Result<Self, crate::UnknownName> {
        crate::profile::by_name("model kind", name, &ModelKind::ALL, ModelKind::name)
    }
}

/// Everything that fixes a model's shape and loss.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    pub kind: ModelKind,
    pub layers: usize,
    pub hidden: usize,
    /// Task-signal length (letters per word).
    pub task: usize,
    /// Position dimensions.
    pub m: usize,
    /// Synergy count and length (proposed only).
    pub n: usize,
    pub k: usize,
    /// softplus(linear + offset): -6 starts the activities near zero.
    pub offset: f64,
    /// Weight of the mean activity in the loss (proposed only).
    pub alpha: f64,
    /// Learnable initial LSTM state (h0, c0 parameters broadcast over the batch).
    pub learnable_state: bool,
    /// Positions are multiplied by this before the model sees them (100: centimetres).
    pub position_scale: f64,
}

impl ModelConfig {
    /// The paper's sizes: proposed 1 x 256 (learnable state, offset -6, alpha 0.1),
    /// baseline-A 1 x 256, baseline-B 3 x 256.
    pub fn paper(kind: ModelKind, n: usize, k: usize) -> Self {
        let layers = if kind == ModelKind::BaselineB { 3 } else { 1 };
        ModelConfig {
            kind,
            layers,
            hidden: 256,
            task: 3,
            m: 2,
            n,
            k,
            offset: -6.0,
            alpha: if kind == ModelKind::Proposed { 0.1 } else { 0.0 },
            learnable_state: kind == ModelKind::Proposed,
            position_scale: 100.0,
        }
    }

    /// Refuses sizes and constants that cannot make a model (the error names the field);
    /// `tvsyn_policy::Model::new` checks it.
    pub fn validate(&self) -> Result<(), ConfigError> {
        require(self.layers >= 1, "layers", "at least one layer")?;
        require(self.hidden >= 1, "hidden", "at least one unit")?;
        require(self.m >= 1, "m", "at least one position dimension")?;
        if self.kind == ModelKind::Proposed {
            require(self.n >= 1, "n", "at least one synergy")?;
            require(self.k >= 1, "k", "synergies of at least one sample")?;
            require(self.alpha.is_finite() && self.alpha >= 0.0, "alpha", "a finite weight of 0 or more")?;
            require(self.offset.is_finite(), "offset", "a finite offset")?;
        }
        require(
            self.position_scale.is_finite() && self.position_scale > 0.0,
            "position_scale",
            "a finite scale above 0",
        )
    }

    pub fn input_size(&self) -> usize {
        self.m + self.task
    }

    pub fn output_size(&self) -> usize {
        match self.kind {
            ModelKind::Proposed => self.n,
            _ => self.m,
        }
    }
}

/// How far the sequences of a batch are padded.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Padding {
    /// Every batch to the longest training sequence: the paper's (and its
    /// implementation's) rule, and what the loss of docs/method.md section 4 means.
    #[default]
    Longest,
    /// Each batch to its own longest sequence, the batches drawn from buckets of
    /// sequences of similar length: a step costs about the mean length instead of the
    /// longest. The loss then sees less padding (the repeated last position).
    Batch,
}

impl Padding {
    pub const ALL: [Padding; 2] = [Padding::Longest, Padding::Batch];

    pub fn name(self) -> &'static str {
        match self {
            Padding::Longest => "longest",
            Padding::Batch => "batch",
        }
    }
}

impl std::str::FromStr for Padding {
    type Err = crate::UnknownName;
    fn from_str(name: &str) -> Result<Self, crate::UnknownName> {
        crate::profile::by_name("padding", name, &Padding::ALL, Padding::name)
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    pub epochs: usize,
    pub batch: usize,
    pub lr: f64,
    pub seed: u64,
    /// Leave the padding out of the loss (the paper does not).
    pub mask_padding: bool,
    /// How far each batch is padded (the paper: to the longest training sequence).
    #[serde(default)]
    pub padding: Padding,
    /// Save a checkpoint every this many epochs (and at the end).
    pub checkpoint_every: usize,
    /// Compute the validation loss every this many epochs (and at the end).
    #[serde(default = "every_epoch")]
    pub validation_every: usize,
    /// When set, the learning rate falls from `lr` to this along a half cosine over the
    /// run's epochs (set per epoch, so a resumed run follows the same schedule).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lr_final: Option<f64>,
    /// When set, the loss of the current weights on the whole training set is measured
    /// every this many epochs (and at the last), and the run ends with the weights that
    /// measured lowest. Adam at a constant rate spikes now and then (the loss jumps 3 to
    /// 10 times and recovers within tens of epochs); a run whose last epochs fall in a
    /// spike writes far worse than it did a few epochs before (docs/policy.md). Only the
    /// training sequences are seen. Unset: the last epoch's weights (the authors'
    /// implementation).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub keep_lowest_every: Option<usize>,
}

impl TrainConfig {
    /// Refuses a schedule that cannot run (the error names the field); training checks
    /// it before the first step, a program can before it loads anything.
    pub fn validate(&self) -> Result<(), ConfigError> {
        require(self.epochs >= 1, "epochs", "at least 1")?;
        require(self.batch >= 1, "batch", "the batch size must be at least 1")?;
        require(self.lr.is_finite() && self.lr > 0.0, "lr", "a finite rate above 0")?;
        let final_ok = self.lr_final.is_none_or(|l| l.is_finite() && l >= 0.0);
        require(final_ok, "lr_final", "a finite rate of 0 or more")
    }

    /// The learning rate of `epoch` (0-based).
    pub fn lr_at(&self, epoch: usize) -> f64 {
        match self.lr_final {
            None => self.lr,
            Some(last) => {
                let progress = epoch as f64 / (self.epochs.max(2) - 1) as f64;
                last + (self.lr - last) * 0.5 * (1.0 + (std::f64::consts::PI * progress.min(1.0)).cos())
            }
        }
    }
}

fn every_epoch() -> usize {
    1
}

/// One epoch's figures, as written to the log.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpochRecord {
    pub epoch: usize,
    pub step: u64,
    pub loss: f64,
    pub validation_loss: Option<f64>,
    /// The loss of the weights at the end of the epoch on the whole training set (only
    /// on the epochs [`TrainConfig::keep_lowest_every`] measures).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub training_set_loss: Option<f64>,
    /// Seconds of training from the run's start to this epoch's end, over every
    /// invocation of a resumed run.
    pub seconds: f64,
}

/// The weights kept by [`TrainConfig::keep_lowest_every`]: the epoch they end and their loss.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Kept {
    pub epoch: usize,
    pub loss: f64,
}

/// Where a run stands: what a checkpoint restores.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    pub epochs_done: usize,
    pub history: Vec<EpochRecord>,
    /// The lowest-loss weights so far (their values travel in the checkpoint).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kept: Option<Kept>,
}
