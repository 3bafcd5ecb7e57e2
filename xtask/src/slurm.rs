//! `cargo xtask slurm-test`: the Slurm executor against a real Slurm, a one-node cluster
//! started on this machine (as root; Debian's slurm-wlm and munge, installed if missing).
//!
//! The cluster's configuration, state and logs live in `target/slurm-test/` (`SLURM_CONF`
//! points there; nothing under /etc but munge's key, created only if the package left
//! none). Two tests, each compared field by field with the regression profile's expected
//! report (the local executor's): the regression profile through Slurm; and the same with
//! one training sent its time-limit warning (SIGUSR1: it saves and requeues itself) and
//! another cancelled mid-run (`scancel`), then resubmitted. The daemons this job
//! started are stopped at the end, whatever happened: an error, a panic, or Ctrl-C
//! (the test ends at its next step and the cluster is taken down).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{bail, ensure, Context, Result};

/// Set by Ctrl-C: the test's next step fails, so that the cluster's drop
/// stops the daemons.
static INTERRUPTED: AtomicBool = AtomicBool::new(false);

/// Fails once the test was interrupted.
fn go_on() -> Result<()> {
    if INTERRUPTED.load(Ordering::SeqCst) {
        bail!("interrupted: stopping the cluster's daemons");
    }
    Ok(())
}

use tvsyn_run::{CheckpointSummary, ModelKey, RunFolder, SynergySet};

use crate::{compare_with_expected, root};

/// The model the test cancels.
const N3_K80: ModelKey = ModelKey::Proposed(SynergySet { n: 3, k: 80 });

fn sh(command: &str) -> Result<String> {
    let output = Command::new("bash").args(["-c", command]).output().with_context(|| format!("running {command}"))?;
    ensure!(
        output.status.success(),
        "`{command}` failed ({}): {}",
        output.status,
        String::from_utf8_lossy(&output.stderr).trim()
    );
    Ok(String::from_utf8_lossy(&output.stdout).trim().to_string())
}

/// The daemons this job started, stopped on drop.
struct Cluster {
    dir: PathBuf,
    started_munged: bool,
}

impl Drop for Cluster {
    fn drop(&mut self) {
        // The jobs first (KillWait is 30 s), then the daemons: SIGTERM, SIGKILL if one
        // is still there after 10 s.
        let _ = sh("scancel --user=root");
        let started = Instant::now();
        while sh("squeue --noheader --format=%i").is_ok_and(|s| !s.is_empty()) && started.elapsed().as_secs() < 45 {
            std::thread::sleep(Duration::from_secs(1));
        }
        for daemon in ["slurmd", "slurmctld"] {
            let Ok(pid) = std::fs::read_to_string(self.dir.join(format!("{daemon}.pid"))) else { continue };
            let pid = pid.trim();
            let _ = sh(&format!("kill {pid}"));
            let started = Instant::now();
            while sh(&format!("kill -0 {pid}")).is_ok() && started.elapsed().as_secs() < 10 {
                std::thread::sleep(Duration::from_millis(200));
            }
            let _ = sh(&format!("kill -9 {pid}"));
        }
        if self.started_munged {
            let _ = sh("pkill -x munged");
        }
        println!("slurm-test: daemons stopped");
    }
}

