//! `tvsyn robot run` and `tvsyn robot experiment`: a trained policy writing with the
//! simulated arm, logged to MCAP and scored by the paper's rule.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use candle_core::{DType, Device};
use clap::{Args, Subcommand};
use serde::{Deserialize, Serialize};
use tvsyn_demos::files::mcap_json::JsonMcapWriter;
use tvsyn_demos::similarity::TopTwoRule;
use tvsyn_demos::{Corpus, Demonstration, Pattern, MIN_SAMPLES};
use tvsyn_eval::SuccessRates;
use tvsyn_policy::{load_checkpoint, Model, Stepper};
use tvsyn_robot::control::{run_trial, LoopParams, Policy, Stop, Trial};
use tvsyn_robot::kinematics::Chain;
use tvsyn_robot::plant::PlantParams;

use crate::demos::DemosArg;
use tvsyn_figures::{self as figures, ActivityFigure, CorpusFigure, SensitivityFigure};

/// The trained policy behind the robot crate's trait.
struct OnArm<'a>(Stepper<'a>);

impl Policy for OnArm<'_> {
    fn step(&mut self, measured: [f64; 2]) -> tvsyn_robot::Result<[f64; 2]> {
        self.0.step(measured).map_err(|e| tvsyn_robot::Error::Invalid(e.to_string()))
    }

    fn output(&self) -> Vec<f64> {
        self.0.output().to_vec()
    }
}

/// The arm's parameters: plant and loop, each field defaulting (docs/robot.md).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RobotConfig {
    pub plant: PlantParams,
    #[serde(rename = "loop")]
    pub control: LoopParams,
}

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
            Some(path) => {
                serde_json::from_slice(&std::fs::read(path).with_context(|| format!("reading {}", path.display()))?)
                    .with_context(|| format!("{}: not a robot configuration (fields: plant, loop)", path.display()))?
            }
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

fn parse_named(text: &str) -> std::result::Result<(String, PathBuf), String> {
    let (name, dir) = text.split_once('=').ok_or_else(|| format!("expected NAME=DIR, got {text}"))?;
    Ok((name.to_string(), PathBuf::from(dir)))
}

/// Friction and gain multipliers of the sensitivity grid.
const FRICTION_SCALES: [f64; 4] = [0.0, 0.5, 1.0, 2.0];
const GAIN_SCALES: [f64; 3] = [0.5, 1.0, 2.0];

fn sensitivity(models: &[(String, PathBuf)], corpus: &Corpus, out: &Path) -> Result<()> {
    std::fs::create_dir_all(out)?;
    let mut cells = Vec::new();
    let mut table = String::from(
        "| model | Kp x | friction x | learned % | unlearned % | total % | stopped |\n|---|---|---|---|---|---|---|\n",
    );
    for (name, dir) in models {
        let loaded = load_checkpoint(dir, DType::F32, &Device::Cpu)?;
        for gain in GAIN_SCALES {
            for friction in FRICTION_SCALES {
                let mut config = RobotConfig::default();
                config.control.kp = config.control.kp.map(|k| k * gain);
                let contact = &mut config.plant.contact;
                contact.friction = friction > 0.0;
                contact.mu_static *= friction;
                contact.mu_kinetic *= friction;
                let (r, _, _) = experiment(&loaded.model, corpus, &config, 1, None)?;
                let (rates, stopped) = (&r.rates, r.stopped);
                println!("{name} Kp x {gain} friction x {friction}: total {:.1} %, {stopped} stopped", rates.total);
                table += &format!(
                    "| {name} | {gain} | {friction} | {:.1} | {:.1} | {:.1} | {} |\n",
                    rates.learned, rates.unlearned, rates.total, stopped
                );
                cells.push((name.clone(), gain, friction, rates.total));
            }
        }
    }
    tvsyn_files::write_bytes(&out.join("sensitivity.md"), table.as_bytes())?;
    let json = serde_json::to_string_pretty(&cells)? + "\n";
    tvsyn_files::write_bytes(&out.join("sensitivity.json"), json.as_bytes())?;
    figures::save(&SensitivityFigure { cells: &cells }, &out.join("sensitivity.png"))?;
    println!("{table}wrote {0}/sensitivity.md, .json and {0}/sensitivity.png", out.display());
    Ok(())
}

