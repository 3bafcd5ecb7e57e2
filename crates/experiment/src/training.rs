//! The training stage: every (model, seed) trained or resumed from its checkpoint, side
//! by side on the machine's cores, then generated from every demonstration's start and
//! scored (the run's `stage.json`).

use std::collections::hash_map::Entry;
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::Mutex;
use std::time::Instant;

use tvsyn_demos::files::mcap_corpus;
use tvsyn_demos::similarity::TopTwoRule;
use tvsyn_demos::{Corpus, Demonstration, Split};
use tvsyn_files::write_json;
use tvsyn_policy::{train, Model, ModelConfig, ThreadBudget, TrainConfig, TrainState, TrainingSet};
use tvsyn_run::report::Evaluation;
use tvsyn_run::{ModelKey, RunDir, StageRecord};

use crate::card::{load_policy, LoadedPolicy, PolicyCard, DEFAULT_UNITS};
use crate::claim::{read_stage, read_stage_checked, take_lock};
use crate::extraction::reachable_words;
use crate::generation::{generate_from_every_start, sequences};
use crate::policy_training::{new_policy, read_decoder};
use crate::synergy_file::read_synergies;
use crate::{Cancel, Error, Prepared, Progress, Result, Task};

/// How the trainings share the machine: `jobs` run side by side, and the `cores` are
/// divided among those running (one each while as many run as there are cores, those
/// left over to the longest; all of them for the last one), unless `per_training` fixes
/// the threads of each. Results do not depend on any of it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Threads {
    pub jobs: usize,
    pub cores: usize,
    pub per_training: Option<usize>,
}

impl Threads {
    /// Every core this process may use (`available_parallelism`: its CPU affinity and
    /// cgroup quota), one training side by side per core. Trainings are independent and a
    /// batch-4 step gains less from a second thread (1.5 to 1.8 times as fast:
    /// docs/notes/2026-12-22-two-threads-and-cores.md) than a second training does, so
    /// cores go to trainings first, and to the threads of those running once fewer remain.
    pub fn all_cores() -> Self {
        Threads::on(std::thread::available_parallelism().map_or(1, |n| n.get()))
    }

    /// One training side by side per core of `cores`.
    pub fn on(cores: usize) -> Self {
        Threads { jobs: cores, cores, per_training: None }
    }

    /// `jobs` trainings side by side ([`Threads::all_cores`]'s one per core where `None`),
    /// unless the environment's `TVSYN_THREADS` fixes the threads per training.
    pub fn from_env(jobs: Option<usize>) -> Self {
        let per_training = std::env::var("TVSYN_THREADS").ok().and_then(|v| v.parse().ok()).map(|n: usize| n.max(1));
        let all = Threads::all_cores();
        Threads { jobs: jobs.unwrap_or(all.jobs), per_training, ..all }
    }
}

/// One training of one model with one seed.
pub(crate) struct Run {
    pub(crate) model: ModelKey,
    pub(crate) seed: u64,
    pub(crate) dir: RunDir,
    pub(crate) hash: String,
    pub(crate) config: ModelConfig,
    pub(crate) schedule: TrainConfig,
    pub(crate) synergy_file: Option<PathBuf>,
    /// Reachable targets (proposed models only): trained on its synergies' best words.
    pub(crate) reachable: bool,
}

impl Run {
    pub(crate) fn done(&self) -> bool {
        read_stage::<Evaluation>(&self.dir.stage(), &self.hash).is_some()
    }

    fn name(&self) -> String {
        format!("{} seed {}", self.model, self.seed)
    }
}

/// A training of the experiment, as a scheduler sees it.
#[derive(Clone, Debug)]
pub struct Training {
    pub model: ModelKey,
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

impl Prepared {
    /// Every training of the experiment (model by model, seeds in order).
    pub fn trainings(&self) -> Vec<Training> {
        let training = |r: &Run| Training {
            model: r.model,
            seed: r.seed,
            dir: r.dir.dir().to_path_buf(),
            epochs: r.schedule.epochs,
            done: r.done(),
        };
        self.runs.iter().map(training).collect()
    }

