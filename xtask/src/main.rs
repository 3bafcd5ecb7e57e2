//! `cargo xtask <job>`: the project's build system (aliased in `.cargo/config.toml`).
//!
//! Jobs are plain Rust that run cargo and the `tvsyn` binary, so they run the same on
//! every machine with a Rust toolchain. xtask depends on no crate of the workspace (it
//! never compiles candle): it builds in seconds, and the heavy build is `tvsyn`'s alone.

mod slurm;

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use tvsyn_run::report::StopCounts;
use tvsyn_run::{ModelKey, ModelKind, Report};

#[derive(Parser)]
#[command(name = "cargo xtask", about = "tvsyn's build jobs")]
struct Xtask {
    #[command(subcommand)]
    job: Job,
}

#[derive(Subcommand)]
enum Job {
    /// Regenerate the synthetic corpora under datasets/ (byte for byte, from their fixed
    /// seeds) and their figures: jqk-synthetic/ (the paper's task) and tool-paths/ (3-D
    /// tool paths, the general experiment's).
    GenDataset,
    /// Run the benchmarks (release build): training step and generation of the fused LSTM
    /// against candle_nn's LSTM (tvsyn-policy), the real step of `tvsyn train` on the
    /// committed corpus beside the command's own (tvsyn-experiment), synergy extraction
    /// (tvsyn-synergy), then the round trip of `tvsyn serve` on loopback (tvsyn-serve).
    /// Candle's thread pool is held at one thread for the policy, the arrangement
    /// docs/notes/2026-12-22-training-studies.md measured.
    Bench,
    /// The paper's experiment end to end, built in release: --profile smoke (a minute),
    /// regression (8 min), quick (45 min, the default), long (95 min) or paper (days).
    ///
    /// `tvsyn reproduce-paper` with the arguments given; its --help lists the options
    /// (--profile, --demos, --seeds, --out, --force, --jobs, ...). Times are on 2 cores.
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
    /// CI's regression check: the regression profile (models clearly above chance) into
    /// target/regression, every field of its report.json compared with
    /// tests/expected/regression-report.json (tolerances in docs/reproduce.md). --bless
    /// prints what changed and writes the new report there, when a change is intended.
    Regression {
        #[arg(long)]
        bless: bool,
    },
    /// The Slurm executor against a real one-node Slurm cluster started here (root;
    /// installs Debian's slurm-wlm and munge when missing): the regression profile through
    /// Slurm, then with one training cancelled and one warned of its time limit and
    /// resubmitted; both reports compared with the regression profile's expected one. The
    /// daemons it starts are stopped at the end.
    SlurmTest,
    /// The smoke profile (a few epochs per model: the whole pipeline runs, about 2 minutes)
    /// into target/smoke, with the dev build the tests share.
    Smoke,
}

/// The workspace root: xtask lives one folder below it.
fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("xtask is inside the workspace").to_path_buf()
}

/// Where the canonical corpus lives in the repository.
pub const DATASET: &str = "datasets/jqk-synthetic";
/// The second synthetic task (3-D tool paths), on which the general experiment runs.
pub const TOOL_DATASET: &str = "datasets/tool-paths";

fn main() -> Result<()> {
    match Xtask::parse().job {
        Job::GenDataset => gen_dataset(),
        Job::Bench => bench(),
        Job::Regression { bless } => regression(bless),
        Job::TorchReference { fixture } => torch_reference(fixture),
        Job::SlurmTest => slurm::slurm_test(),
        Job::Smoke => tvsyn(&["reproduce-paper", "--profile", "smoke", "--out", "target/smoke", "--force"]),
        Job::ReproducePaper { args } => {
            // A release build: the dev profile's gives the same numbers, more slowly
            // (docs/notes/2026-12-20-measurements-behind-the-code.md).
            let status = std::process::Command::new(env!("CARGO"))
                .args(["run", "--release", "--quiet", "-p", "tvsyn-cli", "--", "reproduce-paper"])
                .args(&args)
                .current_dir(root())
                .status()?;
            std::process::exit(status.code().unwrap_or(1));
        }
    }
}