/// The result of one model's robot experiment.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RobotResult {
    #[serde(flatten)]
    pub rates: SuccessRates,
    pub seeds: u64,
    /// Trials the safety monitor stopped (counted as failures), and why.
    pub stopped: usize,
    pub stops: Vec<String>,
    /// Simulated seconds per wall-clock second.
    pub real_time_factor: f64,
}

/// One trial of `pattern` (from `start`), logged to `log` when given.
pub fn trial(
    model: &Model,
    config: &RobotConfig,
    pattern: &Pattern,
    start: [f64; 2],
    steps: usize,
    seed: u64,
    log: Option<&Path>,
) -> Result<Trial> {
    let chain = Chain::arm5();
    let mut policy = OnArm(Stepper::new(model, start, pattern.task_signal())?);
    let trial = run_trial(&chain, &config.plant, &config.control, &mut policy, start, steps, seed)?;
    if let Some(path) = log {
        write_log(path, &trial, pattern)?;
    }
    Ok(trial)
}

fn write_log(path: &Path, trial: &Trial, pattern: &Pattern) -> Result<()> {
    let mut writer = JsonMcapWriter::create(path)?;
    let schema = serde_json::json!({"type": "object"});
    let meta = BTreeMap::from([("pattern".to_string(), pattern.to_string())]);
    let channel = writer.add_channel("/robot/tick", "tvsyn.RobotTick", &schema, &meta)?;
    for r in &trial.records {
        writer.write(channel, r.time, r)?;
    }
    if let Some(stop) = &trial.stop {
        let channel = writer.add_channel("/robot/stop", "tvsyn.RobotStop", &schema, &meta)?;
        writer.write(channel, trial.records.last().map_or(0.0, |r| r.time), stop)?;
    }
    writer.finish()?;
    Ok(())
}

/// The paper's experiment: one trial per pattern from its first demonstration's start,
/// for each seed; the traces scored against all demonstrations.
pub fn experiment(
    model: &Model,
    corpus: &Corpus,
    config: &RobotConfig,
    seeds: u64,
    out: Option<&Path>,
) -> Result<(RobotResult, Corpus, Corpus)> {
    let steps = corpus.max_len() - 1;
    let firsts: Vec<&Demonstration> =
        Pattern::all_three_letter().iter().filter_map(|p| corpus.demos().iter().find(|d| &d.pattern == p)).collect();
    if firsts.len() != 27 {
        bail!("the robot experiment needs a demonstration of every one of the 27 patterns, found {}", firsts.len());
    }
    let started = Instant::now();
    let (mut traces, mut inks, mut stops, mut stopped) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut simulated = 0.0;
    for seed in 0..seeds {
        for (i, demo) in firsts.iter().enumerate() {
            let log = out.map(|o| o.join("logs").join(format!("{}-seed{seed}.mcap", demo.pattern)));
            if let Some(parent) = log.as_ref().and_then(|l| l.parent()) {
                std::fs::create_dir_all(parent)?;
            }
            let t =
                trial(model, config, &demo.pattern, demo.positions[0], steps, seed * 1000 + i as u64, log.as_deref())?;
            simulated += t.records.last().map_or(0.0, |r| r.time);
            if let Some(stop) = &t.stop {
                // The arm's noise seed, where the experiment runs several.
                let arm_seed = if seeds > 1 { format!(" (arm seed {seed})") } else { String::new() };
                stops.push(format!("{}{arm_seed}: {}", demo.pattern, describe(stop)));
            }
            let as_demo = |positions: Vec<[f64; 2]>| Demonstration {
                positions,
                provenance: None,
                trial: seed as u32 + 1,
                ..(*demo).clone()
            };
            stopped.push(t.stop.is_some());
            // A trial stopped within its first steps holds its last position, so that its
            // trace is a demonstration (MIN_SAMPLES long) to score: as a failure.
            let mut trace = t.trace.clone();
            while trace.len() < MIN_SAMPLES {
                trace.push(*trace.last().expect("a trial starts at its start point"));
            }
            traces.push(as_demo(trace));
            inks.push(as_demo(t.ink.iter().flatten().copied().collect()));
        }
    }
    let wall = started.elapsed().as_secs_f64();
    let traces = Corpus::new(traces)?;
    let inks = Corpus::new(inks.into_iter().filter(|d| d.positions.len() >= MIN_SAMPLES).collect())?;
    let rates = tvsyn_eval::success_rates(&robot_outcomes(&traces, corpus, &stopped), TopTwoRule::AtLeastOne);
    let result =
        RobotResult { rates, seeds, stopped: stops.len(), stops, real_time_factor: simulated / wall.max(1e-9) };
    Ok((result, traces, inks))
}

