//! Studies of the extraction itself: the (N, K) sweep that chooses N and K from data
//! (R2 on the learned and on the held-out demonstrations over seeds), and the comparison
//! of the paper's algorithm with the project's options at the paper's three (N, K). Each
//! writes its table (markdown), its numbers (JSON) and, for the sweep, a figure.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;
use tvsyn_demos::{Corpus, Split};
use tvsyn_figures::{SweepFigure, SweepPoint};
use tvsyn_files::write_json;
use tvsyn_run::MeanSd;
use tvsyn_synergy::{r2, Algorithm, R2Definition, SynergyUpdate};

use crate::extraction::{fit, used_and_random, AlgorithmOptions, ExtractOptions, Fit, STILL_RANDOM, USED_SHARE};
use crate::{Error, Progress, Quiet, Result};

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

/// What a study wrote: its table (also printed by the CLI) and its files.
#[derive(Clone, Debug)]
pub struct Study {
    pub table: String,
    pub files: Vec<PathBuf>,
}

fn pooled_r2(corpus: &Corpus, fit: &Fit, split: Split) -> f64 {
    let idx: Vec<usize> = (0..corpus.len()).filter(|&i| corpus.demos()[i].split == split).collect();
    let residuals: Vec<Vec<f64>> =
        idx.iter().map(|&i| fit.encodings[i].residual(fit.signals.get(i), &fit.synergies)).collect();
    let xs: Vec<&[f64]> = idx.iter().map(|&i| fit.signals.get(i)).collect();
    let rs: Vec<&[f64]> = residuals.iter().map(Vec::as_slice).collect();
    r2(&xs, &rs, 4, R2Definition::GrandMean)
}

/// Extracts every (N, K) of the grid from seeds `0..seeds` (one restart each) and writes
/// `sweep.md`, `sweep.json` and `sweep.png`/`.svg` into `out`.
pub fn sweep(
    corpus: &Corpus,
    source: &str,
    (ns, ks): (&[usize], &[usize]),
    seeds: u64,
    algorithm: &AlgorithmOptions,
    out: &Path,
    progress: &dyn Progress,
) -> Result<Study> {
    let task = progress.task("sweep", Some((ns.len() * ks.len()) as u64 * seeds));
    let mut cells = Vec::new();
    for &n in ns {
        for &k in ks {
            let started = Instant::now();
            let (mut learned, mut held_out) = (Vec::new(), Vec::new());
            for seed in 0..seeds {
                task.set(cells.len() as u64 * seeds + seed, &format!("N={n} K={k} seed {seed}"));
                let options = ExtractOptions { n, k, seed, restarts: 1, algorithm: algorithm.clone() };
                let fit = fit(corpus, source, &options, &Quiet)?;
                learned.push(pooled_r2(corpus, &fit, Split::Learned));
                held_out.push(pooled_r2(corpus, &fit, Split::Unlearned));
            }
            let (l, h) = (MeanSd::of_population(&learned), MeanSd::of_population(&held_out));
            let (learned_mean, learned_sd, held_out_mean, held_out_sd) = (l.mean, l.sd, h.mean, h.sd);
            let seconds = started.elapsed().as_secs_f64();
            cells.push(SweepCell {
                n,
                k,
                learned,
                held_out,
                learned_mean,
                learned_sd,
                held_out_mean,
                held_out_sd,
                seconds,
            });
        }
    }
    drop(task);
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
    std::fs::create_dir_all(out).map_err(Error::io(out))?;
    let (md, json) = (out.join("sweep.md"), out.join("sweep.json"));
    tvsyn_files::write_bytes(&md, table.as_bytes())?;
    write_json(&json, &cells)?;
    let point = |c: &SweepCell| SweepPoint {
        n: c.n,
        k: c.k,
        learned_mean: c.learned_mean,
        learned_sd: c.learned_sd,
        held_out_mean: c.held_out_mean,
        held_out_sd: c.held_out_sd,
    };
    let points: Vec<SweepPoint> = cells.iter().map(point).collect();
    let (png, svg) = tvsyn_figures::save(&SweepFigure { cells: &points }, &out.join("sweep.png"))?;
    Ok(Study { table, files: vec![md, json, png, svg] })
}

