//! Synergies from demonstrations as the pipeline and `tvsyn synergy` make them: the
//! options of an extraction, the fit on the learned demonstrations (with restarts), the
//! encoding of every demonstration, and what the synergies can write at all.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;
use tvsyn_demos::preprocess::{synergy_input, DisplacementFilter};
use tvsyn_demos::similarity::TopTwoRule;
use tvsyn_demos::{Corpus, Demonstration, Split, PLANAR};
use tvsyn_eval::{best_written_words, position_error, score, success_rates, table3, written_words, Table3};
use tvsyn_files::write_json;
use tvsyn_policy::{ModelConfig, ModelKind};
use tvsyn_run::report::BestActivityJson;
use tvsyn_synergy::{
    encode, extract, Encoding, Extraction, ExtractionConfig, OnsetRange, Signals, Synergies, SynergyUpdate,
    DEFAULT_AMPLITUDE_THRESHOLD, DEFAULT_GRADIENT_STEP, DEFAULT_STEP_FRACTION,
};

use crate::synergy_file::{self, RestartJson, SynergyMetadata, SynergyUseJson, FORMAT};
use crate::{Error, Progress, Result};

pub use tvsyn_run::DEFAULT_RESTARTS;

/// What to extract: N, K and the seed, and how. Serialised (all but the thread count,
/// which changes no number) as the key of the pipeline's synergy stage.
#[derive(Debug, Clone, Serialize)]
pub struct ExtractOptions {
    /// Number of synergies.
    pub n: usize,
    /// Synergy length in samples (20 Hz).
    pub k: usize,
    /// Seed of the uniform initialisation (of the first restart).
    pub seed: u64,
    /// Extractions from seeds SEED, SEED+1, ...: the one kept is the one whose encodings
    /// write the learned demonstrations closest in position. The default, 1, is the
    /// paper's single extraction: 8 restarts raised N3 K80's policies at 1200 epochs but
    /// lowered N4 K25's at 600 (docs/synergies.md, "Restarts").
    pub restarts: u64,
    pub algorithm: AlgorithmOptions,
}

/// How to extract: the options shared by every command that extracts.
#[derive(Debug, Clone, Serialize)]
pub struct AlgorithmOptions {
    /// The synergy update. The default, the scaled gradient, is the paper's projected
    /// gradient with a step per synergy; `gradient` is the paper's exactly, which can leave
    /// a synergy at its random start (docs/notes/2026-12-22-synergy-studies.md).
    pub update: SynergyUpdate,
    /// Gradient step relative to the data: eta = step / rms^2 (the default equals the
    /// implementation's 1e-3 on this corpus in centimetres).
    pub step: f64,
    /// The scaled gradient's step as a fraction of the Newton step of each synergy.
    pub fraction: f64,
    /// Amplitude threshold relative to the data's rms (the default equals the
    /// implementation's 1e-3 on this corpus in centimetres).
    pub threshold: f64,
    /// Re-fit amplitudes by non-negative least squares after each matching pursuit.
    pub refit: bool,
    /// Which onsets matching pursuit may pick: `implementation`, [0, T-K) as the authors'
    /// implementation, or `full`, [0, T-K].
    pub onsets: OnsetRange,
    /// Onsets blocked on each side of a pick of the same synergy (default floor(K/2),
    /// the implementation's).
    pub refractory: Option<usize>,
    /// Displacement filter before the non-negative form.
    pub filter: DisplacementFilter,
    pub max_iterations: usize,
    /// Worker threads (results do not depend on it).
    #[serde(skip)]
    pub threads: usize,
}

pub const DEFAULT_MAX_ITERATIONS: usize = 2000;
pub const DEFAULT_EXTRACTION_THREADS: usize = 2;

impl Default for AlgorithmOptions {
    fn default() -> Self {
        AlgorithmOptions {
            update: SynergyUpdate::ScaledGradient,
            step: DEFAULT_GRADIENT_STEP,
            fraction: DEFAULT_STEP_FRACTION,
            threshold: DEFAULT_AMPLITUDE_THRESHOLD,
            refit: false,
            onsets: OnsetRange::Implementation,
            refractory: None,
            filter: DisplacementFilter::default(),
            max_iterations: DEFAULT_MAX_ITERATIONS,
            threads: DEFAULT_EXTRACTION_THREADS,
        }
    }
}

