//! An experiment's trainings as Slurm jobs (`reproduce-paper --executor slurm`).
//!
//! The caller prepares the run folder as the local executor does (the identity, the
//! synergies) and hands over its [`Training`]s. [`submit`] writes the experiment as JSON
//! (`RunFolder::experiment_json`), then one job script per model into `<out>/slurm/` (its
//! seeds a job array; each task runs `PROGRAM reproduce-paper --experiment-file F
//! --only-model M --only-seed S`, which trains and evaluates that one run) and one report
//! job that depends on them (`afterok`) and runs the same experiment with the local
//! executor: every stage is then cached and it only writes the arm's trials and the
//! report. [`submit`] then watches the jobs (`squeue`) until the report is written, unless
//! the options detach.
//!
//! Idempotent: a resubmission skips the runs that are done (their `stage.json`), keeps
//! the jobs of this folder that are still queued or running (`slurm/jobs.json`), and a
//! resubmitted training resumes from its checkpoint. Preemptible: the jobs ask for
//! SIGUSR1 before their time limit (`--signal`); a training that receives it saves a
//! checkpoint after its epoch and requeues itself ([`after_stop`]); SIGTERM (`scancel`)
//! saves and ends.
//!
//! Boundary: Slurm's commands (sbatch, squeue, scancel, scontrol) and the folder's record
//! of its jobs; the trainings themselves are `tvsyn-experiment`'s, the paths `tvsyn-run`'s.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant, SystemTime};

use tvsyn_experiment::{Progress, Report, Training};
use tvsyn_files::write_json;
use tvsyn_run::folder::REPORT_JOB;
use tvsyn_run::{Experiment, RunFolder, SubmittedJob};

#[cfg(test)]
mod tests;

/// Why a submission, a watch or a requeue failed.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A Slurm command that could not be started.
    #[error("running {program} (is Slurm installed and on PATH?): {source}")]
    NotRunnable {
        program: &'static str,
        #[source]
        source: std::io::Error,
    },
    /// A Slurm command that ran and failed.
    #[error("{command} failed: {message}")]
    Failed { command: String, message: String },
    /// Jobs that ended without their work done, with their logs' tails.
    #[error("{0}")]
    Jobs(String),
    /// The controller stopped answering: the jobs keep running.
    #[error("the watch ends; the jobs keep running: {0}")]
    WatchEnded(Box<Error>),
    /// Asked to stop while watching.
    #[error("stopped watching; the jobs keep running (their ids in {})", .0.display())]
    StoppedWatching(PathBuf),
    /// A training stopped by a signal other than the time-limit warning.
    #[error("stopped; the checkpoint in {} is saved: the same command resumes it", .0.display())]
    Stopped(PathBuf),
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: {source}", path.display())]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error(transparent)]
    File(#[from] tvsyn_files::Error),
}

pub type Result<T> = std::result::Result<T, Error>;

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
    move |source| Error::Io { path: path.to_path_buf(), source }
}

/// What every job asks of Slurm.
#[derive(Clone, Debug, Default)]
pub struct SlurmOptions {
    /// sbatch `--partition` for every job.
    pub partition: Option<String>,
    /// sbatch `--account` for every job.
    pub account: Option<String>,
    /// sbatch `--time` of a training job.
    pub time: Option<String>,
    /// Cores per training job (a training's threads).
    pub cpus_per_task: usize,
    /// How long before the time limit the warning signal comes.
    pub signal_seconds: u64,
    /// Further sbatch arguments for every job.
    pub sbatch_args: Vec<String>,
    /// Submit and return without watching.
    pub detach: bool,
}

/// How a submission ended.
#[derive(Debug)]
pub enum Submitted {
    /// Submitted and left to run; the same command later collects the report.
    Detached,
    /// The report job wrote this report, `seconds` after the watch began.
    Report { report: Box<Report>, seconds: f64 },
}

