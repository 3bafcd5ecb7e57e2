//! How tvsyn's files are written and read, for every crate that has one (corpora,
//! synergy files, checkpoints, logs, reports): atomically ([`AtomicFile`], [`write_bytes`]),
//! and in the two containers every format of the project is built on: JSON channels in
//! MCAP ([`mcap_json`]: corpora, activities, trajectories, robot logs) and f64 tensors with
//! JSON metadata in safetensors ([`tensors`]: synergy files, checkpoints). Boundary: no
//! tvsyn type and no other tvsyn crate: a format (what its JSON and tensors mean) lives
//! with the type it stores, so any layer can read and write without depending on another.
//!
//! A file is written to a temporary file beside its target (`.tmp-PID-NAME`: on the same
//! file system, so the rename is atomic, and with the target's extension, by which some
//! writers, such as plotters' PNG backend, pick the format), flushed to disk, then renamed
//! over the target. A failure, a panic or a kill before the rename leaves any earlier file
//! untouched; a failure or a drop removes the temporary.

mod atomic;
pub mod lock;
pub mod mcap_json;
mod temp;
pub mod tensors;

use std::path::{Path, PathBuf};

pub use atomic::{remove_temporaries, write_atomically, write_bytes, write_json, AtomicFile};
pub use temp::TempDir;

/// Why a file could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// An I/O failure and the file it happened to.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A value that cannot be written as JSON (a map with keys that are not strings, a
    /// failing `Serialize`).
    #[error("{}: {source}", path.display())]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    /// A file that is not of its container, is damaged, or does not hold what it should.
    #[error("{}: {message}", path.display())]
    Format { path: PathBuf, message: String },
}

impl Error {
    pub(crate) fn at(path: &Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
        move |source| Error::Io { path: path.to_path_buf(), source }
    }

    pub(crate) fn format(path: &Path, message: impl Into<String>) -> Error {
        Error::Format { path: path.to_path_buf(), message: message.into() }
    }
}
