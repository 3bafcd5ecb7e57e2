//! From an experiment to a prepared run: its checks, the corpus, the claimed folder, the
//! synergy stage (Table 3, Fig. 8) and the list of trainings.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use tvsyn_demos::{Corpus, Demonstration, Pattern, Split};
use tvsyn_figures::{self as figures, SynergyFigure};
use tvsyn_files::lock::Lock;
use tvsyn_files::write_json;
use tvsyn_policy::{ModelConfig, TrainConfig, TrainingSet};
use tvsyn_run::report::Table3Json;
use tvsyn_run::{
    Experiment, MeanSd, ModelKey, Profile, ProposedTargets, RunFolder, SkippedModel, StageRecord, SynergySet,
};

use crate::claim::{claim, folder_holds, identity, read_stage_checked, FolderState};
use crate::extraction::{best_activity, fit, used_and_random, ExtractOptions};
use crate::generation::sequences;
use crate::hash::{corpus_hash, Hash};
use crate::synergy_file::write_synergies;
use crate::training::{Run, Trained};
use crate::{Cancel, Error, Progress, Report, Result, Threads};
use tvsyn_policy::ThreadBudget;

/// Checks the counts and every training's configuration, before any work starts.
pub fn validate(experiment: &Experiment) -> Result<()> {
    if experiment.seeds() == 0 {
        return Err(Error::Zero { what: "seeds" });
    }
    if experiment.synergy_restarts == 0 {
        return Err(Error::Zero { what: "synergy restarts" });
    }
    if experiment.models.as_ref().is_some_and(Vec::is_empty) {
        return Err(Error::Zero { what: "models" });
    }
    for model in experiment.model_keys() {
        let set = model.synergies().unwrap_or(SynergySet { n: 0, k: 0 });
        let config_error = |what| move |source| Error::Config { model: model.to_string(), what, source };
        experiment.profile.model_config(model.kind(), set.n, set.k).validate().map_err(config_error("model"))?;
        experiment.schedule(model.kind()).validate().map_err(config_error("schedule"))?;
    }
    Ok(())
}

/// What the run folder holds now, for `experiment` on `corpus`.
pub fn folder_state(experiment: &Experiment, corpus: &Corpus) -> FolderState {
    folder_holds(experiment, &identity(experiment, &corpus_hash(corpus)))
}

/// Loads and checks the demonstrations: some must be learned (the synergies and the
/// policies are fitted on them), and each must be long enough for the synergies of
/// every proposed model named (default models too long for it are left out instead:
/// [`trainable`]). The paper's task needs the paper's vocabulary and every pattern of
/// Table 1 present, for the success rule to mean what it means.
pub fn load_corpus(experiment: &Experiment) -> Result<Corpus> {
    let demos = &experiment.demos;
    let corpus = tvsyn_demos::files::load(demos)?;
    if corpus.with_split(Split::Learned).next().is_none() {
        return Err(Error::NoLearnedDemos { demos: demos.display().to_string() });
    }
    if experiment.models.is_some() {
        if let Some(error) = experiment.model_keys().into_iter().find_map(|m| too_short(experiment, &corpus, m)) {
            return Err(error);
        }
    }
    if !experiment.paper_task {
        return Ok(corpus);
    }
    if !corpus.vocabulary().is_paper() {
        let symbols = corpus.vocabulary().symbols.join(", ");
        return Err(Error::NotPaperVocabulary { demos: demos.clone(), symbols });
    }
    let missing: Vec<String> = Pattern::all_three_letter()
        .into_iter()
        .filter(|p| !corpus.demos().iter().any(|d| d.pattern == *p))
        .map(|p| p.to_string())
        .collect();
    if !missing.is_empty() {
        return Err(Error::MissingPatterns { demos: demos.clone(), missing });
    }
    Ok(corpus)
}

