//! Demonstrations for tvsyn: the data model (a pattern of a corpus's vocabulary, its
//! trial, its positions in D channels; the task signal),
//! the paper's preprocessing (docs/method.md, sections 1-2), the project's two file forms
//! (MCAP and a CSV folder),
//! a generator of human-like synthetic cursive words, and the paper's success rule.
//!
//! Boundary: this crate knows nothing of synergies, neural networks or robots, and
//! depends on no numeric or learning library; everything above it reads demonstrations
//! through this crate's types.

mod demo;
mod error;
pub mod files;
mod pattern;
mod positions;
pub mod preprocess;
pub mod similarity;
pub mod stats;
pub mod synth;
mod vocabulary;

pub use demo::{Corpus, Demonstration, Provenance, MIN_SAMPLES, SAMPLE_PERIOD};
pub use error::Error;
pub use pattern::{Letter, Pattern, UNLEARNED};
pub use positions::{check_channels, Positions, PLANAR};
pub use tvsyn_run::Split;
pub use vocabulary::{TaskEncoding, Vocabulary};
