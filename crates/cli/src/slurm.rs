//! `reproduce-paper --executor slurm`: the flags of `tvsyn-slurm`, which submits the
//! pipeline's trainings as Slurm jobs and watches them.

use std::path::Path;

use anyhow::{Context, Result};
use clap::Args;
use tvsyn_experiment::Training;
use tvsyn_run::Experiment;
use tvsyn_slurm::{SlurmOptions, Submitted};

use crate::progress::Bars;

/// The Slurm options of `--executor slurm` (ignored by the local executor).
#[derive(Args, Debug, Clone)]
pub struct SlurmArgs {
    /// sbatch --partition for every job.
    #[arg(long, value_name = "NAME")]
    pub partition: Option<String>,
    /// sbatch --account for every job.
    #[arg(long, value_name = "NAME")]
    pub account: Option<String>,
    /// sbatch --time of a training job (e.g. 6:00:00; docs/cluster.md has the times
    /// measured per model). Jobs get SIGUSR1 --signal-seconds before it, save a
    /// checkpoint and requeue themselves.
    #[arg(long, value_name = "TIME")]
    pub time: Option<String>,
    /// Cores per training job (a training's threads; one is the most efficient per core).
    #[arg(long, default_value_t = 1, value_name = "N")]
    pub cpus_per_task: usize,
    /// How long before the time limit the warning signal comes.
    #[arg(long, default_value_t = 120, value_name = "SECONDS")]
    pub signal_seconds: u64,
    /// Another sbatch argument for every job (repeatable), e.g. --sbatch-arg=--mem=4G.
    #[arg(long, value_name = "ARG", allow_hyphen_values = true)]
    pub sbatch_arg: Vec<String>,
    /// Submit and return; `reproduce-paper --out DIR` (same options) later collects
    /// the report once the jobs are done (or resubmits what is missing with --executor slurm).
    #[arg(long)]
    pub detach: bool,
}

impl SlurmArgs {
    fn options(&self) -> SlurmOptions {
        let SlurmArgs { partition, account, time, cpus_per_task, signal_seconds, sbatch_arg, detach } = self.clone();
        SlurmOptions { partition, account, time, cpus_per_task, signal_seconds, sbatch_args: sbatch_arg, detach }
    }
}

/// Cancels the jobs of the run a folder holds, before `--force` empties it.
pub fn cancel_previous(out: &Path) {
    let ids = tvsyn_slurm::cancel_previous(out);
    if !ids.is_empty() {
        println!("--force: cancelled this folder's earlier jobs {}", ids.join(", "));
    }
}

/// Submits what is missing and watches the jobs until the report is written.
pub fn run(args: &SlurmArgs, experiment: &Experiment, trainings: &[Training]) -> Result<()> {
    let program = std::env::current_exe().context("finding the tvsyn binary")?;
    let stop = crate::stop_flag();
    match tvsyn_slurm::submit(&args.options(), experiment, trainings, &program, &Bars::new(), stop)? {
        Submitted::Detached => println!(
            "detached; when the jobs are done, `tvsyn reproduce-paper --out {}` (same options) prints the report",
            experiment.out().display()
        ),
        Submitted::Report { report, seconds } => {
            println!("{}", tvsyn_experiment::tables_markdown(&report));
            println!(
                "all jobs done in {seconds:.0} s; wrote {out}/report.md, {out}/report.json and {out}/figures/",
                out = experiment.out().display()
            );
        }
    }
    Ok(())
}

/// A training job stopped by a signal: requeued on the time-limit warning, else an error.
pub fn after_stop(run_dir: &Path) -> Result<()> {
    let warned = crate::stop_signal() == Some(libc::SIGUSR1);
    Ok(tvsyn_slurm::after_stop(run_dir, warned, &Bars::new())?)
}
