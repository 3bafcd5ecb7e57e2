//! The stages and the run folder. Every stage writes its result with the hash of its
//! inputs and configuration; a rerun skips stages whose hash matches and resumes
//! interrupted trainings from their checkpoints. `run.json` names the run a folder
//! holds; another run's folder is refused unless the experiment says `force`.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

use candle_core::{DType, Device};
use serde::{Deserialize, Serialize};
use tvsyn_demos::files::mcap_corpus;
use tvsyn_demos::similarity::{corpus_chance_level, TopTwoRule};
use tvsyn_demos::{Corpus, Demonstration, Pattern, Split};
use tvsyn_eval::{over_seeds, LengthBreakdown, SuccessRates};
use tvsyn_figures::{self as figures, CorpusFigure, ProgressFigure, SynergyFigure};
use tvsyn_policy::{
    train, Kept, Model, ModelConfig, ModelKind, Padding, ThreadBudget, TrainConfig, TrainState, TrainingSet,
    CHECKPOINT_FILE,
};

use crate::arm::{self, RobotConfig, RobotResult};
use crate::card::{load_policy, PolicyCard, SynergyCard, DEFAULT_UNITS};
use crate::extraction::{best_activity, fit, reachable_words, used_and_random, ExtractOptions};
use crate::generation::{generate_from_every_start, paper_schedule, sequences};
use crate::hash::{corpus_hash, Hash};
use crate::report::{report_markdown, DemosJson, MeanSdJson, Report, RobotEntry, Table3Json, Table4Entry, Table4Json};
use crate::synergy_file::{read_synergies, write_synergies};
use crate::{Cancel, Error, Progress, Result, Task};
use tvsyn_files::lock::Lock;

/// A schedule of the experiment: how long each model trains, with how many seeds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Profile {
    /// A few epochs per model: checks that the whole pipeline runs, a minute.
    Smoke,
    /// CI's regression check: the quick profile's rates for a third of its epochs, one
    /// seed; its models write at three times chance and more, and its smaller workspace
    /// stops trials on the arm, so a broken rule, monitor or generation shows in its
    /// numbers (7 minutes on 2 cores).
    Regression,
    /// The cheapest schedule found that shows the paper's qualitative result (docs/reproduce.md).
    Quick,
    /// The quick profile for twice its epochs (1200): about 95 minutes on 2 cores; every
    /// proposed model writes at least 90 % of the learned words in the mean of 3 seeds
    /// (docs/results-long).
    Long,
    /// Table 2 exactly: 100 000 epochs of batch 4 (days on a CPU).
    Paper,
}

impl Profile {
    pub fn name(self) -> &'static str {
        match self {
            Profile::Smoke => "smoke",
            Profile::Regression => "regression",
            Profile::Quick => "quick",
            Profile::Long => "long",
            Profile::Paper => "paper",
        }
    }

    /// What the proposed models learn to write unless the experiment says: the paper
    /// profile trains as the paper does, the others on what the synergies can write
    /// (docs/synergies.md: N3 K80 writes 17-24 points more of the learned words).
    pub fn proposed_targets(self) -> ProposedTargets {
        match self {
            Profile::Paper => ProposedTargets::Demonstrations,
            _ => ProposedTargets::Reachable,
        }
    }

    /// The training schedule of one model under this profile.
    pub fn schedule(self, kind: ModelKind) -> TrainConfig {
        let paper = paper_schedule(kind);
        let (epochs, lr, validation_every, keep_lowest_every) = match self {
            Profile::Smoke => (3, paper.lr, 1, 1),
            Profile::Regression => (REGRESSION_EPOCHS, 1e-3, 50, KEEP_LOWEST_EVERY),
            Profile::Quick => (QUICK_EPOCHS, 1e-3, 50, KEEP_LOWEST_EVERY),
            Profile::Long => (2 * QUICK_EPOCHS, 1e-3, 50, KEEP_LOWEST_EVERY),
            Profile::Paper => (paper.epochs, paper.lr, 100, 100),
        };
        let keep_lowest_every = Some(keep_lowest_every);
        TrainConfig {
            epochs,
            batch: paper.batch,
            lr,
            seed: 0,
            mask_padding: false,
            padding: Padding::Longest,
            checkpoint_every: 100,
            validation_every,
            lr_final: None,
            keep_lowest_every,
        }
    }

    /// The model: the paper's sizes and loss; the quick profile weights the activity
    /// penalty 0.01 instead of 0.1 (docs/reproduce.md: its weight depends on the position
    /// unit, which the paper leaves unstated).
    pub fn model_config(self, kind: ModelKind, n: usize, k: usize) -> ModelConfig {
        let mut config = ModelConfig::paper(kind, n, k);
        if matches!(self, Profile::Quick | Profile::Long | Profile::Regression) && kind == ModelKind::Proposed {
            config.alpha = QUICK_ALPHA;
        }
        config
    }

    /// The simulated arm: the defaults (docs/robot.md), but for the regression profile a
    /// workspace of REGRESSION_WORKSPACE around the paper's origin, inside the words' own
    /// reach (the demonstrations end 6 to 8.4 cm from it), so that the safety monitor
    /// stops the trials that overshoot: a monitor that never fired would pass unseen.
    pub fn robot_config(self) -> RobotConfig {
        let mut config = RobotConfig::default();
        if self == Profile::Regression {
            config.control.safety.workspace_radius = REGRESSION_WORKSPACE;
        }
        config
    }

    /// Seeds per model: a claim about learning rests on three at least (one seed of the
    /// quick profile moves by 20-40 points with the seed, or with the rounding of a sum).
    pub fn default_seeds(self) -> usize {
        match self {
            Profile::Smoke => 2,
            Profile::Regression => 1,
            Profile::Quick | Profile::Long => 3,
            Profile::Paper => 1,
        }
    }
}

/// The quick profile's epochs and activity penalty (the schedule search in docs/reproduce.md).
const QUICK_EPOCHS: usize = 600;
const REGRESSION_EPOCHS: usize = 200;
const REGRESSION_WORKSPACE: f64 = 0.07;
const QUICK_ALPHA: f64 = 0.01;
/// How often the quick and regression profiles measure the weights for keeping the
/// lowest-loss ones: a 48-sequence forward pass every 10 epochs of 12 steps, about 4 %
/// more work; the loss spikes it steps around last tens of epochs.
const KEEP_LOWEST_EVERY: usize = 10;

/// What the proposed models are trained to write (reports written before the choice
/// existed were trained on the demonstrations).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum ProposedTargets {
    /// The learned demonstrations, as the paper trains.
    #[default]
    Demonstrations,
    /// The learned demonstrations projected onto what the model's synergies can write.
    Reachable,
}

impl ProposedTargets {
    pub fn name(self) -> &'static str {
        match self {
            ProposedTargets::Demonstrations => "demonstrations",
            ProposedTargets::Reachable => "reachable",
        }
    }
}

