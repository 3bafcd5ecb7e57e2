//! The results of a run as data: what `report.json` holds, the records of each stage, and
//! the rates and counts they are made of. The pipeline writes them, the report renders them,
//! xtask compares them, Python reads them; none of them needs candle.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::config::{Kept, ModelConfig, TrainConfig};
use crate::key::ModelKey;
use crate::profile::ProposedTargets;
use crate::Split;

/// A mean and a standard deviation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MeanSd {
    pub mean: f64,
    pub sd: f64,
}

impl MeanSd {
    /// The mean and the sample standard deviation (n - 1; 0 for one value).
    pub fn of_sample(values: &[f64]) -> MeanSd {
        Self::with_divisor(values, values.len().saturating_sub(1).max(1) as f64)
    }

    /// The mean and the population standard deviation (n).
    pub fn of_population(values: &[f64]) -> MeanSd {
        Self::with_divisor(values, values.len().max(1) as f64)
    }

    fn with_divisor(values: &[f64], divisor: f64) -> MeanSd {
        let mean = values.iter().sum::<f64>() / values.len().max(1) as f64;
        let sd = (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / divisor).sqrt();
        MeanSd { mean, sd }
    }
}

/// Success rates in percent, with the counts they are out of.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SuccessRates {
    pub learned: f64,
    pub unlearned: f64,
    pub total: f64,
    pub n_learned: usize,
    pub n_unlearned: usize,
}

/// Success rates over training seeds: the mean of each rate and the sample standard
/// deviation of each (0 for one seed).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OverSeeds {
    pub learned: f64,
    pub unlearned: f64,
    pub total: f64,
    pub sd_learned: f64,
    pub sd_unlearned: f64,
    pub sd_total: f64,
    pub n_learned: usize,
    pub n_unlearned: usize,
    pub seeds: usize,
    /// Each seed's rates, in seed order.
    #[serde(default)]
    pub per_seed: Vec<SuccessRates>,
}

pub fn over_seeds(per_seed: &[SuccessRates]) -> OverSeeds {
    let mean_sd = |f: fn(&SuccessRates) -> f64| MeanSd::of_sample(&per_seed.iter().map(f).collect::<Vec<_>>());
    let (MeanSd { mean: learned, sd: sd_learned }, MeanSd { mean: unlearned, sd: sd_unlearned }) =
        (mean_sd(|r| r.learned), mean_sd(|r| r.unlearned));
    let MeanSd { mean: total, sd: sd_total } = mean_sd(|r| r.total);
    let first = per_seed.first();
    OverSeeds {
        learned,
        unlearned,
        total,
        sd_learned,
        sd_unlearned,
        sd_total,
        n_learned: first.map_or(0, |r| r.n_learned),
        n_unlearned: first.map_or(0, |r| r.n_unlearned),
        seeds: per_seed.len(),
        per_seed: per_seed.to_vec(),
    }
}

/// One pattern length and split of a run's words (`tvsyn_eval::by_length`): how many words of it were written,
/// how many succeeded by the rule (at least one of the top two), and how many had their
/// own pattern as the best match under each comparison.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LengthCounts {
    /// Symbols of the commanded patterns.
    pub symbols: usize,
    pub split: Split,
    pub words: usize,
    pub successes: usize,
    pub best_own: usize,
    pub best_own_held: usize,
}

/// The words whose best match is not their commanded pattern, and of those, how many
/// best match a proper prefix of it (a word stopped early, or a comparison that favours
/// the shorter reference) or a proper suffix.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Misses {
    pub misses: usize,
    pub prefix: usize,
    pub suffix: usize,
}

/// What the words of different lengths did: counts per commanded length and split, and
/// the misses of each split under the paper's comparison and the held-end one.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LengthBreakdown {
    pub lengths: Vec<LengthCounts>,
    pub learned: Misses,
    pub unlearned: Misses,
    pub learned_held: Misses,
    pub unlearned_held: Misses,
}

