//! `cargo xtask <job>`: the project's build system (aliased in `.cargo/config.toml`).
//!
//! Jobs are plain Rust calling the library crates, so they run the same on every
//! machine with a Rust toolchain and nothing else.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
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
    /// The paper's experiment end to end (`tvsyn reproduce-paper`, built in release; its
    /// --help lists the options: --profile smoke|quick|paper, --demos, --seeds, --out,
    /// --force, --jobs).
    #[command(disable_help_flag = true)]
    ReproducePaper {
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// tvsyn's policies against an independent PyTorch model (tests/reference/policy_reference.py)
    /// at the paper's sizes (hidden 256, 262 steps, batch 4): positions, loss, every
    /// gradient, one Adam step and a rollout, f64 and f32. Needs python3 with torch,
    /// numpy and safetensors (pip install torch numpy safetensors). --fixture rewrites the
    /// small fixture that `cargo test` checks without PyTorch.
    TorchReference {
        #[arg(long)]
        fixture: bool,
    },
    /// CI's regression check: the smoke profile into target/smoke, its report.json compared
    /// with tests/expected/smoke-report.json (tolerances in docs/reproduce.md). --bless
    /// writes the new report there instead, when a change of the numbers is intended.
    Smoke {
        #[arg(long)]
        bless: bool,
    },
}

/// The workspace root: xtask lives one folder below it.
fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("xtask is inside the workspace").to_path_buf()
}

/// Where the canonical corpus lives in the repository.
pub const DATASET: &str = "datasets/jqk-synthetic";

