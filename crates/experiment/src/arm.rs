//! The paper's robot experiment on the simulated arm: a trained policy writes every
//! pattern once (per arm seed) from its first demonstration's start, logged to MCAP and
//! scored by the paper's rule on the pen-tip trace; Figs. 11 and 12. The arm writes on
//! paper: it takes corpora of pen positions (x, y) only.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};
use tvsyn_demos::similarity::TopTwoRule;
use tvsyn_demos::{Corpus, Demonstration, Pattern, Positions, MIN_SAMPLES};
use tvsyn_figures::{self as figures, ActivityFigure, CorpusFigure, SensitivityFigure};
use tvsyn_files::mcap_json::JsonMcapWriter;
use tvsyn_files::write_json;
use tvsyn_policy::Stepper;
use tvsyn_robot::control::{run_trial, LoopParams, Policy, Stop, Trial};
use tvsyn_robot::kinematics::Chain;
use tvsyn_robot::plant::PlantParams;
use tvsyn_run::report::{over_seeds, RobotEntry, RobotResult, StopCounts};
use tvsyn_run::{ModelKind, Profile, StageRecord};

use crate::claim::read_stage_checked;
use crate::hash::Hash;
use crate::{load_policy, Cancel, Error, LoadedPolicy, Prepared, Progress, Result};

/// The trained policy behind the robot crate's trait.
struct OnArm<'a>(Stepper<&'a tvsyn_policy::Model>);