/// One experiment: what to run on which demonstrations, and where its results go.
#[derive(Clone, Debug)]
pub struct Experiment {
    pub profile: Profile,
    /// Demonstrations (an MCAP file, a CSV folder or a folder holding corpus.mcap).
    pub demos: PathBuf,
    /// Training seeds per model; the profile's default when `None`.
    pub seeds: Option<usize>,
    /// Synergy extractions per (N, K) (`ExtractOptions::restarts`).
    pub synergy_restarts: u64,
    /// The profile's choice when `None`.
    pub proposed_targets: Option<ProposedTargets>,
    /// The run folder; `results/<profile>` when `None`.
    pub out: Option<PathBuf>,
    /// Delete a folder that holds another run's results instead of refusing it.
    pub force: bool,
    /// The paper's task (reproduce-paper): the paper's vocabulary and all 27 words are
    /// required, and the report sets the paper's numbers beside ours. When false (the
    /// general experiment), any corpus runs: positions of any channels, its own vocabulary,
    /// the patterns it has, its split.
    pub paper_task: bool,
    /// The models to train, by their keys in report.json (`proposed_N4_K25`,
    /// `baseline_a`, ..., or `proposed_N<n>_K<k>` for other synergies); all five of
    /// Table 4 when `None`.
    pub models: Option<Vec<String>>,
    /// Changes to every training's schedule (none by default: the profile's).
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
            synergy_restarts: crate::extraction::DEFAULT_RESTARTS,
            proposed_targets: None,
            out: None,
            force: false,
            paper_task: true,
            models: None,
            schedule_changes: ScheduleChanges::default(),
        }
    }

    /// The models this experiment trains, in report order ([`ModelSpec::rank`]).
    pub fn model_specs(&self) -> Result<Vec<ModelSpec>> {
        let Some(names) = &self.models else { return Ok(MODELS.to_vec()) };
        if names.is_empty() {
            return Err(Error::Zero { what: "--models" });
        }
        let mut specs: Vec<ModelSpec> = Vec::new();
        for name in names {
            let spec = ModelSpec::parse(name).ok_or_else(|| Error::UnknownModel {
                name: name.clone(),
                known: MODELS.iter().map(|m| &*m.key).collect::<Vec<_>>().join(", "),
            })?;
            if !specs.contains(&spec) {
                specs.push(spec);
            }
        }
        specs.sort_by_key(ModelSpec::rank);
        Ok(specs)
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

    /// Checks the counts and every training's configuration, before any work starts.
    pub fn validate(&self) -> Result<()> {
        if self.seeds() == 0 {
            return Err(Error::Zero { what: "--seeds" });
        }
        if self.synergy_restarts == 0 {
            return Err(Error::Zero { what: "--synergy-restarts" });
        }
        for spec in self.model_specs()? {
            let (n, k) = spec.synergies.unwrap_or((0, 0));
            let key = &spec.key;
            let config_error = |what| move |source| Error::Config { model: key.to_string(), what, source };
            self.profile.model_config(spec.kind, n, k).validate().map_err(config_error("model"))?;
            self.schedule(spec.kind).validate().map_err(config_error("schedule"))?;
        }
        Ok(())
    }

    fn identity(&self, demos_hash: &str) -> RunIdentity {
        RunIdentity {
            version: env!("CARGO_PKG_VERSION").to_string(),
            profile: self.profile,
            demos: self.demos.display().to_string(),
            demos_hash: demos_hash.to_string(),
            seeds: self.seeds(),
        }
    }

    /// What the run folder holds now, for this experiment on `corpus`.
    pub fn folder_state(&self, corpus: &Corpus) -> FolderState {
        self.folder_holds(&self.identity(&corpus_hash(corpus)))
    }

    fn folder_holds(&self, identity: &RunIdentity) -> FolderState {
        let out = self.out();
        let existing = read_identity(&out);
        // The folder's lock and a killed writer's temporaries are not results.
        let non_empty = std::fs::read_dir(&out).is_ok_and(|d| {
            d.flatten().any(|e| e.file_name() != FOLDER_LOCK && !e.file_name().to_string_lossy().starts_with(".tmp-"))
        });
        if !non_empty {
            FolderState::Empty
        } else if existing.as_ref().is_some_and(|e| e == identity || (self.seeds.is_some() && e.same_run(identity))) {
            // Another seed count continues the run only when asked for: a command that
            // leaves --seeds out does not lower a folder's count to the profile's.
            FolderState::ThisRun
        } else {
            FolderState::Other(existing)
        }
    }

    /// Loads and checks the demonstrations: some must be learned (the synergies and the
    /// policies are fitted on them), and each must be long enough for the synergies of
    /// every proposed model named. The paper's task needs the paper's vocabulary and
    /// every pattern of Table 1 present, for the success rule to mean what it means.
    pub fn load_corpus(&self) -> Result<Corpus> {
        let corpus = tvsyn_demos::files::load(&self.demos)?;
        if corpus.with_split(Split::Learned).next().is_none() {
            return Err(Error::NoLearnedDemos { demos: self.demos.display().to_string() });
        }
        for (n, k) in self.model_specs()?.iter().filter_map(|m| m.synergies) {
            // Every demonstration is encoded, so every one must hold a synergy's onset.
            let onsets = ExtractOptions::new(n, k, 0).config().onset_range;
            if let Some(d) = corpus.demos().iter().find(|d| onsets.count(d.len(), k) == 0) {
                return Err(Error::DemoTooShort {
                    demos: self.demos.display().to_string(),
                    demo: d.label(),
                    samples: d.len(),
                    k,
                });
            }
        }
        if !self.paper_task {
            return Ok(corpus);
        }
        if !corpus.vocabulary().is_paper() {
            return Err(Error::NotPaperVocabulary {
                demos: self.demos.clone(),
                symbols: corpus.vocabulary().symbols.join(", "),
            });
        }
        let missing: Vec<String> = Pattern::all_three_letter()
            .into_iter()
            .filter(|p| !corpus.demos().iter().any(|d| d.pattern == *p))
            .map(|p| p.to_string())
            .collect();
        if !missing.is_empty() {
            return Err(Error::MissingPatterns { demos: self.demos.clone(), missing });
        }
        Ok(corpus)
    }

    /// Claims the run folder (refusing or, with `force`, emptying another run's), then
    /// extracts the synergies (or finds them cached) and lists the trainings.
    pub fn prepare(&self, progress: &dyn Progress) -> Result<Prepared> {
        self.validate()?;
        let corpus = self.load_corpus()?;
        let demos_hash = corpus_hash(&corpus);
        let identity = self.identity(&demos_hash);
        let out = self.out();
        let doing = format!("the pipeline, profile {}", self.profile.name());
        let lock = take_lock(&out.join(FOLDER_LOCK), &doing, self.force, progress)?;
        match self.folder_holds(&identity) {
            FolderState::Empty | FolderState::ThisRun => {}
            FolderState::Other(existing) => {
                let holds = match &existing {
                    Some(e) => format!(
                        "the results of another run (profile {}, demos {}, {} seeds)",
                        e.profile.name(),
                        e.demos,
                        e.seeds
                    ),
                    None => "files that are not a tvsyn run".to_string(),
                };
                if !self.force {
                    return Err(Error::ForeignFolder { folder: out, holds });
                }
                wait_for_trainings(&out, progress)?;
                progress.message(&format!("--force: deleting the contents of {}", out.display()));
                empty_folder(&out)?;
            }
        }
        std::fs::create_dir_all(&out).map_err(Error::io(&out))?;
        for folder in [out.clone(), out.join("synergies"), out.join("figures")] {
            tvsyn_files::remove_temporaries(&folder)?;
        }
        write_json(&out.join("run.json"), &identity)?;
        Prepared::new(self, corpus, demos_hash, progress, true, Some(lock))
    }

    /// The folder another invocation prepared (a training job of a cluster): refused
    /// unless its run.json is this experiment's; nothing is computed but what a job does.
    pub fn open_prepared(&self, progress: &dyn Progress) -> Result<Prepared> {
        self.validate()?;
        let corpus = self.load_corpus()?;
        let demos_hash = corpus_hash(&corpus);
        // A job submitted before the run's seed count was raised keeps its own count.
        if !read_identity(&self.out()).is_some_and(|e| e.same_run(&self.identity(&demos_hash))) {
            return Err(Error::NotPrepared { folder: self.out() });
        }
        Prepared::new(self, corpus, demos_hash, progress, false, None)
    }
}