fn start_cluster(dir: &Path) -> Result<Cluster> {
    ensure!(sh("id -u")? == "0", "slurm-test starts Slurm's daemons and must run as root");
    if sh("command -v sbatch").is_err() {
        println!("slurm-test: installing slurm-wlm and munge");
        sh("apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq slurm-wlm munge >/dev/null")?;
    }
    if std::fs::exists(dir)? {
        std::fs::remove_dir_all(dir)?;
    }
    std::fs::create_dir_all(dir.join("state/ctld"))?;
    std::fs::create_dir_all(dir.join("state/d"))?;
    if !Path::new("/etc/munge/munge.key").exists() {
        sh("dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 status=none && chown munge:munge /etc/munge/munge.key && chmod 400 /etc/munge/munge.key")?;
    }
    let started_munged = sh("pgrep -x munged").is_err();
    if started_munged {
        sh("mkdir -p /run/munge && chown munge:munge /run/munge && runuser -u munge -- /usr/sbin/munged")?;
    }
    let cluster = Cluster { dir: dir.to_path_buf(), started_munged };
    let host = sh("hostname -s")?;
    let cpus = sh("nproc")?;
    let d = dir.display();
    let conf = format!(
        "ClusterName=tvsyn-test\nSlurmctldHost={host}\nSlurmUser=root\nAuthType=auth/munge\n\
         ProctrackType=proctrack/linuxproc\nTaskPlugin=task/none\nSelectType=select/cons_tres\n\
         SelectTypeParameters=CR_Core\nSchedulerType=sched/backfill\nMpiDefault=none\nReturnToService=2\n\
         StateSaveLocation={d}/state/ctld\nSlurmdSpoolDir={d}/state/d\nSlurmctldPidFile={d}/slurmctld.pid\n\
         SlurmdPidFile={d}/slurmd.pid\nSlurmctldLogFile={d}/slurmctld.log\nSlurmdLogFile={d}/slurmd.log\n\
         JobCompType=jobcomp/none\nAccountingStorageType=accounting_storage/none\nMinJobAge=3600\nKillWait=30\n\
         DependencyParameters=kill_invalid_depend\n\
         NodeName={host} CPUs={cpus} State=UNKNOWN\nPartitionName=test Nodes={host} Default=YES MaxTime=INFINITE State=UP\n"
    );
    std::fs::write(dir.join("slurm.conf"), conf)?;
    std::fs::write(dir.join("cgroup.conf"), "CgroupPlugin=autodetect\nIgnoreSystemd=yes\n")?;
    std::env::set_var("SLURM_CONF", dir.join("slurm.conf"));
    sh("slurmctld -c")?;
    sh("slurmd")?;
    let started = Instant::now();
    loop {
        if sh("sinfo --noheader --format=%T").is_ok_and(|s| s.starts_with("idle")) {
            break;
        }
        ensure!(started.elapsed() < Duration::from_secs(60), "the node did not come up; logs in {d}");
        std::thread::sleep(Duration::from_secs(1));
    }
    println!("slurm-test: one-node cluster up on {host} ({cpus} CPUs), configuration in {d}");
    Ok(cluster)
}

fn tvsyn(args: &[&str]) -> Result<()> {
    go_on()?;
    let status = Command::new(crate::dev_tvsyn()?).args(args).current_dir(root()).status()?;
    go_on()?;
    ensure!(status.success(), "tvsyn {} failed: {status}", args.join(" "));
    Ok(())
}

/// The epochs the last checkpoint of `model`'s seed 0 holds.
fn epochs_done(out: &Path, model: ModelKey) -> usize {
    CheckpointSummary::read(RunFolder::new(out).run(model, 0).dir()).map_or(0, |s| s.epochs_done)
}

/// The Slurm job id of `model` in a run folder's record of its jobs.
fn job_of(out: &Path, model: ModelKey) -> Result<String> {
    let folder = RunFolder::new(out);
    let job = folder.read_jobs().into_iter().find(|j| j.name == model.to_string());
    job.map(|j| j.id).with_context(|| format!("no job of {model} in {}", folder.jobs().display()))
}

/// Interrupts `model`'s seed-0 training (by `interrupt`, given its job id) once its run
/// has the checkpoint of epoch 100 of its 200; true once done. A run that completed first
/// is an error: the test would show nothing.
fn interrupt_at_midpoint(out: &Path, model: ModelKey, interrupt: impl FnOnce(&str) -> Result<String>) -> Result<bool> {
    let epochs = epochs_done(out, model);
    ensure!(epochs < 200, "{model} finished its 200 epochs before it could be interrupted at epoch 100");
    if epochs < 100 {
        return Ok(false);
    }
    let what = interrupt(&job_of(out, model)?)?;
    println!("slurm-test 2: {what} at a checkpoint of epoch {epochs}");
    Ok(true)
}

