//! The loop that writes: a policy at 20 Hz on the measured pen position, its position
//! commands interpolated to 1 kHz, the paper's task-space controller
//! omega_ref = J^-1 Kp (p_cmd - p), and a safety monitor that stops a trial.

use serde::{Deserialize, Serialize};

use crate::kinematics::{damped_solve, Chain, DOF};
use crate::oscillation::OscillationMonitor;
use crate::plant::{Plant, PlantParams, TICK};
use crate::{Error, Result};

/// Anything that writes: sees the measured pen position in the paper frame (metres,
/// the demonstrations' frame) and answers with the next position command.
pub trait Policy {
    fn step(&mut self, measured: [f64; 2]) -> Result<[f64; 2]>;
    /// The policy's internal output to log (synergy activities, displacements), if any.
    fn output(&self) -> Vec<f64> {
        Vec::new()
    }
}

/// Replays a fixed trajectory, one point per policy tick (ignores the measurement): the
/// controller's test input, or a demonstration played on the arm.
pub struct Scripted {
    pub points: Vec<[f64; 2]>,
    next: usize,
}

impl Scripted {
    pub fn new(points: Vec<[f64; 2]>) -> Self {
        Scripted { points, next: 1 }
    }
}

impl Policy for Scripted {
    fn step(&mut self, _measured: [f64; 2]) -> Result<[f64; 2]> {
        let p = self.points[self.next.min(self.points.len() - 1)];
        self.next += 1;
        Ok(p)
    }
}

/// The experiment's settings (the paper's, with documented defaults).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LoopParams {
    /// Task-space gains over (x, y, z, pitch, yaw), 1/s.
    pub kp: [f64; DOF],
    /// Damping of the inverse Jacobian (m): negligible away from singularities.
    pub damping: f64,
    /// Policy rate, Hz (the paper's text: 20; its Fig. 7 caption: 10).
    pub policy_hz: f64,
    /// Where the paper frame's origin lies in the base frame (x, y), m.
    pub origin: [f64; 2],
    /// How far below the paper surface the pen is commanded (keeps contact), m.
    pub press_depth: f64,
    pub safety: SafetyParams,
}

impl Default for LoopParams {
    fn default() -> Self {
        LoopParams {
            kp: [40.0, 50.0, 40.0, 20.0, 20.0],
            damping: 1e-3,
            policy_hz: 20.0,
            origin: [0.20, -0.107],
            press_depth: 1e-3,
            safety: SafetyParams::default(),
        }
    }
}

/// When a trial is stopped (and counts as a failure).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SafetyParams {
    /// Sustained oscillation: the commanded tip velocity reverses direction more than
    /// `max_reversals` times within any `window` seconds.
    pub window: f64,
    pub max_reversals: usize,
    /// The pen tip must stay within this distance (m) of the paper frame's origin.
    pub workspace_radius: f64,
    /// A joint counts as at its limit this far (rad) inside the URDF's: room for the arm to
    /// stop before the hard limit. The default, 0, is the URDF's limits.
    pub joint_margin: f64,
}