impl ExtractOptions {
    /// The defaults for N synergies of K samples from `seed`: one extraction of the
    /// default algorithm (the command line's defaults are these).
    pub fn new(n: usize, k: usize, seed: u64) -> Self {
        ExtractOptions { n, k, seed, restarts: DEFAULT_RESTARTS, algorithm: AlgorithmOptions::default() }
    }

    pub fn config(&self) -> ExtractionConfig {
        let a = &self.algorithm;
        ExtractionConfig {
            seed: self.seed,
            amplitude_threshold: a.threshold,
            onset_range: a.onsets,
            update: a.update,
            gradient_step: a.step,
            step_fraction: a.fraction,
            refit_amplitudes: a.refit,
            refractory: a.refractory,
            max_iterations: a.max_iterations,
            threads: a.threads,
            ..ExtractionConfig::new(self.n, self.k)
        }
    }
}

/// The non-negative synergy input of each demonstration: 2D channels for D position channels.
pub fn signals_of(demos: &[&Demonstration], filter: DisplacementFilter) -> Result<Signals> {
    let data = demos.iter().map(|d| synergy_input(&d.positions, d.dt, filter)).collect();
    let dims = demos.first().map_or(PLANAR.len(), |d| d.positions.dims());
    Ok(Signals::new(2 * dims, data)?)
}

/// One extraction on the learned demonstrations of `corpus`, and the encoding of all of them.
pub struct Fit {
    pub synergies: Synergies,
    pub metadata: SynergyMetadata,
    pub signals: Signals,
    pub encodings: Vec<Encoding>,
    pub table3: Table3,
}

/// Fits on the learned demonstrations and encodes every demonstration; `source` names
/// the corpus in the metadata. `progress` gets a task per restart with its iteration, R2
/// and R2's change.
pub fn fit(corpus: &Corpus, source: &str, options: &ExtractOptions, progress: &dyn Progress) -> Result<Fit> {
    let learned: Vec<&Demonstration> = corpus.with_split(Split::Learned).collect();
    if learned.is_empty() {
        return Err(Error::NoLearnedDemos { demos: source.to_string() });
    }
    if options.restarts == 0 {
        return Err(Error::Zero { what: "synergy restarts" });
    }
    let filter = options.algorithm.filter;
    let fit_signals = signals_of(&learned, filter)?;
    let learned_corpus = corpus.derived(learned.iter().map(|d| (*d).clone()).collect())?;
    let started = Instant::now();
    let mut restarts = Vec::new();
    let mut kept: Option<(f64, ExtractionConfig, Extraction)> = None;
    for seed in options.seed..options.seed + options.restarts {
        let config = ExtractionConfig { seed, ..options.config() };
        let what = format!(
            "extracting N={} K={}, seed {seed} ({} of {})",
            options.n,
            options.k,
            restarts.len() + 1,
            options.restarts
        );
        let task = progress.task(&what, None);
        let (extraction, error) = extract_once(&fit_signals, &config, &learned_corpus, source, &*task)?;
        drop(task);
        restarts.push(RestartJson {
            seed,
            iterations: extraction.history.len(),
            r2_grand_mean: extraction.history.last().map_or(f64::NAN, |r| r.r2_grand_mean),
            position_error: error,
        });
        // Ties keep the earlier seed.
        if kept.as_ref().is_none_or(|(best, ..)| error < *best) {
            kept = Some((error, config, extraction));
        }
    }
    let (_, config, extraction) = kept.expect("at least one restart");
    let seconds = started.elapsed().as_secs_f64();
    let all: Vec<&Demonstration> = corpus.demos().iter().collect();
    let signals = signals_of(&all, filter)?;
    let encodings = encode(&extraction.synergies, &signals, &config, extraction.threshold)?;
    let table3 = table3(corpus, &signals, &encodings, &extraction.synergies);
    let metadata = SynergyMetadata {
        format: FORMAT.to_string(),
        n: options.n,
        k: options.k,
        channels: 2 * corpus.dims(),
        m: corpus.dims(),
        dt: corpus.dt(),
        seed: config.seed,
        restarts,
        algorithm: config.algorithm(),
        onset_range: config.onset_range,
        refractory: config.refractory.unwrap_or(config.k / 2),
        max_events: config.max_events,
        amplitude_threshold: config.amplitude_threshold,
        absolute_threshold: extraction.threshold,
        filter,
        demos: source.to_string(),
        fitted_demos: learned.len(),
        iterations: extraction.history.len(),
        converged: extraction.converged,
        seconds,
        r2_grand_mean_history: extraction.history.iter().map(|r| r.r2_grand_mean).collect(),
        r2_paper_history: extraction.history.iter().map(|r| r.r2_paper).collect(),
        usage: usage_of(&extraction, options.n),
        best_activity: None, // costly: the callers that record it fill it in
    };
    Ok(Fit { synergies: extraction.synergies, metadata, signals, encodings, table3 })
}