/// Why `corpus` cannot train `model`: a demonstration too short to hold one onset of its
/// synergies (every demonstration is encoded).
fn too_short(experiment: &Experiment, corpus: &Corpus, model: ModelKey) -> Option<Error> {
    let set = model.synergies()?;
    let onsets = ExtractOptions::new(set.n, set.k, 0).config().onset_range;
    let d = corpus.demos().iter().find(|d| onsets.count(d.len(), set.k) == 0)?;
    let (demos, demo, samples, k) = (experiment.demos.display().to_string(), d.label(), d.len(), set.k);
    Some(Error::DemoTooShort { demos, demo, samples, k })
}

/// `experiment` as it runs on `corpus`: where it trains the default models, those the
/// corpus cannot train are left out (the models it then names), each with the reason.
pub fn trainable(experiment: &Experiment, corpus: &Corpus) -> (Experiment, Vec<SkippedModel>) {
    if experiment.models.is_some() {
        return (experiment.clone(), Vec::new());
    }
    let (mut kept, mut skipped) = (Vec::new(), Vec::new());
    for model in experiment.model_keys() {
        match too_short(experiment, corpus, model) {
            Some(why) => skipped.push(SkippedModel { model, reason: why.to_string() }),
            None => kept.push(model),
        }
    }
    let models = (!skipped.is_empty()).then_some(kept);
    (Experiment { models, ..experiment.clone() }, skipped)
}

/// Claims the run folder (refusing or, with `force`, emptying another run's), then
/// extracts the synergies (or finds them cached) and lists the trainings.
pub fn prepare(experiment: &Experiment, progress: &dyn Progress) -> Result<Prepared> {
    validate(experiment)?;
    let corpus = load_corpus(experiment)?;
    let demos_hash = corpus_hash(&corpus);
    let lock = claim(experiment, &identity(experiment, &demos_hash), progress)?;
    Prepared::new(experiment, corpus, demos_hash, progress, true, Some(lock))
}

/// The folder another invocation prepared (a training job of a cluster): refused
/// unless its run.json is this experiment's; nothing is computed but what a job does.
pub fn open_prepared(experiment: &Experiment, progress: &dyn Progress) -> Result<Prepared> {
    validate(experiment)?;
    let corpus = load_corpus(experiment)?;
    let demos_hash = corpus_hash(&corpus);
    // A job submitted before the run's seed count was raised keeps its own count.
    let folder = RunFolder::new(experiment.out());
    if !folder.read_identity().is_some_and(|e| e.same_run(&identity(experiment, &demos_hash))) {
        return Err(Error::NotPrepared { folder: experiment.out() });
    }
    Prepared::new(experiment, corpus, demos_hash, progress, false, None)
}

/// One training of a prepared folder as a cluster job runs it: the folder is opened,
/// never claimed (the other jobs use it), and the training runs on the calling thread with
/// `cores` threads (every core where `None`).
pub fn train_job(
    experiment: &Experiment,
    (model, seed): (ModelKey, u64),
    cores: Option<usize>,
    progress: &dyn Progress,
    cancel: Cancel,
) -> Result<Trained> {
    let prepared = open_prepared(experiment, progress)?;
    let cores = cores.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    prepared.train_one(model, seed, &ThreadBudget::new(cores), progress, cancel)
}

/// The whole experiment: [`prepare`], [`Prepared::train_all`] and [`Prepared::report`].
pub fn run(experiment: &Experiment, threads: &Threads, progress: &dyn Progress, cancel: Cancel) -> Result<Report> {
    let prepared = prepare(experiment, progress)?;
    prepared.train_all(threads, progress, cancel)?;
    prepared.report(threads, progress, cancel)
}

/// An experiment whose folder is claimed and whose synergies exist: the trainings to run
/// and the report to make.
pub struct Prepared {
    pub(crate) folder: RunFolder,
    pub(crate) profile: Profile,
    pub(crate) seeds: usize,
    pub(crate) targets: ProposedTargets,
    pub(crate) paper_task: bool,
    pub(crate) models: Vec<ModelKey>,
    pub(crate) skipped_models: Vec<SkippedModel>,
    pub(crate) corpus: Corpus,
    pub(crate) source: String,
    pub(crate) table3: BTreeMap<String, Table3Json>,
    pub(crate) synergy_seconds: f64,
    pub(crate) runs: Vec<Run>,
    pub(crate) schedules: BTreeMap<String, TrainConfig>,
    pub(crate) train_set: TrainingSet,
    pub(crate) validation: Option<TrainingSet>,
    pub(crate) started: Instant,
    /// Break other hosts' training locks.
    pub(crate) force: bool,
    /// The folder's lock, for the invocation that claimed it (a cluster's training job
    /// holds only its training's).
    _lock: Option<Lock>,
}

