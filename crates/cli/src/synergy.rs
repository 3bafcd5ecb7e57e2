//! `tvsyn synergy ...`: extraction, encoding, the (N, K) sweep, the algorithm
//! comparison and the Fig. 8 figure; and Table 3 (R2 per pattern).

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use tvsyn_demos::{preprocess::DisplacementFilter, Demonstration};
use tvsyn_eval::table3;
use tvsyn_experiment::extraction::{
    best_activity, encode_with, extract_to_file, AlgorithmOptions, Encoded, ExtractOptions, Extracted,
    DEFAULT_EXTRACTION_THREADS, DEFAULT_MAX_ITERATIONS,
};
use tvsyn_experiment::summary::{restarts_text, table3_text, usage_text, words_text};
use tvsyn_experiment::synergy_file;
use tvsyn_experiment::synergy_study::{compare, sweep, Study};
use tvsyn_run::DEFAULT_RESTARTS;
use tvsyn_synergy::{Encoding, OnsetRange, SynergyUpdate};
use tvsyn_synergy::{DEFAULT_AMPLITUDE_THRESHOLD, DEFAULT_GRADIENT_STEP, DEFAULT_STEP_FRACTION};

use crate::demos::DemosArg;
use crate::named;
use crate::progress::Bars;
use tvsyn_figures::{self as figures, SynergyFigure};

/// What to extract: N, K, the seed and the restarts, and how (the flags of [`ExtractOptions`]).
#[derive(Args, Debug, Clone)]
pub struct ExtractArgs {
    /// Number of synergies.
    #[arg(long, default_value_t = 4)]
    pub n: usize,
    /// Synergy length in samples (20 Hz).
    #[arg(long, default_value_t = 25)]
    pub k: usize,
    /// Seed of the uniform initialisation (of the first restart).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Extractions from seeds SEED, SEED+1, ...: the one kept is the one whose encodings
    /// write the learned demonstrations closest in position. The default, 1, is the
    /// paper's single extraction (docs/synergies.md, "Restarts").
    #[arg(long, default_value_t = DEFAULT_RESTARTS)]
    pub restarts: u64,
    #[command(flatten)]
    pub algorithm: AlgorithmArgs,
}

impl ExtractArgs {
    fn options(&self) -> ExtractOptions {
        let (n, k, seed, restarts) = (self.n, self.k, self.seed, self.restarts);
        ExtractOptions { n, k, seed, restarts, algorithm: self.algorithm.options() }
    }
}

/// How to extract: the flags of [`AlgorithmOptions`], shared by every command that extracts.
#[derive(Args, Debug, Clone)]
pub struct AlgorithmArgs {
    /// The synergy update. The default, `scaled-gradient`, is the paper's projected
    /// gradient with a step per synergy; `gradient` is the paper's exactly, which can leave
    /// a synergy at its random start (docs/synergies.md, "The default update"); also `multiplicative`, `least-squares`.
    #[arg(long, value_parser = named(&SynergyUpdate::ALL, SynergyUpdate::name), default_value = "scaled-gradient")]
    pub update: SynergyUpdate,
    /// Gradient step relative to the data: eta = step / rms^2 (the default equals the
    /// implementation's 1e-3 on this corpus in centimetres).
    #[arg(long, default_value_t = DEFAULT_GRADIENT_STEP)]
    pub step: f64,
    /// The scaled gradient's step as a fraction of the Newton step of each synergy.
    #[arg(long, default_value_t = DEFAULT_STEP_FRACTION)]
    pub fraction: f64,
    /// Amplitude threshold relative to the data's rms (the default equals the
    /// implementation's 1e-3 on this corpus in centimetres).
    #[arg(long, default_value_t = DEFAULT_AMPLITUDE_THRESHOLD)]
    pub threshold: f64,
    /// Re-fit amplitudes by non-negative least squares after each matching pursuit.
    #[arg(long)]
    pub refit: bool,
    /// Which onsets matching pursuit may pick: `implementation`, [0, T-K) as the authors'
    /// implementation, or `full`, [0, T-K].
    #[arg(long, default_value = "implementation", value_name = "RANGE")]
    pub onsets: OnsetRange,
    /// Onsets blocked on each side of a pick of the same synergy (default floor(K/2),
    /// the implementation's).
    #[arg(long)]
    pub refractory: Option<usize>,
    /// Displacement filter before the non-negative form: `iir` (tau 0.5, the authors'
    /// implementation), `lowpass` (1.1 Hz zero-phase, the paper's text) or `none`.
    #[arg(long, value_parser = named(&DisplacementFilter::ALL, DisplacementFilter::name), default_value = "iir")]
    pub filter: DisplacementFilter,
    #[arg(long, default_value_t = DEFAULT_MAX_ITERATIONS)]
    pub max_iterations: usize,
    /// Worker threads (results do not depend on it).
    #[arg(long, default_value_t = DEFAULT_EXTRACTION_THREADS)]
    pub threads: usize,
}

