//! One writer per folder: a lock file naming its holder (host, process, when it started,
//! what it is doing), created exclusively. A second writer is refused with who holds the
//! lock and since when; a lock left by a process that is gone from this host is taken
//! over (the caller says so); a lock of another host is never judged from here: it is
//! refused unless the caller forces it (that host's process may be alive, on a shared
//! file system).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};

/// Who holds a lock.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Holder {
    pub host: String,
    pub pid: u32,
    /// The process's start time as the kernel counts it (clock ticks since boot, Linux),
    /// so that a later process given the same id is not taken for the holder.
    #[serde(default)]
    pub process_start: Option<u64>,
    /// Seconds since the Unix epoch when the lock was taken.
    pub since: u64,
    /// What the holder is doing ("training proposed_N4_K25 seed 0").
    pub doing: String,
    /// The batch job it runs in (Slurm's `SLURM_JOB_ID`, with the array task's id), when
    /// it runs in one: a requeued job keeps its id, so its next run, on whatever host,
    /// takes over the lock its previous run left.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub job: Option<String>,
}

impl std::fmt::Display for Holder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let age = now().saturating_sub(self.since);
        let me = if self.pid == std::process::id() && self.host == host_name() { ", this process" } else { "" };
        write!(f, "process {}{me} on {} ({}) since {} s ago", self.pid, self.host, self.doing, age)
    }
}

/// Why a lock could not be taken.
#[derive(Debug, thiserror::Error)]
pub enum LockError {
    /// A live process of this host holds it.
    #[error("{} is in use: {holder} holds {}", folder.display(), path.display())]
    Held { folder: PathBuf, path: PathBuf, holder: Box<Holder> },
    /// Another host's process holds it (or held it: this host cannot tell).
    #[error("{} is in use by another host: {holder} holds {}; if that process is gone, force it", folder.display(), path.display())]
    OtherHost { folder: PathBuf, path: PathBuf, holder: Box<Holder> },
    #[error(transparent)]
    File(#[from] crate::Error),
}

/// A held lock: the file is removed when it is dropped.
#[derive(Debug)]
pub struct Lock {
    path: PathBuf,
    /// The holder whose lock this one replaced (a process gone from this host, or one
    /// of another host when forced), for the caller to report.
    pub took_over: Option<Holder>,
}

fn now() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs())
}

/// This machine's host name.
pub fn host_name() -> String {
    #[cfg(unix)]
    {
        let mut buffer = [0u8; 256];
        // SAFETY: gethostname writes at most `buffer.len()` bytes into the buffer it is given.
        if unsafe { libc::gethostname(buffer.as_mut_ptr().cast(), buffer.len()) } == 0 {
            let end = buffer.iter().position(|&b| b == 0).unwrap_or(buffer.len());
            return String::from_utf8_lossy(&buffer[..end]).into_owned();
        }
    }
    std::env::var("HOSTNAME").unwrap_or_else(|_| "unknown-host".to_string())
}

/// The start time of process `pid` (Linux: field 22 of /proc/PID/stat), when known.
fn process_start(pid: u32) -> Option<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name (field 2) is in parentheses and may hold spaces: count after it.
    let after_name = &stat[stat.rfind(')')? + 1..];
    after_name.split_whitespace().nth(19)?.parse().ok()
}

/// Whether `holder`, a process of this host, is still running.
fn alive(holder: &Holder) -> bool {
    #[cfg(unix)]
    {
        // SAFETY: kill with signal 0 only asks whether the process exists.
        let exists = unsafe { libc::kill(holder.pid as libc::pid_t, 0) } == 0
            || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM);
        if !exists {
            return false;
        }
        // The same id, another process: the holder is gone.
        !matches!((holder.process_start, process_start(holder.pid)), (Some(a), Some(b)) if a != b)
    }
    #[cfg(not(unix))]
    {
        true
    }
}

/// The batch job this process runs in, if any.
fn this_job() -> Option<String> {
    let var = |name: &str| std::env::var(name).ok().filter(|v| !v.is_empty());
    match (var("SLURM_ARRAY_JOB_ID"), var("SLURM_ARRAY_TASK_ID")) {
        (Some(array), Some(task)) => Some(format!("{array}_{task}")),
        _ => var("SLURM_JOB_ID"),
    }
}

/// This process as a holder doing `doing`.
pub fn this_process(doing: &str) -> Holder {
    let pid = std::process::id();
    Holder {
        host: host_name(),
        pid,
        process_start: process_start(pid),
        since: now(),
        doing: doing.to_string(),
        job: this_job(),
    }
}

fn read_holder(path: &Path) -> Option<Holder> {
    std::fs::read(path).ok().and_then(|bytes| serde_json::from_slice(&bytes).ok())
}

impl Holder {
    /// Who holds the lock file `path` now, if anyone does.
    pub fn of(path: &Path) -> Option<Holder> {
        read_holder(path)
    }

    /// Whether the holder is a process of this host that is no longer running (a
    /// process of another host is never known to be gone from here).
    pub fn is_gone(&self) -> bool {
        self.host == host_name() && !alive(self)
    }
}

impl Lock {
    /// Takes the lock file `path` (its folder is created) for this process, doing `doing`.
    /// A lock of this host's process that is gone is taken over; of another host's, only
    /// with `force`. A lock file that cannot be read (cut short by a crash) is taken over.
    pub fn acquire(path: &Path, doing: &str, force: bool) -> Result<Lock, LockError> {
        Lock::acquire_as(path, this_process(doing), force)
    }