fn main() -> Result<()> {
    // `smoke` trains in process through candle, as `tvsyn` does (keep_freed_memory's doc).
    tvsyn_policy::keep_freed_memory();
    match Xtask::parse().job {
        Job::GenDataset => gen_dataset(),
        Job::Bench => bench(),
        Job::Smoke { bless } => smoke(bless),
        Job::TorchReference { fixture } => torch_reference(fixture),
        Job::ReproducePaper { args } => {
            // A release build: the dev profile's build gives the same numbers (measured: the
            // quick profile's report.json equal but for the times) about 20 % slower (a
            // training step of the proposed model at one thread: 31.6 against 25.4 ms; the
            // quick profile 15.6 against 13.0 min).
            let status = std::process::Command::new(env!("CARGO"))
                .args(["run", "--release", "--quiet", "-p", "tvsyn-cli", "--", "reproduce-paper"])
                .args(&args)
                .current_dir(root())
                .status()?;
            std::process::exit(status.code().unwrap_or(1));
        }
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
    std::env::set_current_dir(root())?;
    std::fs::create_dir_all("target/bench")?;
    let ours_json = root().join("target/bench/training_step.json");
    for (package, bench, candle_threads) in
        [("tvsyn-policy", "training_step", Some("1")), ("tvsyn-synergy", "extraction", None)]
    {
        let mut command = std::process::Command::new(env!("CARGO"));
        command.args(["bench", "--locked", "-p", package, "--bench", bench]).env("TVSYN_BENCH_JSON", &ours_json);
        if let Some(threads) = candle_threads {
            command.env("CANDLE_NUM_THREADS", threads).env("RAYON_NUM_THREADS", threads);
        }
        let status = command.status()?;
        anyhow::ensure!(status.success(), "cargo bench -p {package} --bench {bench} failed: {status}");
        if package == "tvsyn-policy" {
            against_pytorch(&ours_json)?;
        }
    }
    Ok(())
}

/// The same training steps in PyTorch (tests/reference/policy_bench.py), right after
/// ours on the same machine and threads, when python3 has torch; else says how to get it.
fn against_pytorch(ours_json: &Path) -> Result<()> {
    let python = std::env::var("PYTHON").unwrap_or_else(|_| "python3".to_string());
    let ours: serde_json::Value = serde_json::from_slice(&std::fs::read(ours_json)?)?;
    let threads = ours["threads"].as_u64().unwrap_or(1).to_string();
    let output = std::process::Command::new(&python)
        .args(["tests/reference/policy_bench.py", "--threads", &threads])
        .stderr(std::process::Stdio::inherit())
        .output();
    let output = match output {
        Ok(o) if o.status.success() => o,
        _ => {
            println!("\nPyTorch: not compared ({python} with torch, numpy and safetensors runs it: pip install torch numpy safetensors)");
            return Ok(());
        }
    };
    let torch: serde_json::Value = serde_json::from_slice(&output.stdout).context("policy_bench.py's output")?;
    println!(
        "\nagainst PyTorch {} in the same run ({} threads each, {}):\n\n| model | batch | tvsyn step ms | PyTorch step ms | tvsyn speed-up |\n|---|---|---|---|---|",
        torch["torch"].as_str().unwrap_or("?"),
        threads,
        ours["cpu"].as_str().unwrap_or("?")
    );
    for theirs in torch["steps"].as_array().into_iter().flatten() {
        let same = |o: &&serde_json::Value| o["model"] == theirs["model"] && o["batch"] == theirs["batch"];
        if let Some(o) = ours["steps"].as_array().into_iter().flatten().find(same) {
            let (a, b) = (o["ms"].as_f64().unwrap_or(f64::NAN), theirs["ms"].as_f64().unwrap_or(f64::NAN));
            println!(
                "| {} | {} | {a:.1} | {b:.1} | {:.2} x |",
                theirs["model"].as_str().unwrap_or("?"),
                theirs["batch"],
                b / a
            );
        }
    }
    Ok(())
}

/// The committed small fixture of the PyTorch reference, and the sizes it is written at.
const TORCH_FIXTURE: &str = "tests/fixtures/torch-reference-small.safetensors";
const TORCH_FIXTURE_SIZES: [&str; 10] =
    ["--hidden", "12", "--steps", "24", "--batch", "2", "--rollout-steps", "24", "--k", "5"];

fn torch_reference(fixture: bool) -> Result<()> {
    std::env::set_current_dir(root())?;
    let python = std::env::var("PYTHON").unwrap_or_else(|_| "python3".to_string());
    let probe = std::process::Command::new(&python).args(["-c", "import torch, numpy, safetensors"]).status();
    if !probe.is_ok_and(|s| s.success()) {
        anyhow::bail!(
            "{python} cannot import torch, numpy and safetensors: pip install torch numpy safetensors (or set PYTHON)"
        );
    }
    let script = "tests/reference/policy_reference.py";
    let run_python = |out: &str, extra: &[&str]| -> Result<()> {
        let status = std::process::Command::new(&python).args([script, "--out", out]).args(extra).status()?;
        anyhow::ensure!(status.success(), "{script} failed: {status}");
        Ok(())
    };
    if fixture {
        run_python(TORCH_FIXTURE, &TORCH_FIXTURE_SIZES)?;
        return Ok(());
    }
    std::fs::create_dir_all("target/torch-reference")?;
    let out = "target/torch-reference/paper-sizes.safetensors";
    run_python(out, &[])?;
    let status = std::process::Command::new(env!("CARGO"))
        .args(["test", "--release", "--locked", "-p", "tvsyn-policy", "--test", "torch_reference", "--"])
        .args(["--ignored", "--nocapture", "the_papers_sizes"])
        .env("TVSYN_TORCH_REFERENCE", out)
        .status()?;
    anyhow::ensure!(status.success(), "tvsyn differs from the PyTorch reference (the table above)");
    Ok(())
}

/// Where the smoke profile's expected report lives.
const SMOKE_EXPECTED: &str = "tests/expected/smoke-report.json";

fn smoke(bless: bool) -> Result<()> {
    std::env::set_current_dir(root())?;
    let out = "target/smoke";
    // From scratch: the stage cache knows inputs and configuration, not the code under test.
    if Path::new(out).exists() {
        std::fs::remove_dir_all(out)?;
    }
    let started = std::time::Instant::now();
    tvsyn_cli::run(["tvsyn", "reproduce-paper", "--profile", "smoke", "--out", out, "--force"])?;
    println!("smoke profile: {:.0} s", started.elapsed().as_secs_f64());
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(Path::new(out).join("report.json"))?)?;
    if bless {
        std::fs::create_dir_all("tests/expected")?;
        std::fs::write(SMOKE_EXPECTED, serde_json::to_string_pretty(&report)? + "\n")?;
        println!("blessed: wrote {SMOKE_EXPECTED}; commit it with the change that moved the numbers");
        return Ok(());
    }
    let expected: serde_json::Value = serde_json::from_slice(
        &std::fs::read(SMOKE_EXPECTED).with_context(|| format!("reading {SMOKE_EXPECTED} (make it with --bless)"))?,
    )?;
    let differences = smoke_differences(&expected, &report);
    if !differences.is_empty() {
        anyhow::bail!(
            "the smoke profile's numbers moved ({} differences):\n  {}\nIf the change is intended, run `cargo xtask smoke --bless` and commit {SMOKE_EXPECTED}.",
            differences.len(),
            differences.join("\n  ")
        );
    }
    println!("smoke report matches {SMOKE_EXPECTED}");
    Ok(())
}