/// What a run folder holds.
#[derive(Clone, Debug, PartialEq)]
pub enum FolderState {
    /// Nothing (or it does not exist).
    Empty,
    /// This experiment's results: stages whose hash matches are kept.
    ThisRun,
    /// Another run's results (its identity), or files that are not a run (`None`).
    Other(Option<RunIdentity>),
}

/// Whether the corpus's patterns have different numbers of symbols.
fn of_different_lengths(corpus: &Corpus) -> bool {
    let lengths: Vec<usize> = corpus.pattern_set().iter().map(Pattern::len).collect();
    lengths.iter().any(|&l| l != lengths[0])
}

/// The lock of a run folder: its one writer (the pipeline, the submitting command of a
/// cluster's jobs, the report job) holds it.
const FOLDER_LOCK: &str = "lock.json";

/// The lock of one training, beside its folder (which a retraining deletes): the
/// process that trains it holds it (the pipeline's, a cluster job, `tvsyn train`).
pub fn training_lock(dir: &Path) -> PathBuf {
    dir.with_extension("lock.json")
}

/// Takes the lock at `path` for `doing`; says so when it took over a gone process's.
fn take_lock(path: &Path, doing: &str, force: bool, progress: &dyn Progress) -> Result<Lock> {
    let lock = Lock::acquire(path, doing, force)?;
    if let Some(holder) = &lock.took_over {
        let why = if holder.is_gone() { "it is no longer running" } else { "forced" };
        progress.message(&format!("{}: took over the lock of {holder}: {why}", path.display()));
    }
    Ok(lock)
}

/// Waits up to a minute for the trainings that still hold their locks in `out` (a
/// cancelled cluster job writing its last checkpoint) to end, so that emptying the folder
/// does not race them; refuses when one does not.
fn wait_for_trainings(out: &Path, progress: &dyn Progress) -> Result<()> {
    let runs = out.join("runs");
    let held = || -> Vec<(PathBuf, tvsyn_files::lock::Holder)> {
        let Ok(entries) = std::fs::read_dir(&runs) else { return Vec::new() };
        entries
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.to_string_lossy().ends_with(".lock.json"))
            .filter_map(|p| tvsyn_files::lock::Holder::of(&p).filter(|h| !h.is_gone()).map(|h| (p, h)))
            .collect()
    };
    let deadline = Instant::now() + std::time::Duration::from_secs(60);
    let mut told = false;
    loop {
        let holding = held();
        let Some((path, holder)) = holding.first() else { return Ok(()) };
        if Instant::now() > deadline {
            return Err(Error::InUse(tvsyn_files::lock::LockError::Held {
                folder: out.to_path_buf(),
                path: path.clone(),
                holder: Box::new(holder.clone()),
            }));
        }
        if !told {
            progress.message(&format!("waiting for {} training(s) still writing in {}", holding.len(), out.display()));
            told = true;
        }
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
}

/// Deletes everything in `out` but its lock.
fn empty_folder(out: &Path) -> Result<()> {
    for entry in std::fs::read_dir(out).map_err(Error::io(out))?.flatten() {
        let path = entry.path();
        if entry.file_name() == FOLDER_LOCK {
            continue;
        }
        let removed = if path.is_dir() { std::fs::remove_dir_all(&path) } else { std::fs::remove_file(&path) };
        removed.map_err(Error::io(&path))?;
    }
    Ok(())
}

fn read_identity(out: &Path) -> Option<RunIdentity> {
    std::fs::read(out.join("run.json")).ok().and_then(|bytes| serde_json::from_slice(&bytes).ok())
}

/// How the trainings share the machine: `jobs` run side by side, and the `cores` are
/// divided among those running (one each with two of them on two cores; all of them for
/// the last one), unless `per_training` fixes the threads of each. Results do not depend
/// on any of it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Threads {
    pub jobs: usize,
    pub cores: usize,
    pub per_training: Option<usize>,
}

impl Threads {
    /// Two trainings side by side on every core of the machine.
    pub fn all_cores() -> Self {
        Threads { jobs: 2, cores: std::thread::available_parallelism().map_or(1, |n| n.get()), per_training: None }
    }
}

/// What a results folder holds: a run is the same run when all of this is equal.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunIdentity {
    /// The tvsyn version: stage hashes cover inputs and configuration, not the code.
    pub version: String,
    pub profile: Profile,
    pub demos: String,
    pub demos_hash: String,
    pub seeds: usize,
}

impl RunIdentity {
    /// Whether `other` continues this run: everything equal but the seed count, since the
    /// trainings are kept per model and seed (more seeds train only the new ones; fewer
    /// report over the first ones).
    pub fn same_run(&self, other: &RunIdentity) -> bool {
        RunIdentity { seeds: other.seeds, ..self.clone() } == *other
    }
}

/// One model of an experiment, as `report.json` names it: one of Table 4's five, or a
/// proposed model of other synergies (`proposed_N<n>_K<k>`).
#[derive(Clone, Debug, PartialEq)]
pub struct ModelSpec {
    pub key: Cow<'static, str>,
    pub kind: ModelKind,
    /// (N, K) of a proposed model's synergies.
    pub synergies: Option<(usize, usize)>,
}

/// The five models of Table 4.
pub const MODELS: [ModelSpec; 5] = [
    ModelSpec { key: Cow::Borrowed("proposed_N4_K25"), kind: ModelKind::Proposed, synergies: Some((4, 25)) },
    ModelSpec { key: Cow::Borrowed("proposed_N6_K10"), kind: ModelKind::Proposed, synergies: Some((6, 10)) },
    ModelSpec { key: Cow::Borrowed("proposed_N3_K80"), kind: ModelKind::Proposed, synergies: Some((3, 80)) },
    ModelSpec { key: Cow::Borrowed("baseline_a"), kind: ModelKind::BaselineA, synergies: None },
    ModelSpec { key: Cow::Borrowed("baseline_b"), kind: ModelKind::BaselineB, synergies: None },
];

