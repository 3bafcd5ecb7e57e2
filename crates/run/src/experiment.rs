//! An experiment as data: what to run on which demonstrations and where its results go.
//! The pipeline (`tvsyn-experiment`) runs it; the command line and Python build it; a
//! cluster's jobs receive it serialized (`RunFolder::experiment_json`), so that every job
//! runs exactly what was submitted.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::config::{ModelKind, TrainConfig};
use crate::key::{ModelKey, TABLE4};
use crate::profile::{Profile, ProposedTargets};

/// The synergy extractions per (N, K) unless an experiment asks for more: the paper's one.
pub const DEFAULT_RESTARTS: u64 = 1;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Experiment {
    pub profile: Profile,
    /// Demonstrations (an MCAP file, a CSV folder or a folder holding corpus.mcap).
    pub demos: PathBuf,
    /// Training seeds per model; the profile's default when `None`.
    pub seeds: Option<usize>,
    /// Synergy extractions per (N, K), from seeds 0, 1, ...
    pub synergy_restarts: u64,
    /// The profile's choice when `None`.
    pub proposed_targets: Option<ProposedTargets>,
    /// The run folder; `results/<profile>` when `None`.
    pub out: Option<PathBuf>,
    /// Delete a folder that holds another run's results instead of refusing it, and
    /// break another host's locks.
    pub force: bool,
    /// The paper's task (reproduce-paper): the paper's vocabulary and all 27 words are
    /// required, and the report sets the paper's numbers beside ours. When false (the
    /// general experiment), any corpus runs: positions of any channels, its own vocabulary,
    /// the patterns it has, its split.
    pub paper_task: bool,
    /// The models to train; all five of Table 4 when `None`.
    pub models: Option<Vec<ModelKey>>,
    /// Changes to every training's schedule (none by default: the profile's).
    #[serde(default)]
    pub schedule_changes: ScheduleChanges,
}

/// Changes to the profile's training schedule, for every model: what a study of the
/// schedule varies.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ScheduleChanges {
    /// Epochs instead of the profile's.
    pub epochs: Option<usize>,
    /// Leave the padding of shorter sequences out of the loss.
    pub mask_padding: bool,
    /// Evaluate the last epoch's weights instead of the lowest-loss ones kept.
    pub keep_last_epoch: bool,
}

impl ScheduleChanges {
    fn apply(&self, mut schedule: TrainConfig) -> TrainConfig {
        if let Some(epochs) = self.epochs {
            schedule.epochs = epochs;
        }
        schedule.mask_padding |= self.mask_padding;
        if self.keep_last_epoch {
            schedule.keep_lowest_every = None;
        }
        schedule
    }
}

impl Experiment {
    /// The profile on `demos`, with its defaults.
    pub fn new(profile: Profile, demos: impl Into<PathBuf>) -> Self {
        Experiment {
            profile,
            demos: demos.into(),
            seeds: None,
            synergy_restarts: DEFAULT_RESTARTS,
            proposed_targets: None,
            out: None,
            force: false,
            paper_task: true,
            models: None,
            schedule_changes: ScheduleChanges::default(),
        }
    }

    /// The models this experiment trains, each once, in report order ([`ModelKey::rank`]).
    pub fn model_keys(&self) -> Vec<ModelKey> {
        let mut keys = self.models.clone().unwrap_or_else(|| TABLE4.to_vec());
        let mut seen = Vec::new();
        keys.retain(|k| {
            let first = !seen.contains(k);
            seen.push(*k);
            first
        });
        keys.sort_by_key(|k| k.rank());
        keys
    }

    /// The run folder: `results/<profile>` (the general experiment's `results/experiment-<profile>`).
    pub fn out(&self) -> PathBuf {
        let name = if self.paper_task {
            self.profile.name().to_string()
        } else {
            format!("experiment-{}", self.profile.name())
        };
        self.out.clone().unwrap_or_else(|| PathBuf::from("results").join(name))
    }

    pub fn seeds(&self) -> usize {
        self.seeds.unwrap_or(self.profile.default_seeds())
    }

    /// A model's schedule: the profile's with the experiment's changes.
    pub fn schedule(&self, kind: ModelKind) -> TrainConfig {
        self.schedule_changes.apply(self.profile.schedule(kind))
    }

    pub fn targets(&self) -> ProposedTargets {
        self.proposed_targets.unwrap_or(self.profile.proposed_targets())
    }
}
