//! `tvsyn reproduce-paper` (and `cargo xtask reproduce-paper`): the paper's experiment end
//! to end. Demonstrations -> synergies for the three (N, K) -> the five models trained
//! (two at a time, one core each) -> autoregressive evaluation -> the simulated arm
//! (proposed x 3 and baseline-B) -> `report.md`, `report.json` and figures.
//!
//! Every stage writes its result with the hash of its inputs and configuration; a rerun
//! skips stages whose hash matches and resumes interrupted trainings from their
//! checkpoints. `run.json` names the run a folder holds; another run's folder is refused
//! without `--force`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use candle_core::{DType, Device};
use clap::{Args, ValueEnum};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};
use tvsyn_demos::files::mcap_corpus;
use tvsyn_demos::similarity::{chance_level, TopTwoRule};
use tvsyn_demos::{Corpus, Demonstration, Pattern, Split};
use tvsyn_eval::paper::{PaperTables, SYNERGY_SETS};
use tvsyn_eval::{over_seeds, OverSeeds, SuccessRates};
use tvsyn_policy::{
    load_checkpoint, train, Kept, Model, ModelConfig, ModelKind, Padding, ThreadBudget, TrainConfig, TrainState,
    TrainingSet, CHECKPOINT_FILE,
};

use crate::demos::DemosArg;
use crate::policy::{generate_from_every_start, sequences};
use crate::robot::{self, RobotConfig, RobotResult};
use crate::synergy::{best_activity, default_options, fit, reachable_words, used_and_random, ExtractOptions};
use crate::synergy_files::{read_synergies, write_synergies, BestActivityJson};
use tvsyn_figures::{self as figures, CorpusFigure, SynergyFigure};

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum, Serialize, Deserialize)]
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
    pub(crate) fn name(self) -> &'static str {
        match self {
            Profile::Smoke => "smoke",
            Profile::Regression => "regression",
            Profile::Quick => "quick",
            Profile::Long => "long",
            Profile::Paper => "paper",
        }
    }

    /// What the proposed models learn to write unless `--proposed-targets` says: the
    /// paper profile trains as the paper does, the others on what the synergies can write
    /// (docs/synergies.md: N3 K80 writes 17-24 points more of the learned words).
    pub fn proposed_targets(self) -> ProposedTargets {
        match self {
            Profile::Paper => ProposedTargets::Demonstrations,
            _ => ProposedTargets::Reachable,
        }
    }

    /// The training schedule of one model under this profile.
    fn schedule(self, kind: ModelKind) -> TrainConfig {
        let paper = crate::policy::paper_schedule(kind);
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
    fn model_config(self, kind: ModelKind, n: usize, k: usize) -> ModelConfig {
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
    fn robot_config(self) -> RobotConfig {
        let mut config = RobotConfig::default();
        if self == Profile::Regression {
            config.control.safety.workspace_radius = REGRESSION_WORKSPACE;
        }
        config
    }

    /// Seeds per model: a claim about learning rests on three at least (one seed of the
    /// quick profile moves by 20-40 points with the seed, or with the rounding of a sum).
    fn default_seeds(self) -> usize {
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

#[derive(Args, Debug)]
pub struct ReproduceArgs {
    #[arg(long, value_enum, default_value_t = Profile::Quick)]
    pub profile: Profile,
    /// Demonstrations (either form); the committed synthetic corpus by default.
    #[arg(long, value_name = "PATH", default_value = "datasets/jqk-synthetic")]
    pub demos: PathBuf,
    /// Training seeds per model (each model is trained once per seed); the profile's
    /// default when omitted (smoke 2, regression 1, quick 3, long 3, paper 1).
    #[arg(long)]
    pub seeds: Option<usize>,
    /// Synergy extractions per (N, K), from seeds 0, 1, ...; the one kept writes the learned
    /// demonstrations closest in position. 1, the paper's single extraction, by default:
    /// 8 raised N3 K80 and lowered N4 K25 (docs/synergies.md, "Restarts").
    #[arg(long, default_value_t = crate::synergy::DEFAULT_RESTARTS)]
    pub synergy_restarts: u64,
    /// What the proposed models are trained to write: `reachable`, the learned
    /// demonstrations projected onto what each model's synergies can write (the words the
    /// best non-negative activity through its fixed decoder writes; docs/synergies.md, "What
    /// the synergies can write"), or the `demonstrations` themselves, as the paper trains.
    /// Validation, evaluation and the baselines always use the demonstrations. Default:
    /// the paper profile's are the demonstrations, every other profile's reachable.
    #[arg(long, value_enum)]
    pub proposed_targets: Option<ProposedTargets>,
    /// Output folder [default: results/<profile>].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Use a folder that holds another run's results: its contents are deleted first.
    #[arg(long)]
    pub force: bool,
    /// Trainings run side by side. The cores are divided among the trainings running
    /// (one each with two of them on two cores; all of them for the last one), unless
    /// TVSYN_THREADS fixes the threads per training. Results do not depend on either.
    #[arg(long, default_value_t = 2)]
    pub jobs: usize,
    /// Where the trainings run: `local` (this process, --jobs at a time) or `slurm` (one
    /// Slurm job per model and seed, seeds as a job array, the report as a job that
    /// depends on them; docs/cluster.md). The run folder must be on a file system the
    /// jobs see.
    #[arg(long, value_enum, default_value_t = Executor::Local)]
    pub executor: Executor,
    #[command(flatten)]
    pub slurm: crate::slurm::SlurmArgs,
    /// Train and evaluate only this model (its key in report.json, e.g. proposed_N4_K25)
    /// in a folder the same command prepared, then exit: what each Slurm job runs.
    #[arg(long, value_name = "MODEL", requires = "only_seed", hide_short_help = true)]
    pub only_model: Option<String>,
    /// The seed of --only-model (a job array's task id).
    #[arg(long, value_name = "SEED", requires = "only_model", hide_short_help = true)]
    pub only_seed: Option<u64>,
}

/// What the proposed models are trained to write (reports written before the choice
/// existed were trained on the demonstrations).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum, Serialize, Deserialize)]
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

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Executor {
    Local,
    Slurm,
}

/// What a results folder holds: a run is the same run when all of this is equal.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct RunIdentity {
    /// The tvsyn version: stage hashes cover inputs and configuration, not the code.
    version: String,
    profile: Profile,
    demos: String,
    demos_hash: String,
    seeds: usize,
}

/// A 64-bit FNV-1a hash, printed in hex: stable across runs, platforms and versions.
#[derive(Clone, Copy)]
struct Hash(u64);

impl Hash {
    fn new() -> Self {
        Hash(0xcbf2_9ce4_8422_2325)
    }

    fn bytes(mut self, data: &[u8]) -> Self {
        for &b in data {
            self.0 = (self.0 ^ b as u64).wrapping_mul(0x100_0000_01b3);
        }
        self
    }

    fn json(self, value: &impl Serialize) -> Self {
        self.bytes(&serde_json::to_vec(value).expect("serialisable"))
    }

    fn hex(self) -> String {
        format!("{:016x}", self.0)
    }
}

fn corpus_hash(corpus: &Corpus) -> String {
    let mut h = Hash::new();
    for d in corpus.demos() {
        h = h.json(&(d.pattern.to_string(), d.trial, d.split, d.dt));
        for p in &d.positions {
            h = h.bytes(&p[0].to_le_bytes()).bytes(&p[1].to_le_bytes());
        }
    }
    h.hex()
}

/// One model of Table 4, as `report.json` names it.
#[derive(Clone, Copy, Debug)]
struct ModelSpec {
    key: &'static str,
    kind: ModelKind,
    synergies: Option<(usize, usize)>,
}

const MODELS: [ModelSpec; 5] = [
    ModelSpec { key: "proposed_N4_K25", kind: ModelKind::Proposed, synergies: Some((4, 25)) },
    ModelSpec { key: "proposed_N6_K10", kind: ModelKind::Proposed, synergies: Some((6, 10)) },
    ModelSpec { key: "proposed_N3_K80", kind: ModelKind::Proposed, synergies: Some((3, 80)) },
    ModelSpec { key: "baseline_a", kind: ModelKind::BaselineA, synergies: None },
    ModelSpec { key: "baseline_b", kind: ModelKind::BaselineB, synergies: None },
];

fn synergy_key(n: usize, k: usize) -> String {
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

fn write_json(path: &Path, value: &impl Serialize) -> Result<()> {
    let mut text = serde_json::to_string_pretty(value)?;
    text.push('\n');
    tvsyn_files::write_bytes(path, text.as_bytes()).with_context(|| format!("writing {}", path.display()))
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
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct DemosJson {
    pub source: String,
    pub count: usize,
}

/// One row of `table3`: R2 (eq. 17) over learned and unlearned patterns.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Table3Json {
    pub learned: MeanSdJson,
    pub unlearned: MeanSdJson,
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
pub struct MeanSdJson {
    pub mean: f64,
    pub sd: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Table4Json {
    pub autoregressive: BTreeMap<String, Table4Entry>,
    /// The simulated arm (proposed x 3 and baseline-B, as the paper): one trial per pattern.
    pub robot: BTreeMap<String, RobotEntry>,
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
    pub real_time_factor: f64,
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

/// Refuses a folder that holds another run (or anything else) unless `force`; with
/// `force` calls `before_delete`, then empties it. Then writes `run.json`.
fn claim_folder(
    out: &Path,
    identity: &RunIdentity,
    force: bool,
    before_delete: impl FnOnce() -> Result<()>,
) -> Result<()> {
    let run_json = out.join("run.json");
    let existing: Option<RunIdentity> =
        std::fs::read(&run_json).ok().and_then(|bytes| serde_json::from_slice(&bytes).ok());
    let non_empty = std::fs::read_dir(out).map(|mut d| d.next().is_some()).unwrap_or(false);
    let same = existing.as_ref() == Some(identity);
    if non_empty && !same {
        let what = match &existing {
            Some(e) => format!(
                "the results of another run (profile {}, demos {}, {} seeds)",
                e.profile.name(),
                e.demos,
                e.seeds
            ),
            None => "files that are not a tvsyn run".to_string(),
        };
        if !force {
            bail!(
                "{} holds {what}; pass --force to delete them and start afresh, or choose another --out",
                out.display()
            );
        }
        before_delete()?;
        eprintln!("--force: deleting the contents of {}", out.display());
        std::fs::remove_dir_all(out).with_context(|| format!("deleting {}", out.display()))?;
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    write_json(&run_json, identity)
}

/// Every pattern of Table 1 must be present for the success rule to mean what it means.
fn check_corpus(corpus: &Corpus, source: &Path) -> Result<()> {
    let missing: Vec<String> = Pattern::all_three_letter()
        .into_iter()
        .filter(|p| !corpus.demos().iter().any(|d| d.pattern == *p))
        .map(|p| p.to_string())
        .collect();
    if !missing.is_empty() {
        bail!(
            "{} lacks demonstrations of {} of the 27 patterns ({}): the paper's evaluation needs all of them",
            source.display(),
            missing.len(),
            missing.join(", ")
        );
    }
    Ok(())
}

pub fn run(args: ReproduceArgs) -> Result<()> {
    let wall = Instant::now();
    let profile = args.profile;
    let out = args.out.clone().unwrap_or_else(|| PathBuf::from("results").join(profile.name()));
    let seeds = args.seeds.unwrap_or(profile.default_seeds());
    let targets = args.proposed_targets.unwrap_or(profile.proposed_targets());
    if seeds == 0 || args.jobs == 0 {
        bail!("--seeds and --jobs must be at least 1");
    }
    // Every training's configuration is checked before anything runs.
    for spec in MODELS {
        let (n, k) = spec.synergies.unwrap_or((0, 0));
        profile.model_config(spec.kind, n, k).validate().with_context(|| format!("{} model", spec.key))?;
        profile.schedule(spec.kind).validate().with_context(|| format!("{} schedule", spec.key))?;
    }
    let corpus = DemosArg { path: args.demos.clone() }.load()?;
    check_corpus(&corpus, &args.demos)?;
    let source = args.demos.display().to_string();
    let demos_hash = corpus_hash(&corpus);
    let identity = RunIdentity {
        version: env!("CARGO_PKG_VERSION").to_string(),
        profile,
        demos: source.clone(),
        demos_hash: demos_hash.clone(),
        seeds,
    };
    let one_job = args.only_model.as_deref().zip(args.only_seed);
    if one_job.is_some() {
        // A job of a prepared folder: never claim it (other jobs are using it).
        let existing: Option<RunIdentity> =
            std::fs::read(out.join("run.json")).ok().and_then(|bytes| serde_json::from_slice(&bytes).ok());
        if existing.as_ref() != Some(&identity) {
            bail!("{} was not prepared for this run (its run.json differs or is missing)", out.display());
        }
    } else {
        claim_folder(&out, &identity, args.force, || match args.executor {
            Executor::Slurm => crate::slurm::cancel_previous(&out),
            Executor::Local => Ok(()),
        })?;
    }
    println!(
        "reproduce-paper, profile {}: {} demonstrations from {source}, {seeds} seed(s), results in {}",
        profile.name(),
        corpus.len(),
        out.display()
    );
    let mut seconds = BTreeMap::new();

    // Synergies.
    let mut table3 = BTreeMap::new();
    let mut synergy_hashes = BTreeMap::new();
    let mut synergy_seconds = 0.0;
    for (n, k) in SYNERGY_SETS {
        let key = synergy_key(n, k);
        let options = ExtractOptions { restarts: args.synergy_restarts, ..default_options(n, k, 0) };
        let hash = Hash::new().bytes(demos_hash.as_bytes()).json(&options).hex();
        let dir = out.join("synergies");
        let file = dir.join(format!("{key}.safetensors"));
        let stage = dir.join(format!("{key}.stage.json"));
        let record = match read_stage::<Table3Json>(&stage, &hash).filter(|_| file.exists()) {
            Some(r) => {
                println!("synergies {key}: cached");
                r
            }
            None if one_job.is_some() => {
                bail!("{}: the synergies {key} are missing; the submitting command computes them", out.display())
            }
            None => {
                let started = Instant::now();
                let mut fitted = fit(&corpus, &source, &options, true)?;
                fitted.metadata.best_activity = Some(best_activity(&corpus, &fitted.synergies)?.0);
                write_synergies(&file, &fitted.synergies, &fitted.metadata)?;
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
                let record =
                    StageRecord { hash: hash.clone(), seconds: started.elapsed().as_secs_f64(), result: entry };
                write_json(&stage, &record)?;
                let rasters = fig8_rasters(&corpus, &fitted.encodings);
                figures::save(
                    &SynergyFigure {
                        synergies: &fitted.synergies,
                        rasters,
                        title: format!("Fig. 8 analogue: synergies {key} and their activities"),
                    },
                    &out.join("figures").join(format!("fig8-synergies-{key}.png")),
                )?;
                let r = &record.result;
                println!(
                    "synergies {key} ({}, seed {} kept of {} restarts): R2 learned {:.3}, unlearned {:.3} ({} iterations, {:.1} s); {} of {n} synergies used, {} still random",
                    r.algorithm, r.seed, r.restarts, r.learned.mean, r.unlearned.mean, r.iterations, record.seconds, r.used, r.still_random
                );
                record
            }
        };
        synergy_seconds += record.seconds;
        synergy_hashes.insert((n, k), hash);
        table3.insert(key, record.result);
    }
    seconds.insert("synergies".to_string(), synergy_seconds);

    // Trainings.
    let device = Device::Cpu;
    let mut runs = Vec::new();
    let mut parameters = BTreeMap::new();
    let mut schedules = BTreeMap::new();
    for spec in MODELS {
        let (n, k) = spec.synergies.unwrap_or((0, 0));
        let config = profile.model_config(spec.kind, n, k);
        let synergy_file =
            spec.synergies.map(|(n, k)| out.join("synergies").join(format!("{}.safetensors", synergy_key(n, k))));
        for seed in 0..seeds as u64 {
            let schedule = TrainConfig { seed, ..profile.schedule(spec.kind) };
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
                spec,
                seed,
                dir,
                hash,
                config: config.clone(),
                schedule,
                synergy_file: synergy_file.clone(),
                reachable,
            });
        }
        schedules.insert(spec.key.to_string(), profile.schedule(spec.kind));
    }
    let learned: Vec<&Demonstration> = corpus.with_split(Split::Learned).collect();
    let unlearned: Vec<&Demonstration> = corpus.with_split(Split::Unlearned).collect();
    let train_set = TrainingSet::new(&sequences(&learned), 100.0, None)?;
    let validation =
        if unlearned.is_empty() { None } else { Some(TrainingSet::new(&sequences(&unlearned), 100.0, None)?) };
    let training_started = Instant::now();
    let stop = crate::stop_flag();
    let is_done = |r: &Run| read_stage::<Evaluation>(&r.dir.join("stage.json"), &r.hash).is_some();
    if let Some((model, seed)) = one_job {
        let run = runs
            .iter()
            .find(|r| r.spec.key == model && r.seed == seed)
            .with_context(|| format!("no run {model} seed {seed} in this profile with {seeds} seed(s)"))?;
        if is_done(run) {
            println!("{model} seed {seed}: already done");
            return Ok(());
        }
        // The job's own cores (Slurm's allocation, or every core).
        let cores = std::env::var("SLURM_CPUS_PER_TASK").ok().and_then(|c| c.parse().ok());
        let budget =
            ThreadBudget::new(cores.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())));
        println!("training {model} seed {seed}: {} epochs, {} thread(s)", run.schedule.epochs, budget.get());
        let bar = ProgressBar::hidden();
        let say = |line: String| println!("{line}");
        let reachable_set = reachable_training_set(run, &corpus)?;
        let set = reachable_set.as_ref().unwrap_or(&train_set);
        budget.enter(|| train_and_evaluate(run, &corpus, set, validation.as_ref(), &device, stop, &bar, &say))?;
        if !is_done(run) {
            return crate::slurm::after_stop(run.dir.as_path()); // stopped by a signal
        }
        println!("{model} seed {seed}: trained and evaluated in {:.0} s", training_started.elapsed().as_secs_f64());
        return Ok(());
    }
    if args.executor == Executor::Slurm {
        let jobs: Vec<crate::slurm::TrainingJob> = runs
            .iter()
            .map(|r| crate::slurm::TrainingJob {
                model: r.spec.key,
                seed: r.seed,
                dir: r.dir.clone(),
                done: is_done(r),
            })
            .collect();
        return crate::slurm::run(&args, &out, &jobs);
    }
    let mut pending: Vec<&Run> = runs.iter().filter(|r| !is_done(r)).collect();
    // One reachable training set per proposed model (its synergies), for the runs to do.
    let mut reachable_sets: BTreeMap<&str, TrainingSet> = BTreeMap::new();
    for run in &pending {
        if !reachable_sets.contains_key(run.spec.key) {
            if let Some(set) = reachable_training_set(run, &corpus)? {
                reachable_sets.insert(run.spec.key, set);
            }
        }
    }
    // Longest first (baseline-B's 3 layers cost about three of the others), so the other
    // core fills up with the short ones and neither idles at the end.
    pending.sort_by_key(|r| std::cmp::Reverse(r.config.layers * r.schedule.epochs));
    println!("training: {} of {} runs to do, {} at a time", pending.len(), runs.len(), args.jobs);
    let bars = MultiProgress::new();
    let overall = bars.add(ProgressBar::new(pending.len() as u64));
    overall.set_style(ProgressStyle::with_template("trainings {pos}/{len} [{elapsed}]").expect("valid template"));
    let queue = Mutex::new(pending.into_iter());
    let failures: Mutex<Vec<String>> = Mutex::new(Vec::new());
    let running = ThreadShare::new();
    std::thread::scope(|scope| {
        for _ in 0..args.jobs {
            scope.spawn(|| loop {
                let Some(run) = queue.lock().expect("not poisoned").next() else { break };
                if stop.load(Ordering::SeqCst) {
                    break;
                }
                let share = running.join();
                let bar = bars.add(ProgressBar::new(run.schedule.epochs as u64));
                bar.set_style(
                    ProgressStyle::with_template("{prefix:>22} {bar:30} {pos}/{len} {msg} [{elapsed}<{eta}]")
                        .expect("valid template"),
                );
                bar.set_prefix(format!("{} seed {}", run.spec.key, run.seed));
                let say = |line: String| bars.println(line).unwrap_or(());
                let set = reachable_sets.get(run.spec.key).unwrap_or(&train_set);
                let result = share
                    .budget
                    .enter(|| train_and_evaluate(run, &corpus, set, validation.as_ref(), &device, stop, &bar, &say));
                bar.finish_and_clear();
                bars.remove(&bar);
                match result {
                    Ok(()) => overall.inc(1),
                    Err(e) => failures
                        .lock()
                        .expect("not poisoned")
                        .push(format!("{} seed {}: {e:#}", run.spec.key, run.seed)),
                }
            });
        }
    });
    overall.finish_and_clear();
    let failures = failures.into_inner().expect("not poisoned");
    if !failures.is_empty() {
        bail!("{} training(s) failed:\n  {}", failures.len(), failures.join("\n  "));
    }
    if stop.load(Ordering::SeqCst) {
        bail!("stopped; checkpoints are saved: run the same command again to resume");
    }
    println!("training done in {:.0} s", training_started.elapsed().as_secs_f64());

    // Evaluation summary over seeds.
    let mut autoregressive = BTreeMap::new();
    let mut training_seconds = 0.0;
    let mut evaluation_seconds = 0.0;
    for spec in MODELS {
        let mut at_least_one = Vec::new();
        let mut both = Vec::new();
        let mut losses = Vec::new();
        let mut kept = Vec::new();
        for run in runs.iter().filter(|r| r.spec.key == spec.key) {
            let record = read_stage::<Evaluation>(&run.dir.join("stage.json"), &run.hash)
                .with_context(|| format!("{}: the evaluation of {} is missing", run.dir.display(), spec.key))?;
            at_least_one.push(record.result.at_least_one);
            both.push(record.result.both);
            losses.push(record.result.final_loss);
            kept.extend(record.result.kept);
            training_seconds += record.result.training_seconds;
            evaluation_seconds += record.seconds - record.result.training_seconds;
            parameters.insert(spec.key.to_string(), record.result.parameters);
        }
        let entry = Table4Entry {
            rates: over_seeds(&at_least_one),
            both_rule: over_seeds(&both),
            final_loss: losses,
            kept_epoch: kept.iter().map(|k| k.epoch).collect(),
            kept_loss: kept.iter().map(|k| k.loss).collect(),
        };
        autoregressive.insert(spec.key.to_string(), entry);
    }
    seconds.insert("training".to_string(), training_seconds);
    seconds.insert("evaluation".to_string(), evaluation_seconds);
    let (robot, robot_seconds) = robot_stage(&out, &corpus, &runs, &profile.robot_config())?;
    seconds.insert("robot".to_string(), robot_seconds);
    seconds.insert("wall_this_invocation".to_string(), wall.elapsed().as_secs_f64());
    let report = Report {
        profile: profile.name().to_string(),
        cpu: crate::cpu_model(),
        demos: DemosJson { source: source.clone(), count: corpus.len() },
        table3,
        table4: Table4Json { autoregressive, robot },
        parameters,
        seconds,
        chance_percent: 100.0 * chance_level(corpus.len(), corpus.len() / 27, TopTwoRule::AtLeastOne),
        schedules,
        proposed_targets: targets,
    };
    write_json(&out.join("report.json"), &report)?;
    write_figures(&out, &corpus, &runs)?;
    let markdown = report_markdown(&report, &runs)?;
    tvsyn_files::write_bytes(&out.join("report.md"), markdown.as_bytes())?;
    println!("{}", tables_markdown(&report));
    println!("wrote {0}/report.md, {0}/report.json and {0}/figures/", out.display());
    Ok(())
}

/// Fig. 8's activity panels: every trial of jjj, jqj and jqk.
fn fig8_rasters<'a>(
    corpus: &'a Corpus,
    encodings: &'a [tvsyn_synergy::Encoding],
) -> Vec<Vec<(&'a Demonstration, &'a tvsyn_synergy::Encoding)>> {
    ["jjj", "jqj", "jqk"]
        .iter()
        .map(|p| corpus.demos().iter().zip(encodings).filter(|(d, _)| d.pattern.to_string() == *p).collect())
        .collect()
}

/// Divides the cores among the trainings running: each training that starts or ends
/// sets every running training's budget to cores / trainings (the team spins while it
/// waits, so two trainings of two threads each on two cores would cost dearly). Left
/// alone when TVSYN_THREADS fixes the count.
struct ThreadShare {
    running: Mutex<Vec<ThreadBudget>>,
    cores: usize,
    fixed: bool,
}

impl ThreadShare {
    fn new() -> Self {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        ThreadShare { running: Mutex::new(Vec::new()), cores, fixed: std::env::var_os("TVSYN_THREADS").is_some() }
    }

    /// One more training runs, with the guard's budget, until the guard drops.
    fn join(&self) -> ThreadShareGuard<'_> {
        let budget = ThreadBudget::new(tvsyn_policy::threads());
        let mut running = self.running.lock().expect("not poisoned");
        running.push(budget.clone());
        self.rebalance(&running);
        ThreadShareGuard { share: self, budget }
    }

    fn rebalance(&self, running: &[ThreadBudget]) {
        if !self.fixed {
            for budget in running {
                budget.set(self.cores / running.len().max(1));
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
    let learned = Corpus::new(corpus.with_split(Split::Learned).cloned().collect())?;
    let (words, _) = reachable_words(&learned, &synergies)?;
    let words: Vec<&Demonstration> = words.demos().iter().collect();
    Ok(Some(TrainingSet::new(&sequences(&words), run.config.position_scale, None)?))
}

/// Trains (or resumes) one run, then generates from every demonstration's start and
/// scores the words; writes `stage.json` with the evaluation when done. `say` prints a
/// line (above the progress bars).
#[allow(clippy::too_many_arguments)]
fn train_and_evaluate(
    run: &Run,
    corpus: &Corpus,
    train_set: &TrainingSet,
    validation: Option<&TrainingSet>,
    device: &Device,
    stop: &AtomicBool,
    bar: &ProgressBar,
    say: &dyn Fn(String),
) -> Result<()> {
    let hash_file = run.dir.join("hash.txt");
    let resumable = run.dir.join(CHECKPOINT_FILE).exists()
        && std::fs::read_to_string(&hash_file).is_ok_and(|h| h.trim() == run.hash);
    let (model, adam, state) = if resumable {
        let loaded = load_checkpoint(&run.dir, DType::F32, device)?;
        say(format!("{} seed {}: resuming from epoch {}", run.spec.key, run.seed, loaded.state.epochs_done));
        (loaded.model, Some(loaded.resume), loaded.state)
    } else {
        if run.dir.exists() {
            std::fs::remove_dir_all(&run.dir).with_context(|| format!("clearing {}", run.dir.display()))?;
        }
        std::fs::create_dir_all(&run.dir)?;
        tvsyn_files::write_bytes(&hash_file, run.hash.as_bytes())?;
        let synergies = run.synergy_file.as_ref().map(|f| read_synergies(f).map(|s| s.0)).transpose()?;
        (Model::new(run.config.clone(), synergies, run.seed, DType::F32, device)?, None, TrainState::default())
    };
    bar.set_position(state.epochs_done as u64);
    let state = train(&model, adam, train_set, validation, &run.schedule, state, &run.dir, stop, |r| {
        bar.set_position(r.epoch as u64);
        bar.set_message(format!("loss {:.3}", r.loss));
    })?;
    if state.epochs_done < run.schedule.epochs {
        return Ok(()); // stopped: resumed next time
    }
    let training_seconds = state.history.last().map_or(0.0, |r| r.seconds);
    let evaluation_started = Instant::now();
    let generated = generate_from_every_start(&model, corpus)?;
    mcap_corpus::write_corpus(&generated, &run.dir.join("generated.mcap"))?;
    let outcomes = tvsyn_eval::score(&generated, corpus);
    let patterns = Pattern::all_three_letter();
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
    };
    // Training time as the run's history has it (resumed runs included), plus this evaluation.
    let seconds = training_seconds + evaluation_started.elapsed().as_secs_f64();
    write_json(&run.dir.join("stage.json"), &StageRecord { hash: run.hash.clone(), seconds, result: evaluation })
}

/// The robot half of Table 4: each trained proposed and baseline-B run writes every
/// pattern once on the simulated arm (the profile's arm, `Profile::robot_config`; the arm's
/// noise seeds are the experiment's own, the same for every run); cached per run.
fn robot_stage(
    out: &Path,
    corpus: &Corpus,
    runs: &[Run],
    config: &RobotConfig,
) -> Result<(BTreeMap<String, RobotEntry>, f64)> {
    let mut table = BTreeMap::new();
    let mut seconds = 0.0;
    for spec in MODELS.iter().filter(|m| m.kind != ModelKind::BaselineA) {
        let mut rates = Vec::new();
        let (mut stopped, mut factor, mut stops) = (0, 0.0, Vec::new());
        for run in runs.iter().filter(|r| r.spec.key == spec.key) {
            let hash = Hash::new().bytes(run.hash.as_bytes()).json(config).hex();
            let stage = run.dir.join("robot.json");
            let record = match read_stage::<RobotResult>(&stage, &hash) {
                Some(r) => r,
                None => {
                    let started = Instant::now();
                    let loaded = load_checkpoint(&run.dir, DType::F32, &Device::Cpu)?;
                    let (result, traces, inks) = robot::experiment(&loaded.model, corpus, config, 1, None)?;
                    if run.seed == 0 {
                        robot::experiment_figures(&out.join("figures"), spec.key, corpus, &traces, &inks)?;
                    }
                    let record = StageRecord { hash, seconds: started.elapsed().as_secs_f64(), result };
                    write_json(&stage, &record)?;
                    println!(
                        "robot {} seed {}: total {:.1} %, {} stopped",
                        spec.key, run.seed, record.result.rates.total, record.result.stopped
                    );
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
        table.insert(spec.key.to_string(), RobotEntry { rates: over_seeds(&rates), stopped, stops, real_time_factor });
    }
    Ok((table, seconds))
}

fn write_figures(out: &Path, corpus: &Corpus, runs: &[Run]) -> Result<()> {
    let dir = out.join("figures");
    figures::save(
        &CorpusFigure { corpus, background: None, title: "Fig. 4 analogue: the demonstrations".to_string() },
        &dir.join("fig4-demonstrations.png"),
    )?;
    for run in runs.iter().filter(|r| r.seed == 0) {
        let generated = mcap_corpus::read_corpus(&run.dir.join("generated.mcap"))?;
        let title =
            format!("Fig. 9 analogue: {} (colour, autoregressive) over the demonstrations (grey)", run.spec.key);
        figures::save(
            &CorpusFigure { corpus: &generated, background: Some(corpus), title },
            &dir.join(format!("fig9-{}.png", run.spec.key)),
        )?;
    }
    Ok(())
}

fn fmt_paper(v: Option<f64>) -> String {
    v.map_or("-".to_string(), |v| format!("{v:.1}"))
}

/// A rate over seeds: "mean +- sd (seed 0, seed 1, ...)", or the one value.
fn over_seeds_text(e: &OverSeeds, rate: fn(&SuccessRates) -> f64, mean: f64, sd: f64) -> String {
    if e.seeds <= 1 {
        return format!("{mean:.1}");
    }
    let each: Vec<String> = e.per_seed.iter().map(|r| format!("{:.1}", rate(r))).collect();
    format!("{mean:.1} +- {sd:.1} ({})", each.join(", "))
}

/// Tables 3 and 4, ours beside the paper's.
pub(crate) fn tables_markdown(report: &Report) -> String {
    let paper = PaperTables::get();
    let mut s = String::new();
    s += "### Table 3: R2 of the reconstruction (eq. 17), mean +- sd over patterns\n\n";
    s += "| N, K | learned (ours) | learned (paper) | unlearned (ours) | unlearned (paper) | update | kept seed (of restarts) | iterations | synergies used | best activity writes: learned / unlearned %, loss floor (cm^2) | seconds |\n";
    s += "|---|---|---|---|---|---|---|---|---|---|---|\n";
    for (n, k) in SYNERGY_SETS {
        let key = synergy_key(n, k);
        let (ours, theirs) = (&report.table3[&key], paper.table3_r2.get(&key));
        let p = |f: fn(&tvsyn_eval::paper::PaperR2) -> (f64, f64)| {
            theirs.map_or("-".to_string(), |t| {
                let (m, sd) = f(t);
                format!("{m:.3} +- {sd:.3}")
            })
        };
        s += &format!(
            "| {n}, {k} | {:.3} +- {:.3} | {} | {:.3} +- {:.3} | {} | {} | {} ({}) | {} | {} of {n} | {} | {:.1} |\n",
            ours.learned.mean,
            ours.learned.sd,
            p(|t| (t.learned.0, t.learned.1)),
            ours.unlearned.mean,
            ours.unlearned.sd,
            p(|t| (t.unlearned.0, t.unlearned.1)),
            ours.algorithm,
            ours.seed,
            ours.restarts,
            ours.iterations,
            ours.used,
            ours.best_activity
                .as_ref()
                .map_or("-".to_string(), |b| format!("{:.1} / {:.1}, {:.4}", b.learned, b.unlearned, b.position_floor)),
            ours.seconds
        );
    }
    let seeds = report.table4.autoregressive.values().map(|e| e.rates.seeds).max().unwrap_or(1);
    let per_seed =
        if seeds > 1 { format!(": mean +- sd over {seeds} seeds (each seed's value)") } else { String::new() };
    s += &format!("\n### Table 4 (autoregressive): success %{per_seed}; at least one of the two nearest demonstrations has the commanded pattern\n\n");
    s += "| model | learned (ours) | learned (paper) | unlearned (ours) | unlearned (paper) | total (ours) | total (paper) | both-rule total |\n";
    s += "|---|---|---|---|---|---|---|---|\n";
    for spec in MODELS {
        let (e, both) =
            (&report.table4.autoregressive[spec.key].rates, &report.table4.autoregressive[spec.key].both_rule);
        let theirs = paper.table4_success_percent.autoregressive.get(spec.key);
        s += &format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} |\n",
            spec.key,
            over_seeds_text(e, |r| r.learned, e.learned, e.sd_learned),
            fmt_paper(theirs.map(|t| t.learned)),
            over_seeds_text(e, |r| r.unlearned, e.unlearned, e.sd_unlearned),
            fmt_paper(theirs.map(|t| t.unlearned)),
            over_seeds_text(e, |r| r.total, e.total, e.sd_total),
            fmt_paper(theirs.map(|t| t.total)),
            over_seeds_text(both, |r| r.total, both.total, both.sd_total),
        );
    }
    s += &format!("\n### Table 4 (robot, simulated arm): success %{per_seed}; one trial per pattern and seed\n\n");
    s += "| model | learned (ours) | learned (paper) | unlearned (ours) | unlearned (paper) | total (ours) | total (paper) | stopped |\n";
    s += "|---|---|---|---|---|---|---|---|\n";
    for (key, entry) in &report.table4.robot {
        let (e, stopped) = (&entry.rates, entry.stopped);
        let theirs = paper.table4_success_percent.robot.get(key);
        s += &format!(
            "| {key} | {} | {} | {} | {} | {} | {} | {} of {} |\n",
            over_seeds_text(e, |r| r.learned, e.learned, e.sd_learned),
            fmt_paper(theirs.map(|t| t.learned)),
            over_seeds_text(e, |r| r.unlearned, e.unlearned, e.sd_unlearned),
            fmt_paper(theirs.map(|t| t.unlearned)),
            over_seeds_text(e, |r| r.total, e.total, e.sd_total),
            fmt_paper(theirs.map(|t| t.total)),
            stopped,
            (e.n_learned + e.n_unlearned) * e.seeds,
        );
    }
    s
}

fn report_markdown(report: &Report, runs: &[Run]) -> Result<String> {
    let mut s = format!(
        "# tvsyn reproduce-paper: profile {}\n\n{} demonstrations from `{}`; chance level of the success rule {:.1} %. Made on: {}.\n\n",
        report.profile, report.demos.count, report.demos.source, report.chance_percent, report.cpu
    );
    s += &tables_markdown(report);
    if let Some(e) = report.table4.autoregressive.values().next() {
        s += &format!(
            "\nAutoregressive: {} learned and {} unlearned trajectories per seed (one from each demonstration's start); the arm: one trial per pattern. With several seeds, ours is the mean +- sd (sample) over seeds, each seed's value in brackets.\n",
            e.rates.n_learned, e.rates.n_unlearned
        );
    }
    s += &format!(
        "\n### Schedules\n\nThe proposed models were trained on {}; the baselines on the demonstrations.\n\n| model | epochs | batch | lr | parameters |\n|---|---|---|---|---|\n",
        match report.proposed_targets {
            ProposedTargets::Demonstrations => "the learned demonstrations (the paper's)",
            ProposedTargets::Reachable =>
                "reachable targets: the learned demonstrations projected onto what each one's synergies write (`--proposed-targets reachable`)",
        }
    );
    for spec in MODELS {
        let c = &report.schedules[spec.key];
        s += &format!("| {} | {} | {} | {} | {} |\n", spec.key, c.epochs, c.batch, c.lr, report.parameters[spec.key]);
    }
    s += "\n### Time (compute seconds per stage)\n\n";
    for (stage, secs) in &report.seconds {
        s += &format!("- {stage}: {secs:.0} s\n");
    }
    s += "\n### Confusion (seed 0): commanded pattern -> best-matching pattern, misses only\n\n";
    for run in runs.iter().filter(|r| r.seed == 0) {
        let record: StageRecord<Evaluation> = serde_json::from_slice(&std::fs::read(run.dir.join("stage.json"))?)?;
        let patterns = Pattern::all_three_letter();
        let misses: Vec<String> = record
            .result
            .confusion
            .iter()
            .enumerate()
            .flat_map(|(c, row)| {
                let patterns = &patterns;
                row.iter()
                    .enumerate()
                    .filter(move |(n, &count)| *n != c && count > 0)
                    .map(move |(n, count)| format!("{}->{} x{count}", patterns[c], patterns[n]))
            })
            .collect();
        s += &format!(
            "- {}: {}\n",
            run.spec.key,
            if misses.is_empty() { "none".to_string() } else { misses.join(", ") }
        );
    }
    s += "\nFigures: `figures/fig4-demonstrations.png`, `figures/fig8-synergies-*.png`, `figures/fig9-*.png` (autoregressive), `figures/fig11-*.png` and `figures/fig12-*.png` (the arm's traces and ink), PNG and SVG.\n";
    s += "\n### Reading\n\n";
    s += &reading(report);
    Ok(s)
}

/// In how many seeds `holds(seed)` is true, as "every seed", "k of n seeds" or "no seed".
fn in_seeds(seeds: usize, holds: impl Fn(usize) -> bool) -> (bool, String) {
    let k = (0..seeds).filter(|&i| holds(i)).count();
    let text = match k {
        k if k == seeds && seeds == 1 => "the one seed".to_string(),
        k if k == seeds => "every seed".to_string(),
        0 => "no seed".to_string(),
        k => format!("{k} of {seeds} seeds"),
    };
    (k == seeds, text)
}

/// A short reading of how ours compares with the paper, from the numbers themselves: an
/// ordering is stated only when every seed shows it.
fn reading(report: &Report) -> String {
    let t4 = &report.table4.autoregressive;
    let rates = |key: &str| &t4[key].rates;
    let proposed: Vec<&ModelSpec> = MODELS.iter().filter(|m| m.kind == ModelKind::Proposed).collect();
    let seeds = MODELS.iter().map(|m| rates(m.key).per_seed.len()).min().unwrap_or(0);
    let total = |key: &str, seed: usize| rates(key).per_seed[seed].total;
    let mut s = String::new();
    let min_learned = proposed.iter().map(|m| rates(m.key).learned).fold(f64::INFINITY, f64::min);
    s += &format!(
        "- Learned patterns (the paper: 100 % for every proposed model): the lowest proposed model's mean here is {min_learned:.1} %.\n"
    );
    for m in &proposed {
        let (_, text) = in_seeds(seeds, |i| total(m.key, i) > total("baseline_a", i).max(total("baseline_b", i)));
        s += &format!("- {} writes more words in total than both baselines in {text}.\n", m.key);
    }
    let (_, a_worst) = in_seeds(seeds, |i| {
        MODELS.iter().filter(|m| m.key != "baseline_a").all(|m| total(m.key, i) > total("baseline_a", i))
    });
    s += &format!("- Baseline-A is the worst model in {a_worst}.\n");
    let robot = &report.table4.robot;
    if let Some(b) = robot.get("baseline_b") {
        let (_, drops) =
            in_seeds(seeds.min(b.rates.per_seed.len()), |i| b.rates.per_seed[i].total < total("baseline_b", i));
        s += &format!(
            "- Baseline-B on the simulated arm: {:.1} % against {:.1} % autoregressive (the paper: 65.4 -> 11.1 %); lower on the arm in {drops}.\n",
            b.rates.total,
            rates("baseline_b").total
        );
    }
    for m in &proposed {
        if let Some(r) = robot.get(m.key) {
            s += &format!(
                "- {} on the arm: {:.1} % total against {:.1} % autoregressive.\n",
                m.key,
                r.rates.total,
                rates(m.key).total
            );
        }
    }
    if seeds < 3 {
        s += "- Fewer than 3 seeds: one seed of a short schedule moves by 20-40 points with the seed or the rounding of a sum; these numbers carry no claim.\n";
    }
    if report.profile != "paper" {
        s += "- This profile trains for far fewer epochs than Table 2's 100 000 (see the schedules above and docs/reproduce.md): its numbers say how far a short schedule gets, not what the method reaches.\n";
    }
    s += "- Table 3: our synergies come from the synthetic corpus (the paper's recordings were never published); docs/synergies.md compares the updates.\n";
    s
}
