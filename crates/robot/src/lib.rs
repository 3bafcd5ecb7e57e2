//! A simulated 5-DoF series-elastic writing arm (docs/method.md, section 6) and the loop that
//! lets a policy write
//! with it: URDF kinematics ([`kinematics`]), the plant with pen-paper stick-slip
//! ([`plant`]), the 1 kHz task-space controller, the 20 Hz policy loop and the safety
//! monitor ([`control`]); and the safety guard that stands between a policy and a real
//! arm ([`guard`]).
//!
//! Boundary: never depends on candle or on the policy crate. A policy reaches the arm
//! through the [`control::Policy`] trait (measured pen position in, position command
//! out); scoring the written words is the evaluation crate's job.

pub mod control;
pub mod guard;
pub mod kinematics;
mod oscillation;
pub mod plant;

/// Why an arm could not be built or a trial could not run.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{}: {source}", path.display())]
    Io {
        path: std::path::PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A URDF that is not one, or not a serial chain the controller can drive (`in_file`:
    /// where it came from, when it was a file).
    #[error("{}URDF: {message}", in_file.as_ref().map_or(String::new(), |p| format!("{}: ", p.display())))]
    Urdf { in_file: Option<std::path::PathBuf>, message: String },
    /// Inverse kinematics found no joint angles for a task pose from its start.
    #[error("inverse kinematics did not reach {target:?} from {seed:?}")]
    Unreachable { target: [f64; kinematics::DOF], seed: [f64; kinematics::DOF] },
    /// The loop's parameters cannot work.
    #[error("{0}")]
    Loop(String),
    /// The policy failed to answer a step.
    #[error("the policy: {0}")]
    Policy(Box<dyn std::error::Error + Send + Sync>),
}

pub type Result<T> = std::result::Result<T, Error>;