/// Compares the figures that must not move: Table 3 (R2 to 1e-6, iterations exactly),
/// Table 4 success rates under both rules and on the arm, stopped trials (exactly: they
/// are counts out of 48 and 33, or 16 and 11),
/// parameter counts (exactly) and final training losses (1e-3 relative). Times and paths
/// are left out.
fn smoke_differences(expected: &serde_json::Value, actual: &serde_json::Value) -> Vec<String> {
    use serde_json::Value;
    let mut out = Vec::new();
    let mut compare = |path: String, e: &Value, a: &Value, tolerance: f64, relative: bool| {
        out.extend(difference(&path, e, a, tolerance, relative));
    };
    let keys = |v: &Value| -> Vec<String> { v.as_object().map_or(Vec::new(), |o| o.keys().cloned().collect()) };
    for set in keys(&expected["table3"]) {
        for split in ["learned", "unlearned"] {
            for stat in ["mean", "sd"] {
                let (e, a) = (&expected["table3"][&set][split][stat], &actual["table3"][&set][split][stat]);
                compare(format!("table3.{set}.{split}.{stat}"), e, a, 1e-6, false);
            }
        }
        compare(
            format!("table3.{set}.iterations"),
            &expected["table3"][&set]["iterations"],
            &actual["table3"][&set]["iterations"],
            0.0,
            false,
        );
    }
    let (e4, a4) = (&expected["table4"]["autoregressive"], &actual["table4"]["autoregressive"]);
    for model in keys(e4) {
        for field in ["learned", "unlearned", "total", "n_learned", "n_unlearned", "seeds"] {
            compare(format!("table4.{model}.{field}"), &e4[&model][field], &a4[&model][field], 1e-9, false);
        }
        for field in ["learned", "unlearned", "total"] {
            let (e, a) = (&e4[&model]["both_rule"][field], &a4[&model]["both_rule"][field]);
            compare(format!("table4.{model}.both_rule.{field}"), e, a, 1e-9, false);
        }
        let (el, al) = (e4[&model]["final_loss"].as_array(), a4[&model]["final_loss"].as_array());
        match (el, al) {
            (Some(el), Some(al)) if el.len() == al.len() => {
                for (i, (e, a)) in el.iter().zip(al).enumerate() {
                    compare(format!("table4.{model}.final_loss[{i}]"), e, a, 1e-3, true);
                }
            }
            _ => compare(
                format!("table4.{model}.final_loss"),
                &e4[&model]["final_loss"],
                &a4[&model]["final_loss"],
                0.0,
                false,
            ),
        }
    }
    let (er, ar) = (&expected["table4"]["robot"], &actual["table4"]["robot"]);
    for model in keys(er) {
        for field in ["learned", "unlearned", "total", "stopped", "seeds"] {
            compare(format!("table4.robot.{model}.{field}"), &er[&model][field], &ar[&model][field], 1e-9, false);
        }
    }
    for model in keys(&expected["parameters"]) {
        compare(
            format!("parameters.{model}"),
            &expected["parameters"][&model],
            &actual["parameters"][&model],
            0.0,
            false,
        );
    }
    out
}

/// `path: expected E, got A` when `a` is further than `tolerance` from `e` (relative to
/// |e| when `relative`); anything but numbers must be equal.
fn difference(
    path: &str,
    e: &serde_json::Value,
    a: &serde_json::Value,
    tolerance: f64,
    relative: bool,
) -> Option<String> {
    match (e.as_f64(), a.as_f64()) {
        (Some(x), Some(y)) => {
            let scale = if relative { x.abs().max(1e-12) } else { 1.0 };
            (((x - y) / scale).abs() > tolerance).then(|| format!("{path}: expected {x}, got {y}"))
        }
        _ => (e != a).then(|| format!("{path}: expected {e}, got {a}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_smoke_check_passes_equal_reports_and_names_each_moved_figure() {
        let report = serde_json::json!({
            "table3": {"N4_K25": {"learned": {"mean": 0.7, "sd": 0.03}, "unlearned": {"mean": 0.6, "sd": 0.05}, "iterations": 79, "seconds": 0.2}},
            "table4": {"autoregressive": {"baseline_a": {
                "learned": 6.25, "unlearned": 9.09, "total": 7.4, "n_learned": 48, "n_unlearned": 33, "seeds": 1,
                "both_rule": {"learned": 0.0, "unlearned": 3.0, "total": 1.2}, "final_loss": [12.5]}}},
            "parameters": {"baseline_a": 269826},
            "seconds": {"training": 10.0}
        });
        assert!(smoke_differences(&report, &report).is_empty());
        let mut moved = report.clone();
        moved["seconds"]["training"] = 99.0.into(); // times are not compared
        moved["table4"]["autoregressive"]["baseline_a"]["final_loss"][0] = 12.5001.into(); // within 1e-3
        assert!(smoke_differences(&report, &moved).is_empty());
        moved["table4"]["autoregressive"]["baseline_a"]["learned"] = 8.33.into();
        moved["table3"]["N4_K25"]["iterations"] = 80.into();
        moved["parameters"]["baseline_a"] = 1.into();
        let found = smoke_differences(&report, &moved);
        assert_eq!(found.len(), 3, "{found:?}");
        assert!(found[1].starts_with("table4.baseline_a.learned: expected 6.25, got 8.33"), "{found:?}");
    }
}