impl ModelSpec {
    /// The model a key names: Table 4's five, or `proposed_N<n>_K<k>` (N, K >= 1) for the
    /// proposed model on synergies of one's own choice.
    pub fn parse(key: &str) -> Option<ModelSpec> {
        if let Some(known) = MODELS.iter().find(|m| m.key == key) {
            return Some(known.clone());
        }
        let (n, k) = key.strip_prefix("proposed_N")?.split_once("_K")?;
        let digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit()) && !s.starts_with('0');
        if !digits(n) || !digits(k) {
            return None;
        }
        let (n, k) = (n.parse().ok()?, k.parse().ok()?);
        Some(ModelSpec { key: Cow::Owned(key.to_string()), kind: ModelKind::Proposed, synergies: Some((n, k)) })
    }

    /// Where the model stands in a report (sort by it): Table 4's proposed models, the
    /// others of one's own choice by N, then K, then the baselines.
    pub fn rank(&self) -> (usize, Option<(usize, usize)>) {
        match MODELS.iter().position(|m| m.key == self.key) {
            Some(i) => (2 * i, None),
            None => (2 * MODELS.iter().filter(|m| m.kind == ModelKind::Proposed).count() - 1, self.synergies),
        }
    }
}

pub(crate) fn synergy_key(n: usize, k: usize) -> String {
    format!("N{n}_K{k}")
}

/// A finished stage's record, `stage.json` beside its outputs.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct StageRecord<T> {
    hash: String,
    seconds: f64,
    result: T,
}

fn read_stage<T: for<'de> Deserialize<'de>>(path: &Path, hash: &str) -> Option<StageRecord<T>> {
    let record: StageRecord<T> = serde_json::from_slice(&std::fs::read(path).ok()?).ok()?;
    (record.hash == hash).then_some(record)
}

/// [`read_stage`], saying so through `progress` when the file exists but does not parse
/// (a crash cannot leave one half-written; a disk that filled before the rename, an edit
/// or another version can): the stage is then computed again.
fn read_stage_checked<T: for<'de> Deserialize<'de>>(
    path: &Path,
    hash: &str,
    progress: &dyn Progress,
) -> Option<StageRecord<T>> {
    let bytes = std::fs::read(path).ok()?;
    match serde_json::from_slice::<StageRecord<T>>(&bytes) {
        Ok(record) => (record.hash == hash).then_some(record),
        Err(e) => {
            progress.message(&format!("warning: {} does not parse ({e}): computing it again", path.display()));
            None
        }
    }
}

fn write_json(path: &Path, value: &impl Serialize) -> Result<()> {
    let mut text = serde_json::to_string_pretty(value).map_err(|source| Error::Json { path: path.into(), source })?;
    text.push('\n');
    Ok(tvsyn_files::write_bytes(path, text.as_bytes())?)
}

/// A trained run's evaluation: both readings of the rule and the confusion matrix.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct Evaluation {
    at_least_one: SuccessRates,
    both: SuccessRates,
    /// counts[commanded][nearest] in the corpus's pattern order.
    confusion: Vec<Vec<usize>>,
    final_loss: f64,
    final_validation_loss: Option<f64>,
    /// The weights evaluated, when the schedule keeps the lowest-loss ones.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    kept: Option<Kept>,
    training_seconds: f64,
    parameters: usize,
    /// The words per commanded length (absent from records written before it was kept:
    /// the report scores the run's generated words again).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    lengths: Option<LengthBreakdown>,
}

/// One training of one model with one seed.
struct Run {
    spec: ModelSpec,
    seed: u64,
    dir: PathBuf,
    hash: String,
    config: ModelConfig,
    schedule: TrainConfig,
    synergy_file: Option<PathBuf>,
    /// Reachable targets (proposed models only): trained on its synergies' best words.
    reachable: bool,
}

impl Run {
    fn done(&self) -> bool {
        read_stage::<Evaluation>(&self.dir.join("stage.json"), &self.hash).is_some()
    }
}

/// A training of the experiment, as a scheduler sees it.
#[derive(Clone, Debug)]
pub struct Training {
    /// The model's key in report.json (e.g. `proposed_N4_K25`).
    pub model: String,
    pub seed: u64,
    /// Its folder (checkpoints, log, stage.json).
    pub dir: PathBuf,
    pub epochs: usize,
    /// Trained and evaluated already.
    pub done: bool,
}

/// How [`Prepared::train_one`] ended.
#[derive(Clone, Debug, PartialEq)]
pub enum Trained {
    /// Its evaluation was there already: nothing ran.
    AlreadyDone,
    /// Trained (or resumed) and evaluated now.
    Now,
    /// Cancelled; its checkpoint in `dir` is saved.
    Stopped { dir: PathBuf },
}

/// An experiment whose folder is claimed and whose synergies exist: the trainings to run
/// and the report to make.
pub struct Prepared {
    out: PathBuf,
    profile: Profile,
    seeds: usize,
    targets: ProposedTargets,
    paper_task: bool,
    models: Vec<ModelSpec>,
    corpus: Corpus,
    source: String,
    table3: BTreeMap<String, Table3Json>,
    synergy_seconds: f64,
    runs: Vec<Run>,
    schedules: BTreeMap<String, TrainConfig>,
    train_set: TrainingSet,
    validation: Option<TrainingSet>,
    started: Instant,
    /// Break other hosts' training locks.
    force: bool,
    /// The folder's lock, for the invocation that claimed it (a cluster's training job
    /// holds only its training's).
    _lock: Option<Lock>,
}

