//! A trained policy behind a TCP socket, for the controller of a real arm (docs/method.md,
//! section 6): the arm's loop
//! connects, sends the measured position every policy tick and gets the next position
//! command ([`protocol`]); a safety guard (`tvsyn_robot::guard`, on by default, limits
//! from the policy's card) stands between the policy and the arm ([`server`]). The
//! [`client`] side of the protocol lets the simulated arm, or a benchmark, drive the
//! same server.
//!
//! Boundary: the socket, the protocol and the guard's place in it. The policy and its
//! card come from `tvsyn-experiment`, the guard and the simulated arm from `tvsyn-robot`;
//! flags and printing are the CLI's.

pub mod client;
pub mod protocol;
pub mod server;

#[cfg(test)]
mod tests;

pub use client::{dry_run, Client, DryRun, Ending, Ready};
pub use protocol::{Reply, Request, StopKind};
pub use server::{Server, SessionEnd, Settings};

/// Why serving or a client could not go on.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Safety limits (or settings) that cannot guard this policy.
    #[error("the safety limits: {0}")]
    Limits(String),
    #[error("{what}: {source}")]
    Io {
        what: String,
        #[source]
        source: std::io::Error,
    },
    /// A message that is not the protocol's.
    #[error("protocol: {0}")]
    Protocol(String),
    /// The server refused the word.
    #[error("the server refused the word ({kind:?}): {reason}")]
    Refused { kind: StopKind, reason: String },
    /// The simulated arm of a dry run.
    #[error(transparent)]
    Arm(#[from] tvsyn_experiment::Error),
}

pub type Result<T> = std::result::Result<T, Error>;

/// Reads a safety limits file (JSON, as `tvsyn policy limits` writes the defaults).
pub fn read_limits(path: &std::path::Path) -> Result<tvsyn_robot::guard::SafetyLimits> {
    let what = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| Error::Io { what: what.clone(), source })?;
    serde_json::from_str(&text).map_err(|e| {
        Error::Limits(format!("{what}: not safety limits (`tvsyn policy limits` writes the defaults): {e}"))
    })
}