/// Job states in which Slurm will still run the job (or is running it).
fn is_active(state: &str) -> bool {
    matches!(
        state,
        "PENDING"
            | "RUNNING"
            | "REQUEUED"
            | "REQUEUE_HOLD"
            | "REQUEUE_FED"
            | "CONFIGURING"
            | "COMPLETING"
            | "SUSPENDED"
            | "RESIZING"
            | "STOPPED"
            | "SIGNALING"
            | "STAGE_OUT"
    )
}

/// Runs a Slurm command, its output captured.
fn output(program: &'static str, args: &[String]) -> Result<std::process::Output> {
    Command::new(program).args(args).output().map_err(|source| Error::NotRunnable { program, source })
}

/// Runs a Slurm command whose outcome only matters to the user's eyes.
fn best_effort(program: &str, args: &[&str]) -> bool {
    Command::new(program).args(args).status().is_ok_and(|s| s.success())
}

/// `squeue`'s state of each job and array task it still knows ("123" and "123_4").
fn job_states(ids: &[String]) -> Result<BTreeMap<String, String>> {
    let mut states = BTreeMap::new();
    if ids.is_empty() {
        return Ok(states);
    }
    let args = ["--noheader", "--array", "--states=all", "--format=%i|%T", "--jobs"].map(String::from);
    let output = output("squeue", &[&args[..], &[ids.join(",")]].concat())?;
    // squeue fails when it knows none of the ids any more (finished jobs age out); any
    // other failure (the controller not answering) must not read as "no jobs": a
    // resubmission would then start a second writer of a running training.
    if !output.status.success() {
        let stderr = String::from_utf8_lossy(&output.stderr);
        if !stderr.contains("Invalid job id") {
            let message = format!("{}: {}", output.status, stderr.trim());
            return Err(Error::Failed { command: "squeue".into(), message });
        }
    }
    for line in String::from_utf8_lossy(&output.stdout).lines() {
        if let Some((id, state)) = line.trim().split_once('|') {
            states.insert(id.to_string(), state.to_string());
        }
    }
    Ok(states)
}

/// The state of `seed`'s task of job `id` (or of the whole job when it is no array).
fn task_state<'a>(states: &'a BTreeMap<String, String>, id: &str, seed: Option<u64>) -> Option<&'a str> {
    let task = seed.map(|s| format!("{id}_{s}"));
    task.as_ref().and_then(|t| states.get(t)).or_else(|| states.get(id)).map(String::as_str)
}

fn shell_quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', r"'\''"))
}

/// The command every job runs: the experiment `file` holds, by `program`'s subcommand
/// for it, quoted.
fn pipeline_command(program: &Path, experiment: &Experiment, file: &Path) -> String {
    let subcommand = if experiment.paper_task { "reproduce-paper" } else { "experiment" };
    let (exe, file) = (shell_quote(&program.display().to_string()), shell_quote(&file.display().to_string()));
    format!("{exe} {subcommand} --experiment-file {file}")
}

/// The experiment as every job runs it: the seeds, targets and folder fixed (a job never
/// falls back to a default another version might change), never forcing.
fn job_experiment(experiment: &Experiment, out: &Path) -> Experiment {
    Experiment {
        seeds: Some(experiment.seeds()),
        proposed_targets: Some(experiment.targets()),
        out: Some(out.to_path_buf()),
        force: false,
        ..experiment.clone()
    }
}

/// A job script: the `#SBATCH` header, then `exec` of the command from `cwd`, so the
/// job's signals reach tvsyn itself.
fn job_script(name: &str, header: &[String], cwd: &Path, command: &str) -> String {
    let mut s = format!("#!/bin/bash\n# Written by `tvsyn reproduce-paper --executor slurm`; sbatch it again to rerun.\n#SBATCH --job-name=tvsyn-{name}\n");
    for h in header {
        s += &format!("#SBATCH {h}\n");
    }
    s += &format!("set -e\ncd {}\nexec {command}\n", shell_quote(&cwd.display().to_string()));
    s
}