impl Prepared {
    /// The synergy stage (computed where `compute`, else it must be cached), then the runs.
    fn new(
        experiment: &Experiment,
        corpus: Corpus,
        demos_hash: String,
        progress: &dyn Progress,
        compute: bool,
        lock: Option<Lock>,
    ) -> Result<Self> {
        let started = Instant::now();
        let profile = experiment.profile;
        let out = experiment.out();
        let seeds = experiment.seeds();
        let targets = experiment.targets();
        let source = experiment.demos.display().to_string();
        progress.message(&format!(
            "{}, profile {}: {} demonstrations from {source}, {seeds} seed(s), results in {}",
            if experiment.paper_task { "reproduce-paper" } else { "experiment" },
            profile.name(),
            corpus.len(),
            out.display()
        ));

        let mut table3 = BTreeMap::new();
        let mut synergy_hashes = BTreeMap::new();
        let mut synergy_seconds = 0.0;
        let models = experiment.model_specs()?;
        // The synergies of the proposed models the experiment trains (one model per set).
        for (n, k) in models.iter().filter_map(|m| m.synergies) {
            let key = synergy_key(n, k);
            let options = ExtractOptions { restarts: experiment.synergy_restarts, ..ExtractOptions::new(n, k, 0) };
            let hash = Hash::new().bytes(demos_hash.as_bytes()).json(&options).hex();
            let dir = out.join("synergies");
            let file = dir.join(format!("{key}.safetensors"));
            let stage = dir.join(format!("{key}.stage.json"));
            let record = match read_stage_checked::<Table3Json>(&stage, &hash, progress).filter(|_| file.exists()) {
                Some(r) => {
                    progress.message(&format!("synergies {key}: cached"));
                    r
                }
                None if !compute => return Err(Error::MissingSynergies { folder: out, key }),
                None => synergy_stage(&corpus, &source, &options, &out, &key, hash.clone(), progress)?,
            };
            synergy_seconds += record.seconds;
            synergy_hashes.insert((n, k), hash);
            table3.insert(key, record.result);
        }

        let mut runs = Vec::new();
        let mut schedules = BTreeMap::new();
        for spec in models.iter().cloned() {
            let (n, k) = spec.synergies.unwrap_or((0, 0));
            // The task signal's width is the corpus's (the paper's words: 3).
            let config =
                ModelConfig { task: corpus.task_width(), m: corpus.dims(), ..profile.model_config(spec.kind, n, k) };
            let synergy_file =
                spec.synergies.map(|(n, k)| out.join("synergies").join(format!("{}.safetensors", synergy_key(n, k))));
            for seed in 0..seeds as u64 {
                let schedule = TrainConfig { seed, ..experiment.schedule(spec.kind) };
                let upstream = spec.synergies.map(|nk| synergy_hashes[&nk].clone()).unwrap_or_default();
                let reachable = spec.synergies.is_some() && targets == ProposedTargets::Reachable;
                let mut hash =
                    Hash::new().bytes(demos_hash.as_bytes()).bytes(upstream.as_bytes()).json(&config).json(&schedule);
                if reachable {
                    hash = hash.bytes(b"reachable targets");
                }
                let hash = hash.hex();
                let dir = out.join("runs").join(format!("{}-seed{seed}", spec.key));
                runs.push(Run {
                    spec: spec.clone(),
                    seed,
                    dir,
                    hash,
                    config: config.clone(),
                    schedule,
                    synergy_file: synergy_file.clone(),
                    reachable,
                });
            }
            schedules.insert(spec.key.to_string(), experiment.schedule(spec.kind));
        }
        let learned: Vec<&Demonstration> = corpus.with_split(Split::Learned).collect();
        let unlearned: Vec<&Demonstration> = corpus.with_split(Split::Unlearned).collect();
        let train_set = TrainingSet::new(&sequences(&corpus, &learned), 100.0, None)?;
        let validation = if unlearned.is_empty() {
            None
        } else {
            Some(TrainingSet::new(&sequences(&corpus, &unlearned), 100.0, None)?)
        };
        Ok(Prepared {
            out,
            profile,
            seeds,
            targets,
            paper_task: experiment.paper_task,
            models,
            corpus,
            source,
            table3,
            synergy_seconds,
            runs,
            schedules,
            train_set,
            validation,
            started,
            force: experiment.force,
            _lock: lock,
        })
    }

    /// Every training of the experiment (model by model, seeds in order).
    pub fn trainings(&self) -> Vec<Training> {
        self.runs
            .iter()
            .map(|r| Training {
                model: r.spec.key.to_string(),
                seed: r.seed,
                dir: r.dir.clone(),
                epochs: r.schedule.epochs,
                done: r.done(),
            })
            .collect()
    }

    /// Trains and evaluates one model with one seed on the calling thread with
    /// `budget`'s threads (what one job of a cluster runs).
    pub fn train_one(
        &self,
        model: &str,
        seed: u64,
        budget: &ThreadBudget,
        progress: &dyn Progress,
        cancel: Cancel,
    ) -> Result<Trained> {
        let run = self
            .runs
            .iter()
            .find(|r| r.spec.key == model && r.seed == seed)
            .ok_or_else(|| Error::UnknownTraining { model: model.to_string(), seed, seeds: self.seeds })?;
        if run.done() {
            return Ok(Trained::AlreadyDone);
        }
        progress.message(&format!(
            "training {model} seed {seed}: {} epochs, {} thread(s)",
            run.schedule.epochs,
            budget.get()
        ));
        let reachable_set = reachable_training_set(run, &self.corpus)?;
        let set = reachable_set.as_ref().unwrap_or(&self.train_set);
        let task = progress.task(&format!("{} seed {}", run.spec.key, run.seed), Some(run.schedule.epochs as u64));
        budget.enter(|| self.train_and_evaluate(run, set, cancel, &*task, progress))?;
        Ok(if run.done() { Trained::Now } else { Trained::Stopped { dir: run.dir.clone() } })
    }

    /// Trains and evaluates every training not done yet, `threads.jobs` at a time,
    /// longest first. Fails with [`Error::Stopped`] when cancelled (checkpoints saved),
    /// with [`Error::TrainingsFailed`] when any failed (after the others ran).
    pub fn train_all(&self, threads: &Threads, progress: &dyn Progress, cancel: Cancel) -> Result<()> {
        if threads.jobs == 0 {
            return Err(Error::Zero { what: "--jobs" });
        }
        let training_started = Instant::now();
        let mut pending: Vec<&Run> = self.runs.iter().filter(|r| !r.done()).collect();
        // One reachable training set per proposed model (its synergies), for the runs to do.
        let mut reachable_sets: BTreeMap<&str, TrainingSet> = BTreeMap::new();
        for run in &pending {
            if !reachable_sets.contains_key(&*run.spec.key) {
                if let Some(set) = reachable_training_set(run, &self.corpus)? {
                    reachable_sets.insert(&run.spec.key, set);
                }
            }
        }
        // Longest first (baseline-B's 3 layers cost about three of the others), so the other
        // core fills up with the short ones and neither idles at the end.
        pending.sort_by_key(|r| std::cmp::Reverse(r.config.layers * r.schedule.epochs));
        progress.message(&format!(
            "training: {} of {} runs to do, {} at a time",
            pending.len(),
            self.runs.len(),
            threads.jobs
        ));
        let overall = progress.task("trainings", Some(pending.len() as u64));
        let finished = Mutex::new(0u64);
        let queue = Mutex::new(pending.into_iter());
        let failures: Mutex<Vec<(String, Error)>> = Mutex::new(Vec::new());
        let running = ThreadShare::new(threads);
        std::thread::scope(|scope| {
            for _ in 0..threads.jobs {
                scope.spawn(|| loop {
                    let Some(run) = queue.lock().expect("not poisoned").next() else { break };
                    if cancel.is_cancelled() {
                        break;
                    }
                    let share = running.join();
                    let task =
                        progress.task(&format!("{} seed {}", run.spec.key, run.seed), Some(run.schedule.epochs as u64));
                    let set = reachable_sets.get(&*run.spec.key).unwrap_or(&self.train_set);
                    let result = share.budget.enter(|| self.train_and_evaluate(run, set, cancel, &*task, progress));
                    drop(task);
                    match result {
                        Ok(()) => {
                            let mut done = finished.lock().expect("not poisoned");
                            *done += 1;
                            overall.set(*done, "");
                        }
                        Err(e) => failures
                            .lock()
                            .expect("not poisoned")
                            .push((format!("{} seed {}", run.spec.key, run.seed), e)),
                    }
                });
            }
        });
        drop(overall);
        let failures = failures.into_inner().expect("not poisoned");
        if !failures.is_empty() {
            return Err(Error::TrainingsFailed(failures));
        }
        if cancel.is_cancelled() {
            return Err(Error::Stopped);
        }
        progress.message(&format!("training done in {:.0} s", training_started.elapsed().as_secs_f64()));
        Ok(())
    }