impl Default for SafetyParams {
    fn default() -> Self {
        SafetyParams { window: 1.0, max_reversals: 12, workspace_radius: 0.3, joint_margin: 0.0 }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Stop {
    Oscillation { time: f64, reversals: usize },
    JointLimit { time: f64, joint: String },
    Workspace { time: f64 },
}

/// One policy tick of a trial, for logs and figures.
#[derive(Clone, Debug, Serialize)]
pub struct TickRecord {
    pub time: f64,
    /// Measured pen position (paper frame) and the command the policy answered with.
    pub measured: [f64; 2],
    pub command: [f64; 2],
    pub joints: [f64; DOF],
    pub joint_velocities: [f64; DOF],
    pub motor_commands: [f64; DOF],
    /// True pen tip (base frame) and the contact force on it.
    pub tip: [f64; 3],
    pub contact_force: [f64; 3],
    pub policy_output: Vec<f64>,
}

/// What a trial produced.
#[derive(Clone, Debug)]
pub struct Trial {
    pub records: Vec<TickRecord>,
    /// The pen tip's path in the paper frame at each policy tick (the trace scored by
    /// the success rule), the start first.
    pub trace: Vec<[f64; 2]>,
    /// The same, only where the pen touched the paper (the ink).
    pub ink: Vec<Option<[f64; 2]>>,
    pub stop: Option<Stop>,
}

/// The paper's controller: joint velocities that move the measured task vector toward
/// the command, through a damped inverse of the Jacobian.
pub fn task_velocity_command(
    chain: &Chain,
    loop_params: &LoopParams,
    q: &[f64; DOF],
    target: &[f64; DOF],
) -> [f64; DOF] {
    let task = chain.task(q);
    let error: [f64; DOF] = std::array::from_fn(|i| loop_params.kp[i] * (target[i] - task[i]));
    damped_solve(&chain.jacobian(q), &error, loop_params.damping)
}

/// The joint angles that rest the pen tip on the paper (height `paper_z`) at the base
/// frame point `xy`, pen perpendicular, with the kit pose's wrist heading; and that heading.
pub fn pen_down_pose(chain: &Chain, xy: [f64; 2], paper_z: f64) -> Result<([f64; DOF], f64)> {
    let kit_pose = [0.01, 1.0, 2.5, 1.5, -1.5];
    let yaw = chain.task(&kit_pose)[4];
    Ok((chain.inverse(&[xy[0], xy[1], paper_z, 0.0, yaw], &kit_pose)?, yaw))
}

/// Runs `policy` on the arm for `policy_steps` policy ticks from the paper-frame point
/// `start` (the arm starts at rest there, pen on the paper).
pub fn run_trial(
    chain: &Chain,
    plant_params: &PlantParams,
    loop_params: &LoopParams,
    policy: &mut dyn Policy,
    start: [f64; 2],
    policy_steps: usize,
    seed: u64,
) -> Result<Trial> {
    let paper_z = plant_params.contact.paper_height;
    let z_cmd = paper_z - loop_params.press_depth;
    let to_base = |p: [f64; 2]| [p[0] + loop_params.origin[0], p[1] + loop_params.origin[1]];
    let to_paper = |p: [f64; 3]| [p[0] - loop_params.origin[0], p[1] - loop_params.origin[1]];
    let (q0, yaw) = pen_down_pose(chain, to_base(start), paper_z)?;
    let mut plant = Plant::new(chain.clone(), plant_params.clone(), q0, seed);
    let ticks_per_step = (1.0 / (loop_params.policy_hz * TICK)).round() as usize;
    if ticks_per_step == 0 {
        return Err(Error::Loop(format!(
            "a policy rate of {} Hz is above the 1 kHz control rate",
            loop_params.policy_hz
        )));
    }
    // Commanded steps under 10 um are the pen at rest.
    let mut monitor = OscillationMonitor::new(1e-5);
    let (mut records, mut trace, mut ink) = (Vec::new(), vec![start], vec![Some(start)]);
    let mut command = start;
    let mut stop = None;
    'steps: for _ in 0..policy_steps {
        let q_meas = plant.measure();
        let measured = to_paper(chain.tip(&q_meas).translation);
        let next = policy.step(measured)?;
        let reversals =
            monitor.push(plant.time, &[next[0] - command[0], next[1] - command[1]], loop_params.safety.window);
        if reversals > loop_params.safety.max_reversals {
            stop = Some(Stop::Oscillation { time: plant.time, reversals });
        }
        let previous = command;
        command = next;
        let mut motor_commands = [0.0; DOF];
        for tick in 1..=ticks_per_step {
            let s = tick as f64 / ticks_per_step as f64;
            let p =
                to_base([previous[0] + s * (command[0] - previous[0]), previous[1] + s * (command[1] - previous[1])]);
            let q_meas = plant.measure();
            motor_commands = task_velocity_command(chain, loop_params, &q_meas, &[p[0], p[1], z_cmd, 0.0, yaw]);
            plant.tick(&motor_commands);
        }
        let tip = chain.tip(&plant.q).translation;
        records.push(TickRecord {
            time: plant.time,
            measured,
            command,
            joints: plant.q,
            joint_velocities: plant.qd,
            motor_commands,
            tip,
            contact_force: plant.contact_force,
            policy_output: policy.output(),
        });
        let on_paper = to_paper(tip);
        trace.push(on_paper);
        ink.push((plant.contact_force[2] > 0.0).then_some(on_paper));
        if stop.is_some() {
            break;
        }
        for (i, joint) in chain.joints.iter().enumerate() {
            let margin = loop_params.safety.joint_margin;
            if plant.q[i] < joint.lower + margin || plant.q[i] > joint.upper - margin {
                stop = Some(Stop::JointLimit { time: plant.time, joint: joint.name.clone() });
                break 'steps;
            }
        }
        if on_paper[0].hypot(on_paper[1]) > loop_params.safety.workspace_radius {
            stop = Some(Stop::Workspace { time: plant.time });
            break;
        }
    }
    Ok(Trial { records, trace, ink, stop })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frictionless() -> PlantParams {
        let mut p = PlantParams::default();
        p.contact.friction = false;
        p
    }

    #[test]
    fn with_friction_off_the_controller_tracks_a_written_loop_within_a_millimetre() {
        let chain = Chain::arm5();
        let loop_params = LoopParams::default();
        // A 2 cm loop drawn in 4 s plus a 2 cm drift: a letter's size and speed.
        let points: Vec<[f64; 2]> = (0..=80)
            .map(|i| {
                let t = i as f64 / 20.0;
                let a = std::f64::consts::PI * t / 2.0;
                [0.005 * t + 0.01 * a.sin(), 0.01 * (1.0 - a.cos())]
            })
            .collect();
        let mut policy = Scripted::new(points.clone());
        let trial = run_trial(&chain, &frictionless(), &loop_params, &mut policy, points[0], 80, 1).unwrap();
        assert_eq!(trial.stop, None);
        // The tip lags the interpolated command by about 1/Kp: compare at each policy tick
        // against the command of that tick, after the first half second.
        let errors: Vec<f64> = trial
            .records
            .iter()
            .skip(10)
            .map(|r| {
                let p = [r.tip[0] - loop_params.origin[0], r.tip[1] - loop_params.origin[1]];
                (p[0] - r.command[0]).hypot(p[1] - r.command[1])
            })
            .collect();
        let worst = errors.iter().cloned().fold(0.0, f64::max);
        let rms = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
        eprintln!("tracking error: rms {:.3} mm, worst {:.3} mm", rms * 1e3, worst * 1e3);
        assert!(worst < 1e-3, "worst tracking error {worst} m");
        assert!(trial.ink.iter().all(|p| p.is_some()), "the pen stays on the paper");
    }

    /// A straight line from the start, `step` metres per policy tick along `direction`.
    fn line(start: [f64; 2], direction: [f64; 2], step: f64, ticks: usize) -> Vec<[f64; 2]> {
        (0..=ticks)
            .map(|i| [start[0] + direction[0] * step * i as f64, start[1] + direction[1] * step * i as f64])
            .collect()
    }

    #[test]
    fn the_workspace_stop_fires_once_the_pen_leaves_the_workspace_and_not_before() {
        let chain = Chain::arm5();
        let mut loop_params = LoopParams::default();
        loop_params.safety.workspace_radius = 0.05;
        // 2 mm a tick to the right: past 5 cm from the paper's origin after about 25 ticks.
        let points = line([0.0, 0.0], [1.0, 0.0], 0.002, 60);
        let trial =
            run_trial(&chain, &frictionless(), &loop_params, &mut Scripted::new(points.clone()), points[0], 60, 2)
                .unwrap();
        let Some(Stop::Workspace { time }) = trial.stop else {
            panic!("not stopped by the workspace: {:?}", trial.stop)
        };
        let last = trial.trace.last().unwrap();
        assert!(last[0].hypot(last[1]) > 0.05, "stopped at {last:?}, inside the workspace");
        let before = trial.trace[trial.trace.len() - 2];
        assert!(before[0].hypot(before[1]) <= 0.05, "the tick before was already outside: {before:?}");
        assert!((0.9..2.0).contains(&time), "stopped at {time} s");
        // The same line inside the default workspace is not stopped.
        let trial = run_trial(
            &chain,
            &frictionless(),
            &LoopParams::default(),
            &mut Scripted::new(points.clone()),
            points[0],
            60,
            2,
        )
        .unwrap();
        assert_eq!(trial.stop, None);
    }

    #[test]
    fn the_joint_limit_stop_fires_when_a_joint_passes_its_limit() {
        let mut chain = Chain::arm5();
        let loop_params = LoopParams::default();
        let start = [0.0, 0.0];
        let paper_z = frictionless().contact.paper_height;
        let (q0, _) =
            pen_down_pose(&chain, [start[0] + loop_params.origin[0], start[1] + loop_params.origin[1]], paper_z)
                .unwrap();
        // Moving the pen along y turns the base joint: give it 0.02 rad of room either way.
        chain.joints[0].lower = q0[0] - 0.02;
        chain.joints[0].upper = q0[0] + 0.02;
        let points = line(start, [0.0, 1.0], 0.002, 60);
        let trial = run_trial(&chain, &frictionless(), &loop_params, &mut Scripted::new(points), start, 60, 3).unwrap();
        match &trial.stop {
            Some(Stop::JointLimit { joint, time }) => {
                assert_eq!(joint, &chain.joints[0].name);
                assert!(*time < 3.0, "stopped at {time} s");
            }
            other => panic!("not stopped by the joint limit: {other:?}"),
        }
        assert!(trial.records.len() < 60, "the trial went on after the stop");
        // With 0.02 rad of margin the same room is none: the stop comes at the first tick.
        let safety = SafetyParams { joint_margin: 0.02, ..SafetyParams::default() };
        let narrowed = LoopParams { safety, ..LoopParams::default() };
        let points = line(start, [0.0, 1.0], 0.002, 60);
        let trial = run_trial(&chain, &frictionless(), &narrowed, &mut Scripted::new(points), start, 60, 3).unwrap();
        assert!(matches!(trial.stop, Some(Stop::JointLimit { .. })) && trial.records.len() <= 2, "{:?}", trial.stop);
    }

    /// Drives the tip along x at a slow constant commanded speed for 4 s at 1 kHz and
    /// returns (the fraction of ticks it sticks, below 10 % of that speed; its peak speed
    /// over that speed), from the second second on.
    fn stick_fraction_and_peak(params: &PlantParams) -> (f64, f64) {
        stick_at(params, 0.003)
    }

    fn stick_at(params: &PlantParams, speed: f64) -> (f64, f64) {
        let chain = Chain::arm5();
        let loop_params = LoopParams::default();
        let z = params.contact.paper_height - loop_params.press_depth;
        let (q0, yaw) = pen_down_pose(&chain, loop_params.origin, params.contact.paper_height).unwrap();
        let mut plant = Plant::new(chain.clone(), params.clone(), q0, 4);
        let mut speeds = Vec::new();
        for tick in 0..4000 {
            let x = loop_params.origin[0] + speed * tick as f64 * TICK;
            let q = plant.measure();
            let omega = task_velocity_command(&chain, &loop_params, &q, &[x, loop_params.origin[1], z, 0.0, yaw]);
            plant.tick(&omega);
            if tick >= 1000 {
                speeds.push(plant.tip_velocity()[0]);
            }
        }
        let sticking = speeds.iter().filter(|v| v.abs() < 0.1 * speed).count() as f64 / speeds.len() as f64;
        let peak = speeds.iter().cloned().fold(0.0, f64::max) / speed;
        (sticking, peak)
    }

    #[test]
    fn stick_slip_appears_with_friction_and_not_without() {
        let (sticking, peak) = stick_fraction_and_peak(&PlantParams::default());
        eprintln!("friction on: sticks {:.0} % of the time, peak speed {peak:.1} x the command", 100.0 * sticking);
        assert!(sticking > 0.2 && peak > 2.0, "stick-slip expected: sticking {sticking}, peak {peak}");
        let (sticking, peak) = stick_fraction_and_peak(&frictionless());
        eprintln!("friction off: sticks {:.0} % of the time, peak speed {peak:.1} x the command", 100.0 * sticking);
        assert!(sticking < 0.05 && peak < 1.5, "smooth sliding expected: sticking {sticking}, peak {peak}");
    }

    #[test]
    fn the_safety_monitor_stops_an_oscillating_trial() {
        let chain = Chain::arm5();
        // A policy that jumps 4 mm back and forth every tick: the baselines' failure mode.
        let points: Vec<[f64; 2]> = (0..200).map(|i| [if i % 2 == 0 { 0.0 } else { 0.004 }, 0.0]).collect();
        let mut policy = Scripted::new(points);
        let trial = run_trial(&chain, &PlantParams::default(), &LoopParams::default(), &mut policy, [0.0, 0.0], 200, 3)
            .unwrap();
        match trial.stop {
            Some(Stop::Oscillation { time, reversals }) => {
                assert!(time < 1.5 && reversals > 12, "stopped at {time} s after {reversals} reversals")
            }
            other => panic!("expected an oscillation stop, got {other:?}"),
        }
        assert!(trial.records.len() < 40, "stopped early, not after {} ticks", trial.records.len());
        // The same amplitude written smoothly is not stopped.
        let smooth: Vec<[f64; 2]> = (0..200).map(|i| [0.004 * (i as f64 / 20.0).sin(), 0.0]).collect();
        let trial = run_trial(
            &chain,
            &PlantParams::default(),
            &LoopParams::default(),
            &mut Scripted::new(smooth),
            [0.0, 0.0],
            200,
            3,
        )
        .unwrap();
        assert_eq!(trial.stop, None);
    }

    #[test]
    fn a_trial_is_deterministic_for_a_seed_and_the_encoder_noise_follows_the_seed() {
        let chain = Chain::arm5();
        let points: Vec<[f64; 2]> = (0..40).map(|i| [0.001 * i as f64, 0.0]).collect();
        let run = |seed| {
            let mut policy = Scripted::new(points.clone());
            run_trial(&chain, &PlantParams::default(), &LoopParams::default(), &mut policy, [0.0, 0.0], 40, seed)
                .unwrap()
        };
        let (a, b, c) = (run(7), run(7), run(8));
        assert_eq!(a.trace, b.trace, "same seed, same trace to the bit");
        assert_ne!(a.trace, c.trace, "another seed draws other encoder noise");
    }

    #[test]
    fn the_spring_torque_never_exceeds_the_effort_limit() {
        let chain = Chain::arm5();
        // A braked wrist link: the motor winds the spring as fast as it can.
        let mut params = PlantParams::default();
        params.link_damping[3] = 20.0;
        let (q0, _) = pen_down_pose(&chain, LoopParams::default().origin, params.contact.paper_height).unwrap();
        let mut plant = Plant::new(chain.clone(), params.clone(), q0, 0);
        // Drive the wrist (2.5 N m) at full speed for half a second.
        for _ in 0..500 {
            plant.tick(&[0.0, 0.0, 0.0, 9.6, 0.0]);
        }
        let k = params.spring_stiffness[3];
        let torque = k * (plant.motor[3] - plant.q[3]);
        assert!(torque.abs() <= chain.joints[3].effort_limit * 1.05, "wrist spring torque {torque} N m");
    }
}
