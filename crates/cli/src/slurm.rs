//! `reproduce-paper --executor slurm`: the pipeline's trainings as Slurm jobs.
//!
//! The submitting command prepares the run folder as the local one does (the identity,
//! the synergies), writes the experiment as JSON (`RunFolder::experiment_json`), then one
//! job script per model into `<out>/slurm/` (its seeds a job array; each task runs
//! `reproduce-paper --experiment-file F --only-model M --only-seed S`, which trains and
//! evaluates that one run) and one report job that depends on them (`afterok`) and runs
//! the same experiment with the local executor: every stage is then cached and it only
//! writes the arm's trials and the report. It watches the jobs
//! (`squeue`) until the report is written, or leaves them with `--detach`.
//!
//! Idempotent: a resubmission skips the runs that are done (their `stage.json`), keeps
//! the jobs of this folder that are still queued or running (`slurm/jobs.json`), and a
//! resubmitted training resumes from its checkpoint. Preemptible: the jobs ask for
//! SIGUSR1 before their time limit (`--signal`); a training that receives it saves a
//! checkpoint after its epoch and requeues itself; SIGTERM (`scancel`) saves and ends.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant, SystemTime};

use anyhow::{bail, Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use tvsyn_experiment::Training;
use tvsyn_run::folder::REPORT_JOB;
use tvsyn_run::{Experiment, RunFolder, SubmittedJob};

use crate::reproduce::ReproduceArgs;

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

/// `squeue`'s state of each job and array task it still knows ("123" and "123_4").
fn job_states(ids: &[String]) -> Result<BTreeMap<String, String>> {
    let mut states = BTreeMap::new();
    if ids.is_empty() {
        return Ok(states);
    }
    let output = Command::new("squeue")
        .args(["--noheader", "--array", "--states=all", "--format=%i|%T", "--jobs"])
        .arg(ids.join(","))
        .output()
        .context("running squeue (is Slurm installed and on PATH?)")?;
    // squeue fails when it knows none of the ids any more (finished jobs age out); any
    // other failure (the controller not answering) must not read as "no jobs": a
    // resubmission would then start a second writer of a running training.
    if !output.status.success() {
        let stderr = String::from_utf8_lossy(&output.stderr);
        if !stderr.contains("Invalid job id") {
            bail!("squeue failed ({}): {}", output.status, stderr.trim());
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

/// The command every job runs: the experiment `file` holds, by the subcommand that
/// submitted it, quoted.
fn pipeline_command(experiment: &Experiment, file: &Path) -> Result<String> {
    let exe = std::env::current_exe().context("finding the tvsyn binary")?;
    let subcommand = if experiment.paper_task { "reproduce-paper" } else { "experiment" };
    let (exe, file) = (shell_quote(&exe.display().to_string()), shell_quote(&file.display().to_string()));
    Ok(format!("{exe} {subcommand} --experiment-file {file}"))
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

/// A job script: the `#SBATCH` header, then `exec` of the command, so the job's signals
/// reach tvsyn itself.
fn job_script(name: &str, header: &[String], command: &str) -> Result<String> {
    let cwd = std::env::current_dir().context("the current folder")?;
    let mut s = format!("#!/bin/bash\n# Written by `tvsyn reproduce-paper --executor slurm`; sbatch it again to rerun.\n#SBATCH --job-name=tvsyn-{name}\n");
    for h in header {
        s += &format!("#SBATCH {h}\n");
    }
    s += &format!("set -e\ncd {}\nexec {command}\n", shell_quote(&cwd.display().to_string()));
    Ok(s)
}

fn sbatch(script: &Path, dependency: Option<String>) -> Result<String> {
    let mut command = Command::new("sbatch");
    command.arg("--parsable");
    if let Some(d) = dependency {
        command.arg(format!("--dependency={d}"));
    }
    let output = command.arg(script).output().context("running sbatch (is Slurm installed and on PATH?)")?;
    if !output.status.success() {
        bail!("sbatch {} failed: {}", script.display(), String::from_utf8_lossy(&output.stderr).trim());
    }
    // --parsable prints "id" or "id;cluster".
    let text = String::from_utf8_lossy(&output.stdout);
    let id = text.trim().split(';').next().unwrap_or_default().to_string();
    if id.is_empty() {
        bail!("sbatch {} printed no job id", script.display());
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

/// Cancels the jobs a folder's `slurm/jobs.json` names (before `--force` empties it, so
/// that no old job writes into the new run).
pub fn cancel_previous(out: &Path) -> Result<()> {
    let ids: Vec<String> = RunFolder::new(out).read_jobs().into_iter().map(|j| j.id).collect();
    if !ids.is_empty() && Command::new("scancel").args(&ids).status().is_ok() {
        println!("--force: cancelled this folder's earlier jobs {}", ids.join(", "));
    }
    Ok(())
}

/// Submits what is missing and watches the jobs until the report is written.
pub fn run(args: &ReproduceArgs, experiment: &Experiment, trainings: &[Training]) -> Result<()> {
    let slurm = &args.slurm;
    let out = experiment.out();
    let out = std::path::absolute(&out).with_context(|| format!("resolving {}", out.display()))?;
    let folder = RunFolder::new(&out);
    let logs = folder.job_logs();
    std::fs::create_dir_all(&logs).with_context(|| format!("creating {}", logs.display()))?;
    let kept = keep_running_jobs(&folder, trainings)?;
    let waiting_on = |model: &str, seed: u64| kept.iter().any(|j| j.name == model && j.seeds.contains(&seed));
    let mut to_submit: BTreeMap<String, Vec<u64>> = BTreeMap::new();
    for t in trainings.iter().filter(|t| !t.done && !waiting_on(&t.model.to_string(), t.seed)) {
        to_submit.entry(t.model.to_string()).or_default().push(t.seed);
    }
    let experiment_file = folder.experiment_json();
    let experiment_json = serde_json::to_string_pretty(&job_experiment(experiment, &out))? + "\n";
    tvsyn_files::write_bytes(&experiment_file, experiment_json.as_bytes())?;
    let base = pipeline_command(experiment, &experiment_file)?;
    let mut common = Vec::new();
    common.extend(slurm.partition.iter().map(|p| format!("--partition={p}")));
    common.extend(slurm.account.iter().map(|a| format!("--account={a}")));
    common.extend(slurm.sbatch_arg.iter().cloned());
    let mut submitted = kept.clone();
    for (model, seeds_of_model) in &to_submit {
        let job = submit_training(&folder, slurm, &common, &base, model, seeds_of_model)?;
        submitted.push(job);
        // Recorded at once: if a later sbatch fails, a resubmission still knows this job.
        record_jobs(&folder, &submitted)?;
    }
    // Kept jobs by their tasks still to run (another of their tasks may have failed and
    // been resubmitted above), new ones as a whole.
    let mut after: Vec<String> = kept.iter().flat_map(|j| j.seeds.iter().map(|s| format!("{}_{s}", j.id))).collect();
    after.extend(submitted[kept.len()..].iter().map(|j| j.id.clone()));
    // The report's own modification time now (the file server's clock, as the report job's
    // write will be): a report is new when that changes, whatever this node's clock says.
    let report_before = report_written(&folder);
    let report = submit_report(&folder, common, &base, &after)?;
    let report_id = report.id.clone();
    submitted.push(report);
    record_jobs(&folder, &submitted)?;
    println!("job scripts and logs: {}", folder.slurm().display());
    if slurm.detach {
        println!(
            "detached; when the jobs are done, `tvsyn reproduce-paper --out {}` (same options) prints the report",
            out.display()
        );
        return Ok(());
    }
    watch(&folder, trainings, &submitted, &report_id, report_before)
}

/// The training jobs of the folder's record that Slurm will still run (their tasks of
/// seeds the run still has); an old report job and tasks of seeds the run no longer has
/// (a lower --seeds) are cancelled, held tasks released.
fn keep_running_jobs(folder: &RunFolder, trainings: &[Training]) -> Result<Vec<SubmittedJob>> {
    let previous = folder.read_jobs();
    let previous_ids: Vec<String> = previous.iter().map(|j| j.id.clone()).collect();
    let states = job_states(&previous_ids)?;
    release_held(&previous, &states);
    let mut kept: Vec<SubmittedJob> = Vec::new();
    for job in &previous {
        let active = |s: &u64| task_state(&states, &job.id, Some(*s)).is_some_and(is_active);
        let active: Vec<u64> = job.seeds.iter().copied().filter(active).collect();
        if job.name == REPORT_JOB {
            if task_state(&states, &job.id, None).is_some_and(is_active) {
                let _ = Command::new("scancel").arg(&job.id).status();
            }
            continue;
        }
        let wanted = |s: &u64| trainings.iter().any(|t| t.model.to_string() == job.name && t.seed == *s);
        for s in active.iter().filter(|s| !wanted(s)) {
            let _ = Command::new("scancel").arg(format!("{}_{s}", job.id)).status();
        }
        let active: Vec<u64> = active.into_iter().filter(|s| wanted(s)).collect();
        if !active.is_empty() {
            kept.push(SubmittedJob { seeds: active, ..job.clone() });
        }
    }
    Ok(kept)
}

/// Writes the folder's record of its jobs.
fn record_jobs(folder: &RunFolder, jobs: &[SubmittedJob]) -> Result<()> {
    Ok(tvsyn_files::write_bytes(&folder.jobs(), (serde_json::to_string_pretty(jobs)? + "\n").as_bytes())?)
}

/// Writes and submits one model's training job, its seeds an array.
fn submit_training(
    folder: &RunFolder,
    slurm: &SlurmArgs,
    common: &[String],
    base: &str,
    model: &str,
    seeds: &[u64],
) -> Result<SubmittedJob> {
    let mut header = vec![
        format!("--array={}", seeds.iter().map(u64::to_string).collect::<Vec<_>>().join(",")),
        format!("--cpus-per-task={}", slurm.cpus_per_task),
        "--ntasks=1".to_string(),
        format!("--output={}", output_pattern(&folder.job_logs(), &RunFolder::job_log_prefix(model), "%a.log")),
        "--open-mode=append".to_string(),
        "--requeue".to_string(),
        format!("--signal=B:USR1@{}", slurm.signal_seconds),
    ];
    header.extend(slurm.time.iter().map(|t| format!("--time={t}")));
    header.extend(common.iter().cloned());
    let command = format!("{base} --only-model {model} --only-seed \"$SLURM_ARRAY_TASK_ID\"");
    let script = folder.job_script(model);
    tvsyn_files::write_bytes(&script, job_script(model, &header, &command)?.as_bytes())?;
    let id = sbatch(&script, None)?;
    println!("submitted {model} seeds {seeds:?}: job {id}");
    Ok(SubmittedJob { id, name: model.to_string(), seeds: seeds.to_vec(), script })
}

/// Writes and submits the report job, after the tasks `after`.
fn submit_report(folder: &RunFolder, common: Vec<String>, base: &str, after: &[String]) -> Result<SubmittedJob> {
    let mut header = vec![
        "--cpus-per-task=2".to_string(),
        "--ntasks=1".to_string(),
        // A failed training makes the dependency unsatisfiable: end the report job rather
        // than leave it pending (a detached run has no watch to cancel it).
        "--kill-on-invalid-dep=yes".to_string(),
        format!("--output={}", output_pattern(&folder.job_logs(), &format!("{REPORT_JOB}.log"), "")),
        "--open-mode=append".to_string(),
    ];
    header.extend(common);
    let script = folder.job_script(REPORT_JOB);
    tvsyn_files::write_bytes(&script, job_script(REPORT_JOB, &header, base)?.as_bytes())?;
    let dependency = (!after.is_empty()).then(|| format!("afterok:{}", after.join(":")));
    let id = sbatch(&script, dependency)?;
    println!("submitted the report: job {id} (after {})", if after.is_empty() { "nothing" } else { "the trainings" });
    Ok(SubmittedJob { id, name: REPORT_JOB.into(), seeds: Vec::new(), script })
}

/// Releases the training tasks Slurm holds after a requeue (state REQUEUE_HOLD): held,
/// they would never run, and a watch would wait on them for ever.
fn release_held(jobs: &[SubmittedJob], states: &BTreeMap<String, String>) {
    for job in jobs {
        for &s in job.seeds.iter().filter(|&&s| task_state(states, &job.id, Some(s)) == Some("REQUEUE_HOLD")) {
            let task = format!("{}_{s}", job.id);
            match Command::new("scontrol").args(["release", &task]).status() {
                Ok(status) if status.success() => println!("released job {task}, held after its requeue"),
                _ => println!("could not release job {task}, held after its requeue: `scontrol release {task}`"),
            }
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

fn training_states<'a>(
    folder: &RunFolder,
    trainings: &[Training],
    submitted: &[SubmittedJob],
    states: &'a BTreeMap<String, String>,
) -> TrainingStates<'a> {
    let mut seen = TrainingStates { counts: BTreeMap::new(), failed: Vec::new(), running: false };
    for job in submitted.iter().filter(|j| j.name != REPORT_JOB) {
        for &seed in &job.seeds {
            let run_done = trainings.iter().any(|t| t.model.to_string() == job.name && t.seed == seed && evaluated(t));
            let state = task_state(states, &job.id, Some(seed));
            *seen.counts.entry(state.unwrap_or("GONE")).or_default() += 1;
            seen.running |= state.is_some_and(is_active);
            if let Some(s) = state.filter(|s| !run_done && !is_active(s) && *s != "COMPLETED") {
                let log = folder.job_log(&job.name, Some(seed));
                let (id, name, path) = (&job.id, &job.name, log.display());
                let tail = tail(&log, 10);
                seen.failed.push(format!("job {id}_{seed} ({name} seed {seed}) ended {s}; its log {path}:\n{tail}"));
            }
        }
    }
    seen
}

/// Shows the trainings' progress until the report job has written the report; a failed
/// job's log ends the watch with an error.
fn watch(
    folder: &RunFolder,
    trainings: &[Training],
    submitted: &[SubmittedJob],
    report_id: &str,
    report_before: Option<SystemTime>,
) -> Result<()> {
    let bar = ProgressBar::new(trainings.len() as u64);
    bar.set_style(ProgressStyle::with_template("trainings {pos}/{len} {bar:30} {msg} [{elapsed}]").expect("template"));
    let ids: Vec<String> = submitted.iter().map(|j| j.id.clone()).collect();
    let stop = crate::stop_flag();
    let started = Instant::now();
    let mut answered = Instant::now();
    loop {
        let states = match job_states(&ids) {
            Ok(states) => {
                answered = Instant::now();
                states
            }
            // A controller that is busy or restarting does not answer for a while: retry.
            Err(e) if answered.elapsed() < Duration::from_secs(300) && !stop.load(Ordering::SeqCst) => {
                bar.set_message(format!("{e:#}; retrying"));
                std::thread::sleep(Duration::from_secs(5));
                continue;
            }
            Err(e) => return Err(e.context("the watch ends; the jobs keep running")),
        };
        release_held(submitted, &states);
        let done = trainings.iter().filter(|t| t.done || evaluated(t)).count();
        bar.set_position(done as u64);
        let TrainingStates { counts, failed, running } = training_states(folder, trainings, submitted, &states);
        if !failed.is_empty() {
            bar.finish_and_clear();
            let _ = Command::new("scancel").arg(report_id).status();
            bail!(
                "{}the report job {report_id} is cancelled; the same command resubmits what is missing (trainings resume from their checkpoints)",
                failed.concat()
            );
        }
        let report_state = task_state(&states, report_id, None).map(str::to_string);
        bar.set_message(counts.iter().map(|(s, n)| format!("{n} {}", s.to_lowercase())).collect::<Vec<_>>().join(", "));
        let report = folder.report_json();
        let written = report_written(folder);
        let fresh = written.is_some() && written != report_before;
        match report_state.as_deref() {
            Some("COMPLETED") | None if fresh => {
                bar.finish_and_clear();
                let report: tvsyn_experiment::Report = serde_json::from_slice(&std::fs::read(&report)?)
                    .with_context(|| format!("reading {}", report.display()))?;
                println!("{}", tvsyn_experiment::tables_markdown(&report));
                println!(
                    "all jobs done in {:.0} s; wrote {out}/report.md, {out}/report.json and {out}/figures/",
                    started.elapsed().as_secs_f64(),
                    out = folder.root().display()
                );
                return Ok(());
            }
            Some(s) if !is_active(s) && !running => {
                bar.finish_and_clear();
                let log = folder.job_log(REPORT_JOB, None);
                bail!("the report job {report_id} ended {s}; its log {}:\n{}", log.display(), tail(&log, 15));
            }
            None if done == trainings.len() && started.elapsed() > Duration::from_secs(60) => {
                bail!("the report job {report_id} is unknown to Slurm and wrote no report; resubmit to try again");
            }
            _ => {}
        }
        if stop.load(Ordering::SeqCst) {
            bar.finish_and_clear();
            bail!("stopped watching; the jobs keep running (their ids in {})", folder.jobs().display());
        }
        std::thread::sleep(Duration::from_secs(2));
    }
}

/// What a training job does once a signal stopped it after a checkpoint: on the
/// time-limit warning (SIGUSR1) inside a Slurm job it requeues itself, so it resumes
/// from the checkpoint; otherwise (SIGTERM from `scancel`, Ctrl-C) it ends with an error.
pub fn after_stop(run_dir: &Path) -> Result<()> {
    let job = std::env::var("SLURM_JOB_ID").ok();
    if crate::stop_signal() == Some(libc::SIGUSR1) {
        if let Some(id) = job {
            println!("time-limit warning: checkpoint saved in {}; requeueing job {id}", run_dir.display());
            let status = Command::new("scontrol").args(["requeue", &id]).status().context("running scontrol")?;
            if !status.success() {
                bail!("scontrol requeue {id} failed; resubmit to resume from the checkpoint");
            }
            return Ok(());
        }
    }
    bail!("stopped; the checkpoint in {} is saved: the same command resumes it", run_dir.display())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_output_path_with_spaces_and_percents_names_its_own_file() {
        let value = output_pattern(Path::new("/scratch/my runs/100%"), "baseline_b-seed", "%a.log");
        assert_eq!(value, "\"/scratch/my runs/100%%/baseline_b-seed%a.log\"");
        let script = job_script("m", &[format!("--output={value}")], "tvsyn x").unwrap();
        assert!(script.contains("#SBATCH --output=\"/scratch/my runs/100%%/baseline_b-seed%a.log\"\n"), "{script}");
    }

    #[test]
    fn an_array_task_state_is_found_by_task_and_a_plain_job_by_its_id() {
        let states: BTreeMap<String, String> = [("12_0", "RUNNING"), ("12_2", "CANCELLED"), ("13", "PENDING")]
            .into_iter()
            .map(|(a, b)| (a.to_string(), b.to_string()))
            .collect();
        assert_eq!(task_state(&states, "12", Some(0)), Some("RUNNING"));
        assert_eq!(task_state(&states, "12", Some(2)), Some("CANCELLED"));
        assert_eq!(task_state(&states, "12", Some(1)), None, "a task squeue no longer lists");
        // A job that is no array (the report) goes by its id.
        assert_eq!(task_state(&states, "13", None), Some("PENDING"));
        assert!(is_active("PENDING") && is_active("REQUEUED") && is_active("COMPLETING"));
        assert!(!is_active("COMPLETED") && !is_active("CANCELLED") && !is_active("TIMEOUT"));
    }

    #[test]
    fn a_job_script_quotes_what_the_shell_would_split() {
        assert_eq!(shell_quote("a b"), "'a b'");
        assert_eq!(shell_quote("it's"), r"'it'\''s'");
        let script = job_script("m", &["--array=0,2".to_string()], "tvsyn x").unwrap();
        let lines: Vec<&str> = script.lines().collect();
        assert_eq!(lines[0], "#!/bin/bash");
        assert!(lines.contains(&"#SBATCH --job-name=tvsyn-m") && lines.contains(&"#SBATCH --array=0,2"));
        // exec: the job's signals (--signal=B:USR1) reach tvsyn, not a shell around it.
        assert_eq!(lines.last(), Some(&"exec tvsyn x"));
    }
}
