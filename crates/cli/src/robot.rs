//! `tvsyn robot run` and `tvsyn robot experiment`: a trained policy writing with the
//! simulated arm, logged to MCAP and scored by the paper's rule.

use std::path::{Path, PathBuf};
use std::time::Instant;

use std::time::Duration;

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use tvsyn_demos::{Corpus, Demonstration, Pattern, Positions};
use tvsyn_experiment::arm::{describe, experiment, experiment_figures, sensitivity, trial, trial_figures, RobotConfig};
use tvsyn_experiment::load_policy;
use tvsyn_robot::control::Trial;
use tvsyn_serve::dry_run;

use crate::demos::DemosArg;
use crate::progress::Bars;

#[derive(Args, Debug, Clone)]
pub struct ArmArgs {
    /// JSON file of arm parameters (plant, loop); absent fields keep their defaults.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Policy rate in Hz (the paper's text says 20, its Fig. 7 caption 10).
    #[arg(long)]
    pub policy_hz: Option<f64>,
    /// Turn pen-paper friction off (the controller alone).
    #[arg(long)]
    pub no_friction: bool,
}

impl ArmArgs {
    pub fn config(&self) -> Result<RobotConfig> {
        let mut config = match &self.config {
            Some(path) => RobotConfig::read(path)?,
            None => RobotConfig::default(),
        };
        if let Some(hz) = self.policy_hz {
            config.control.policy_hz = hz;
        }
        if self.no_friction {
            config.plant.contact.friction = false;
        }
        Ok(config)
    }
}

/// A trained policy on the arm: what `run` and `experiment` share.
#[derive(Args, Debug)]
pub struct OnArmArgs {
    /// Folder of a trained policy (`tvsyn train --out`).
    #[arg(long)]
    pub checkpoint: PathBuf,
    #[command(flatten)]
    pub demos: DemosArg,
    #[command(flatten)]
    pub arm: ArmArgs,
    /// `run`: the trial's MCAP log (figures beside it); `experiment`: a folder.
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Subcommand, Debug)]
pub enum RobotCommand {
    /// One trial: the policy writes one pattern from its first demonstration's start; the
    /// run is logged to MCAP (joints, commands, pen tip, contact force, activity) and scored.
    Run {
        #[arg(long)]
        pattern: String,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[command(flatten)]
        on_arm: OnArmArgs,
    },
    /// The paper's robot experiment: one trial per pattern (and per seed), success by the
    /// paper's rule on the pen-tip trace, stopped trials counted; figures of the traces
    /// (Fig. 11) and the ink (Fig. 12), a log per trial.
    Experiment {
        #[arg(long, default_value_t = 1)]
        seeds: u64,
        #[command(flatten)]
        on_arm: OnArmArgs,
    },
    /// The simulated arm as a client of `tvsyn serve`: the dry run of a real arm over the
    /// exact wire protocol. The arm writes the pattern from its first demonstration's
    /// start (or --start), its controller sending the measured pen position each tick and
    /// following the server's commands, holding the last one when the server stops the
    /// word; the trial is logged to MCAP and scored like `robot run`.
    Client(ClientArgs),
    /// Beyond the paper: success against pen-paper friction (x 0, 0.5, 1, 2 of the
    /// default coefficients) and controller gain (Kp x 0.5, 1, 2) for each checkpoint
    /// given, as a table (sensitivity.md, .json) and a figure.
    Sensitivity {
        /// NAME=DIR, once per model (e.g. proposed=results/quick/runs/proposed_N4_K25-seed0).
        #[arg(long = "model", required = true, value_parser = parse_named)]
        models: Vec<(String, PathBuf)>,
        #[command(flatten)]
        demos: DemosArg,
        #[arg(long)]
        out: PathBuf,
    },
}

fn parse_start(text: &str) -> std::result::Result<[f64; 2], String> {
    let values: std::result::Result<Vec<f64>, _> = text.split(',').map(|v| v.trim().parse::<f64>()).collect();
    match values.map_err(|e| format!("expected x,y, got {text}: {e}"))?[..] {
        [x, y] if x.is_finite() && y.is_finite() => Ok([x, y]),
        _ => Err(format!("expected two finite numbers x,y, got {text}")),
    }
}

fn parse_named(text: &str) -> std::result::Result<(String, PathBuf), String> {
    let (name, dir) = text.split_once('=').ok_or_else(|| format!("expected NAME=DIR, got {text}"))?;
    Ok((name.to_string(), PathBuf::from(dir)))
}

/// The first demonstration of `pattern`, where a trial starts.
fn first_demo<'a>(corpus: &'a Corpus, pattern: &Pattern, demos: &DemosArg) -> Result<&'a Demonstration> {
    let first = corpus.demos().iter().find(|d| &d.pattern == pattern);
    first.with_context(|| format!("{} has no demonstration of {pattern} to start from", demos.path.display()))
}

/// Scores one trial's trace against the corpus, draws it and prints the outcome.
fn report_trial(t: &Trial, corpus: &Corpus, demo: &Demonstration, wall: f64, what: &str, out: &Path) -> Result<()> {
    let simulated = t.records.last().map_or(0.0, |r| r.time);
    let (outcome, [activity, trace]) = trial_figures(t, corpus, demo, what, out)?;
    println!(
        "{}: {} (nearest demonstration {}); {simulated:.1} s simulated in {wall:.2} s ({:.0} x real time); wrote {}",
        demo.pattern,
        if outcome.at_least_one && t.stop.is_none() { "success" } else { "failure" },
        outcome.nearest,
        simulated / wall.max(1e-9),
        out.display()
    );
    println!("figures: {} and {}", activity.display(), trace.display());
    Ok(())
}