fn sbatch(script: &Path, dependency: Option<String>) -> Result<String> {
    let mut args = vec!["--parsable".to_string()];
    args.extend(dependency.map(|d| format!("--dependency={d}")));
    args.push(script.display().to_string());
    let output = output("sbatch", &args)?;
    let command = format!("sbatch {}", script.display());
    if !output.status.success() {
        let message = String::from_utf8_lossy(&output.stderr).trim().to_string();
        return Err(Error::Failed { command, message });
    }
    // --parsable prints "id" or "id;cluster".
    let text = String::from_utf8_lossy(&output.stdout);
    let id = text.trim().split(';').next().unwrap_or_default().to_string();
    if id.is_empty() {
        return Err(Error::Failed { command, message: "it printed no job id".into() });
    }
    Ok(id)
}

/// The last `n` lines of a log, or why there are none.
fn tail(path: &Path, n: usize) -> String {
    match std::fs::read_to_string(path) {
        Ok(text) => {
            let lines: Vec<&str> = text.lines().collect();
            lines[lines.len().saturating_sub(n)..].iter().map(|l| format!("    {l}\n")).collect()
        }
        Err(e) => format!("    (no log: {e})\n"),
    }
}

/// An sbatch `--output` value for the file `folder/name` followed by the Slurm pattern
/// `pattern` (`%a`: the array task): a `%` of the path itself is doubled (Slurm's literal
/// percent) and the whole is quoted, so that a path with spaces or percents names its
/// own file.
fn output_pattern(folder: &Path, name: &str, pattern: &str) -> String {
    let literal = folder.join(name).display().to_string().replace('%', "%%");
    format!("\"{}{pattern}\"", literal.replace('\\', "\\\\").replace('"', "\\\""))
}

/// Cancels the jobs a folder's `slurm/jobs.json` names (before a forced run empties it,
/// so that no old job writes into the new run); returns their ids.
pub fn cancel_previous(out: &Path) -> Vec<String> {
    let ids: Vec<String> = RunFolder::new(out).read_jobs().into_iter().map(|j| j.id).collect();
    let args: Vec<&str> = ids.iter().map(String::as_str).collect();
    if !ids.is_empty() && best_effort("scancel", &args) {
        ids
    } else {
        Vec::new()
    }
}

/// Submits what is missing of `trainings` (each job running `program`) and, unless the
/// options detach, watches the jobs until the report is written or `stop` is set.
pub fn submit(
    options: &SlurmOptions,
    experiment: &Experiment,
    trainings: &[Training],
    program: &Path,
    progress: &dyn Progress,
    stop: &AtomicBool,
) -> Result<Submitted> {
    let out = experiment.out();
    let out = std::path::absolute(&out).map_err(io(&out))?;
    let folder = RunFolder::new(&out);
    let logs = folder.job_logs();
    std::fs::create_dir_all(&logs).map_err(io(&logs))?;
    let kept = keep_running_jobs(&folder, trainings, progress)?;
    let waiting_on = |model: &str, seed: u64| kept.iter().any(|j| j.name == model && j.seeds.contains(&seed));
    let mut to_submit: BTreeMap<String, Vec<u64>> = BTreeMap::new();
    for t in trainings.iter().filter(|t| !t.done && !waiting_on(&t.model.to_string(), t.seed)) {
        to_submit.entry(t.model.to_string()).or_default().push(t.seed);
    }
    let experiment_file = folder.experiment_json();
    write_json(&experiment_file, &job_experiment(experiment, &out))?;
    let cwd = std::env::current_dir().map_err(io(Path::new(".")))?;
    let jobs =
        Jobs { folder: &folder, options, cwd: &cwd, base: pipeline_command(program, experiment, &experiment_file) };
    let mut submitted = kept.clone();
    for (model, seeds_of_model) in &to_submit {
        let job = jobs.submit_training(model, seeds_of_model)?;
        progress.message(&format!("submitted {model} seeds {seeds_of_model:?}: job {}", job.id));
        submitted.push(job);
        // Recorded at once: if a later sbatch fails, a resubmission still knows this job.
        write_json(&folder.jobs(), &submitted)?;
    }
    // Kept jobs by their tasks still to run (another of their tasks may have failed and
    // been resubmitted above), new ones as a whole.
    let mut after: Vec<String> = kept.iter().flat_map(|j| j.seeds.iter().map(|s| format!("{}_{s}", j.id))).collect();
    after.extend(submitted[kept.len()..].iter().map(|j| j.id.clone()));
    // The report's own modification time now (the file server's clock, as the report job's
    // write will be): a report is new when that changes, whatever this node's clock says.
    let report_before = report_written(&folder);
    let report = jobs.submit_report(&after)?;
    let after = if after.is_empty() { "nothing" } else { "the trainings" };
    progress.message(&format!("submitted the report: job {} (after {after})", report.id));
    let report_id = report.id.clone();
    submitted.push(report);
    write_json(&folder.jobs(), &submitted)?;
    progress.message(&format!("job scripts and logs: {}", folder.slurm().display()));
    if options.detach {
        return Ok(Submitted::Detached);
    }
    let watch = Watch { folder: &folder, trainings, submitted: &submitted, report_id: &report_id, report_before };
    watch.run(progress, stop)
}