/// One extraction from `config`'s seed on the learned demonstrations' signals, and the
/// position error of the words its encodings write (the restarts' criterion).
fn extract_once(
    signals: &Signals,
    config: &ExtractionConfig,
    learned: &Corpus,
    source: &str,
    task: &dyn crate::Task,
) -> Result<(Extraction, f64)> {
    let too_short = |e: tvsyn_synergy::Error| match e {
        tvsyn_synergy::Error::TooShort { signal, samples, k } => {
            Error::DemoTooShort { demos: source.to_string(), demo: learned.demos()[signal].label(), samples, k }
        }
        other => Error::Synergy(other),
    };
    let extraction = extract(signals, config, |r| {
        let delta = r.delta_r2.map_or("-".to_string(), |d| format!("{d:+.2e}"));
        let message = format!("iteration {}: R2 {:.4} (grand mean), dR2 {delta}", r.iteration, r.r2_grand_mean);
        task.set(r.iteration as u64, &message);
    })
    .map_err(too_short)?;
    let series: Vec<Vec<f64>> = extraction.encodings.iter().map(|e| e.reconstruct(&extraction.synergies)).collect();
    let error = position_error(&written_words(learned, &series)?, learned)?;
    Ok((extraction, error))
}

/// How much the fit uses each synergy, and how far each moved from its random start.
fn usage_of(extraction: &Extraction, n: usize) -> Vec<SynergyUseJson> {
    let usage = tvsyn_synergy::usage(&extraction.encodings, n);
    let of = |(i, u): (usize, &tvsyn_synergy::SynergyUse)| SynergyUseJson {
        events: u.events,
        share: u.share,
        cosine_to_start: extraction.synergies.cosine(&extraction.start, i),
    };
    usage.iter().enumerate().map(of).collect()
}

/// The encoding options a synergy file was made with.
pub fn config_from_metadata(synergies: &Synergies, meta: &SynergyMetadata) -> ExtractionConfig {
    ExtractionConfig {
        max_events: meta.max_events,
        refractory: Some(meta.refractory),
        onset_range: meta.onset_range,
        refit_amplitudes: meta.algorithm.refit_amplitudes,
        ..ExtractionConfig::new(synergies.n(), synergies.k())
    }
}

/// Steps of the convex fit behind [`best_activity`] and the reachable targets. Not its
/// limit (a longer fit lowers the loss further, docs/method.md section 7): the committed
/// results were trained on these steps' words, and nearer ones moved them.
const BEST_ACTIVITY_ITERATIONS: usize = 4000;

/// The words the best non-negative activity through `synergies` writes for each of
/// `demos`, padded to the longest of them as training pads, and each one's mean squared
/// position error (cm^2): `tvsyn_eval::best_written_words` in the proposed model's unit,
/// on every core.
pub fn reachable_words(demos: &Corpus, synergies: &Synergies) -> Result<(Corpus, Vec<f64>)> {
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let scale = ModelConfig::paper(ModelKind::Proposed, synergies.n(), synergies.k()).position_scale;
    Ok(best_written_words(demos, synergies, scale, BEST_ACTIVITY_ITERATIONS, threads)?)
}