    /// Trains and evaluates one model with one seed on the calling thread with
    /// `budget`'s threads (what one job of a cluster runs).
    pub fn train_one(
        &self,
        model: ModelKey,
        seed: u64,
        budget: &ThreadBudget,
        progress: &dyn Progress,
        cancel: Cancel,
    ) -> Result<Trained> {
        let run = self
            .runs
            .iter()
            .find(|r| r.model == model && r.seed == seed)
            .ok_or_else(|| Error::UnknownTraining { model: model.to_string(), seed, seeds: self.seeds })?;
        if run.done() {
            return Ok(Trained::AlreadyDone);
        }
        let (epochs, threads) = (run.schedule.epochs, budget.get());
        progress.message(&format!("training {model} seed {seed}: {epochs} epochs, {threads} thread(s)"));
        let reachable_set = reachable_training_set(run, &self.corpus)?;
        let set = reachable_set.as_ref().unwrap_or(&self.train_set);
        let task = progress.task(&run.name(), Some(epochs as u64));
        budget.enter(|| self.train_and_evaluate(run, set, cancel, &*task, progress))?;
        Ok(if run.done() { Trained::Now } else { Trained::Stopped { dir: run.dir.dir().to_path_buf() } })
    }

    /// Trains and evaluates every training not done yet, `threads.jobs` at a time,
    /// longest first. Fails with [`Error::Stopped`] when cancelled (checkpoints saved),
    /// with [`Error::TrainingsFailed`] when any failed (after the others ran).
    pub fn train_all(&self, threads: &Threads, progress: &dyn Progress, cancel: Cancel) -> Result<()> {
        if threads.jobs == 0 {
            return Err(Error::Zero { what: "trainings side by side" });
        }
        let training_started = Instant::now();
        let mut pending: Vec<&Run> = self.runs.iter().filter(|r| !r.done()).collect();
        // One reachable training set per proposed model (its synergies), for the runs to do.
        let mut reachable_sets: HashMap<ModelKey, TrainingSet> = HashMap::new();
        for run in &pending {
            if let Entry::Vacant(slot) = reachable_sets.entry(run.model) {
                if let Some(set) = reachable_training_set(run, &self.corpus)? {
                    slot.insert(set);
                }
            }
        }
        // Longest first (baseline-B's 3 layers cost about three of the others), so the other
        // core fills up with the short ones and neither idles at the end.
        pending.sort_by_key(|r| std::cmp::Reverse(r.config.layers * r.schedule.epochs));
        let (to_do, all, jobs) = (pending.len(), self.runs.len(), threads.jobs);
        progress.message(&format!("training: {to_do} of {all} runs to do, {jobs} at a time"));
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
                    let task = progress.task(&run.name(), Some(run.schedule.epochs as u64));
                    let set = reachable_sets.get(&run.model).unwrap_or(&self.train_set);
                    let result = share.budget.enter(|| self.train_and_evaluate(run, set, cancel, &*task, progress));
                    drop(task);
                    match result {
                        Ok(()) => {
                            let mut done = finished.lock().expect("not poisoned");
                            *done += 1;
                            overall.set(*done, "");
                        }
                        Err(e) => failures.lock().expect("not poisoned").push((run.name(), e)),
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
        let _lock = take_lock(&run.dir.lock(), &format!("training {}", run.name()), self.force, progress)?;
        tvsyn_files::remove_temporaries(run.dir.dir())?;
        // An evaluation that does not parse is said so and made again (the training resumes
        // from its checkpoint, done or not).
        read_stage_checked::<Evaluation>(&run.dir.stage(), &run.hash, progress);
        let decoder = run.synergy_file.as_deref().map(read_decoder).transpose()?;
        let (model, adam, state, card) = match resumable(run, progress)? {
            Some(loaded) => {
                progress.message(&format!("{}: resuming from epoch {}", run.name(), loaded.state.epochs_done));
                let card =
                    PolicyCard::new(&self.corpus, &self.source, &run.config, decoder.map(|d| d.1), DEFAULT_UNITS)?;
                (loaded.model, Some(loaded.resume), loaded.state, card)
            }
            None => {
                empty_folder(run)?;
                let (model, card) =
                    new_policy(&self.corpus, &self.source, &run.config, decoder, run.seed, DEFAULT_UNITS)?;
                (model, None, TrainState::default(), card)
            }
        };
        task.set(state.epochs_done as u64, "");
        let validation = self.validation.as_ref();
        let (schedule, card_json) = (&run.schedule, card.to_json());
        let on_epoch = |r: &tvsyn_policy::EpochRecord| task.set(r.epoch as u64, &format!("loss {:.3}", r.loss));
        let state = train(
            &model,
            adam,
            train_set,
            validation,
            schedule,
            state,
            run.dir.dir(),
            &card_json,
            cancel.flag(),
            on_epoch,
        )?;
        if state.epochs_done < run.schedule.epochs || cancel.is_cancelled() {
            return Ok(()); // stopped: resumed (or evaluated) next time
        }
        self.evaluate(run, &model, &card, &state)
    }

    /// Generates from every demonstration's start, scores the words and writes the run's
    /// evaluation.
    fn evaluate(&self, run: &Run, model: &Model, card: &PolicyCard, state: &TrainState) -> Result<()> {
        let corpus = &self.corpus;
        let training_seconds = state.history.last().map_or(0.0, |r| r.seconds);
        let evaluation_started = Instant::now();
        let generated = generate_from_every_start(model, card, corpus)?;
        mcap_corpus::write_corpus(&generated, &run.dir.generated())?;
        let outcomes = tvsyn_eval::score(&generated, corpus);
        let last = state.history.last();
        let evaluation = Evaluation {
            at_least_one: tvsyn_eval::success_rates(&outcomes, TopTwoRule::AtLeastOne),
            both: tvsyn_eval::success_rates(&outcomes, TopTwoRule::Both),
            confusion: tvsyn_eval::confusion(&outcomes, &corpus.pattern_set()),
            final_loss: last.map_or(f64::NAN, |r| r.loss),
            final_validation_loss: last.and_then(|r| r.validation_loss),
            kept: state.kept,
            training_seconds,
            parameters: model.parameter_count(),
            lengths: Some(tvsyn_eval::by_length(&outcomes)),
        };
        // Training time as the run's history has it (resumed runs included), plus this evaluation.
        let seconds = training_seconds + evaluation_started.elapsed().as_secs_f64();
        Ok(write_json(&run.dir.stage(), &StageRecord { hash: run.hash.clone(), seconds, result: evaluation })?)
    }
}

/// The run's checkpoint, when it is of this run's inputs and this format (an older
/// format's is said so and trained again).
fn resumable(run: &Run, progress: &dyn Progress) -> Result<Option<LoadedPolicy>> {
    let same_inputs = std::fs::read_to_string(run.dir.hash()).is_ok_and(|h| h.trim() == run.hash);
    if !(run.dir.checkpoint().exists() && same_inputs) {
        return Ok(None);
    }
    match load_policy(run.dir.dir()) {
        Ok(loaded) => Ok(Some(loaded)),
        Err(Error::Policy(tvsyn_policy::Error::OldCheckpoint { format, .. })) => {
            let name = run.name();
            progress.message(&format!("{name}: its checkpoint is of an older format ({format}): training it again"));
            Ok(None)
        }
        Err(e) => Err(e),
    }
}

/// Empties a run folder for a new model and records the run's inputs' hash.
fn empty_folder(run: &Run) -> Result<()> {
    let dir = run.dir.dir();
    if dir.exists() {
        std::fs::remove_dir_all(dir).map_err(Error::io(dir))?;
    }
    std::fs::create_dir_all(dir).map_err(Error::io(dir))?;
    Ok(tvsyn_files::write_bytes(&run.dir.hash(), run.hash.as_bytes())?)
}

/// Divides the cores among the trainings running: each training that starts or ends
/// sets every running training's budget to its share of the cores (the team spins while it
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

