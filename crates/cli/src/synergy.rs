//! `tvsyn synergy ...`: extraction, encoding, the (N, K) sweep, the algorithm
//! comparison and the Fig. 8 figure; and Table 3 (R2 per pattern).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use tvsyn_demos::similarity::TopTwoRule;
use tvsyn_demos::{Corpus, Demonstration, Split};
use tvsyn_eval::{score, success_rates, table3, written_words, Table3};
use tvsyn_experiment::extraction::{
    best_activity, config_from_metadata, fit, signals_of, used_and_random, AlgorithmOptions, ExtractOptions, Filter,
    Fit, Update, DEFAULT_EXTRACTION_THREADS, DEFAULT_MAX_ITERATIONS, STILL_RANDOM, USED_SHARE,
};
use tvsyn_experiment::synergy_file::{self, SynergyMetadata, SynergyUseJson};
use tvsyn_experiment::Quiet;
use tvsyn_run::report::BestActivityJson;
use tvsyn_run::MeanSd;
use tvsyn_run::DEFAULT_RESTARTS;
use tvsyn_synergy::{encode, r2, Encoding, R2Definition, Signals, Synergies};
use tvsyn_synergy::{OnsetRange, DEFAULT_AMPLITUDE_THRESHOLD, DEFAULT_GRADIENT_STEP, DEFAULT_STEP_FRACTION};

use crate::demos::DemosArg;
use crate::named;
use crate::progress::Bars;
use tvsyn_figures::{self as figures, SweepFigure, SweepPoint, SynergyFigure};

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
    /// a synergy at its random start (docs/synergies.md); also `multiplicative`, `least-squares`.
    #[arg(long, value_parser = named::<Update>(Update::ALL.map(Update::name)), default_value = "scaled-gradient")]
    pub update: Update,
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
    #[arg(long, value_parser = named::<Filter>(Filter::ALL.map(Filter::name)), default_value = "iir")]
    pub filter: Filter,
    #[arg(long, default_value_t = DEFAULT_MAX_ITERATIONS)]
    pub max_iterations: usize,
    /// Worker threads (results do not depend on it).
    #[arg(long, default_value_t = DEFAULT_EXTRACTION_THREADS)]
    pub threads: usize,
}

