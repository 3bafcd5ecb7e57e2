//! The paper's experiment as a library: demonstrations -> synergies for the three (N, K)
//! -> the five models trained -> autoregressive evaluation -> the simulated arm -> a typed
//! [`Report`] (with `report.md`, `report.json` and figures in the run folder). The stages
//! are cached by a hash of their inputs and configuration and resume from checkpoints.
//! The `tvsyn` command line, `cargo xtask` and the end-to-end tests drive it; so can any
//! program (`examples/small_experiment.rs`).
//!
//! Boundary: the library crates composed into the paper's pipeline, their files
//! ([`synergy_file`]) and the run folder. It prints nothing, installs no signal handler
//! and changes no process-wide setting: the caller passes a [`Progress`], a [`Cancel`]
//! token and a [`Threads`] budget.

pub mod arm;
pub mod card;
mod error;
pub mod extraction;
pub mod generation;
mod hash;
mod pipeline;
mod progress;
mod report;
pub mod synergy_file;

pub use card::{load_policy, LoadedPolicy, PolicyCard};
pub use error::{Error, Result};
pub use hash::corpus_hash;
pub use pipeline::{
    cpu_model, run, training_lock, Experiment, FolderState, ModelSpec, Prepared, Profile, ProposedTargets, RunIdentity,
    ScheduleChanges, Threads, Trained, Training, MODELS,
};
pub use progress::{Cancel, Progress, Quiet, Task};
pub use report::{tables_markdown, DemosJson, MeanSdJson, Report, RobotEntry, Table3Json, Table4Entry, Table4Json};
