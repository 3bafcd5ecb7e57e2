//! The run folder: every path of a run, in one place. The pipeline, the Slurm executor,
//! xtask and Python find each file through [`RunFolder`] and [`RunDir`], never by a path
//! spelled where they use it.
//!
//! ```text
//! <root>/run.json                     RunIdentity: which run the folder holds
//! <root>/lock.json                    the folder's writer (tvsyn_files::lock)
//! <root>/report.json, report.md       the report
//! <root>/invocations.json             the wall time of each invocation that worked on it
//! <root>/figures/                     its figures
//! <root>/synergies/N4_K25.safetensors a synergy set, and N4_K25.stage.json its record
//! <root>/runs/proposed_N4_K25-seed0/  one training (RunDir), and ...-seed0.lock.json its lock
//! <root>/slurm/experiment.json        the experiment the cluster's jobs run
//! <root>/slurm/jobs.json              the jobs submitted (SubmittedJob)
//! <root>/slurm/<name>.sh, logs/       their scripts and logs
//! ```

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::key::{ModelKey, SynergySet};
use crate::profile::Profile;

/// A checkpoint's file in its folder (`tvsyn-policy` writes it).
pub const CHECKPOINT_FILE: &str = "checkpoint.safetensors";
/// The checkpoint's configuration beside it, for people and tools ([`CheckpointSummary`]).
pub const CHECKPOINT_SUMMARY: &str = "config.json";

/// What `config.json` beside a checkpoint says: its format, card, model and training
/// configuration and how far it got (the checkpoint's own copy is the one loading reads).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CheckpointSummary {
    pub format: String,
    pub card: serde_json::Value,
    pub model: crate::config::ModelConfig,
    pub train: crate::config::TrainConfig,
    pub epochs_done: usize,
}