/// One algorithm at one (N, K) over seeds.
#[derive(Clone, Debug, Serialize)]
pub struct CompareRow {
    pub n: usize,
    pub k: usize,
    pub algorithm: Algorithm,
    pub seeds: Vec<u64>,
    pub iterations: Vec<usize>,
    pub r2_fit: Vec<f64>,
    pub table3_learned: Vec<f64>,
    pub table3_unlearned: Vec<f64>,
    pub used: Vec<usize>,
    pub still_random: Vec<usize>,
    pub seconds: Vec<f64>,
}

/// The updates compared, with and without the amplitude refit.
const ALGORITHMS: [(SynergyUpdate, bool); 7] = [
    (SynergyUpdate::Gradient, false),
    (SynergyUpdate::ScaledGradient, false),
    (SynergyUpdate::Gradient, true),
    (SynergyUpdate::Multiplicative, false),
    (SynergyUpdate::Multiplicative, true),
    (SynergyUpdate::LeastSquares, false),
    (SynergyUpdate::LeastSquares, true),
];

/// The paper's algorithm: its projected gradient, no refit.
const PAPER: Algorithm = Algorithm { update: SynergyUpdate::Gradient, refit_amplitudes: false };

/// One algorithm at one (N, K) from seeds `0..seeds`.
fn compare_row(
    corpus: &Corpus,
    source: &str,
    (n, k): (usize, usize),
    (update, refit_amplitudes): (SynergyUpdate, bool),
    seeds: u64,
) -> Result<CompareRow> {
    let mut row = CompareRow {
        n,
        k,
        algorithm: Algorithm { update, refit_amplitudes },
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
        (options.algorithm.update, options.algorithm.refit) = (update, refit_amplitudes);
        let fit = fit(corpus, source, &options, &Quiet)?;
        let m = &fit.metadata;
        row.iterations.push(m.iterations);
        row.r2_fit.push(m.r2_grand_mean_history.last().copied().unwrap_or(f64::NAN));
        row.table3_learned.push(fit.table3.learned_paper.mean);
        row.table3_unlearned.push(fit.table3.unlearned_paper.mean);
        let (used, random) = used_and_random(&m.usage);
        row.used.push(used);
        row.still_random.push(random);
        row.seconds.push(m.seconds);
    }
    Ok(row)
}

/// Every algorithm at the paper's three (N, K) from seeds `0..seeds`; writes the table
/// to `out` and the rows beside it as JSON, where `out` is given.
pub fn compare(
    corpus: &Corpus,
    source: &str,
    seeds: u64,
    out: Option<&Path>,
    progress: &dyn Progress,
) -> Result<Study> {
    let task = progress.task("compare", Some(tvsyn_run::paper::SYNERGY_SETS.len() as u64 * ALGORITHMS.len() as u64));
    let mut rows = Vec::new();
    for set in tvsyn_run::paper::SYNERGY_SETS {
        for algorithm in ALGORITHMS {
            task.set(rows.len() as u64, &format!("N={} K={} {:?} refit {}", set.0, set.1, algorithm.0, algorithm.1));
            rows.push(compare_row(corpus, source, set, algorithm, seeds)?);
        }
    }
    drop(task);
    let table = compare_table(&rows, seeds);
    let mut files = Vec::new();
    if let Some(out) = out {
        let json = out.with_extension("json");
        tvsyn_files::write_bytes(out, table.as_bytes())?;
        write_json(&json, &rows)?;
        files = vec![out.to_path_buf(), json];
    }
    Ok(Study { table, files })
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
            if r.algorithm == PAPER { " (paper)" } else { "" },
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