/// The paper's rule on each trial's pen-tip trace; a stopped trial (`stopped[i]`) is a
/// failure under both readings, whatever its partial trace resembles.
fn robot_outcomes(traces: &Corpus, corpus: &Corpus, stopped: &[bool]) -> Vec<tvsyn_eval::Outcome> {
    let mut outcomes = tvsyn_eval::score(traces, corpus);
    assert_eq!(outcomes.len(), stopped.len(), "one stopped flag per trace");
    for (o, _) in outcomes.iter_mut().zip(stopped).filter(|(_, &s)| s) {
        (o.at_least_one, o.both) = (false, false);
    }
    outcomes
}

fn describe(stop: &Stop) -> String {
    match stop {
        Stop::Oscillation { time, reversals } => {
            format!("oscillation at {time:.2} s ({reversals} reversals in the window)")
        }
        Stop::JointLimit { time, joint } => format!("joint limit of {joint} at {time:.2} s"),
        Stop::Workspace { time } => format!("left the workspace at {time:.2} s"),
    }
}

/// Figs. 11 and 12: the traces and the ink over the demonstrations.
pub fn experiment_figures(dir: &Path, name: &str, corpus: &Corpus, traces: &Corpus, inks: &Corpus) -> Result<()> {
    figures::save(
        &CorpusFigure {
            corpus: traces,
            background: Some(corpus),
            title: format!("Fig. 11 analogue: {name} on the arm, pen-tip trace"),
        },
        &dir.join(format!("fig11-{name}.png")),
    )?;
    figures::save(
        &CorpusFigure {
            corpus: inks,
            background: None,
            title: format!("Fig. 12 analogue: {name} on the arm, the ink"),
        },
        &dir.join(format!("fig12-{name}.png")),
    )?;
    Ok(())
}