impl AlgorithmArgs {
    fn options(&self) -> AlgorithmOptions {
        AlgorithmOptions {
            update: self.update,
            step: self.step,
            fraction: self.fraction,
            threshold: self.threshold,
            refit: self.refit,
            onsets: self.onsets,
            refractory: self.refractory,
            filter: self.filter,
            max_iterations: self.max_iterations,
            threads: self.threads,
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

/// How well the synergies can write at all: the success (the paper's rule, against the
/// demonstrations) of the words that the extraction's own encodings write, and of the
/// demonstrations rebuilt from the synergy input (what the displacement filter leaves of
/// them). A policy is trained on the unfiltered positions, so neither bounds it exactly,
/// but a policy's failures that the encodings share are the synergies' (docs/reproduce.md).
pub fn words_text(
    corpus: &Corpus,
    signals: &Signals,
    encodings: &[Encoding],
    synergies: &Synergies,
    best: &BestActivityJson,
) -> Result<String> {
    let rates = |series: Vec<Vec<f64>>| -> Result<String> {
        let r = success_rates(&score(&written_words(corpus, &series)?, corpus), TopTwoRule::AtLeastOne);
        Ok(format!("learned {:.1} %, unlearned {:.1} %, total {:.1} %", r.learned, r.unlearned, r.total))
    };
    let encoded = rates(encodings.iter().map(|e| e.reconstruct(synergies)).collect())?;
    let filtered = rates((0..signals.len()).map(|i| signals.get(i).to_vec()).collect())?;
    Ok(format!(
        "success of the words the encodings write: {encoded}\n  (the filtered demonstrations: {filtered})\n  \
         (the best non-negative activity through these synergies: learned {:.1} %, unlearned {:.1} %, total {:.1} %; \
         floor of the training loss {:.4} cm^2)\n",
        best.learned, best.unlearned, best.total, best.position_floor
    ))
}

/// Which restart was kept, and every restart's figures (the position error in cm^2).
pub fn restarts_text(m: &SynergyMetadata) -> String {
    let each: Vec<String> = m
        .restarts
        .iter()
        .map(|r| format!("seed {} {:.3} (R2 {:.3})", r.seed, 1e4 * r.position_error, r.r2_grand_mean))
        .collect();
    format!(
        "kept seed {} of {} restart(s), the lowest position error of the written learned words (cm^2): {}\n",
        m.seed,
        m.restarts.len(),
        each.join(", ")
    )
}

/// One line per synergy: how often the fit uses it and whether it left its start.
pub fn usage_text(usage: &[SynergyUseJson]) -> String {
    usage
        .iter()
        .enumerate()
        .map(|(i, u)| {
            format!(
                "synergy {}: {} activations, {:.1} % of the reconstruction energy, cosine to its random start {:.3}\n",
                i + 1,
                u.events,
                100.0 * u.share,
                u.cosine_to_start
            )
        })
        .collect()
}

pub fn table3_text(t: &Table3) -> String {
    format!(
        "Table 3, N={} K={}: R2 per pattern (trials pooled), mean +- sd over patterns\n\
         {:<28} {:>18} {:>18}\n\
         {:<28} {:>9.3} +- {:<6.4} {:>9.3} +- {:<6.4}\n\
         {:<28} {:>9.3} +- {:<6.4} {:>9.3} +- {:<6.4}\n",
        t.n,
        t.k,
        "",
        "learned",
        "unlearned",
        "paper eq. 17 (per-demo mean)",
        t.learned_paper.mean,
        t.learned_paper.sd,
        t.unlearned_paper.mean,
        t.unlearned_paper.sd,
        "grand mean (implementation)",
        t.learned_grand_mean.mean,
        t.learned_grand_mean.sd,
        t.unlearned_grand_mean.mean,
        t.unlearned_grand_mean.sd,
    )
}

pub fn run(command: SynergyCommand) -> Result<()> {
    match command {
        SynergyCommand::Extract { demos, options, out } => {
            let options = options.options();
            let corpus = demos.load()?;
            let source = demos.path.display().to_string();
            let mut fit = fit(&corpus, &source, &options, &Bars::new())?;
            let (best, _) = best_activity(&corpus, &fit.synergies)?;
            fit.metadata.best_activity = Some(best.clone());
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
            print!("{}", restarts_text(m));
            print!("{}", table3_text(&fit.table3));
            print!("{}", usage_text(&fit.metadata.usage));
            print!("{}", words_text(&corpus, &fit.signals, &fit.encodings, &fit.synergies, &best)?);
            synergy_file::write_synergies(&out, &fit.synergies, &fit.metadata)?;
            let all: Vec<&Demonstration> = corpus.demos().iter().collect();
            let activity = synergy_file::activity_path(&out);
            synergy_file::write_activity(&activity, &all, &fit.encodings, options.n)?;
            let table = out.with_extension("table3.json");
            tvsyn_files::write_bytes(&table, serde_json::to_string_pretty(&fit.table3)?.as_bytes())?;
            println!("wrote {}, {} and {}", out.display(), activity.display(), table.display());
            Ok(())
        }
        SynergyCommand::Encode { synergies, demos, out, best_words } => {
            let (syn, meta) = synergy_file::read_synergies(&synergies)?;
            let corpus = demos.load()?;
            let all: Vec<&Demonstration> = corpus.demos().iter().collect();
            let signals = signals_of(&all, meta.filter)?;
            let config = config_from_metadata(&syn, &meta);
            let encodings = encode(&syn, &signals, &config, meta.absolute_threshold)
                .with_context(|| format!("encoding {} with {}", demos.path.display(), synergies.display()))?;
            print!("{}", table3_text(&table3(&corpus, &signals, &encodings, &syn)));
            let (best, written) = best_activity(&corpus, &syn)?;
            print!("{}", words_text(&corpus, &signals, &encodings, &syn, &best)?);
            if let Some(dir) = best_words {
                tvsyn_demos::files::csv::write_corpus(&written, &dir)?;
                println!("wrote the best activity's words to {}", dir.display());
            }
            if let Some(out) = out {
                synergy_file::write_activity(&out, &all, &encodings, syn.n())?;
                println!("wrote {}", out.display());
            }
            Ok(())
        }
        SynergyCommand::Sweep { demos, n, k, seeds, algorithm, out } => {
            sweep(&demos, &n, &k, seeds, &algorithm.options(), &out)
        }
        SynergyCommand::Compare { demos, seeds, out } => compare(&demos, seeds, out.as_deref()),
        SynergyCommand::Plot { synergies, demos, patterns, out } => {
            let (syn, meta) = synergy_file::read_synergies(&synergies)?;
            let corpus = demos.load()?;
            let all: Vec<&Demonstration> = corpus.demos().iter().collect();
            let signals = signals_of(&all, meta.filter)?;
            let config = config_from_metadata(&syn, &meta);
            let encodings = encode(&syn, &signals, &config, meta.absolute_threshold)?;
            let mut rasters = Vec::new();
            for p in &patterns {
                let pattern: tvsyn_demos::Pattern = p.parse()?;
                let trials: Vec<(&Demonstration, &Encoding)> =
                    all.iter().zip(&encodings).filter(|(d, _)| d.pattern == pattern).map(|(d, e)| (*d, e)).collect();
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

/// One (N, K) cell of the sweep.
#[derive(Clone, Debug, Serialize)]
pub struct SweepCell {
    pub n: usize,
    pub k: usize,
    /// R2 (grand mean) of all learned demos pooled, and of all unlearned ones, per seed.
    pub learned: Vec<f64>,
    pub held_out: Vec<f64>,
    pub learned_mean: f64,
    pub learned_sd: f64,
    pub held_out_mean: f64,
    pub held_out_sd: f64,
    pub seconds: f64,
}

fn pooled_r2(corpus: &Corpus, fit: &Fit, split: Split) -> f64 {
    let idx: Vec<usize> = (0..corpus.len()).filter(|&i| corpus.demos()[i].split == split).collect();
    let residuals: Vec<Vec<f64>> =
        idx.iter().map(|&i| fit.encodings[i].residual(fit.signals.get(i), &fit.synergies)).collect();
    let xs: Vec<&[f64]> = idx.iter().map(|&i| fit.signals.get(i)).collect();
    let rs: Vec<&[f64]> = residuals.iter().map(Vec::as_slice).collect();
    r2(&xs, &rs, 4, R2Definition::GrandMean)
}

fn sweep(
    demos: &DemosArg,
    ns: &[usize],
    ks: &[usize],
    seeds: u64,
    algorithm: &AlgorithmOptions,
    out: &Path,
) -> Result<()> {
    let corpus = demos.load()?;
    let source = demos.path.display().to_string();
    let total = (ns.len() * ks.len()) as u64 * seeds;
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template("sweep [{bar:30}] {pos}/{len} {msg} [{elapsed}<{eta}]").expect("valid template"),
    );
    let mut cells = Vec::new();
    for &n in ns {
        for &k in ks {
            let started = Instant::now();
            let (mut learned, mut held_out) = (Vec::new(), Vec::new());
            for seed in 0..seeds {
                bar.set_message(format!("N={n} K={k} seed {seed}"));
                let options = ExtractOptions { n, k, seed, restarts: 1, algorithm: algorithm.clone() };
                let fit = fit(&corpus, &source, &options, &Quiet)?;
                learned.push(pooled_r2(&corpus, &fit, Split::Learned));
                held_out.push(pooled_r2(&corpus, &fit, Split::Unlearned));
                bar.inc(1);
            }
            let (l, h) = (MeanSd::of_population(&learned), MeanSd::of_population(&held_out));
            cells.push(SweepCell {
                n,
                k,
                learned,
                held_out,
                learned_mean: l.mean,
                learned_sd: l.sd,
                held_out_mean: h.mean,
                held_out_sd: h.sd,
                seconds: started.elapsed().as_secs_f64(),
            });
        }
    }
    bar.finish_and_clear();
    let mut table = format!(
        "R2 (grand mean) over {seeds} seeds, fitted on the learned demos of {source}; held out = the unlearned demos\n\n\
         | N | K | N x K | R2 learned | R2 held out | seconds |\n| ---: | ---: | ---: | --- | --- | ---: |\n"
    );
    for c in &cells {
        table += &format!(
            "| {} | {} | {} | {:.3} +- {:.3} | {:.3} +- {:.3} | {:.1} |\n",
            c.n,
            c.k,
            c.n * c.k,
            c.learned_mean,
            c.learned_sd,
            c.held_out_mean,
            c.held_out_sd,
            c.seconds
        );
    }
    print!("{table}");
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    tvsyn_files::write_bytes(&out.join("sweep.md"), table.as_bytes())?;
    tvsyn_files::write_bytes(&out.join("sweep.json"), serde_json::to_string_pretty(&cells)?.as_bytes())?;
    let points: Vec<SweepPoint> = cells
        .iter()
        .map(|c| SweepPoint {
            n: c.n,
            k: c.k,
            learned_mean: c.learned_mean,
            learned_sd: c.learned_sd,
            held_out_mean: c.held_out_mean,
            held_out_sd: c.held_out_sd,
        })
        .collect();
    let (png, svg) = figures::save(&SweepFigure { cells: &points }, &out.join("sweep.png"))?;
    println!("wrote {}/sweep.md, sweep.json, {} and {}", out.display(), png.display(), svg.display());
    Ok(())
}

/// One algorithm at one (N, K) over seeds.
#[derive(Clone, Debug, Serialize)]
struct CompareRow {
    n: usize,
    k: usize,
    algorithm: String,
    seeds: Vec<u64>,
    iterations: Vec<usize>,
    r2_fit: Vec<f64>,
    table3_learned: Vec<f64>,
    table3_unlearned: Vec<f64>,
    used: Vec<usize>,
    still_random: Vec<usize>,
    seconds: Vec<f64>,
}

fn compare(demos: &DemosArg, seeds: u64, out: Option<&Path>) -> Result<()> {
    let corpus = demos.load()?;
    let source = demos.path.display().to_string();
    let algorithms = [
        (Update::Gradient, false),
        (Update::ScaledGradient, false),
        (Update::Gradient, true),
        (Update::Multiplicative, false),
        (Update::Multiplicative, true),
        (Update::LeastSquares, false),
        (Update::LeastSquares, true),
    ];
    let bar = ProgressBar::new(3 * algorithms.len() as u64 * seeds);
    bar.set_style(
        ProgressStyle::with_template("compare [{bar:30}] {pos}/{len} {msg} [{elapsed}<{eta}]").expect("valid template"),
    );
    let mut rows = Vec::new();
    for (n, k) in tvsyn_run::paper::SYNERGY_SETS {
        for (update, refit) in algorithms {
            let mut row = CompareRow {
                n,
                k,
                algorithm: String::new(),
                seeds: (0..seeds).collect(),
                iterations: vec![],
                r2_fit: vec![],
                table3_learned: vec![],
                table3_unlearned: vec![],
                used: vec![],
                still_random: vec![],
                seconds: vec![],
            };
            for seed in 0..seeds {
                let mut options = ExtractOptions { restarts: 1, ..ExtractOptions::new(n, k, seed) };
                options.algorithm.update = update;
                options.algorithm.refit = refit;
                let fit = fit(&corpus, &source, &options, &Quiet)?;
                let m = &fit.metadata;
                bar.set_message(format!("N={n} K={k} {} seed {seed}", m.algorithm));
                row.algorithm = m.algorithm.clone();
                row.iterations.push(m.iterations);
                row.r2_fit.push(m.r2_grand_mean_history.last().copied().unwrap_or(f64::NAN));
                row.table3_learned.push(fit.table3.learned_paper.mean);
                row.table3_unlearned.push(fit.table3.unlearned_paper.mean);
                let (used, random) = used_and_random(&m.usage);
                row.used.push(used);
                row.still_random.push(random);
                row.seconds.push(m.seconds);
                bar.inc(1);
            }
            rows.push(row);
        }
    }
    bar.finish_and_clear();
    let table = compare_table(&rows, seeds);
    print!("{table}");
    if let Some(out) = out {
        tvsyn_files::write_bytes(out, table.as_bytes())?;
        let json = out.with_extension("json");
        tvsyn_files::write_bytes(&json, serde_json::to_string_pretty(&rows)?.as_bytes())?;
        println!("wrote {} and {}", out.display(), json.display());
    }
    Ok(())
}

/// The comparison's table in markdown.
fn compare_table(rows: &[CompareRow], seeds: u64) -> String {
    let stat = |v: &[f64]| {
        let m = MeanSd::of_population(v);
        format!("{:.3} +- {:.3}", m.mean, m.sd)
    };
    let list = |v: &[usize]| v.iter().map(usize::to_string).collect::<Vec<_>>().join(" ");
    let mut table = format!(
        "Seeds {}; mean +- sd over seeds; Table 3 is the mean over patterns (eq. 17); used: synergies with at least \
         {:.0} % of the reconstruction energy, per seed; still random: cosine to the initialisation above {STILL_RANDOM}\n\n\
         | N, K | algorithm | iterations | seconds | R2 fit (grand mean) | Table 3 learned | Table 3 unlearned | used | still random |\n\
         | --- | --- | --- | ---: | --- | --- | --- | --- | --- |\n",
        list(&(0..seeds as usize).collect::<Vec<_>>()),
        100.0 * USED_SHARE
    );
    for r in rows {
        table += &format!(
            "| {}, {} | {}{} | {} | {:.2} | {} | {} | {} | {} | {} |\n",
            r.n,
            r.k,
            r.algorithm,
            if r.algorithm == "gradient" { " (paper)" } else { "" },
            list(&r.iterations),
            r.seconds.iter().sum::<f64>() / r.seconds.len() as f64,
            stat(&r.r2_fit),
            stat(&r.table3_learned),
            stat(&r.table3_unlearned),
            list(&r.used),
            list(&r.still_random),
        );
    }
    table
}