    /// Trains (or resumes) one run, then generates from every demonstration's start and
    /// scores the words; writes `stage.json` with the evaluation when done.
    fn train_and_evaluate(
        &self,
        run: &Run,
        train_set: &TrainingSet,
        cancel: Cancel,
        task: &dyn Task,
        progress: &dyn Progress,
    ) -> Result<()> {
        let device = Device::Cpu;
        let corpus = &self.corpus;
        let doing = format!("training {} seed {}", run.spec.key, run.seed);
        let _lock = take_lock(&training_lock(&run.dir), &doing, self.force, progress)?;
        tvsyn_files::remove_temporaries(&run.dir)?;
        // An evaluation that does not parse is said so and made again (the training resumes
        // from its checkpoint, done or not).
        read_stage_checked::<Evaluation>(&run.dir.join("stage.json"), &run.hash, progress);
        let hash_file = run.dir.join("hash.txt");
        let resumable = run.dir.join(CHECKPOINT_FILE).exists()
            && std::fs::read_to_string(&hash_file).is_ok_and(|h| h.trim() == run.hash);
        let loaded = if resumable {
            match load_policy(&run.dir) {
                Ok(loaded) => Some(loaded),
                Err(Error::Policy(tvsyn_policy::Error::OldCheckpoint { format, .. })) => {
                    progress.message(&format!(
                        "{} seed {}: its checkpoint is of an older format ({format}): training it again",
                        run.spec.key, run.seed
                    ));
                    None
                }
                Err(e) => return Err(e),
            }
        } else {
            None
        };
        let (model, adam, state) = match loaded {
            Some(loaded) => {
                progress.message(&format!(
                    "{} seed {}: resuming from epoch {}",
                    run.spec.key, run.seed, loaded.state.epochs_done
                ));
                (loaded.model, Some(loaded.resume), loaded.state)
            }
            None => {
                if run.dir.exists() {
                    std::fs::remove_dir_all(&run.dir).map_err(Error::io(&run.dir))?;
                }
                std::fs::create_dir_all(&run.dir).map_err(Error::io(&run.dir))?;
                tvsyn_files::write_bytes(&hash_file, run.hash.as_bytes())?;
                let synergies = run.synergy_file.as_ref().map(|f| read_synergies(f).map(|s| s.0)).transpose()?;
                let model = Model::new(run.config.clone(), synergies, run.seed, DType::F32, &device)?;
                (model, None, TrainState::default())
            }
        };
        let synergies = match (&run.synergy_file, run.spec.synergies) {
            (Some(file), Some((n, k))) => Some(SynergyCard::of_file(file, n, k)?),
            _ => None,
        };
        let card = PolicyCard::new(corpus, &self.source, &run.config, synergies, DEFAULT_UNITS)?;
        task.set(state.epochs_done as u64, "");
        let state = train(
            &model,
            adam,
            train_set,
            self.validation.as_ref(),
            &run.schedule,
            state,
            &run.dir,
            &card.to_json(),
            cancel.flag(),
            |r| task.set(r.epoch as u64, &format!("loss {:.3}", r.loss)),
        )?;
        if state.epochs_done < run.schedule.epochs || cancel.is_cancelled() {
            return Ok(()); // stopped: resumed (or evaluated) next time
        }
        let training_seconds = state.history.last().map_or(0.0, |r| r.seconds);
        let evaluation_started = Instant::now();
        let generated = generate_from_every_start(&model, &card, corpus)?;
        mcap_corpus::write_corpus(&generated, &run.dir.join("generated.mcap"))?;
        let outcomes = tvsyn_eval::score(&generated, corpus);
        let patterns = corpus.pattern_set();
        let last = state.history.last();
        let evaluation = Evaluation {
            at_least_one: tvsyn_eval::success_rates(&outcomes, TopTwoRule::AtLeastOne),
            both: tvsyn_eval::success_rates(&outcomes, TopTwoRule::Both),
            confusion: tvsyn_eval::confusion(&outcomes, &patterns),
            final_loss: last.map_or(f64::NAN, |r| r.loss),
            final_validation_loss: last.and_then(|r| r.validation_loss),
            kept: state.kept,
            training_seconds,
            parameters: model.parameter_count(),
            lengths: Some(tvsyn_eval::by_length(&outcomes)),
        };
        // Training time as the run's history has it (resumed runs included), plus this evaluation.
        let seconds = training_seconds + evaluation_started.elapsed().as_secs_f64();
        write_json(&run.dir.join("stage.json"), &StageRecord { hash: run.hash.clone(), seconds, result: evaluation })
    }

    /// The words per length of a run whose stage record predates them, from its generated words.
    fn score_generated(&self, run: &Run) -> Result<LengthBreakdown> {
        let generated = tvsyn_demos::files::load(&run.dir.join("generated.mcap"))?;
        Ok(tvsyn_eval::by_length(&tvsyn_eval::score(&generated, &self.corpus)))
    }