/// The words the best non-negative activity through the synergies writes
/// (`tvsyn_eval::best_written_words`), scored by the paper's rule, and the floor of the
/// proposed model's training loss they give.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BestActivityJson {
    /// Mean squared position error per coordinate over the learned demonstrations,
    /// padded as training pads them (cm^2): no policy's position loss goes below it.
    pub position_floor: f64,
    /// Success % of those words (at least one of the two nearest demonstrations).
    pub learned: f64,
    pub unlearned: f64,
    pub total: f64,
}

/// The result of one model's robot experiment.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RobotResult {
    #[serde(flatten)]
    pub rates: SuccessRates,
    pub seeds: u64,
    /// Trials the safety monitor stopped (counted as failures), and why.
    pub stopped: usize,
    pub stops: Vec<String>,
    /// The stops by what stopped them (absent in reports made before they were counted).
    #[serde(default)]
    pub stopped_by: StopCounts,
    /// Simulated seconds per wall-clock second.
    pub real_time_factor: f64,
}

/// Trials stopped, by the safety monitor's reason.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StopCounts {
    /// The commanded path reversed too often within the window.
    pub oscillation: usize,
    /// A joint reached its limit (less the profile's margin).
    pub joint_limit: usize,
    /// The pen left the workspace.
    pub workspace: usize,
}

impl StopCounts {
    /// These and `other`'s together (the stops of several seeds).
    pub fn add(&mut self, other: &StopCounts) {
        self.oscillation += other.oscillation;
        self.joint_limit += other.joint_limit;
        self.workspace += other.workspace;
    }
}

/// A trained run's evaluation (`runs/<model>-seed<s>/stage.json`): both readings of the
/// rule, the confusion matrix, the words per length, the training's end.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Evaluation {
    pub at_least_one: SuccessRates,
    pub both: SuccessRates,
    /// counts[commanded][nearest] in the corpus's pattern order.
    pub confusion: Vec<Vec<usize>>,
    pub final_loss: f64,
    pub final_validation_loss: Option<f64>,
    /// The weights evaluated, when the schedule keeps the lowest-loss ones.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kept: Option<Kept>,
    pub training_seconds: f64,
    pub parameters: usize,
    /// The words per commanded length (absent from records written before it was kept:
    /// the report scores the run's generated words again).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lengths: Option<LengthBreakdown>,
}

/// A finished stage's record beside its outputs: the hash of its inputs and
/// configuration (a stage is kept only while that matches), its seconds, its result.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StageRecord<T> {
    pub hash: String,
    pub seconds: f64,
    pub result: T,
}

/// One row of `table4.autoregressive` in report.json: the rates over seeds (learned,
/// unlearned, total, counts, seeds, sds), the paper's stricter reading beside them.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Table4Entry {
    #[serde(flatten)]
    pub rates: OverSeeds,
    /// The same under the paper's stricter reading (both of the two nearest).
    pub both_rule: OverSeeds,
    /// Final training loss of each seed (cm^2; a regression check).
    pub final_loss: Vec<f64>,
    /// Each seed's evaluated weights, where the schedule keeps the lowest-loss ones: the
    /// epoch they end and their loss on the whole training set (cm^2).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub kept_epoch: Vec<usize>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub kept_loss: Vec<f64>,
    /// Each seed's words per commanded length, for a corpus whose patterns differ in length.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub lengths: Vec<LengthBreakdown>,
}

/// `report.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Report {
    pub profile: String,
    /// The CPU the run was made on (its model name as Linux reports it).
    #[serde(default)]
    pub cpu: String,
    pub demos: DemosJson,
    pub table3: BTreeMap<String, Table3Json>,
    pub table4: Table4Json,
    pub parameters: BTreeMap<String, usize>,
    /// Compute seconds of each stage as it ran (cached stages keep their first time), and
    /// the wall time of this invocation.
    pub seconds: BTreeMap<String, f64>,
    /// The success rule's chance level for this corpus (its trials per pattern), percent.
    pub chance_percent: f64,
    pub schedules: BTreeMap<String, TrainConfig>,
    /// What the proposed models were trained to write (`--proposed-targets`).
    #[serde(default)]
    pub proposed_targets: ProposedTargets,
    /// Whether the corpus is the paper's task (its numbers beside ours); false for the
    /// general experiment on a corpus of one's own (absent from the paper's reports).
    #[serde(default = "paper_task", skip_serializing_if = "is_paper_task")]
    pub paper_task: bool,
    /// Default models left out because the corpus cannot train them (none named by the
    /// experiment is ever left out: a named model that cannot be trained is an error).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub skipped_models: Vec<SkippedModel>,
    /// Each model's configuration (its sizes and activity penalty), for the schedule table
    /// and the deviations (absent from reports made before they were kept).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub model_configs: BTreeMap<String, ModelConfig>,
    /// The build, machine and date that made the report (absent from reports made before
    /// it was kept).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub made: Option<Made>,
}