/// What the best non-negative activity through `synergies` writes on `corpus`: each
/// split fitted padded to its own longest (the learned ones as training pads them), the
/// words scored against the whole corpus, and the floor of the training loss.
pub fn best_activity(corpus: &Corpus, synergies: &Synergies) -> Result<(BestActivityJson, Corpus)> {
    let mut words: Vec<Option<Demonstration>> = vec![None; corpus.len()];
    let mut position_floor = f64::NAN;
    for split in [Split::Learned, Split::Unlearned] {
        let (indices, demos): (Vec<usize>, Vec<Demonstration>) =
            corpus.demos().iter().enumerate().filter(|(_, d)| d.split == split).map(|(i, d)| (i, d.clone())).unzip();
        if demos.is_empty() {
            continue;
        }
        let (written, errors) = reachable_words(&corpus.derived(demos)?, synergies)?;
        if split == Split::Learned {
            position_floor = errors.iter().sum::<f64>() / errors.len() as f64;
        }
        for (i, w) in indices.into_iter().zip(written.into_demos()) {
            words[i] = Some(w);
        }
    }
    let written = corpus.derived(words.into_iter().map(|w| w.expect("every demonstration is in a split")).collect())?;
    let r = success_rates(&score(&written, corpus), TopTwoRule::AtLeastOne);
    Ok((BestActivityJson { position_floor, learned: r.learned, unlearned: r.unlearned, total: r.total }, written))
}

/// A synergy counts as used when it carries at least this share of the reconstruction
/// energy, and as still random when its cosine to its initialisation is above
/// `STILL_RANDOM`: the paper's gradient left dead synergies at 0.1-1.4 % and 0.98-0.99,
/// every used one was below 0.8 (docs/notes/2026-12-22-synergy-studies.md).
pub const USED_SHARE: f64 = 0.01;
pub const STILL_RANDOM: f64 = 0.95;

/// How many of a fit's synergies are used and how many still random.
pub fn used_and_random(usage: &[SynergyUseJson]) -> (usize, usize) {
    (
        usage.iter().filter(|u| u.share >= USED_SHARE).count(),
        usage.iter().filter(|u| u.cosine_to_start > STILL_RANDOM).count(),
    )
}

/// An extraction and the files it wrote.
pub struct Extracted {
    pub fit: Fit,
    /// What the best non-negative activity through the synergies writes (also in their metadata).
    pub best: BestActivityJson,
    /// The synergies (safetensors), the encodings' activities (MCAP) and Table 3 (JSON).
    pub files: [PathBuf; 3],
}

/// Extracts synergies and writes them to `out` with the encodings' activities beside it
/// ([`crate::synergy_file::activity_path`]) and Table 3 (`.table3.json`).
pub fn extract_to_file(
    corpus: &Corpus,
    source: &str,
    options: &ExtractOptions,
    out: &Path,
    progress: &dyn Progress,
) -> Result<Extracted> {
    let mut fit = fit(corpus, source, options, progress)?;
    let (best, _) = best_activity(corpus, &fit.synergies)?;
    fit.metadata.best_activity = Some(best.clone());
    synergy_file::write_synergies(out, &fit.synergies, &fit.metadata)?;
    let all: Vec<&Demonstration> = corpus.demos().iter().collect();
    let activity = synergy_file::activity_path(out);
    synergy_file::write_activity(&activity, &all, &fit.encodings, options.n)?;
    let table = out.with_extension("table3.json");
    write_json(&table, &fit.table3)?;
    Ok(Extracted { fit, best, files: [out.to_path_buf(), activity, table] })
}

/// Every demonstration of a corpus encoded with the synergies of a file.
pub struct Encoded {
    pub synergies: Synergies,
    pub metadata: SynergyMetadata,
    /// The synergy input (filtered displacements) of every demonstration, in corpus order.
    pub signals: Signals,
    pub encodings: Vec<Encoding>,
}

/// Encodes every demonstration of `corpus` with the fixed synergies of `file`, as the
/// extraction that made them would.
pub fn encode_with(file: &Path, corpus: &Corpus) -> Result<Encoded> {
    let (synergies, metadata) = synergy_file::read_synergies(file)?;
    let (signals, encodings) = encode_corpus(&synergies, &metadata, corpus)?;
    Ok(Encoded { synergies, metadata, signals, encodings })
}

/// Every demonstration of `corpus` encoded with fixed synergies as the extraction that
/// made them (`metadata`) would: its filter, onsets, refractory period, threshold and refit.
pub fn encode_corpus(
    synergies: &Synergies,
    metadata: &SynergyMetadata,
    corpus: &Corpus,
) -> Result<(Signals, Vec<Encoding>)> {
    let all: Vec<&Demonstration> = corpus.demos().iter().collect();
    let signals = signals_of(&all, metadata.filter)?;
    let config = config_from_metadata(synergies, metadata);
    let encodings = encode(synergies, &signals, &config, metadata.absolute_threshold)?;
    Ok((signals, encodings))
}
