//! The data of a run, without candle: the configurations of a model and its training
//! (docs/method.md, sections 4 and 8),
//! the typed model keys, the profiles and the paper's tables, an experiment as data, the
//! report and every stage's record, and the run folder's layout. Every crate and tool that
//! reads or writes a run (the policy, the pipeline, the CLI, the Slurm executor, xtask,
//! Python) uses these definitions; none of them spells a path or a key of its own.
//!
//! Boundary: plain data, serde and the layout of files; no computation beyond what a
//! field's meaning needs (a schedule's learning rate at an epoch, a mean and sd), no I/O
//! beyond reading a record back.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

pub mod config;
pub mod experiment;
pub mod folder;
pub mod key;
pub mod paper;
pub mod profile;
pub mod report;

pub use config::{ConfigError, EpochRecord, Kept, ModelConfig, ModelKind, Padding, TrainConfig, TrainState};
pub use experiment::{Experiment, ScheduleChanges, DEFAULT_RESTARTS};
pub use folder::{
    CheckpointSummary, RunDir, RunFolder, RunIdentity, SubmittedJob, CHECKPOINT_FILE, CHECKPOINT_SUMMARY,
};
pub use key::{ModelKey, SynergySet, UnknownModel, TABLE4};
pub use profile::{by_name, paper_schedule, Profile, ProposedTargets, UnknownName};
pub use report::{Invocation, Made, MeanSd, OverSeeds, Report, SkippedModel, StageRecord, SuccessRates};

/// A split name that is neither `learned` nor `unlearned`.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("unknown split {0:?} (learned or unlearned)")]
pub struct UnknownSplit(pub String);

/// Whether a demonstration is used for synergy extraction and training (`Learned`)
/// or held out to test generalisation (`Unlearned`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Learned,
    Unlearned,
}

impl fmt::Display for Split {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Split::Learned => "learned",
            Split::Unlearned => "unlearned",
        })
    }
}

impl FromStr for Split {
    type Err = UnknownSplit;
    fn from_str(s: &str) -> Result<Self, UnknownSplit> {
        match s.trim() {
            "learned" => Ok(Split::Learned),
            "unlearned" => Ok(Split::Unlearned),
            other => Err(UnknownSplit(other.to_string())),
        }
    }
}