/// Where, when and with which build a report was made: what a reader needs to compare
/// its times with another's or to make it again.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Made {
    /// The commit the `tvsyn` build came from (`git rev-parse HEAD` when it was built;
    /// "unknown" when built outside a git checkout).
    pub commit: String,
    /// The cargo profile and optimisation level of that build ("release, opt-level 3").
    pub build: String,
    /// When the report was written, UTC (RFC 3339).
    pub date: String,
    /// The cores this process could use (its CPU affinity and cgroup quota).
    pub cores: usize,
    /// Trainings side by side in this invocation, and the threads of each where fixed
    /// (`TVSYN_THREADS`); `None`: the cores shared among the trainings running.
    pub trainings_side_by_side: usize,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub threads_per_training: Option<usize>,
    /// The wall seconds of every invocation that worked on the run folder, this one's last.
    pub invocations: Vec<Invocation>,
}

impl Made {
    /// The wall time of the whole run: its invocations' together.
    pub fn wall_seconds(&self) -> f64 {
        self.invocations.iter().map(|i| i.wall_seconds).sum()
    }
}

/// One invocation of the pipeline on a run folder (a row of `invocations.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Invocation {
    /// When it ended, UTC (RFC 3339).
    pub ended: String,
    pub wall_seconds: f64,
}

/// A default model the experiment did not train, and why.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SkippedModel {
    pub model: ModelKey,
    pub reason: String,
}

fn paper_task() -> bool {
    true
}

fn is_paper_task(paper_task: &bool) -> bool {
    *paper_task
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct DemosJson {
    pub source: String,
    pub count: usize,
}

/// One row of `table3`: R2 (eq. 17) over learned and unlearned patterns.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Table3Json {
    pub learned: MeanSd,
    pub unlearned: MeanSd,
    pub iterations: usize,
    pub seconds: f64,
    /// The synergy update, and how many synergies the fit uses (at least 1 % of the
    /// reconstruction energy) and leaves at their random start.
    #[serde(default)]
    pub algorithm: String,
    #[serde(default)]
    pub used: usize,
    #[serde(default)]
    pub still_random: usize,
    /// The seed of the kept extraction, and how many were run (docs/synergies.md, "Restarts").
    #[serde(default)]
    pub seed: u64,
    #[serde(default)]
    pub restarts: usize,
    /// What the best non-negative activity through the synergies writes, and the floor of
    /// the proposed model's training loss (docs/synergies.md, "What the synergies can write").
    #[serde(default)]
    pub best_activity: Option<BestActivityJson>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Table4Json {
    pub autoregressive: BTreeMap<String, Table4Entry>,
    /// The simulated arm (proposed x 3 and baseline-B, as the paper): one trial per pattern.
    pub robot: BTreeMap<String, RobotEntry>,
    /// Why the robot stage did not run (the arm writes pen paths only); absent when it ran.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robot_skipped: Option<String>,
}

/// One row of `table4.robot`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RobotEntry {
    #[serde(flatten)]
    pub rates: OverSeeds,
    /// Trials the safety monitor stopped, over all seeds, and why ("seed S: ...").
    pub stopped: usize,
    #[serde(default)]
    pub stops: Vec<String>,
    /// The same stops by reason.
    #[serde(default)]
    pub stopped_by: StopCounts,
    pub real_time_factor: f64,
}