    /// cores / trainings each, and the cores left over one each to the trainings that
    /// started first: the longest, as they start longest first.
    fn rebalance(&self, running: &[ThreadBudget]) {
        if self.threads.per_training.is_none() {
            let trainings = running.len().max(1);
            let (each, left_over) = (self.threads.cores / trainings, self.threads.cores % trainings);
            for (i, budget) in running.iter().enumerate() {
                budget.set(each + usize::from(i < left_over));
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_core_runs_a_training_and_the_spare_ones_go_to_those_running() {
        for cores in [1, 2, 16, 64] {
            assert_eq!(Threads::on(cores), Threads { jobs: cores, cores, per_training: None });
        }
        let here = Threads::all_cores();
        assert_eq!((here.jobs, here.cores), (here.cores, std::thread::available_parallelism().unwrap().get()));
        // 16 cores, 15 trainings: one thread each and the spare core to the first (the
        // longest); when 3 are left, five each and the spare one to the first again.
        let share = ThreadShare::new(&Threads::on(16));
        let mut running: Vec<ThreadShareGuard> = (0..15).map(|_| share.join()).collect();
        let budgets: Vec<usize> = running.iter().map(|g| g.budget.get()).collect();
        assert_eq!(budgets, [2, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1]);
        running.truncate(3);
        let budgets: Vec<usize> = running.iter().map(|g| g.budget.get()).collect();
        assert_eq!(budgets, [6, 5, 5]);
        // 64 cores, 15 trainings: four each, the four left over to the first four.
        let share = ThreadShare::new(&Threads::on(64));
        let running: Vec<ThreadShareGuard> = (0..15).map(|_| share.join()).collect();
        assert_eq!(running.iter().map(|g| g.budget.get()).sum::<usize>(), 64);
        assert_eq!(running.iter().filter(|g| g.budget.get() == 5).count(), 4);
    }
}