    fn acquire_as(path: &Path, me: Holder, force: bool) -> Result<Lock, LockError> {
        let folder = path.parent().unwrap_or(Path::new(".")).to_path_buf();
        std::fs::create_dir_all(&folder).map_err(crate::Error::at(&folder))?;
        let text = serde_json::to_string(&me).expect("a holder serialises") + "\n";
        let mut took_over = None;
        // Twice at most: once as things are, once after taking a stale lock away.
        for _ in 0..2 {
            match std::fs::OpenOptions::new().write(true).create_new(true).open(path) {
                Ok(mut file) => {
                    file.write_all(text.as_bytes()).and_then(|()| file.sync_all()).map_err(crate::Error::at(path))?;
                    return Ok(Lock { path: path.to_path_buf(), took_over });
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
                Err(e) => return Err(crate::Error::Io { path: path.to_path_buf(), source: e }.into()),
            }
            let holder = read_holder(path);
            if let Some(holder) = &holder {
                let ours = holder.host == me.host;
                if ours && holder.pid == me.pid && holder.process_start == me.process_start {
                    return Err(LockError::Held { folder, path: path.to_path_buf(), holder: Box::new(holder.clone()) });
                }
                // The previous run of this very batch job (requeued): gone, wherever it ran.
                let same_job = holder.job.is_some() && holder.job == me.job;
                if ours && !same_job && alive(holder) {
                    return Err(LockError::Held { folder, path: path.to_path_buf(), holder: Box::new(holder.clone()) });
                }
                if !ours && !same_job && !force {
                    return Err(LockError::OtherHost {
                        folder,
                        path: path.to_path_buf(),
                        holder: Box::new(holder.clone()),
                    });
                }
            }
            // Stale (or forced): remove it unless someone replaced it meanwhile.
            if read_holder(path) == holder {
                let _ = std::fs::remove_file(path);
            }
            took_over = holder;
        }
        let holder = read_holder(path).unwrap_or_else(|| this_process("unknown"));
        Err(LockError::Held { folder, path: path.to_path_buf(), holder: Box::new(holder) })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for Lock {
    fn drop(&mut self) {
        // Only our own file: a forced takeover may have replaced it.
        if read_holder(&self.path).is_some_and(|h| h.pid == std::process::id() && h.host == host_name()) {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_holder_is_refused_with_the_first_one_named_and_a_released_lock_is_free() {
        let dir = crate::TempDir::new("lock").unwrap();
        let path = dir.join("lock.json");
        let first = Lock::acquire(&path, "training a", false).unwrap();
        assert!(first.took_over.is_none());
        let e = Lock::acquire(&path, "training b", false).unwrap_err().to_string();
        assert!(e.contains(&format!("process {}", std::process::id())) && e.contains("training a"), "{e}");
        drop(first);
        assert!(!path.exists(), "released");
        Lock::acquire(&path, "training b", false).unwrap();
    }

    #[test]
    fn a_dead_processes_lock_is_taken_over_and_another_hosts_only_when_forced() {
        let dir = crate::TempDir::new("lock-stale").unwrap();
        let path = dir.join("lock.json");
        // A process of this host that is gone: an id above any the kernel hands out.
        let mut gone = this_process("training before a crash");
        gone.pid = i32::MAX as u32 - 15;
        std::fs::write(&path, serde_json::to_string(&gone).unwrap()).unwrap();
        let taken = Lock::acquire(&path, "training again", false).unwrap();
        assert_eq!(taken.took_over.as_ref().map(|h| h.pid), Some(gone.pid));
        drop(taken);
        // A lock of the same batch job's previous run (requeued) on another host is its own.
        let requeued = Holder { host: "another-host".into(), job: Some("777_1".into()), ..gone.clone() };
        std::fs::write(&path, serde_json::to_string(&requeued).unwrap()).unwrap();
        let me = Holder { job: Some("777_1".into()), ..this_process("training after a requeue") };
        let taken = Lock::acquire_as(&path, me.clone(), false).unwrap();
        assert_eq!(taken.took_over.as_ref().map(|h| h.host.as_str()), Some("another-host"));
        drop(taken);
        let other_job = Holder { job: Some("778_1".into()), ..requeued };
        std::fs::write(&path, serde_json::to_string(&other_job).unwrap()).unwrap();
        assert!(Lock::acquire_as(&path, me, false).is_err(), "another job's lock on another host");
        std::fs::remove_file(&path).unwrap();
        // Another host's lock: reported, not broken; broken when forced.
        let other = Holder { host: "another-host".into(), ..gone };
        std::fs::write(&path, serde_json::to_string(&other).unwrap()).unwrap();
        let e = Lock::acquire(&path, "training", false).unwrap_err();
        assert!(matches!(e, LockError::OtherHost { .. }) && e.to_string().contains("another-host"), "{e}");
        assert!(path.exists(), "not broken");
        let forced = Lock::acquire(&path, "training", true).unwrap();
        assert_eq!(forced.took_over.as_ref().map(|h| h.host.as_str()), Some("another-host"));
        // A lock file cut short by a crash is taken over too.
        drop(Lock::acquire(&dir.join("other.json"), "x", false).unwrap());
        std::fs::write(dir.join("cut.json"), b"{\"host\": \"a").unwrap();
        Lock::acquire(&dir.join("cut.json"), "training", false).unwrap();
    }

    #[test]
    fn a_reused_process_id_is_not_the_holder() {
        let mut me = this_process("x");
        if me.process_start.is_none() {
            return; // no /proc: only the id is known
        }
        assert!(alive(&me));
        me.process_start = me.process_start.map(|s| s + 1);
        assert!(!alive(&me), "another start time: another process");
    }
}
