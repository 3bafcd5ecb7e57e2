//! A simulated 5-DoF series-elastic writing arm and the loop that lets a policy write
//! with it: URDF kinematics ([`kinematics`]), the plant with pen-paper stick-slip
//! ([`plant`]), the 1 kHz task-space controller, the 20 Hz policy loop and the safety
//! monitor ([`control`]).
//!
//! Boundary: never depends on candle or on the policy crate. A policy reaches the arm
//! through the [`control::Policy`] trait (measured pen position in, position command
//! out); scoring the written words is the evaluation crate's job.

pub mod control;
pub mod kinematics;
pub mod plant;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{0}")]
    Invalid(String),
}

pub type Result<T> = std::result::Result<T, Error>;