/// Builds the workspace's binaries in the dev profile (once per process) and returns the
/// `tvsyn` it made. The whole workspace is selected so that features resolve as they do for
/// `cargo test --workspace` and the build is the tests' one (`-p tvsyn-cli` resolves them
/// for that package alone and recompiles candle); the dev build gives the release build's
/// numbers.
fn dev_tvsyn() -> Result<PathBuf> {
    static BUILT: std::sync::OnceLock<()> = std::sync::OnceLock::new();
    if BUILT.get().is_none() {
        let status = std::process::Command::new(env!("CARGO"))
            .args(["build", "--quiet", "--locked", "--workspace", "--bins"])
            .current_dir(root())
            .status()?;
        anyhow::ensure!(status.success(), "building tvsyn failed: {status}");
        BUILT.get_or_init(|| ());
    }
    Ok(root().join("target/debug/tvsyn"))
}

/// Runs `tvsyn` (the dev build, [`dev_tvsyn`]) from the repository root.
fn tvsyn(args: &[&str]) -> Result<()> {
    let status = std::process::Command::new(dev_tvsyn()?).args(args).current_dir(root()).status()?;
    anyhow::ensure!(status.success(), "tvsyn {} failed: {status}", args.join(" "));
    Ok(())
}

fn gen_dataset() -> Result<()> {
    // Relative paths from the root, so figures and messages are the same on every machine.
    tvsyn(&["demos", "generate", "--out", DATASET, "--force"])?;
    let corpus_png = format!("{DATASET}/figures/corpus.png");
    let strokes_png = format!("{DATASET}/figures/strokes-jqk-1.png");
    tvsyn(&["demos", "plot", "--demos", DATASET, "--out", &corpus_png])?;
    tvsyn(&["demos", "strokes", "--pattern", "jqk", "--trial", "1", "--out", &strokes_png])?;
    tvsyn(&["demos", "stats", "--demos", DATASET])?;
    tvsyn(&["demos", "generate", "--task", "tool-paths", "--out", TOOL_DATASET, "--force"])?;
    let tool_png = format!("{TOOL_DATASET}/figures/corpus.png");
    tvsyn(&["demos", "plot", "--demos", TOOL_DATASET, "--out", &tool_png])?;
    tvsyn(&["demos", "stats", "--demos", TOOL_DATASET])?;
    Ok(())
}