/// The flags of `tvsyn robot client`.
#[derive(Args, Debug)]
pub struct ClientArgs {
    /// The server's address.
    #[arg(long, default_value = "127.0.0.1:7878")]
    pub connect: String,
    #[arg(long)]
    pub pattern: String,
    /// The pen's start, `x,y` in the demonstrations' frame [default: the pattern's
    /// first demonstration's start].
    #[arg(long, value_parser = parse_start, allow_hyphen_values = true)]
    pub start: Option<[f64; 2]>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Seconds to wait for each reply.
    #[arg(long, default_value_t = 5.0)]
    pub timeout: f64,
    #[command(flatten)]
    pub demos: DemosArg,
    #[command(flatten)]
    pub arm: ArmArgs,
    /// The trial's MCAP log (figures beside it).
    #[arg(long)]
    pub out: PathBuf,
}

pub fn run(command: RobotCommand) -> Result<()> {
    match command {
        RobotCommand::Run { pattern, seed, on_arm } => one_trial(&pattern, seed, on_arm),
        RobotCommand::Client(args) => client(args),
        RobotCommand::Experiment { seeds, on_arm } => robot_experiment(seeds, on_arm),
        RobotCommand::Sensitivity { models, demos, out } => {
            let table = sensitivity(&models, &demos.load()?, &out, &Bars::new())?;
            println!("{table}wrote {0}/sensitivity.md, .json and {0}/sensitivity.png", out.display());
            Ok(())
        }
    }
}

/// `tvsyn robot run`: one trial of the policy on the simulated arm.
fn one_trial(pattern: &str, seed: u64, on_arm: OnArmArgs) -> Result<()> {
    let OnArmArgs { checkpoint, demos, arm, out } = on_arm;
    let policy = load_policy(&checkpoint)?;
    let corpus = demos.load()?;
    policy.card.check_corpus(&corpus, &demos.path.display().to_string())?;
    let pattern = policy.card.pattern(pattern).with_context(|| format!("--pattern {pattern}"))?;
    let demo = first_demo(&corpus, &pattern, &demos)?;
    let started = Instant::now();
    let t = trial(&policy, &arm.config()?, &corpus, demo, corpus.max_len() - 1, seed, Some(&out))?;
    let proposed = policy.model.config.kind == tvsyn_policy::ModelKind::Proposed;
    let what = if proposed { "synergy activities" } else { "displacements (model units)" };
    report_trial(&t, &corpus, demo, started.elapsed().as_secs_f64(), what, &out)?;
    println!("{}", t.stop.as_ref().map_or("not stopped".to_string(), describe));
    Ok(())
}

/// `tvsyn robot client`: the simulated arm driven by a policy server.
fn client(args: ClientArgs) -> Result<()> {
    let ClientArgs { connect, pattern, start, seed, timeout, demos, arm, out } = args;
    let corpus = demos.load()?;
    let pattern_read = corpus.vocabulary().parse(&pattern).with_context(|| format!("--pattern {pattern}"))?;
    let demo = first_demo(&corpus, &pattern_read, &demos)?;
    let start = start.unwrap_or([demo.positions[0][0], demo.positions[0][1]]);
    let config = arm.config()?;
    let run = dry_run(&connect, start, &pattern_read, Duration::from_secs_f64(timeout), config, (seed, Some(&out)))
        .with_context(|| format!("asking {connect} for {pattern_read}"))?;
    let (ready, t) = (&run.ready, &run.trial);
    let guard = if ready.guard { "on" } else { "OFF" };
    println!("{connect}: {} steps at {} Hz, safety guard {guard}", ready.steps, ready.policy_hz);
    let demo = Demonstration { positions: Positions::planar([start]), ..demo.clone() };
    report_trial(t, &corpus, &demo, run.wall_seconds, "the served policy's output", &out)?;
    println!("the server answered {} of {} steps and ended the word: {}", run.answered, ready.steps, run.ending);
    if let Some(stop) = &t.stop {
        println!("the arm's own monitor: {}", describe(stop));
    }
    Ok(())
}

/// `tvsyn robot experiment`: the paper's robot experiment for one policy.
fn robot_experiment(seeds: u64, on_arm: OnArmArgs) -> Result<()> {
    let OnArmArgs { checkpoint, demos, arm, out } = on_arm;
    let policy = load_policy(&checkpoint)?;
    let corpus = demos.load()?;
    policy.card.check_corpus(&corpus, &demos.path.display().to_string())?;
    std::fs::create_dir_all(&out)?;
    let (result, traces, inks) = experiment(&policy, &corpus, &arm.config()?, seeds, Some(&out))?;
    experiment_figures(&out, "policy", &corpus, &traces, inks.as_ref())?;
    tvsyn_files::write_json(&out.join("robot.json"), &result)?;
    print!("{}", tvsyn_experiment::summary::robot_text(&result, corpus.pattern_set().len() as u64 * seeds));
    let ink = if inks.is_some() { " and fig12-policy.png" } else { " (no trial inked: no fig12)" };
    println!("wrote {0}/robot.json, {0}/logs/, {0}/fig11-policy.png{ink}", out.display());
    Ok(())
}
