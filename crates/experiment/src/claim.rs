//! The run folder's writer: its lock, what the folder holds, emptying another run's
//! results, and the stage records kept in it (each with the hash of its inputs).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use serde::Deserialize;
use tvsyn_files::lock::{Holder, Lock, LockError};
use tvsyn_files::write_json;
use tvsyn_run::folder::FOLDER_LOCK;
use tvsyn_run::{Experiment, RunFolder, RunIdentity, StageRecord};

use crate::{Error, Progress, Result};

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

/// The run `experiment` is on a corpus of hash `demos_hash`.
pub(crate) fn identity(experiment: &Experiment, demos_hash: &str) -> RunIdentity {
    RunIdentity {
        version: env!("CARGO_PKG_VERSION").to_string(),
        profile: experiment.profile,
        demos: experiment.demos.display().to_string(),
        demos_hash: demos_hash.to_string(),
        seeds: experiment.seeds(),
    }
}

/// What `experiment`'s run folder holds, for the run `identity`.
pub(crate) fn folder_holds(experiment: &Experiment, identity: &RunIdentity) -> FolderState {
    let folder = RunFolder::new(experiment.out());
    let existing = folder.read_identity();
    // The folder's lock and a killed writer's temporaries are not results.
    let non_empty = std::fs::read_dir(folder.root()).is_ok_and(|d| {
        d.flatten().any(|e| e.file_name() != FOLDER_LOCK && !e.file_name().to_string_lossy().starts_with(".tmp-"))
    });
    if !non_empty {
        FolderState::Empty
    } else if existing.as_ref().is_some_and(|e| e == identity || (experiment.seeds.is_some() && e.same_run(identity))) {
        // Another seed count continues the run only when asked for: a command that
        // leaves the seed count out does not lower a folder's count to the profile's.
        FolderState::ThisRun
    } else {
        FolderState::Other(existing)
    }
}

/// Takes the folder's lock, refuses another run's folder (or, when the experiment forces,
/// empties it once its trainings let go), and records the run in `run.json`.
pub(crate) fn claim(experiment: &Experiment, identity: &RunIdentity, progress: &dyn Progress) -> Result<Lock> {
    let folder = RunFolder::new(experiment.out());
    let doing = format!("the pipeline, profile {}", experiment.profile.name());
    let lock = take_lock(&folder.lock(), &doing, experiment.force, progress)?;
    if let FolderState::Other(existing) = folder_holds(experiment, identity) {
        let holds = match &existing {
            Some(e) => format!(
                "the results of another run (profile {}, demos {}, {} seeds)",
                e.profile.name(),
                e.demos,
                e.seeds
            ),
            None => "files that are not a tvsyn run".to_string(),
        };
        if !experiment.force {
            return Err(Error::ForeignFolder { folder: folder.root().to_path_buf(), holds });
        }
        wait_for_trainings(&folder, progress)?;
        progress.message(&format!("forced: deleting the contents of {}", folder.root().display()));
        empty_folder(folder.root())?;
    }
    std::fs::create_dir_all(folder.root()).map_err(Error::io(folder.root()))?;
    for dir in [folder.root().to_path_buf(), folder.synergies(), folder.figures()] {
        tvsyn_files::remove_temporaries(&dir)?;
    }
    write_json(&folder.identity(), identity)?;
    Ok(lock)
}

/// Takes the lock at `path` for `doing`; says so when it took over a gone process's.
pub(crate) fn take_lock(path: &Path, doing: &str, force: bool, progress: &dyn Progress) -> Result<Lock> {
    let lock = Lock::acquire(path, doing, force)?;
    if let Some(holder) = &lock.took_over {
        let why = if holder.is_gone() { "it is no longer running" } else { "forced" };
        progress.message(&format!("{}: took over the lock of {holder}: {why}", path.display()));
    }
    Ok(lock)
}

/// Waits up to a minute for the trainings that still hold their locks in the folder (a
/// cancelled cluster job writing its last checkpoint) to end, so that emptying the folder
/// does not race them; refuses when one does not.
fn wait_for_trainings(folder: &RunFolder, progress: &dyn Progress) -> Result<()> {
    let held = || -> Vec<(PathBuf, Holder)> {
        let locks = folder.training_locks().into_iter();
        locks.filter_map(|p| Holder::of(&p).filter(|h| !h.is_gone()).map(|h| (p, h))).collect()
    };
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut told = false;
    loop {
        let holding = held();
        let Some((path, holder)) = holding.first() else { return Ok(()) };
        if Instant::now() > deadline {
            return Err(Error::InUse(LockError::Held {
                folder: folder.root().to_path_buf(),
                path: path.clone(),
                holder: Box::new(holder.clone()),
            }));
        }
        if !told {
            let (count, root) = (holding.len(), folder.root().display());
            progress.message(&format!("waiting for {count} training(s) still writing in {root}"));
            told = true;
        }
        std::thread::sleep(Duration::from_millis(200));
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

/// The stage record at `path` when it is of the inputs `hash`.
pub(crate) fn read_stage<T: for<'de> Deserialize<'de>>(path: &Path, hash: &str) -> Option<StageRecord<T>> {
    let record: StageRecord<T> = serde_json::from_slice(&std::fs::read(path).ok()?).ok()?;
    (record.hash == hash).then_some(record)
}

/// [`read_stage`], saying so through `progress` when the file exists but does not parse
/// (a crash cannot leave one half-written; a disk that filled before the rename, an edit
/// or another version can): the stage is then computed again.
pub(crate) fn read_stage_checked<T: for<'de> Deserialize<'de>>(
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