fn bench() -> Result<()> {
    std::env::set_current_dir(root())?;
    std::fs::create_dir_all("target/bench")?;
    let ours_json = root().join("target/bench/training_step.json");
    for (package, bench, candle_threads) in [
        ("tvsyn-policy", "training_step", Some("1")),
        ("tvsyn-experiment", "real_step", Some("1")),
        ("tvsyn-synergy", "extraction", None),
        ("tvsyn-serve", "latency", Some("1")),
    ] {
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
const TORCH_FIXTURE_SIZES: [&str; 12] =
    ["--hidden", "12", "--steps", "24", "--batch", "2", "--rollout-steps", "24", "--n", "3", "--k", "5"];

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

/// Where the regression profile's expected report lives.
const EXPECTED: &str = "tests/expected/regression-report.json";

fn regression(bless: bool) -> Result<()> {
    std::env::set_current_dir(root())?;
    let out = "target/regression";
    // From scratch: the stage cache knows inputs and configuration, not the code under test.
    if Path::new(out).exists() {
        std::fs::remove_dir_all(out)?;
    }
    let started = std::time::Instant::now();
    tvsyn(&["reproduce-paper", "--profile", "regression", "--out", out, "--force"])?;
    println!("regression profile: {:.0} s", started.elapsed().as_secs_f64());
    let report_file = Path::new(out).join("report.json");
    if !bless {
        return compare_with_expected(&report_file);
    }
    let bytes = std::fs::read(&report_file)?;
    let report: serde_json::Value = serde_json::from_slice(&bytes)?;
    let expected: Option<serde_json::Value> =
        std::fs::read(EXPECTED).ok().and_then(|bytes| serde_json::from_slice(&bytes).ok());
    {
        // A report that differs from itself holds a null or a NaN: never the reference;
        // nor one whose numbers could not catch a broken rule, model or monitor.
        let typed: Report = serde_json::from_slice(&bytes).context("the report is not a tvsyn report")?;
        let mut unusable = report_differences(&report, &report);
        unusable.extend(too_weak_to_bless(&typed));
        if !unusable.is_empty() {
            anyhow::bail!("this run's report cannot be blessed:\n  {}", unusable.join("\n  "));
        }
        match &expected {
            Some(expected) => {
                let changed = report_differences(expected, &report);
                println!("{} field(s) changed:\n  {}", changed.len(), changed.join("\n  "));
            }
            None => println!("no readable {EXPECTED} before: every field is new"),
        }
        std::fs::create_dir_all("tests/expected")?;
        std::fs::write(EXPECTED, serde_json::to_string_pretty(&report)? + "\n")?;
        println!("blessed: wrote {EXPECTED}; commit it with the change that moved the numbers");
    }
    Ok(())
}

/// Why a regression report cannot be the reference: a proposed model under three times
/// the chance level (a broken model or rule would hide among chance-level numbers), or an
/// arm that stopped no trial by leaving the workspace, or none by a joint limit or an
/// oscillation (a broken safety monitor would pass unseen).
fn too_weak_to_bless(report: &Report) -> Vec<String> {
    let mut why = Vec::new();
    let floor = 3.0 * report.chance_percent;
    for (key, entry) in &report.table4.autoregressive {
        let proposed = key.parse::<ModelKey>().is_ok_and(|m| m.kind() == ModelKind::Proposed);
        if proposed && entry.rates.total < floor {
            why.push(format!("{key} writes {:.1} % in total, under 3 x chance ({floor:.1} %)", entry.rates.total));
        }
    }
    let stops =
        |count: fn(&StopCounts) -> usize| report.table4.robot.values().map(|r| count(&r.stopped_by)).sum::<usize>();
    if stops(|s| s.workspace) == 0 {
        why.push("the arm stopped no trial for leaving the workspace: that stop is not shown to work".to_string());
    }
    if stops(|s| s.joint_limit + s.oscillation) == 0 {
        why.push(
            "the arm stopped no trial at a joint limit or for oscillating: those stops are not shown to work".into(),
        );
    }
    why
}

/// Compares a regression-profile report with the expected one, every field; both must
/// read as tvsyn reports.
fn compare_with_expected(report_file: &Path) -> Result<()> {
    let bytes = std::fs::read(report_file).with_context(|| format!("reading {}", report_file.display()))?;
    serde_json::from_slice::<Report>(&bytes)
        .with_context(|| format!("{}: not a tvsyn report", report_file.display()))?;
    let report: serde_json::Value = serde_json::from_slice(&bytes)?;
    let expected: serde_json::Value = std::fs::read(root().join(EXPECTED))
        .ok()
        .and_then(|bytes| serde_json::from_slice(&bytes).ok())
        .with_context(|| format!("reading {EXPECTED} (make it with --bless)"))?;
    let differences = report_differences(&expected, &report);
    if !differences.is_empty() {
        anyhow::bail!(
            "the regression profile's numbers moved ({} differences):\n  {}\nIf the change is intended, run `cargo xtask regression --bless` and commit {EXPECTED}.",
            differences.len(),
            differences.join("\n  ")
        );
    }
    println!("{} matches {EXPECTED}", report_file.display());
    Ok(())
}

/// How a field of the report is compared, by its path.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Tolerance {
    /// Times, the machine's name, real-time factors: they differ between runs and machines.
    Ignored,
    /// Within this absolute difference.
    Absolute(f64),
    /// Within this difference relative to the expected value.
    Relative(f64),
}

/// The tolerance of the field at `path` (dot-separated keys, `[i]` for array elements).
/// Synergies are fitted in f64 and deterministically: R2 to 1e-6. Success rates and
/// counts are fractions of 48, 33, 16 or 11 words: a change of one word is a change, so
/// they must be equal (to rounding). The training sums in one order on every x86-64
/// CPU (the fused kernels on any instruction set, the head's ordered product), so its
/// final losses are the same bits on another machine; 1e-3 relative leaves room for
/// another system's libm (exp, log) only, and any change to the model, data or
/// optimiser moves them by far more. Everything else (counts, schedules, parameter
/// counts, chance level, demo counts, strings) must be equal.
fn tolerance(path: &str) -> Tolerance {
    let last = path.rsplit('.').next().unwrap_or(path);
    let last = last.split('[').next().unwrap_or(last);
    // `made`: the build, machine, date and wall times of the run, all of them this run's.
    let of_this_run = path == "cpu" || path == "made" || path.starts_with("made.") || path.starts_with("seconds");
    if of_this_run || last == "seconds" || last == "real_time_factor" {
        Tolerance::Ignored
    } else if path.starts_with("table3.") && matches!(last, "mean" | "sd") {
        Tolerance::Absolute(1e-6)
    } else if last == "final_loss" || last == "kept_loss" {
        Tolerance::Relative(1e-3)
    } else {
        Tolerance::Absolute(1e-9)
    }
}

/// Every difference between the expected report and this run's, each with its path: a
/// key on one side only, a type that differs, a null or a NaN anywhere, a value outside
/// its [`tolerance`].
fn report_differences(expected: &serde_json::Value, actual: &serde_json::Value) -> Vec<String> {
    let mut out = Vec::new();
    compare_value("", expected, actual, &mut out);
    out
}

fn compare_value(path: &str, e: &serde_json::Value, a: &serde_json::Value, out: &mut Vec<String>) {
    use serde_json::Value;
    let join = |key: &str| if path.is_empty() { key.to_string() } else { format!("{path}.{key}") };
    if tolerance(path) == Tolerance::Ignored {
        return;
    }
    match (e, a) {
        (Value::Object(eo), Value::Object(ao)) => {
            for (key, ev) in eo {
                match ao.get(key) {
                    Some(av) => compare_value(&join(key), ev, av, out),
                    None => out.push(format!("{}: missing from this run's report", join(key))),
                }
            }
            // A field not compared may be new: reports made before it was kept lack it.
            for key in ao.keys().filter(|k| !eo.contains_key(*k) && tolerance(&join(k)) != Tolerance::Ignored) {
                out.push(format!("{}: not in the expected report", join(key)));
            }
        }
        (Value::Array(ea), Value::Array(aa)) => {
            if ea.len() != aa.len() {
                out.push(format!("{path}: {} elements expected, {} found", ea.len(), aa.len()));
            }
            for (i, (ev, av)) in ea.iter().zip(aa).enumerate() {
                compare_value(&format!("{path}[{i}]"), ev, av, out);
            }
        }
        (Value::Null, _) | (_, Value::Null) => out.push(format!("{path}: null (expected {e}, found {a})")),
        (Value::Number(en), Value::Number(an)) => {
            let (x, y) = (en.as_f64().unwrap_or(f64::NAN), an.as_f64().unwrap_or(f64::NAN));
            let off = match tolerance(path) {
                Tolerance::Absolute(t) => (x - y).abs() > t,
                Tolerance::Relative(t) => (x - y).abs() > t * x.abs(),
                Tolerance::Ignored => false,
            };
            if !x.is_finite() || !y.is_finite() || off {
                out.push(format!("{path}: expected {x}, found {y}"));
            }
        }
        _ if e == a => {}
        _ => out.push(format!("{path}: expected {e}, found {a}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::{json, Value};

    /// Every `cargo xtask ...` of README.md and docs/*.md, in a code block or a code span
    /// of the text, names a job and arguments it takes (the usage notation's `[...]`
    /// groups and comments left out; `--help` is taken as asked).
    #[test]
    fn every_xtask_command_in_the_docs_is_a_job() {
        let mut pages = vec![root().join("README.md")];
        pages.extend(std::fs::read_dir(root().join("docs")).unwrap().map(|e| e.unwrap().path()));
        let (mut checked, mut refused) = (0, Vec::new());
        for page in pages.iter().filter(|p| p.extension().is_some_and(|e| e == "md")) {
            let mut fenced = false;
            for (i, line) in std::fs::read_to_string(page).unwrap().lines().enumerate() {
                fenced ^= line.trim_start().starts_with("```");
                let line = if fenced { line.split(" #").next().unwrap() } else { line };
                let mut rest = line;
                while let Some(at) = rest.find("cargo xtask ") {
                    rest = &rest[at + "cargo xtask ".len()..];
                    let end = if fenced { rest.find("&&") } else { rest.find('`') };
                    let command = &rest[..end.unwrap_or(rest.len())];
                    let args: Vec<&str> = command
                        .split_whitespace()
                        .filter(|t| !t.contains('[') && !t.contains(']') && *t != "...")
                        .collect();
                    if args.is_empty() {
                        continue; // `cargo xtask ...`: the jobs in general
                    }
                    checked += 1;
                    match Xtask::try_parse_from(std::iter::once("cargo xtask").chain(args)) {
                        Err(e) if e.kind() != clap::error::ErrorKind::DisplayHelp => {
                            refused.push(format!("{}:{}: {command}: {}", page.display(), i + 1, e.kind()))
                        }
                        _ => {}
                    }
                }
            }
        }
        assert!(refused.is_empty(), "{}", refused.join("\n"));
        assert!(checked >= 20, "only {checked} found");
    }

    /// `cargo xtask --help` names every job and, on reproduce-paper's line, every profile.
    #[test]
    fn the_help_lists_every_job_and_every_profile() {
        use clap::CommandFactory;
        let help = Xtask::command().render_help().to_string();
        for job in Xtask::command().get_subcommands().filter(|c| c.get_name() != "help") {
            assert!(help.contains(job.get_name()), "{} missing from:\n{help}", job.get_name());
        }
        let line = help.lines().find(|l| l.trim_start().starts_with("reproduce-paper")).unwrap();
        for profile in tvsyn_run::Profile::ALL {
            assert!(line.contains(profile.name()), "{} missing from: {line}", profile.name());
        }
    }

    /// The committed fixture was written at the sizes `torch-reference --fixture` passes
    /// (the script records each; the policy crate's test checks its hashes).
    #[test]
    fn the_torch_fixture_holds_the_sizes_its_job_writes() {
        let bytes = std::fs::read(root().join(TORCH_FIXTURE)).unwrap();
        let length = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        let header: Value = serde_json::from_slice(&bytes[8..8 + length]).unwrap();
        let meta: Value = serde_json::from_str(header["__metadata__"]["tvsyn"].as_str().unwrap()).unwrap();
        for pair in TORCH_FIXTURE_SIZES.chunks(2) {
            let key = pair[0].trim_start_matches("--").replace('-', "_");
            assert_eq!(meta[&key].to_string(), pair[1], "{key} in {TORCH_FIXTURE}");
        }
    }

    fn report() -> Value {
        json!({
            "profile": "regression",
            "cpu": "some CPU",
            "demos": {"source": "datasets/jqk-synthetic", "count": 81},
            "table3": {"N4_K25": {"learned": {"mean": 0.7, "sd": 0.03}, "unlearned": {"mean": 0.6, "sd": 0.05}, "iterations": 79, "seconds": 0.2}},
            "table4": {
                "autoregressive": {"baseline_a": {
                    "learned": 6.25, "unlearned": 9.09, "total": 7.4, "sd_total": 1.5, "n_learned": 48, "n_unlearned": 33, "seeds": 1,
                    "per_seed": [{"learned": 6.25, "unlearned": 9.09, "total": 7.4}],
                    "both_rule": {"learned": 0.0, "unlearned": 3.0, "total": 1.2}, "final_loss": [12.5],
                    "kept_epoch": [90], "kept_loss": [11.5]}},
                "robot": {"baseline_b": {"total": 11.1, "stopped": 1, "stops": ["oscillation at 3.2 s"], "real_time_factor": 80.0}}
            },
            "parameters": {"baseline_a": 269826},
            "seconds": {"training": 10.0},
            "chance_percent": 7.3,
            "schedules": {"baseline_a": {"epochs": 100, "lr": 0.001, "padding": "longest"}}
        })
    }

    /// `report()` with the value at `path` (keys separated by '/') replaced.
    fn with(path: &str, value: Value) -> Value {
        let mut r = report();
        *r.pointer_mut(&format!("/{path}")).expect("the path exists") = value;
        r
    }

    #[test]
    fn a_report_at_chance_or_with_no_stopped_trial_cannot_be_blessed() {
        let expected = std::fs::read(root().join(EXPECTED)).unwrap();
        let report: Report = serde_json::from_slice(&expected).expect("the expected report reads as a Report");
        assert_eq!(too_weak_to_bless(&report), Vec::<String>::new());
        let mut at_chance = report.clone();
        let n4 = at_chance.table4.autoregressive.get_mut("proposed_N4_K25").unwrap();
        n4.rates.total = 2.9 * report.chance_percent;
        let why = too_weak_to_bless(&at_chance);
        assert!(why.len() == 1 && why[0].contains("proposed_N4_K25") && why[0].contains("3 x chance"), "{why:?}");
        // A baseline may be weak: it is what the proposed models are compared with.
        let mut weak_baseline = report.clone();
        weak_baseline.table4.autoregressive.get_mut("baseline_a").unwrap().rates.total = 0.0;
        assert!(too_weak_to_bless(&weak_baseline).is_empty());
        let mut no_joint_stop = report.clone();
        no_joint_stop.table4.robot.values_mut().for_each(|r| r.stopped_by.joint_limit = 0);
        let why = too_weak_to_bless(&no_joint_stop);
        assert!(why.len() == 1 && why[0].contains("joint limit or for oscillating"), "{why:?}");
        let mut never_stopped = report;
        never_stopped.table4.robot.values_mut().for_each(|r| r.stopped_by = StopCounts::default());
        let why = too_weak_to_bless(&never_stopped);
        assert!(why.len() == 2 && why[0].contains("leaving the workspace"), "{why:?}");
    }

    #[test]
    fn equal_reports_and_changed_times_pass() {
        assert!(report_differences(&report(), &report()).is_empty());
        for (path, value) in [
            ("seconds/training", json!(99.0)),
            ("table3/N4_K25/seconds", json!(3.0)),
            ("cpu", json!("another CPU")),
            ("table4/robot/baseline_b/real_time_factor", json!(10.0)),
        ] {
            assert!(report_differences(&report(), &with(path, value)).is_empty(), "{path} is not compared");
        }
        // The header of a report made after the expected one was blessed.
        let mut with_header = report();
        with_header["made"] = json!({"commit": "0123abc", "date": "2026-12-22T06:25:01Z", "invocations": []});
        assert!(report_differences(&report(), &with_header).is_empty(), "made is not compared");
    }

    #[test]
    fn a_value_just_outside_its_tolerance_fails_and_just_inside_passes() {
        let cases: [(&str, f64, f64, f64); 7] = [
            ("table3/N4_K25/learned/mean", 0.7, 0.7 + 0.9e-6, 0.7 + 1.1e-6),
            ("table4/autoregressive/baseline_a/final_loss/0", 12.5, 12.5 * (1.0 + 0.9e-3), 12.5 * (1.0 + 1.1e-3)),
            ("table4/autoregressive/baseline_a/kept_loss/0", 11.5, 11.5 * (1.0 + 0.9e-3), 11.5 * (1.0 + 1.1e-3)),
            ("table4/autoregressive/baseline_a/kept_epoch/0", 90.0, 90.0, 80.0),
            ("table4/autoregressive/baseline_a/learned", 6.25, 6.25 + 0.5e-9, 6.25 + 1e-6),
            ("table4/autoregressive/baseline_a/sd_total", 1.5, 1.5, 1.5 + 1e-6),
            ("chance_percent", 7.3, 7.3, 7.31),
        ];
        for (path, _, inside, outside) in cases {
            assert!(report_differences(&report(), &with(path, json!(inside))).is_empty(), "{path} within tolerance");
            let found = report_differences(&report(), &with(path, json!(outside)));
            assert_eq!(found.len(), 1, "{path}: {found:?}");
            let dotted = path.replace('/', ".").replace(".0", "[0]");
            assert!(found[0].starts_with(&dotted), "{found:?} names {dotted}");
        }
    }

    #[test]
    fn counts_strings_and_schedules_must_be_equal() {
        for (path, value) in [
            ("table3/N4_K25/iterations", json!(80)),
            ("parameters/baseline_a", json!(1)),
            ("demos/count", json!(80)),
            ("table4/robot/baseline_b/stopped", json!(0)),
            ("table4/robot/baseline_b/stops/0", json!("joint limit at 1.0 s")),
            ("schedules/baseline_a/padding", json!("batch")),
            ("profile", json!("smoke")),
        ] {
            assert_eq!(report_differences(&report(), &with(path, value)).len(), 1, "{path}");
        }
    }

    #[test]
    fn missing_and_extra_keys_nulls_nans_and_lengths_fail_with_their_path() {
        let mut missing = report();
        missing["table4"]["robot"]["baseline_b"].as_object_mut().unwrap().remove("stopped");
        assert_eq!(
            report_differences(&report(), &missing),
            vec!["table4.robot.baseline_b.stopped: missing from this run's report"]
        );
        assert_eq!(
            report_differences(&missing, &report()),
            vec!["table4.robot.baseline_b.stopped: not in the expected report"]
        );
        let null = with("table3/N4_K25/learned/sd", Value::Null);
        assert!(report_differences(&report(), &null)[0].starts_with("table3.N4_K25.learned.sd: null"));
        assert!(report_differences(&null, &report())[0].starts_with("table3.N4_K25.learned.sd: null"));
        // JSON has no NaN: serde_json writes a NaN as null, which fails as above.
        assert_eq!(serde_json::to_value(f64::NAN).unwrap(), Value::Null);
        let longer = with("table4/autoregressive/baseline_a/final_loss", json!([12.5, 13.0]));
        assert_eq!(
            report_differences(&report(), &longer),
            vec!["table4.autoregressive.baseline_a.final_loss: 1 elements expected, 2 found"]
        );
        let retyped = with("table4/autoregressive/baseline_a/seeds", json!("1"));
        assert_eq!(report_differences(&report(), &retyped).len(), 1);
    }
}
