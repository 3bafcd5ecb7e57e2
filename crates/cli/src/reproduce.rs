//! `tvsyn reproduce-paper` (and `cargo xtask reproduce-paper`): the paper's experiment
//! end to end, `tvsyn_experiment` driven from flags, with progress bars and Ctrl-C; or
//! its trainings as Slurm jobs (`crate::slurm`).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use tvsyn_experiment::{tables_markdown, Cancel, FolderState, Threads, Trained};
use tvsyn_run::{Experiment, ModelKey, Profile, ProposedTargets, ScheduleChanges};

use crate::named;
use crate::progress::Bars;

#[derive(Args, Debug)]
pub struct ReproduceArgs {
    #[arg(long, value_parser = named(&Profile::ALL, Profile::name), default_value = "quick")]
    pub profile: Profile,
    /// Demonstrations (either form); the committed synthetic corpus by default.
    #[arg(long, value_name = "PATH", default_value = "datasets/jqk-synthetic")]
    pub demos: PathBuf,
    /// Training seeds per model (each model is trained once per seed); the profile's
    /// default when omitted (smoke 2, regression 1, quick 3, long 3, paper 1). Seeds
    /// 0..SEEDS; another count over a folder continues its run (only the new seeds train).
    #[arg(long)]
    pub seeds: Option<usize>,
    /// Synergy extractions per (N, K), from seeds 0, 1, ...; the one kept writes the learned
    /// demonstrations closest in position. 1, the paper's single extraction, by default:
    /// 8 raised N3 K80 and lowered N4 K25 (docs/synergies.md, "Restarts").
    #[arg(long, default_value_t = tvsyn_run::DEFAULT_RESTARTS)]
    pub synergy_restarts: u64,
    /// What the proposed models are trained to write: `reachable`, the learned
    /// demonstrations projected onto what each model's synergies can write (the words the
    /// best non-negative activity through its fixed decoder writes; docs/synergies.md, "What
    /// the synergies can write"), or the `demonstrations` themselves, as the paper trains.
    /// Validation, evaluation and the baselines always use the demonstrations. Default:
    /// the paper profile's are the demonstrations, every other profile's reachable.
    #[arg(long, value_parser = named(&ProposedTargets::ALL, ProposedTargets::name))]
    pub proposed_targets: Option<ProposedTargets>,
    /// The models to train, by their keys in report.json, comma-separated (e.g.
    /// `proposed_N4_K25,baseline_a,baseline_b`) [default: all five of Table 4];
    /// `proposed_N<n>_K<k>` is the proposed model on N synergies of K samples of one's own
    /// choice (e.g. `proposed_N8_K15`). A proposed model's synergies span K samples: leave
    /// out those whose K a corpus's shortest demonstration does not reach.
    #[arg(long, value_delimiter = ',', value_name = "MODEL,...")]
    pub models: Option<Vec<ModelKey>>,
    /// Train every model for this many epochs instead of the profile's.
    #[arg(long)]
    pub epochs: Option<usize>,
    /// Leave the padding of shorter training sequences out of the loss (the paper pads
    /// every sequence to the longest with its last position and keeps it in).
    #[arg(long)]
    pub mask_padding: bool,
    /// Evaluate each training's last-epoch weights (the authors' implementation) instead
    /// of the lowest-loss ones the profile keeps.
    #[arg(long)]
    pub keep_last_epoch: bool,
    /// Output folder [default: results/<profile>].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Use a folder that holds another run's results: its contents are deleted first.
    #[arg(long)]
    pub force: bool,
    /// Trainings run side by side: by default one per core this process may use (its
    /// CPU affinity and cgroup quota). The cores are divided among the trainings running
    /// (one each while as many run as there are cores, those left over to the longest
    /// trainings; all of them for the last one), unless TVSYN_THREADS fixes the threads per training. Results do not depend on either.
    #[arg(long)]
    pub jobs: Option<usize>,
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
    pub only_model: Option<ModelKey>,
    /// The seed of --only-model (a job array's task id).
    #[arg(long, value_name = "SEED", requires = "only_model", hide_short_help = true)]
    pub only_seed: Option<u64>,
    /// The experiment as JSON (what a Slurm job runs: the submitting command writes it to
    /// `<out>/slurm/experiment.json`), instead of the flags above.
    #[arg(long, value_name = "FILE", hide_short_help = true)]
    pub experiment_file: Option<PathBuf>,
    /// The general experiment (`tvsyn experiment`), not the paper's task.
    #[arg(skip)]
    pub general: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Executor {
    Local,
    Slurm,
}

impl ReproduceArgs {
    /// The experiment of `--experiment-file`, or of the flags.
    pub fn experiment(&self) -> Result<Experiment> {
        if let Some(file) = &self.experiment_file {
            let bytes = std::fs::read(file).with_context(|| format!("reading {}", file.display()))?;
            return serde_json::from_slice(&bytes).with_context(|| format!("{}: not an experiment", file.display()));
        }
        Ok(Experiment {
            profile: self.profile,
            demos: self.demos.clone(),
            seeds: self.seeds,
            synergy_restarts: self.synergy_restarts,
            proposed_targets: self.proposed_targets,
            out: self.out.clone(),
            force: self.force,
            paper_task: !self.general,
            models: self.models.clone(),
            schedule_changes: ScheduleChanges {
                epochs: self.epochs,
                mask_padding: self.mask_padding,
                keep_last_epoch: self.keep_last_epoch,
            },
        })
    }
}

pub fn run(args: ReproduceArgs) -> Result<()> {
    let experiment = args.experiment()?;
    let out = experiment.out();
    let progress = Bars::new();
    let cancel = Cancel::new(crate::stop_flag());
    if let Some((model, seed)) = args.only_model.zip(args.only_seed) {
        // The job's own cores (Slurm's allocation, or every core).
        let cores = std::env::var("SLURM_CPUS_PER_TASK").ok().and_then(|c| c.parse().ok());
        let started = Instant::now();
        match tvsyn_experiment::train_job(&experiment, (model, seed), cores, &progress, cancel)? {
            Trained::AlreadyDone => println!("{model} seed {seed}: already done"),
            Trained::Now => {
                println!("{model} seed {seed}: trained and evaluated in {:.0} s", started.elapsed().as_secs_f64())
            }
            Trained::Stopped { dir } => return crate::slurm::after_stop(&dir), // stopped by a signal
        }
        return Ok(());
    }
    if args.executor == Executor::Slurm && args.force {
        // The jobs of the run the folder holds would write into the new one.
        let corpus = tvsyn_experiment::load_corpus(&experiment)?;
        if matches!(tvsyn_experiment::folder_state(&experiment, &corpus), FolderState::Other(_)) {
            crate::slurm::cancel_previous(&out);
        }
    }
    let prepared = tvsyn_experiment::prepare(&experiment, &progress)?;
    if args.executor == Executor::Slurm {
        // A stop asked for while the synergies were fitted: nothing is submitted.
        if cancel.is_cancelled() {
            return Err(tvsyn_experiment::Error::Stopped.into());
        }
        let trainings = prepared.trainings();
        // The folder's lock goes with the preparation: the report job takes it.
        drop(prepared);
        return crate::slurm::run(&args.slurm, &experiment, &trainings);
    }
    let threads = Threads::from_env(args.jobs);
    prepared.train_all(&threads, &progress, cancel)?;
    let report = prepared.report(&threads, &progress, cancel)?;
    println!("{}", tables_markdown(&report));
    println!("wrote {0}/report.md, {0}/report.json and {0}/figures/", out.display());
    Ok(())
}
