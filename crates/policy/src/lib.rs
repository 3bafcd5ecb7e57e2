//! The policies of the paper (section 4 of `method.md`, Fig. 5, Table 2), in candle:
//! the proposed LSTM that emits synergy activities decoded by the fixed synergies,
//! and the two LSTM baselines that emit displacements. Training, checkpoints,
//! batched autoregressive generation, and a step-at-a-time policy for control loops.
//!
//! Boundary: knows positions, task signals and synergies, not files of demonstrations
//! (the CLI builds [`Sequence`]s) nor robots (they drive [`Stepper`] through plain
//! slices). The fixed decoder's streaming form comes from `tvsyn-decoder`.

mod adam;
mod checkpoint;
mod data;
mod fused;
mod generate;
mod lstm;
mod model;
mod train;

pub use checkpoint::{load_checkpoint, save_checkpoint, Checkpoint, Loaded, CHECKPOINT_FILE, CHECKPOINT_FORMAT};
pub use data::{Batch, Sequence, TrainingSet};
pub use generate::{rollout, Stepper};
pub use model::{Model, ModelConfig, ModelKind};
pub use train::{train, EpochRecord, TrainConfig, TrainState};

/// Errors of the policy crate; candle's are wrapped.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{0}")]
    Invalid(String),
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
    #[error("{path}: {message}")]
    File { path: std::path::PathBuf, message: String },
}

pub(crate) fn invalid(message: impl Into<String>) -> Error {
    Error::Invalid(message.into())
}

pub type Result<T> = std::result::Result<T, Error>;

#[cfg(test)]
mod tests;