pub fn run(command: RobotCommand) -> Result<()> {
    match command {
        RobotCommand::Run { pattern, seed, on_arm: OnArmArgs { checkpoint, demos, arm, out } } => {
            let loaded = load_checkpoint(&checkpoint, DType::F32, &Device::Cpu)?;
            let corpus = demos.load()?;
            let pattern: Pattern = pattern.parse().with_context(|| format!("--pattern {pattern}"))?;
            let Some(demo) = corpus.demos().iter().find(|d| d.pattern == pattern) else {
                bail!("{} has no demonstration of {pattern} to start from", demos.path.display());
            };
            let started = Instant::now();
            let t = trial(
                &loaded.model,
                &arm.config()?,
                &pattern,
                demo.positions[0],
                corpus.max_len() - 1,
                seed,
                Some(&out),
            )?;
            let wall = started.elapsed().as_secs_f64();
            let simulated = t.records.last().map_or(0.0, |r| r.time);
            let traced =
                Corpus::new(vec![Demonstration { positions: t.trace.clone(), provenance: None, ..demo.clone() }])?;
            let outcome = &tvsyn_eval::score(&traced, &corpus)[0];
            let series: Vec<(f64, Vec<f64>)> = t.records.iter().map(|r| (r.time, r.policy_output.clone())).collect();
            let what = if loaded.model.config.kind == tvsyn_policy::ModelKind::Proposed {
                "synergy activities"
            } else {
                "displacements (model units)"
            };
            let (png, _) = figures::save(
                &ActivityFigure {
                    series: &series,
                    title: format!("Fig. 14 analogue: {pattern} on the arm, the policy's {what}"),
                },
                &out.with_extension("activity.png"),
            )?;
            figures::save(
                &CorpusFigure {
                    corpus: &traced,
                    background: Some(&corpus),
                    title: format!("{pattern} on the arm (colour) over the demonstrations (grey)"),
                },
                &out.with_extension("trace.png"),
            )?;
            println!(
                "{pattern}: {} (nearest demonstration {}), {}; {simulated:.1} s simulated in {wall:.2} s ({:.0} x real time); wrote {}",
                if outcome.at_least_one && t.stop.is_none() { "success" } else { "failure" },
                outcome.nearest,
                t.stop.as_ref().map_or("not stopped".to_string(), describe),
                simulated / wall.max(1e-9),
                out.display()
            );
            println!("figures: {} and {}", png.display(), out.with_extension("trace.png").display());
            Ok(())
        }
        RobotCommand::Experiment { seeds, on_arm: OnArmArgs { checkpoint, demos, arm, out } } => {
            let loaded = load_checkpoint(&checkpoint, DType::F32, &Device::Cpu)?;
            let corpus = demos.load()?;
            std::fs::create_dir_all(&out)?;
            let (result, traces, inks) = experiment(&loaded.model, &corpus, &arm.config()?, seeds, Some(&out))?;
            experiment_figures(&out, "policy", &corpus, &traces, &inks)?;
            let text = serde_json::to_string_pretty(&result)? + "\n";
            tvsyn_files::write_bytes(&out.join("robot.json"), text.as_bytes())?;
            println!(
                "robot: learned {:.1} % of {}, unlearned {:.1} % of {}, total {:.1} %; {} of {} trials stopped; {:.0} x real time",
                result.rates.learned,
                result.rates.n_learned,
                result.rates.unlearned,
                result.rates.n_unlearned,
                result.rates.total,
                result.stopped,
                27 * seeds,
                result.real_time_factor
            );
            for s in &result.stops {
                println!("  stopped: {s}");
            }
            println!("wrote {0}/robot.json, {0}/logs/, {0}/fig11-policy.png and {0}/fig12-policy.png", out.display());
            Ok(())
        }
        RobotCommand::Sensitivity { models, demos, out } => sensitivity(&models, &demos.load()?, &out),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tvsyn_demos::synth::{generate_corpus, SynthConfig};

    #[test]
    fn a_stopped_trial_is_a_failure_in_the_scores() {
        // Traces that are the demonstrations themselves all succeed; the same traces
        // marked stopped fail, under both readings, and only those.
        let corpus = generate_corpus(&SynthConfig::default()).unwrap();
        let firsts: Vec<Demonstration> = Pattern::all_three_letter()
            .iter()
            .map(|p| corpus.demos().iter().find(|d| &d.pattern == p).unwrap().clone())
            .collect();
        let traces = Corpus::new(firsts).unwrap();
        let none = robot_outcomes(&traces, &corpus, &[false; 27]);
        assert!(none.iter().all(|o| o.at_least_one));
        let stopped: Vec<bool> = (0..27).map(|i| i % 4 == 0).collect();
        let some = robot_outcomes(&traces, &corpus, &stopped);
        for (i, o) in some.iter().enumerate() {
            let expected = if stopped[i] { (false, false) } else { (none[i].at_least_one, none[i].both) };
            assert_eq!((o.at_least_one, o.both), expected, "trial {i}");
        }
        let rates = tvsyn_eval::success_rates(&some, TopTwoRule::AtLeastOne);
        assert!((rates.total - 100.0 * 20.0 / 27.0).abs() < 1e-9, "{}", rates.total);
    }
}