    /// The evaluations over seeds, the robot stage, and the report: `report.json`,
    /// `report.md` and the figures in the run folder. Every training must be done.
    pub fn report(&self, progress: &dyn Progress, cancel: Cancel) -> Result<Report> {
        let mut seconds = BTreeMap::new();
        seconds.insert("synergies".to_string(), self.synergy_seconds);
        let mut autoregressive = BTreeMap::new();
        let mut parameters = BTreeMap::new();
        let mut confusions = Vec::new();
        let mut training_seconds = 0.0;
        let mut evaluation_seconds = 0.0;
        let of_different_lengths = of_different_lengths(&self.corpus);
        for spec in &self.models {
            let mut at_least_one = Vec::new();
            let mut both = Vec::new();
            let mut losses = Vec::new();
            let mut kept = Vec::new();
            let mut lengths = Vec::new();
            for run in self.runs.iter().filter(|r| r.spec.key == spec.key) {
                let record = read_stage::<Evaluation>(&run.dir.join("stage.json"), &run.hash)
                    .ok_or_else(|| Error::MissingEvaluation { folder: run.dir.clone(), model: spec.key.to_string() })?;
                let result = record.result;
                at_least_one.push(result.at_least_one);
                both.push(result.both);
                losses.push(result.final_loss);
                kept.extend(result.kept);
                training_seconds += result.training_seconds;
                evaluation_seconds += record.seconds - result.training_seconds;
                parameters.insert(spec.key.to_string(), result.parameters);
                if of_different_lengths {
                    lengths.push(match result.lengths {
                        Some(l) => l,
                        None => self.score_generated(run)?,
                    });
                }
                if run.seed == 0 {
                    confusions.push((&*spec.key, result.confusion));
                }
            }
            let entry = Table4Entry {
                rates: over_seeds(&at_least_one),
                both_rule: over_seeds(&both),
                final_loss: losses,
                kept_epoch: kept.iter().map(|k| k.epoch).collect(),
                kept_loss: kept.iter().map(|k| k.loss).collect(),
                lengths,
            };
            autoregressive.insert(spec.key.to_string(), entry);
        }
        seconds.insert("training".to_string(), training_seconds);
        seconds.insert("evaluation".to_string(), evaluation_seconds);
        let robot_skipped = (!self.corpus.is_planar()).then(|| {
            format!(
                "The simulated arm writes pen paths (channels x,y); this corpus's positions have channels {}.",
                self.corpus.channels().join(",")
            )
        });
        let (robot, robot_seconds) = match &robot_skipped {
            Some(why) => {
                progress.message(&format!("robot stage skipped: {why}"));
                (BTreeMap::new(), 0.0)
            }
            None => self.robot_stage(&self.profile.robot_config(), progress, cancel)?,
        };
        seconds.insert("robot".to_string(), robot_seconds);
        seconds.insert("wall_this_invocation".to_string(), self.started.elapsed().as_secs_f64());
        let corpus = &self.corpus;
        let report = Report {
            profile: self.profile.name().to_string(),
            cpu: cpu_model(),
            demos: DemosJson { source: self.source.clone(), count: corpus.len() },
            table3: self.table3.clone(),
            table4: Table4Json { autoregressive, robot, robot_skipped },
            parameters,
            seconds,
            chance_percent: 100.0 * corpus_chance_level(corpus, TopTwoRule::AtLeastOne),
            schedules: self.schedules.clone(),
            proposed_targets: self.targets,
            paper_task: self.paper_task,
        };
        write_json(&self.out.join("report.json"), &report)?;
        self.write_figures()?;
        let confusions: Vec<(&str, &[Vec<usize>])> = confusions.iter().map(|(k, c)| (*k, c.as_slice())).collect();
        let markdown = report_markdown(&report, &corpus.pattern_set(), &confusions);
        tvsyn_files::write_bytes(&self.out.join("report.md"), markdown.as_bytes())?;
        Ok(report)
    }

    /// The robot half of Table 4: each trained proposed and baseline-B run writes every
    /// pattern once on the simulated arm (the profile's arm, `Profile::robot_config`; the
    /// arm's noise seeds are the experiment's own, the same for every run); cached per run.
    fn robot_stage(
        &self,
        config: &RobotConfig,
        progress: &dyn Progress,
        cancel: Cancel,
    ) -> Result<(BTreeMap<String, RobotEntry>, f64)> {
        let mut table = BTreeMap::new();
        let mut seconds = 0.0;
        for spec in self.models.iter().filter(|m| m.kind != ModelKind::BaselineA) {
            let mut rates = Vec::new();
            let (mut stopped, mut factor, mut stops) = (0, 0.0, Vec::new());
            for run in self.runs.iter().filter(|r| r.spec.key == spec.key) {
                let hash = Hash::new().bytes(run.hash.as_bytes()).json(config).hex();
                let stage = run.dir.join("robot.json");
                let record = match read_stage_checked::<RobotResult>(&stage, &hash, progress) {
                    Some(r) => r,
                    // A stop between trials: what is done is kept (each run's record).
                    None if cancel.is_cancelled() => return Err(Error::Stopped),
                    None => {
                        let started = Instant::now();
                        let policy = load_policy(&run.dir)?;
                        let (result, traces, inks) = arm::experiment(&policy, &self.corpus, config, 1, None)?;
                        if run.seed == 0 {
                            arm::experiment_figures(
                                &self.out.join("figures"),
                                &spec.key,
                                &self.corpus,
                                &traces,
                                &inks,
                            )?;
                        }
                        let record = StageRecord { hash, seconds: started.elapsed().as_secs_f64(), result };
                        write_json(&stage, &record)?;
                        progress.message(&format!(
                            "robot {} seed {}: total {:.1} %, {} stopped",
                            spec.key, run.seed, record.result.rates.total, record.result.stopped
                        ));
                        record
                    }
                };
                seconds += record.seconds;
                stopped += record.result.stopped;
                stops.extend(record.result.stops.iter().map(|s| format!("seed {}: {s}", run.seed)));
                factor += record.result.real_time_factor;
                rates.push(record.result.rates);
            }
            let real_time_factor = factor / rates.len().max(1) as f64;
            table.insert(
                spec.key.to_string(),
                RobotEntry { rates: over_seeds(&rates), stopped, stops, real_time_factor },
            );
        }
        Ok((table, seconds))
    }

    fn write_figures(&self) -> Result<()> {
        let dir = self.out.join("figures");
        let corpus = &self.corpus;
        figures::save(
            &CorpusFigure { corpus, background: None, title: "Fig. 4 analogue: the demonstrations".to_string() },
            &dir.join("fig4-demonstrations.png"),
        )?;
        for run in self.runs.iter().filter(|r| r.seed == 0) {
            let generated = mcap_corpus::read_corpus(&run.dir.join("generated.mcap"))?;
            let title =
                format!("Fig. 9 analogue: {} (colour, autoregressive) over the demonstrations (grey)", run.spec.key);
            figures::save(
                &CorpusFigure { corpus: &generated, background: Some(corpus), title },
                &dir.join(format!("fig9-{}.png", run.spec.key)),
            )?;
            if of_different_lengths(corpus) {
                let title = format!(
                    "{}: distance travelled over time (colour) over the demonstrations' (grey); dashed: where its prefixes end",
                    run.spec.key
                );
                figures::save(
                    &ProgressFigure { corpus: &generated, background: corpus, title },
                    &dir.join(format!("fig10-{}.png", run.spec.key)),
                )?;
            }
        }
        Ok(())
    }
}

