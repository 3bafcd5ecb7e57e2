//! The policies' side of the experiment: the demonstrations as training sequences, and
//! the autoregressive evaluation's words.

use std::path::{Path, PathBuf};

use tvsyn_demos::files::{csv, mcap_corpus};
use tvsyn_demos::{Corpus, Demonstration};
use tvsyn_figures::CorpusFigure;
use tvsyn_policy::{rollout, Model, Sequence};

use crate::{LoadedPolicy, PolicyCard, Result};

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

/// A policy's words from every demonstration's start, scored, and the files they went to.
pub struct Generated {
    pub words: Corpus,
    /// Policy steps per word.
    pub steps: usize,
    pub seconds: f64,
    pub outcomes: Vec<tvsyn_eval::Outcome>,
    /// `trajectories.mcap`, `csv/`, and the figure of the words over the demonstrations
    /// (`generated.png`, `.svg`).
    pub files: [PathBuf; 4],
}

/// Generates from every start of `corpus` (which the policy's card must accept), scores
/// the words by the success rule, and writes them with their figure (`title`) into `out`.
pub fn generate_into(
    policy: &LoadedPolicy,
    corpus: &Corpus,
    source: &str,
    title: String,
    out: &Path,
) -> Result<Generated> {
    policy.card.check_corpus(corpus, source)?;
    let started = std::time::Instant::now();
    let words = generate_from_every_start(&policy.model, &policy.card, corpus)?;
    let seconds = started.elapsed().as_secs_f64();
    let (mcap, csv) = (out.join("trajectories.mcap"), out.join("csv"));
    mcap_corpus::write_corpus(&words, &mcap)?;
    csv::write_corpus(&words, &csv)?;
    let outcomes = tvsyn_eval::score(&words, corpus);
    let figure = CorpusFigure { corpus: &words, background: Some(corpus), title };
    let (png, svg) = tvsyn_figures::save(&figure, &out.join("generated.png"))?;
    Ok(Generated { steps: corpus.max_len() - 1, words, seconds, outcomes, files: [mcap, csv, png, svg] })
}