/// The training jobs of the folder's record that Slurm will still run (their tasks of
/// seeds the run still has); an old report job and tasks of seeds the run no longer has
/// (a lower seed count) are cancelled, held tasks released.
fn keep_running_jobs(folder: &RunFolder, trainings: &[Training], progress: &dyn Progress) -> Result<Vec<SubmittedJob>> {
    let previous = folder.read_jobs();
    let previous_ids: Vec<String> = previous.iter().map(|j| j.id.clone()).collect();
    let states = job_states(&previous_ids)?;
    release_held(&previous, &states, progress);
    let mut kept: Vec<SubmittedJob> = Vec::new();
    for job in &previous {
        let active = |s: &u64| task_state(&states, &job.id, Some(*s)).is_some_and(is_active);
        let active: Vec<u64> = job.seeds.iter().copied().filter(active).collect();
        if job.name == REPORT_JOB {
            if task_state(&states, &job.id, None).is_some_and(is_active) {
                best_effort("scancel", &[&job.id]);
            }
            continue;
        }
        let wanted = |s: &u64| trainings.iter().any(|t| t.model.to_string() == job.name && t.seed == *s);
        for s in active.iter().filter(|s| !wanted(s)) {
            best_effort("scancel", &[&format!("{}_{s}", job.id)]);
        }
        let active: Vec<u64> = active.into_iter().filter(|s| wanted(s)).collect();
        if !active.is_empty() {
            kept.push(SubmittedJob { seeds: active, ..job.clone() });
        }
    }
    Ok(kept)
}

/// What every job of one submission shares.
struct Jobs<'a> {
    folder: &'a RunFolder,
    options: &'a SlurmOptions,
    cwd: &'a Path,
    /// The command the report job runs; a training job adds its model and seed.
    base: String,
}

impl Jobs<'_> {
    /// The options every job gets.
    fn common(&self) -> Vec<String> {
        let o = self.options;
        let mut common = Vec::new();
        common.extend(o.partition.iter().map(|p| format!("--partition={p}")));
        common.extend(o.account.iter().map(|a| format!("--account={a}")));
        common.extend(o.sbatch_args.iter().cloned());
        common
    }

    /// Writes and submits one model's training job, its seeds an array.
    fn submit_training(&self, model: &str, seeds: &[u64]) -> Result<SubmittedJob> {
        let (folder, o) = (self.folder, self.options);
        let mut header = vec![
            format!("--array={}", seeds.iter().map(u64::to_string).collect::<Vec<_>>().join(",")),
            format!("--cpus-per-task={}", o.cpus_per_task),
            "--ntasks=1".to_string(),
            format!("--output={}", output_pattern(&folder.job_logs(), &RunFolder::job_log_prefix(model), "%a.log")),
            "--open-mode=append".to_string(),
            "--requeue".to_string(),
            format!("--signal=B:USR1@{}", o.signal_seconds),
        ];
        header.extend(o.time.iter().map(|t| format!("--time={t}")));
        header.extend(self.common());
        let command = format!("{} --only-model {model} --only-seed \"$SLURM_ARRAY_TASK_ID\"", self.base);
        let script = folder.job_script(model);
        tvsyn_files::write_bytes(&script, job_script(model, &header, self.cwd, &command).as_bytes())?;
        let id = sbatch(&script, None)?;
        Ok(SubmittedJob { id, name: model.to_string(), seeds: seeds.to_vec(), script })
    }

    /// Writes and submits the report job, after the tasks `after`.
    fn submit_report(&self, after: &[String]) -> Result<SubmittedJob> {
        let folder = self.folder;
        let mut header = vec![
            "--cpus-per-task=2".to_string(),
            "--ntasks=1".to_string(),
            // A failed training makes the dependency unsatisfiable: end the report job rather
            // than leave it pending (a detached run has no watch to cancel it).
            "--kill-on-invalid-dep=yes".to_string(),
            format!("--output={}", output_pattern(&folder.job_logs(), &format!("{REPORT_JOB}.log"), "")),
            "--open-mode=append".to_string(),
        ];
        header.extend(self.common());
        let script = folder.job_script(REPORT_JOB);
        tvsyn_files::write_bytes(&script, job_script(REPORT_JOB, &header, self.cwd, &self.base).as_bytes())?;
        let dependency = (!after.is_empty()).then(|| format!("afterok:{}", after.join(":")));
        let id = sbatch(&script, dependency)?;
        Ok(SubmittedJob { id, name: REPORT_JOB.into(), seeds: Vec::new(), script })
    }
}