/// Extracts one (N, K)'s synergies and writes them, their stage record and Fig. 8.
fn synergy_stage(
    corpus: &Corpus,
    source: &str,
    options: &ExtractOptions,
    out: &Path,
    key: &str,
    hash: String,
    progress: &dyn Progress,
) -> Result<StageRecord<Table3Json>> {
    let dir = out.join("synergies");
    let started = Instant::now();
    let mut fitted = fit(corpus, source, options, progress)?;
    fitted.metadata.best_activity = Some(best_activity(corpus, &fitted.synergies)?.0);
    write_synergies(&dir.join(format!("{key}.safetensors")), &fitted.synergies, &fitted.metadata)?;
    let t = &fitted.table3;
    let (used, still_random) = used_and_random(&fitted.metadata.usage);
    let entry = Table3Json {
        learned: MeanSdJson { mean: t.learned_paper.mean, sd: t.learned_paper.sd },
        unlearned: MeanSdJson { mean: t.unlearned_paper.mean, sd: t.unlearned_paper.sd },
        iterations: fitted.metadata.iterations,
        seconds: fitted.metadata.seconds,
        algorithm: fitted.metadata.algorithm.clone(),
        used,
        still_random,
        seed: fitted.metadata.seed,
        restarts: fitted.metadata.restarts.len(),
        best_activity: fitted.metadata.best_activity.clone(),
    };
    let record = StageRecord { hash, seconds: started.elapsed().as_secs_f64(), result: entry };
    write_json(&dir.join(format!("{key}.stage.json")), &record)?;
    // Fig. 8's activity panels: every trial of jjj, jqj and jqk (of the first three
    // patterns where the corpus has none of them).
    let mut shown: Vec<Pattern> = ["jjj", "jqj", "jqk"]
        .iter()
        .map(|p| p.parse().expect("a pattern"))
        .filter(|p| corpus.demos().iter().any(|d| &d.pattern == p))
        .collect();
    if shown.is_empty() {
        shown = corpus.pattern_set().into_iter().take(3).collect();
    }
    let rasters = shown
        .iter()
        .map(|p| corpus.demos().iter().zip(&fitted.encodings).filter(|(d, _)| &d.pattern == p).collect())
        .collect();
    figures::save(
        &SynergyFigure {
            synergies: &fitted.synergies,
            rasters,
            title: format!("Fig. 8 analogue: synergies {key} and their activities"),
        },
        &out.join("figures").join(format!("fig8-synergies-{key}.png")),
    )?;
    let r = &record.result;
    progress.message(&format!(
        "synergies {key} ({}, seed {} kept of {} restarts): R2 learned {:.3}, unlearned {:.3} ({} iterations, {:.1} s); {} of {} synergies used, {} still random",
        r.algorithm, r.seed, r.restarts, r.learned.mean, r.unlearned.mean, r.iterations, record.seconds, r.used, options.n, r.still_random
    ));
    Ok(record)
}

/// Divides the cores among the trainings running: each training that starts or ends
/// sets every running training's budget to cores / trainings (the team spins while it
/// waits, so two trainings of two threads each on two cores would cost dearly). Left
/// alone when the threads per training are fixed.
struct ThreadShare {
    running: Mutex<Vec<ThreadBudget>>,
    threads: Threads,
}

impl ThreadShare {
    fn new(threads: &Threads) -> Self {
        ThreadShare { running: Mutex::new(Vec::new()), threads: *threads }
    }

    /// One more training runs, with the guard's budget, until the guard drops.
    fn join(&self) -> ThreadShareGuard<'_> {
        let budget = ThreadBudget::new(self.threads.per_training.unwrap_or(self.threads.cores));
        let mut running = self.running.lock().expect("not poisoned");
        running.push(budget.clone());
        self.rebalance(&running);
        ThreadShareGuard { share: self, budget }
    }

    fn rebalance(&self, running: &[ThreadBudget]) {
        if self.threads.per_training.is_none() {
            for budget in running {
                budget.set(self.threads.cores / running.len().max(1));
            }
        }
    }
}

struct ThreadShareGuard<'a> {
    share: &'a ThreadShare,
    budget: ThreadBudget,
}

impl Drop for ThreadShareGuard<'_> {
    fn drop(&mut self) {
        let mut running = self.share.running.lock().expect("not poisoned");
        running.retain(|b| !b.same(&self.budget));
        self.share.rebalance(&running);
    }
}

/// A run's own training set where it has reachable targets: the learned demonstrations
/// projected onto what its synergies write (their best non-negative activity's words).
fn reachable_training_set(run: &Run, corpus: &Corpus) -> Result<Option<TrainingSet>> {
    let Some(file) = run.synergy_file.as_ref().filter(|_| run.reachable) else { return Ok(None) };
    let (synergies, _) = read_synergies(file)?;
    let learned = corpus.derived(corpus.with_split(Split::Learned).cloned().collect())?;
    let (words, _) = reachable_words(&learned, &synergies)?;
    let demos: Vec<&Demonstration> = words.demos().iter().collect();
    Ok(Some(TrainingSet::new(&sequences(&words, &demos), run.config.position_scale, None)?))
}

/// The CPU's model name as Linux reports it ("unknown CPU" elsewhere): reports name the
/// machine their figures come from.
pub fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|info| {
            info.lines().find_map(|l| {
                l.strip_prefix("model name").and_then(|r| r.split(':').nth(1)).map(str::trim).map(String::from)
            })
        })
        .unwrap_or_else(|| "unknown CPU".to_string())
}

/// The whole experiment: [`Experiment::prepare`], [`Prepared::train_all`] and
/// [`Prepared::report`].
pub fn run(experiment: &Experiment, threads: &Threads, progress: &dyn Progress, cancel: Cancel) -> Result<Report> {
    let prepared = experiment.prepare(progress)?;
    prepared.train_all(threads, progress, cancel)?;
    prepared.report(progress, cancel)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn model_keys_name_table_4_models_or_synergies_of_ones_choice() {
        assert_eq!(ModelSpec::parse("proposed_N4_K25"), Some(MODELS[0].clone()));
        assert_eq!(ModelSpec::parse("baseline_b"), Some(MODELS[4].clone()));
        let chosen = ModelSpec::parse("proposed_N8_K15").unwrap();
        assert_eq!(
            (chosen.kind, chosen.synergies, &*chosen.key),
            (ModelKind::Proposed, Some((8, 15)), "proposed_N8_K15")
        );
        for bad in [
            "proposed",
            "proposed_N4",
            "proposed_N4_K",
            "proposed_N0_K5",
            "proposed_N4_K0",
            "proposed_N04_K25",
            "proposed_N4_K25x",
            "proposed_N-4_K25",
            "proposed_N4_K+25",
            "baseline_c",
            "Proposed_N4_K25",
        ] {
            assert_eq!(ModelSpec::parse(bad), None, "{bad}");
        }
    }

    #[test]
    fn models_are_ordered_proposed_first_then_the_baselines_and_named_once() {
        let named = ["baseline_a", "proposed_N8_K15", "proposed_N6_K10", "proposed_N2_K5", "baseline_a"];
        let experiment = Experiment {
            models: Some(named.iter().map(|s| s.to_string()).collect()),
            ..Experiment::new(Profile::Smoke, "demos")
        };
        let keys: Vec<String> = experiment.model_specs().unwrap().iter().map(|m| m.key.to_string()).collect();
        assert_eq!(keys, ["proposed_N6_K10", "proposed_N2_K5", "proposed_N8_K15", "baseline_a"]);
        let unknown = Experiment { models: Some(vec!["proposed_N8".to_string()]), ..experiment };
        assert!(matches!(unknown.model_specs(), Err(Error::UnknownModel { name, .. }) if name == "proposed_N8"));
    }
}
