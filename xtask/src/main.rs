//! `cargo xtask <job>`: the project's build system (aliased in `.cargo/config.toml`).
//!
//! Jobs are plain Rust calling the library crates, so they run the same on every
//! machine with a Rust toolchain and nothing else.

use std::path::{Path, PathBuf};

use anyhow::Result;
use clap::{Parser, Subcommand};
use tvsyn_demos::synth::SynthConfig;

#[derive(Parser)]
#[command(name = "cargo xtask", about = "tvsyn's build jobs")]
struct Xtask {
    #[command(subcommand)]
    job: Job,
}

#[derive(Subcommand)]
enum Job {
    /// Regenerate the canonical synthetic corpus under datasets/jqk-synthetic/ (byte for
    /// byte, from its fixed seed) and its figures.
    GenDataset,
    /// Run the benchmarks (release build): training step and generation of the fused LSTM
    /// against candle_nn's LSTM (tvsyn-policy), then synergy extraction (tvsyn-synergy).
    /// Candle's thread pool is held at one thread for the policy, the arrangement
    /// docs/policy.md measured.
    Bench,
}

/// The workspace root: xtask lives one folder below it.
fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("xtask is inside the workspace").to_path_buf()
}

/// Where the canonical corpus lives in the repository.
pub const DATASET: &str = "datasets/jqk-synthetic";

fn main() -> Result<()> {
    match Xtask::parse().job {
        Job::GenDataset => gen_dataset(),
        Job::Bench => bench(),
    }
}

fn gen_dataset() -> Result<()> {
    // Relative paths from the root, so figures and messages are the same on every machine.
    std::env::set_current_dir(root())?;
    let dir = PathBuf::from(DATASET);
    let config = SynthConfig::default();
    let corpus = tvsyn_cli::demos::write_synthetic_corpus(&config, &dir, true)?;
    println!("wrote {} demonstrations (seed {}) to {}", corpus.len(), config.seed, dir.display());
    let figures = dir.join("figures");
    let demos = dir.display().to_string();
    let corpus_png = figures.join("corpus.png");
    let strokes_png = figures.join("strokes-jqk-1.png");
    let (corpus_png, strokes_png) = (corpus_png.display().to_string(), strokes_png.display().to_string());
    tvsyn_cli::run(["tvsyn", "demos", "plot", "--demos", &demos, "--out", &corpus_png])?;
    tvsyn_cli::run(["tvsyn", "demos", "strokes", "--pattern", "jqk", "--trial", "1", "--out", &strokes_png])?;
    tvsyn_cli::run(["tvsyn", "demos", "stats", "--demos", &demos])?;
    Ok(())
}

fn bench() -> Result<()> {
    for (package, bench, candle_threads) in
        [("tvsyn-policy", "training_step", Some("1")), ("tvsyn-synergy", "extraction", None)]
    {
        let mut command = std::process::Command::new(env!("CARGO"));
        command.args(["bench", "-p", package, "--bench", bench]).current_dir(root());
        if let Some(threads) = candle_threads {
            command.env("CANDLE_NUM_THREADS", threads).env("RAYON_NUM_THREADS", threads);
        }
        let status = command.status()?;
        anyhow::ensure!(status.success(), "cargo bench -p {package} --bench {bench} failed: {status}");
    }
    Ok(())
}