/// The synergy stage's results: Table 3's rows, the stages' seconds, each set's hash.
struct SynergyStage {
    table3: BTreeMap<String, Table3Json>,
    seconds: f64,
    hashes: BTreeMap<SynergySet, String>,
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
        let (experiment, skipped_models) = &trainable(experiment, &corpus);
        let folder = RunFolder::new(experiment.out());
        let source = experiment.demos.display().to_string();
        progress.message(&format!(
            "{}, profile {}: {} demonstrations from {source}, {} seed(s), results in {}",
            if experiment.paper_task { "reproduce-paper" } else { "experiment" },
            experiment.profile.name(),
            corpus.len(),
            experiment.seeds(),
            folder.root().display()
        ));
        for skipped in skipped_models {
            progress.message(&format!("{} left out: {}", skipped.model, skipped.reason));
        }
        let models = experiment.model_keys();
        let synergies = synergies(experiment, &folder, &corpus, &source, &demos_hash, compute, progress)?;
        let (runs, schedules) = runs(experiment, &folder, &corpus, &demos_hash, &synergies.hashes);
        let of_split = |split| -> Vec<&Demonstration> { corpus.with_split(split).collect() };
        let (learned, unlearned) = (of_split(Split::Learned), of_split(Split::Unlearned));
        let train_set = TrainingSet::new(&sequences(&corpus, &learned), 100.0, None)?;
        let validation = match unlearned.is_empty() {
            true => None,
            false => Some(TrainingSet::new(&sequences(&corpus, &unlearned), 100.0, None)?),
        };
        Ok(Prepared {
            folder,
            profile: experiment.profile,
            seeds: experiment.seeds(),
            targets: experiment.targets(),
            paper_task: experiment.paper_task,
            models,
            skipped_models: skipped_models.clone(),
            corpus,
            source,
            table3: synergies.table3,
            synergy_seconds: synergies.seconds,
            runs,
            schedules,
            train_set,
            validation,
            started,
            force: experiment.force,
            _lock: lock,
        })
    }
}

/// The synergies of the proposed models the experiment trains (one model per set),
/// cached or extracted.
fn synergies(
    experiment: &Experiment,
    folder: &RunFolder,
    corpus: &Corpus,
    source: &str,
    demos_hash: &str,
    compute: bool,
    progress: &dyn Progress,
) -> Result<SynergyStage> {
    let mut stage = SynergyStage { table3: BTreeMap::new(), seconds: 0.0, hashes: BTreeMap::new() };
    for set in experiment.model_keys().iter().filter_map(|m| m.synergies()) {
        let options = ExtractOptions { restarts: experiment.synergy_restarts, ..ExtractOptions::new(set.n, set.k, 0) };
        let hash = Hash::new().bytes(demos_hash.as_bytes()).json(&options).hex();
        let cached = read_stage_checked::<Table3Json>(&folder.synergy_stage(set), &hash, progress)
            .filter(|_| folder.synergy_file(set).exists());
        let record = match cached {
            Some(r) => {
                progress.message(&format!("synergies {set}: cached"));
                r
            }
            None if !compute => {
                return Err(Error::MissingSynergies { folder: folder.root().to_path_buf(), key: set.to_string() })
            }
            None => synergy_stage(corpus, source, &options, folder, set, hash.clone(), progress)?,
        };
        stage.seconds += record.seconds;
        stage.hashes.insert(set, hash);
        stage.table3.insert(set.to_string(), record.result);
    }
    Ok(stage)
}