impl CheckpointSummary {
    /// The summary beside the checkpoint in `dir`, when there is one that reads.
    pub fn read(dir: &Path) -> Option<Self> {
        std::fs::read(dir.join(CHECKPOINT_SUMMARY)).ok().and_then(|bytes| serde_json::from_slice(&bytes).ok())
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

/// A job the Slurm executor submitted (a row of `slurm/jobs.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SubmittedJob {
    pub id: String,
    /// The model it trains, or "report".
    pub name: String,
    /// The seeds of its array tasks (none for the report).
    pub seeds: Vec<u64>,
    pub script: PathBuf,
}

/// The name of the report job in `jobs.json`.
pub const REPORT_JOB: &str = "report";

/// A run folder.
#[derive(Clone, Debug, PartialEq)]
pub struct RunFolder {
    root: PathBuf,
}

/// The file name of a folder's lock (in the folder; left out when the folder is emptied).
pub const FOLDER_LOCK: &str = "lock.json";

impl RunFolder {
    pub fn new(root: impl Into<PathBuf>) -> Self {
        RunFolder { root: root.into() }
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn identity(&self) -> PathBuf {
        self.root.join("run.json")
    }

    /// The run this folder holds, when its `run.json` reads.
    pub fn read_identity(&self) -> Option<RunIdentity> {
        std::fs::read(self.identity()).ok().and_then(|bytes| serde_json::from_slice(&bytes).ok())
    }

    pub fn lock(&self) -> PathBuf {
        self.root.join(FOLDER_LOCK)
    }

    pub fn report_json(&self) -> PathBuf {
        self.root.join("report.json")
    }

    pub fn report_md(&self) -> PathBuf {
        self.root.join("report.md")
    }

    pub fn figures(&self) -> PathBuf {
        self.root.join("figures")
    }

    /// The invocations that worked on the run ([`crate::report::Invocation`]), oldest first.
    pub fn invocations(&self) -> PathBuf {
        self.root.join("invocations.json")
    }

    /// Those invocations, none where the file is absent or does not read.
    pub fn read_invocations(&self) -> Vec<crate::report::Invocation> {
        std::fs::read(self.invocations()).ok().and_then(|bytes| serde_json::from_slice(&bytes).ok()).unwrap_or_default()
    }

    pub fn synergies(&self) -> PathBuf {
        self.root.join("synergies")
    }

    pub fn synergy_file(&self, set: SynergySet) -> PathBuf {
        self.synergies().join(format!("{set}.safetensors"))
    }

    pub fn synergy_stage(&self, set: SynergySet) -> PathBuf {
        self.synergies().join(format!("{set}.stage.json"))
    }

    pub fn runs(&self) -> PathBuf {
        self.root.join("runs")
    }

    /// One training's folder.
    pub fn run(&self, model: ModelKey, seed: u64) -> RunDir {
        RunDir { dir: self.runs().join(format!("{model}-seed{seed}")) }
    }

    /// The locks of the trainings in this folder.
    pub fn training_locks(&self) -> Vec<PathBuf> {
        let Ok(entries) = std::fs::read_dir(self.runs()) else { return Vec::new() };
        entries.flatten().map(|e| e.path()).filter(|p| p.to_string_lossy().ends_with(TRAINING_LOCK_SUFFIX)).collect()
    }

    pub fn slurm(&self) -> PathBuf {
        self.root.join("slurm")
    }

    /// The experiment the cluster's jobs run, as the submitting command wrote it.
    pub fn experiment_json(&self) -> PathBuf {
        self.slurm().join("experiment.json")
    }

    pub fn jobs(&self) -> PathBuf {
        self.slurm().join("jobs.json")
    }

    /// The jobs `jobs.json` records (none when it is missing or does not read).
    pub fn read_jobs(&self) -> Vec<SubmittedJob> {
        std::fs::read(self.jobs()).ok().and_then(|bytes| serde_json::from_slice(&bytes).ok()).unwrap_or_default()
    }

    pub fn job_script(&self, name: &str) -> PathBuf {
        self.slurm().join(format!("{name}.sh"))
    }

    pub fn job_logs(&self) -> PathBuf {
        self.slurm().join("logs")
    }

    /// A job's log: a training's per seed, the report's alone.
    pub fn job_log(&self, name: &str, seed: Option<u64>) -> PathBuf {
        match seed {
            Some(s) => self.job_logs().join(format!("{name}-seed{s}.log")),
            None => self.job_logs().join(format!("{name}.log")),
        }
    }

    /// The file name of a training job's log before its seed (Slurm fills in `%a`).
    pub fn job_log_prefix(name: &str) -> String {
        format!("{name}-seed")
    }
}

/// A training's lock file ends so: beside its folder, which a retraining deletes.
const TRAINING_LOCK_SUFFIX: &str = ".lock.json";

/// One training's folder.
#[derive(Clone, Debug, PartialEq)]
pub struct RunDir {
    dir: PathBuf,
}

impl RunDir {
    /// The folder of a training outside a run folder (`tvsyn train --out DIR`).
    pub fn at(dir: impl Into<PathBuf>) -> Self {
        RunDir { dir: dir.into() }
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Its lock, beside the folder: the process that trains it holds it.
    pub fn lock(&self) -> PathBuf {
        let name = self.dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        self.dir.with_file_name(format!("{name}{TRAINING_LOCK_SUFFIX}"))
    }

    /// The evaluation's stage record.
    pub fn stage(&self) -> PathBuf {
        self.dir.join("stage.json")
    }

    /// The hash of what the training is (inputs and configuration): its checkpoint resumes
    /// only while it matches.
    pub fn hash(&self) -> PathBuf {
        self.dir.join("hash.txt")
    }

    pub fn checkpoint(&self) -> PathBuf {
        self.dir.join(CHECKPOINT_FILE)
    }

    pub fn generated(&self) -> PathBuf {
        self.dir.join("generated.mcap")
    }

    /// The robot stage's record.
    pub fn robot(&self) -> PathBuf {
        self.dir.join("robot.json")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_folder_names_its_files_as_the_layout_says() {
        let folder = RunFolder::new("/r");
        let key: ModelKey = "proposed_N4_K25".parse().unwrap();
        let run = folder.run(key, 2);
        assert_eq!(run.dir(), Path::new("/r/runs/proposed_N4_K25-seed2"));
        assert_eq!(run.lock(), Path::new("/r/runs/proposed_N4_K25-seed2.lock.json"));
        assert_eq!(run.stage(), Path::new("/r/runs/proposed_N4_K25-seed2/stage.json"));
        assert_eq!(folder.synergy_file(key.synergies().unwrap()), Path::new("/r/synergies/N4_K25.safetensors"));
        assert_eq!(folder.job_log("baseline_b", Some(1)), Path::new("/r/slurm/logs/baseline_b-seed1.log"));
        assert_eq!(RunDir::at("/t/proposed").lock(), Path::new("/t/proposed.lock.json"));
    }
}
