//! The policies' side of the experiment: the demonstrations as training sequences, and
//! the autoregressive evaluation's words.

use tvsyn_demos::{Corpus, Demonstration};
use tvsyn_policy::{rollout, Model, Sequence};

use crate::{PolicyCard, Result};

/// The policy's view of demonstrations of `corpus`: positions and task signal.
pub fn sequences(corpus: &Corpus, demos: &[&Demonstration]) -> Vec<Sequence> {
    demos
        .iter()
        .map(|d| Sequence {
            positions: d.positions.values().to_vec(),
            dims: d.positions.dims(),
            task: corpus.task_signal(&d.pattern),
        })
        .collect()
}

/// The paper's autoregressive evaluation input: the model writes each demonstration's
/// pattern from its start point (the task signal its card gives) for the longest
/// demonstration's length; the words come back as a corpus with the demonstrations'
/// patterns, trials and splits.
pub fn generate_from_every_start(model: &Model, card: &PolicyCard, corpus: &Corpus) -> Result<Corpus> {
    let steps = corpus.max_len() - 1;
    let starts: Vec<Vec<f64>> = corpus.demos().iter().map(|d| d.positions[0].to_vec()).collect();
    let tasks: Vec<Vec<f64>> = corpus.demos().iter().map(|d| card.task_signal(&d.pattern)).collect();
    let trajectories = rollout(model, &starts, &tasks, steps)?;
    Ok(corpus.derived(
        corpus
            .demos()
            .iter()
            .zip(trajectories)
            .map(|(d, values)| Demonstration {
                positions: d.positions.with_values(values),
                provenance: None,
                ..d.clone()
            })
            .collect(),
    )?)
}