/// Releases the training tasks Slurm holds after a requeue (state REQUEUE_HOLD): held,
/// they would never run, and a watch would wait on them for ever.
fn release_held(jobs: &[SubmittedJob], states: &BTreeMap<String, String>, progress: &dyn Progress) {
    for job in jobs {
        for &s in job.seeds.iter().filter(|&&s| task_state(states, &job.id, Some(s)) == Some("REQUEUE_HOLD")) {
            let task = format!("{}_{s}", job.id);
            progress.message(&match best_effort("scontrol", &["release", &task]) {
                true => format!("released job {task}, held after its requeue"),
                false => format!("could not release job {task}, held after its requeue: `scontrol release {task}`"),
            });
        }
    }
}

/// When the folder's report.json was last modified, as its file system records it.
fn report_written(folder: &RunFolder) -> Option<SystemTime> {
    std::fs::metadata(folder.report_json()).and_then(|m| m.modified()).ok()
}

/// Whether a training's evaluation is written.
fn evaluated(t: &Training) -> bool {
    tvsyn_run::RunDir::at(&t.dir).stage().exists()
}

/// Where the training tasks stand: how many in each state, the failures (with their
/// logs' tails), whether any will still run.
struct TrainingStates<'a> {
    counts: BTreeMap<&'a str, usize>,
    failed: Vec<String>,
    running: bool,
}

/// The jobs one watch follows.
struct Watch<'a> {
    folder: &'a RunFolder,
    trainings: &'a [Training],
    submitted: &'a [SubmittedJob],
    report_id: &'a str,
    report_before: Option<SystemTime>,
}