pub fn slurm_test() -> Result<()> {
    std::env::set_current_dir(root())?;
    ctrlc::set_handler(|| INTERRUPTED.store(true, Ordering::SeqCst)).context("handling Ctrl-C")?;
    crate::dev_tvsyn()?;
    let dir = root().join("target/slurm-test");
    let _cluster = start_cluster(&dir)?;
    let regression = ["reproduce-paper", "--profile", "regression", "--executor", "slurm", "--force"];

    // 1. The regression profile through Slurm gives the local executor's report.
    let started = Instant::now();
    let plain = dir.join("plain");
    tvsyn(&[&regression[..], &["--out", &plain.display().to_string()]].concat())?;
    compare_with_expected(&plain.join("report.json"))?;
    let plain_seconds = started.elapsed().as_secs_f64();
    println!("slurm-test 1 (regression profile through Slurm): report equal to the expected one, {plain_seconds:.0} s");

    // 2. Cancelled, warned and resubmitted: the same report.
    let started = Instant::now();
    let out = dir.join("interrupted");
    let out_arg = out.display().to_string();
    tvsyn(&[&regression[..], &["--out", &out_arg, "--detach"]].concat())?;
    // Both interruptions are made at a run's epoch-100 checkpoint (of 200), whichever run
    // gets there first: the jobs' order on the node's cores is the scheduler's, and a
    // run that finished before it was interrupted tests nothing.
    let (mut warned, mut cancelled) = (false, false);
    let polling = Instant::now();
    while !(warned && cancelled) {
        go_on()?;
        ensure!(polling.elapsed() < Duration::from_secs(1800), "the trainings never reached epoch 100");
        if !warned {
            warned = interrupt_at_midpoint(&out, ModelKey::BaselineB, |job| {
                sh(&format!("scancel --batch --signal=USR1 {job}_0"))?;
                Ok(format!("sent the time-limit warning to baseline_b (job {job})"))
            })?;
        }
        if !cancelled {
            cancelled = interrupt_at_midpoint(&out, N3_K80, |job| {
                sh(&format!("scancel {job}"))?;
                Ok(format!("cancelled proposed_N3_K80 (job {job})"))
            })?;
        }
        std::thread::sleep(Duration::from_millis(500));
    }
    let n3 = job_of(&out, N3_K80)?;
    // Wait until the cancelled job has left, then resubmit and watch to the end.
    let left = Instant::now();
    while sh(&format!("squeue --noheader --array --jobs={n3}_0 --format=%T"))
        .is_ok_and(|s| matches!(s.as_str(), "RUNNING" | "COMPLETING" | "PENDING"))
    {
        go_on()?;
        ensure!(left.elapsed() < Duration::from_secs(120), "job {n3} did not end after scancel");
        std::thread::sleep(Duration::from_millis(500));
    }
    tvsyn(&["reproduce-paper", "--profile", "regression", "--executor", "slurm", "--out", &out_arg])?;
    compare_with_expected(&out.join("report.json"))?;
    let log = |model: ModelKey| std::fs::read_to_string(RunFolder::new(&out).job_log(&model.to_string(), Some(0)));
    let log_b = log(ModelKey::BaselineB)?;
    ensure!(
        log_b.contains("requeueing") && log_b.contains("resuming from epoch"),
        "baseline_b's log shows no requeue and resume:\n{log_b}"
    );
    let log_n3 = log(N3_K80)?;
    ensure!(log_n3.contains("resuming from epoch"), "proposed_N3_K80's log shows no resume:\n{log_n3}");
    let seconds = started.elapsed().as_secs_f64();
    println!(
        "slurm-test 2 (one training cancelled, one warned and requeued, resubmitted): report equal to the expected one, {seconds:.0} s"
    );
    Ok(())
}
