//! The paper's experiment as a library (docs/method.md; section 8 lists where it departs from
//! the paper): demonstrations -> synergies for the three (N, K)
//! -> the five models trained -> autoregressive evaluation -> the simulated arm -> a typed
//! [`Report`] (with `report.md`, `report.json` and figures in the run folder). The stages
//! are cached by a hash of their inputs and configuration and resume from checkpoints.
//! The `tvsyn` command line, `cargo xtask` and the end-to-end tests drive it; so can any
//! program (`examples/small_experiment.rs`).
//!
//! Boundary: the stages (synergies, trainings, the robot stage, the report's rendering)
//! composed from the library crates, their files ([`synergy_file`]) and the run folder's
//! writer. What a run is as data (the experiment, its folder's layout, the report) is
//! `tvsyn-run`'s. It prints nothing, installs no signal handler and changes no
//! process-wide setting: the caller passes a [`Progress`], a [`Cancel`] token and a
//! [`Threads`] budget.

pub mod arm;
pub mod card;
mod claim;
mod error;
pub mod extraction;
pub mod generation;
mod hash;
pub mod policy_training;
mod prepare;
mod progress;
mod report;
pub mod summary;
pub mod synergy_file;
pub mod synergy_study;
mod training;

pub use card::{load_policy, LoadedPolicy, PolicyCard};
pub use claim::FolderState;
pub use error::{Error, Result};
pub use hash::corpus_hash;
pub use prepare::{folder_state, load_corpus, open_prepared, prepare, run, train_job, validate, Prepared};
pub use progress::{Cancel, Progress, Quiet, Task};
pub use report::{cpu_model, tables_markdown};
pub use training::{Threads, Trained, Training};
pub use tvsyn_run::report::Report;
pub use tvsyn_run::{Experiment, ModelKey, Profile, ProposedTargets, ScheduleChanges};