impl AlgorithmArgs {
    fn options(&self) -> AlgorithmOptions {
        let AlgorithmArgs {
            update,
            step,
            fraction,
            threshold,
            refit,
            onsets,
            refractory,
            filter,
            max_iterations,
            threads,
        } = self.clone();
        AlgorithmOptions {
            update,
            step,
            fraction,
            threshold,
            refit,
            onsets,
            refractory,
            filter,
            max_iterations,
            threads,
        }
    }
}

#[derive(Subcommand, Debug)]
pub enum SynergyCommand {
    /// Fit N synergies of K samples on the learned demonstrations (as the paper does),
    /// encode every demonstration with them, print R2 and the Table 3 figures, and write
    /// FILE (safetensors), FILE.activity.mcap and FILE.table3.json.
    Extract {
        #[command(flatten)]
        demos: DemosArg,
        #[command(flatten)]
        options: ExtractArgs,
        /// Output file, e.g. synergies.safetensors.
        #[arg(long)]
        out: PathBuf,
    },
    /// Encode demonstrations with fixed synergies and print their R2 (Table 3) and the
    /// success of the words the encodings, and the best non-negative activity, write.
    Encode {
        #[arg(long)]
        synergies: PathBuf,
        #[command(flatten)]
        demos: DemosArg,
        /// Also write the activity series as MCAP.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Also write the words the best non-negative activity writes, as a corpus (CSV
        /// folder) with the demonstrations' patterns, trials and split: the demonstrations
        /// projected onto what the synergies can write.
        #[arg(long)]
        best_words: Option<PathBuf>,
    },
    /// Choose N and K from data: extract over a grid, several seeds, and report R2 on
    /// the learned demos and on the held-out (unlearned) ones; a table and a figure.
    Sweep {
        #[command(flatten)]
        demos: DemosArg,
        #[arg(long, value_delimiter = ',', default_value = "2,3,4,6,8")]
        n: Vec<usize>,
        #[arg(long, value_delimiter = ',', default_value = "10,25,40,80")]
        k: Vec<usize>,
        #[arg(long, default_value_t = 3)]
        seeds: u64,
        #[command(flatten)]
        algorithm: AlgorithmArgs,
        /// Folder for sweep.json, sweep.md and sweep.png/svg.
        #[arg(long)]
        out: PathBuf,
    },
    /// Compare the paper's algorithm with the project's options (synergy update,
    /// amplitude refit) at the paper's three (N, K) over seeds: R2, iterations, time, and
    /// how many synergies each fit uses and leaves at their random start.
    Compare {
        #[command(flatten)]
        demos: DemosArg,
        /// Seeds 0..SEEDS of the initialisation.
        #[arg(long, default_value_t = 5)]
        seeds: u64,
        /// Write the table (markdown) here too.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Draw synergies like the paper's Fig. 8: waveforms per axis (positive and negative
    /// parts), the path each synergy draws, and activity rasters of a learned and an
    /// unlearned pattern (FILE.png and FILE.svg).
    Plot {
        #[arg(long)]
        synergies: PathBuf,
        #[command(flatten)]
        demos: DemosArg,
        /// Patterns whose activities are drawn (their trials overlaid).
        #[arg(long, value_delimiter = ',', default_value = "jqj,jqk")]
        patterns: Vec<String>,
        #[arg(long)]
        out: PathBuf,
    },
}

pub fn run(command: SynergyCommand) -> Result<()> {
    match command {
        SynergyCommand::Extract { demos, options, out } => {
            let (corpus, source) = (demos.load()?, demos.path.display().to_string());
            let Extracted { fit, best, files } =
                extract_to_file(&corpus, &source, &options.options(), &out, &Bars::new())?;
            let m = &fit.metadata;
            println!(
                "fitted {} learned demos in {} iterations ({}; {:.2} s for {} restart(s)): R2 {:.4} (grand mean, the implementation's), {:.4} (paper eq. 17)",
                m.fitted_demos,
                m.iterations,
                if m.converged { "converged" } else { "iteration cap reached" },
                m.seconds,
                m.restarts.len(),
                m.r2_grand_mean_history.last().copied().unwrap_or(f64::NAN),
                m.r2_paper_history.last().copied().unwrap_or(f64::NAN),
            );
            print!("{}{}{}", restarts_text(m), table3_text(&fit.table3), usage_text(&m.usage));
            print!("{}", words_text(&corpus, &fit.signals, &fit.encodings, &fit.synergies, &best)?);
            println!("wrote {}, {} and {}", files[0].display(), files[1].display(), files[2].display());
            Ok(())
        }
        SynergyCommand::Encode { synergies, demos, out, best_words } => {
            let corpus = demos.load()?;
            let Encoded { synergies: syn, signals, encodings, .. } = encode_with(&synergies, &corpus)
                .with_context(|| format!("encoding {} with {}", demos.path.display(), synergies.display()))?;
            print!("{}", table3_text(&table3(&corpus, &signals, &encodings, &syn)));
            let (best, written) = best_activity(&corpus, &syn)?;
            print!("{}", words_text(&corpus, &signals, &encodings, &syn, &best)?);
            if let Some(dir) = best_words {
                tvsyn_demos::files::csv::write_corpus(&written, &dir)?;
                println!("wrote the best activity's words to {}", dir.display());
            }
            if let Some(out) = out {
                let all: Vec<&Demonstration> = corpus.demos().iter().collect();
                synergy_file::write_activity(&out, &all, &encodings, syn.n())?;
                println!("wrote {}", out.display());
            }
            Ok(())
        }
        SynergyCommand::Sweep { demos, n, k, seeds, algorithm, out } => {
            let (corpus, source) = (demos.load()?, demos.path.display().to_string());
            let study = sweep(&corpus, &source, (&n, &k), seeds, &algorithm.options(), &out, &Bars::new())?;
            print_study(&study);
            Ok(())
        }
        SynergyCommand::Compare { demos, seeds, out } => {
            let (corpus, source) = (demos.load()?, demos.path.display().to_string());
            print_study(&compare(&corpus, &source, seeds, out.as_deref(), &Bars::new())?);
            Ok(())
        }
        SynergyCommand::Plot { synergies, demos, patterns, out } => {
            let corpus = demos.load()?;
            let Encoded { synergies: syn, metadata: meta, encodings, .. } = encode_with(&synergies, &corpus)?;
            let mut rasters = Vec::new();
            for p in &patterns {
                let pattern: tvsyn_demos::Pattern = p.parse()?;
                let trials: Vec<(&Demonstration, &Encoding)> =
                    corpus.demos().iter().zip(&encodings).filter(|(d, _)| d.pattern == pattern).collect();
                if trials.is_empty() {
                    bail!("pattern {pattern} is not in {}", demos.path.display());
                }
                rasters.push(trials);
            }
            let title = format!("N={} K={} ({}, seed {})", syn.n(), syn.k(), meta.algorithm, meta.seed);
            let (png, svg) = figures::save(&SynergyFigure { synergies: &syn, rasters, title }, &out)?;
            println!("wrote {} and {}", png.display(), svg.display());
            Ok(())
        }
    }
}

fn print_study(study: &Study) {
    print!("{}", study.table);
    if !study.files.is_empty() {
        let files: Vec<String> = study.files.iter().map(|f| f.display().to_string()).collect();
        println!("wrote {}", files.join(", "));
    }
}