/// Every training of the experiment (model by model, seeds in order) and each model's schedule.
fn runs(
    experiment: &Experiment,
    folder: &RunFolder,
    corpus: &Corpus,
    demos_hash: &str,
    synergy_hashes: &BTreeMap<SynergySet, String>,
) -> (Vec<Run>, BTreeMap<String, TrainConfig>) {
    let mut runs = Vec::new();
    let mut schedules = BTreeMap::new();
    for model in experiment.model_keys() {
        let set = model.synergies().unwrap_or(SynergySet { n: 0, k: 0 });
        // The task signal's width is the corpus's (the paper's words: 3).
        let profile_config = experiment.profile.model_config(model.kind(), set.n, set.k);
        let config = ModelConfig { task: corpus.task_width(), m: corpus.dims(), ..profile_config };
        let synergy_file: Option<PathBuf> = model.synergies().map(|set| folder.synergy_file(set));
        let reachable = model.synergies().is_some() && experiment.targets() == ProposedTargets::Reachable;
        for seed in 0..experiment.seeds() as u64 {
            let schedule = TrainConfig { seed, ..experiment.schedule(model.kind()) };
            let upstream = model.synergies().map(|set| synergy_hashes[&set].clone()).unwrap_or_default();
            let mut hash =
                Hash::new().bytes(demos_hash.as_bytes()).bytes(upstream.as_bytes()).json(&config).json(&schedule);
            if reachable {
                hash = hash.bytes(b"reachable targets");
            }
            let (dir, hash) = (folder.run(model, seed), hash.hex());
            let (config, synergy_file) = (config.clone(), synergy_file.clone());
            runs.push(Run { model, seed, dir, hash, config, schedule, synergy_file, reachable });
        }
        schedules.insert(model.to_string(), experiment.schedule(model.kind()));
    }
    (runs, schedules)
}

/// Extracts one (N, K)'s synergies and writes them, their stage record and Fig. 8.
fn synergy_stage(
    corpus: &Corpus,
    source: &str,
    options: &ExtractOptions,
    folder: &RunFolder,
    set: SynergySet,
    hash: String,
    progress: &dyn Progress,
) -> Result<StageRecord<Table3Json>> {
    let started = Instant::now();
    let mut fitted = fit(corpus, source, options, progress)?;
    fitted.metadata.best_activity = Some(best_activity(corpus, &fitted.synergies)?.0);
    write_synergies(&folder.synergy_file(set), &fitted.synergies, &fitted.metadata)?;
    let t = &fitted.table3;
    let (used, still_random) = used_and_random(&fitted.metadata.usage);
    let entry = Table3Json {
        learned: MeanSd { mean: t.learned_paper.mean, sd: t.learned_paper.sd },
        unlearned: MeanSd { mean: t.unlearned_paper.mean, sd: t.unlearned_paper.sd },
        iterations: fitted.metadata.iterations,
        seconds: fitted.metadata.seconds,
        algorithm: fitted.metadata.algorithm.to_string(),
        used,
        still_random,
        seed: fitted.metadata.seed,
        restarts: fitted.metadata.restarts.len(),
        best_activity: fitted.metadata.best_activity.clone(),
    };
    let record = StageRecord { hash, seconds: started.elapsed().as_secs_f64(), result: entry };
    write_json(&folder.synergy_stage(set), &record)?;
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
    let title = format!("Fig. 8 analogue: synergies {set} and their activities");
    let figure = SynergyFigure { synergies: &fitted.synergies, rasters, title };
    figures::save(&figure, &folder.figures().join(format!("fig8-synergies-{set}.png")))?;
    let r = &record.result;
    progress.message(&format!(
        "synergies {set} ({}, seed {} kept of {} restarts): R2 learned {:.3}, unlearned {:.3} ({} iterations, {:.1} s); {} of {} synergies used, {} still random",
        r.algorithm, r.seed, r.restarts, r.learned.mean, r.unlearned.mean, r.iterations, record.seconds, r.used, options.n, r.still_random
    ));
    Ok(record)
}