impl Policy for OnArm<'_> {
    fn step(&mut self, measured: [f64; 2]) -> tvsyn_robot::Result<[f64; 2]> {
        let command = self.0.step(&measured).map_err(|e| tvsyn_robot::Error::Policy(Box::new(e)))?;
        Ok([command[0], command[1]])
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

impl RobotConfig {
    /// A configuration file (JSON; absent fields keep their defaults).
    pub fn read(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(Error::io(path))?;
        serde_json::from_slice(&bytes).map_err(|source| Error::RobotConfig { path: path.into(), source })
    }

    /// The profile's arm: the defaults (docs/robot.md), in a narrower workspace and with a
    /// margin inside the joint limits where the profile asks for them
    /// ([`Profile::robot_workspace`], [`Profile::robot_joint_margin`]).
    pub fn of_profile(profile: Profile) -> Self {
        let mut config = RobotConfig::default();
        if let Some(radius) = profile.robot_workspace() {
            config.control.safety.workspace_radius = radius;
        }
        if let Some(margin) = profile.robot_joint_margin() {
            config.control.safety.joint_margin = margin;
        }
        config
    }
}

/// One trial of `demo`'s pattern from its start with the trained `policy` in the loop
/// (its task signal from its card), logged to `log` when given.
pub fn trial(
    policy: &LoadedPolicy,
    config: &RobotConfig,
    corpus: &Corpus,
    demo: &Demonstration,
    steps: usize,
    seed: u64,
    log: Option<&Path>,
) -> Result<Trial> {
    require_pen_paths(corpus)?;
    let start = [demo.positions[0][0], demo.positions[0][1]];
    let mut stepper = OnArm(Stepper::new(&policy.model, &start, policy.card.task_signal(&demo.pattern))?);
    drive(&mut stepper, config, start, &demo.pattern, steps, seed, log)
}

/// One trial of `pattern` from `start` with any policy in the loop (a trained one, or
/// one behind a socket), logged to `log` when given.
pub fn drive(
    policy: &mut dyn Policy,
    config: &RobotConfig,
    start: [f64; 2],
    pattern: &Pattern,
    steps: usize,
    seed: u64,
    log: Option<&Path>,
) -> Result<Trial> {
    let trial = run_trial(&Chain::arm5(), &config.plant, &config.control, policy, start, steps, seed)?;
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
    policy: &LoadedPolicy,
    corpus: &Corpus,
    config: &RobotConfig,
    seeds: u64,
    out: Option<&Path>,
) -> Result<(RobotResult, Corpus, Option<Corpus>)> {
    require_pen_paths(corpus)?;
    policy.card.check_corpus(corpus, "the corpus")?;
    let steps = corpus.max_len() - 1;
    let firsts: Vec<&Demonstration> =
        corpus.pattern_set().iter().filter_map(|p| corpus.demos().iter().find(|d| &d.pattern == p)).collect();
    let started = Instant::now();
    let (mut traces, mut inks, mut stops, mut stopped) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut stopped_by = StopCounts::default();
    let mut simulated = 0.0;
    for seed in 0..seeds {
        for (i, demo) in firsts.iter().enumerate() {
            let log = out.map(|o| o.join("logs").join(format!("{}-seed{seed}.mcap", demo.pattern)));
            if let Some(parent) = log.as_ref().and_then(|l| l.parent()) {
                std::fs::create_dir_all(parent).map_err(Error::io(parent))?;
            }
            let t = trial(policy, config, corpus, demo, steps, seed * 1000 + i as u64, log.as_deref())?;
            simulated += t.records.last().map_or(0.0, |r| r.time);
            if let Some(stop) = &t.stop {
                *match stop {
                    Stop::Oscillation { .. } => &mut stopped_by.oscillation,
                    Stop::JointLimit { .. } => &mut stopped_by.joint_limit,
                    Stop::Workspace { .. } => &mut stopped_by.workspace,
                } += 1;
                // The arm's noise seed, where the experiment runs several.
                let arm_seed = if seeds > 1 { format!(" (arm seed {seed})") } else { String::new() };
                stops.push(format!("{}{arm_seed}: {}", demo.pattern, describe(stop)));
            }
            let as_demo = |positions: Vec<[f64; 2]>| Demonstration {
                positions: Positions::planar(positions),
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
    let traces = corpus.derived(traces)?;
    // None when no trial inked enough to draw (every one stopped at once).
    let inks: Vec<Demonstration> = inks.into_iter().filter(|d| d.positions.len() >= MIN_SAMPLES).collect();
    let inks = if inks.is_empty() { None } else { Some(corpus.derived(inks)?) };
    let rates = tvsyn_eval::success_rates(&robot_outcomes(&traces, corpus, &stopped), TopTwoRule::AtLeastOne);
    let real_time_factor = simulated / wall.max(1e-9);
    let result = RobotResult { rates, seeds, stopped: stops.len(), stops, stopped_by, real_time_factor };
    Ok((result, traces, inks))
}

/// The arm writes pen paths: a corpus of other channels cannot go on it.
fn require_pen_paths(corpus: &Corpus) -> Result<()> {
    match corpus.is_planar() {
        true => Ok(()),
        false => Err(Error::NotPenPaths { channels: corpus.channels().join(",") }),
    }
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

/// Why the safety monitor stopped a trial, in words.
pub fn describe(stop: &Stop) -> String {
    match stop {
        Stop::Oscillation { time, reversals } => {
            format!("oscillation at {time:.2} s ({reversals} reversals in the window)")
        }
        Stop::JointLimit { time, joint } => format!("joint limit of {joint} at {time:.2} s"),
        Stop::Workspace { time } => format!("left the workspace at {time:.2} s"),
    }
}

/// Figs. 11 and 12: the traces and the ink over the demonstrations (no Fig. 12 where no
/// trial inked).
pub fn experiment_figures(
    dir: &Path,
    name: &str,
    corpus: &Corpus,
    traces: &Corpus,
    inks: Option<&Corpus>,
) -> Result<()> {
    figures::save(
        &CorpusFigure {
            corpus: traces,
            background: Some(corpus),
            title: format!("Fig. 11 analogue: {name} on the arm, pen-tip trace"),
        },
        &dir.join(format!("fig11-{name}.png")),
    )?;
    if let Some(inks) = inks {
        figures::save(
            &CorpusFigure {
                corpus: inks,
                background: None,
                title: format!("Fig. 12 analogue: {name} on the arm, the ink"),
            },
            &dir.join(format!("fig12-{name}.png")),
        )?;
    }
    Ok(())
}

/// Friction and gain multipliers of the sensitivity grid.
const FRICTION_SCALES: [f64; 4] = [0.0, 0.5, 1.0, 2.0];
const GAIN_SCALES: [f64; 3] = [0.5, 1.0, 2.0];

/// How the arm's success depends on its controller's gains and the pen's friction: each
/// named policy runs the robot experiment (one seed) on the default arm with its gains
/// and friction scaled over a grid; writes `sensitivity.md`, `.json` and `.png` to `out`
/// and returns the table.
pub fn sensitivity(
    models: &[(String, PathBuf)],
    corpus: &Corpus,
    out: &Path,
    progress: &dyn Progress,
) -> Result<String> {
    std::fs::create_dir_all(out).map_err(Error::io(out))?;
    let mut cells = Vec::new();
    let mut table = String::from(
        "| model | Kp x | friction x | learned % | unlearned % | total % | stopped |\n|---|---|---|---|---|---|---|\n",
    );
    for (name, dir) in models {
        let policy = load_policy(dir)?;
        for (gain, friction) in GAIN_SCALES.into_iter().flat_map(|g| FRICTION_SCALES.map(|f| (g, f))) {
            let mut config = RobotConfig::default();
            config.control.kp = config.control.kp.map(|k| k * gain);
            let contact = &mut config.plant.contact;
            contact.friction = friction > 0.0;
            contact.mu_static *= friction;
            contact.mu_kinetic *= friction;
            let (r, _, _) = experiment(&policy, corpus, &config, 1, None)?;
            let (rates, stopped) = (&r.rates, r.stopped);
            progress.message(&format!(
                "{name} Kp x {gain} friction x {friction}: total {:.1} %, {stopped} stopped",
                rates.total
            ));
            table += &format!(
                "| {name} | {gain} | {friction} | {:.1} | {:.1} | {:.1} | {} |\n",
                rates.learned, rates.unlearned, rates.total, stopped
            );
            cells.push((name.clone(), gain, friction, rates.total));
        }
    }
    tvsyn_files::write_bytes(&out.join("sensitivity.md"), table.as_bytes())?;
    write_json(&out.join("sensitivity.json"), &cells)?;
    figures::save(&SensitivityFigure { cells: &cells }, &out.join("sensitivity.png"))?;
    Ok(table)
}

/// One trial's trace scored against the corpus (from `demo`'s start and pattern), and
/// drawn beside `log`: the trace over the demonstrations (`.trace.png`) and the policy's
/// output over time (`.activity.png`, `what` it emits).
pub fn trial_figures(
    t: &Trial,
    corpus: &Corpus,
    demo: &Demonstration,
    what: &str,
    log: &Path,
) -> Result<(tvsyn_eval::Outcome, [PathBuf; 2])> {
    let traced = corpus.derived(vec![Demonstration {
        positions: Positions::planar(t.trace.clone()),
        provenance: None,
        ..demo.clone()
    }])?;
    let outcome = tvsyn_eval::score(&traced, corpus).remove(0);
    let pattern = &demo.pattern;
    let series: Vec<(f64, Vec<f64>)> = t.records.iter().map(|r| (r.time, r.policy_output.clone())).collect();
    let title = format!("Fig. 14 analogue: {pattern} on the arm, {what}");
    let (activity, _) = figures::save(&ActivityFigure { series: &series, title }, &log.with_extension("activity.png"))?;
    let title = format!("{pattern} on the arm (colour) over the demonstrations (grey)");
    let figure = CorpusFigure { corpus: &traced, background: Some(corpus), title };
    let (trace, _) = figures::save(&figure, &log.with_extension("trace.png"))?;
    Ok((outcome, [activity, trace]))
}

impl Prepared {
    /// The robot half of Table 4: each trained proposed and baseline-B run writes every
    /// pattern once on the simulated arm (the profile's arm, [`RobotConfig::of_profile`];
    /// the arm's noise seeds are the experiment's own, the same for every run); cached per
    /// run, and a stop between two runs keeps what is done.
    pub(crate) fn robot_stage(
        &self,
        config: &RobotConfig,
        progress: &dyn Progress,
        cancel: Cancel,
    ) -> Result<(BTreeMap<String, RobotEntry>, f64)> {
        let mut table = BTreeMap::new();
        let mut seconds = 0.0;
        for &model in self.models.iter().filter(|m| m.kind() != ModelKind::BaselineA) {
            let mut rates = Vec::new();
            let (mut stopped, mut factor, mut stops, mut stopped_by) = (0, 0.0, Vec::new(), StopCounts::default());
            for run in self.runs.iter().filter(|r| r.model == model) {
                let hash = Hash::new().bytes(run.hash.as_bytes()).json(config).hex();
                let stage = run.dir.robot();
                let record = match read_stage_checked::<RobotResult>(&stage, &hash, progress) {
                    Some(r) => r,
                    None if cancel.is_cancelled() => return Err(Error::Stopped),
                    None => {
                        let started = Instant::now();
                        let policy = load_policy(run.dir.dir())?;
                        let (result, traces, inks) = experiment(&policy, &self.corpus, config, 1, None)?;
                        if run.seed == 0 {
                            let figures = self.folder.figures();
                            experiment_figures(&figures, &model.to_string(), &self.corpus, &traces, inks.as_ref())?;
                        }
                        let record = StageRecord { hash, seconds: started.elapsed().as_secs_f64(), result };
                        write_json(&stage, &record)?;
                        let (total, stopped) = (record.result.rates.total, record.result.stopped);
                        progress.message(&format!(
                            "robot {model} seed {}: total {total:.1} %, {stopped} stopped",
                            run.seed
                        ));
                        record
                    }
                };
                seconds += record.seconds;
                stopped += record.result.stopped;
                stopped_by.add(&record.result.stopped_by);
                stops.extend(record.result.stops.iter().map(|s| format!("seed {}: {s}", run.seed)));
                factor += record.result.real_time_factor;
                rates.push(record.result.rates);
            }
            let real_time_factor = factor / rates.len().max(1) as f64;
            let entry = RobotEntry { rates: over_seeds(&rates), stopped, stops, stopped_by, real_time_factor };
            table.insert(model.to_string(), entry);
        }
        Ok((table, seconds))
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