impl Watch<'_> {
    fn training_states<'s>(&self, states: &'s BTreeMap<String, String>) -> TrainingStates<'s> {
        let mut seen = TrainingStates { counts: BTreeMap::new(), failed: Vec::new(), running: false };
        for job in self.submitted.iter().filter(|j| j.name != REPORT_JOB) {
            for &seed in &job.seeds {
                let done = |t: &Training| t.model.to_string() == job.name && t.seed == seed && evaluated(t);
                let run_done = self.trainings.iter().any(done);
                let state = task_state(states, &job.id, Some(seed));
                *seen.counts.entry(state.unwrap_or("GONE")).or_default() += 1;
                seen.running |= state.is_some_and(is_active);
                if let Some(s) = state.filter(|s| !run_done && !is_active(s) && *s != "COMPLETED") {
                    let log = self.folder.job_log(&job.name, Some(seed));
                    let (id, name, path) = (&job.id, &job.name, log.display());
                    let tail = tail(&log, 10);
                    seen.failed
                        .push(format!("job {id}_{seed} ({name} seed {seed}) ended {s}; its log {path}:\n{tail}"));
                }
            }
        }
        seen
    }

    /// Shows the trainings' progress until the report job has written the report; a
    /// failed job's log ends the watch with an error.
    fn run(&self, progress: &dyn Progress, stop: &AtomicBool) -> Result<Submitted> {
        let bar = progress.task("trainings", Some(self.trainings.len() as u64));
        let ids: Vec<String> = self.submitted.iter().map(|j| j.id.clone()).collect();
        let (started, mut answered) = (Instant::now(), Instant::now());
        let (report_id, mut done) = (self.report_id, 0);
        loop {
            let states = match job_states(&ids) {
                Ok(states) => {
                    answered = Instant::now();
                    states
                }
                // A controller that is busy or restarting does not answer for a while: retry.
                Err(e) if answered.elapsed() < Duration::from_secs(300) && !stop.load(Ordering::SeqCst) => {
                    bar.set(done as u64, &format!("{e}; retrying"));
                    std::thread::sleep(Duration::from_secs(5));
                    continue;
                }
                Err(e) => return Err(Error::WatchEnded(Box::new(e))),
            };
            release_held(self.submitted, &states, progress);
            done = self.trainings.iter().filter(|t| t.done || evaluated(t)).count();
            let TrainingStates { counts, failed, running } = self.training_states(&states);
            if !failed.is_empty() {
                best_effort("scancel", &[report_id]);
                return Err(Error::Jobs(format!(
                    "{}the report job {report_id} is cancelled; the same command resubmits what is missing (trainings resume from their checkpoints)",
                    failed.concat()
                )));
            }
            let report_state = task_state(&states, report_id, None).map(str::to_string);
            let counts: Vec<String> = counts.iter().map(|(s, n)| format!("{n} {}", s.to_lowercase())).collect();
            bar.set(done as u64, &counts.join(", "));
            let written = report_written(self.folder);
            let fresh = written.is_some() && written != self.report_before;
            match report_state.as_deref() {
                Some("COMPLETED") | None if fresh => {
                    let path = self.folder.report_json();
                    let bytes = std::fs::read(&path).map_err(io(&path))?;
                    let report = serde_json::from_slice(&bytes).map_err(|source| Error::Json { path, source })?;
                    return Ok(Submitted::Report {
                        report: Box::new(report),
                        seconds: started.elapsed().as_secs_f64(),
                    });
                }
                Some(s) if !is_active(s) && !running => {
                    let log = self.folder.job_log(REPORT_JOB, None);
                    let (path, tail) = (log.display(), tail(&log, 15));
                    return Err(Error::Jobs(format!("the report job {report_id} ended {s}; its log {path}:\n{tail}")));
                }
                None if done == self.trainings.len() && started.elapsed() > Duration::from_secs(60) => {
                    return Err(Error::Jobs(format!(
                        "the report job {report_id} is unknown to Slurm and wrote no report; resubmit to try again"
                    )));
                }
                _ => {}
            }
            if stop.load(Ordering::SeqCst) {
                return Err(Error::StoppedWatching(self.folder.jobs()));
            }
            std::thread::sleep(Duration::from_secs(2));
        }
    }
}

/// What a training job does once a signal stopped it after a checkpoint in `run_dir`: on
/// the time-limit warning (`warned`: SIGUSR1) inside a Slurm job it says so and requeues
/// itself, so it resumes from the checkpoint; otherwise (SIGTERM from `scancel`, Ctrl-C)
/// it ends with an error.
pub fn after_stop(run_dir: &Path, warned: bool, progress: &dyn Progress) -> Result<()> {
    match std::env::var("SLURM_JOB_ID") {
        Ok(id) if warned => {
            // Said before the requeue, which ends this job.
            progress.message(&format!(
                "time-limit warning: checkpoint saved in {}; requeueing job {id}",
                run_dir.display()
            ));
            let status = output("scontrol", &["requeue".to_string(), id.clone()])?.status;
            if !status.success() {
                let message = format!("{status}; resubmit to resume from the checkpoint");
                return Err(Error::Failed { command: format!("scontrol requeue {id}"), message });
            }
            Ok(())
        }
        _ => Err(Error::Stopped(run_dir.to_path_buf())),
    }
}
