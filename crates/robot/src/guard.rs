//! The safety guard between a policy and a real arm: every command the policy gives and
//! every position the arm reports passes it, and the first that breaks a limit stops the
//! word, naming why, while the arm holds the last command that passed. In the spirit of
//! an industrial arm's controller (libfranka refuses commands beyond its Cartesian
//! position, velocity and acceleration limits and stops on a path deviation); the arm's
//! own limits stay on beneath it.
//!
//! The limits are in the policy's channels and units (the demonstrations' frame); their
//! defaults come from what the training demonstrations did ([`Envelope`]) with margins
//! ([`SafetyLimits::from_envelope`]).

use std::fmt;

use serde::{Deserialize, Serialize};

use crate::oscillation::OscillationMonitor;

/// What the training demonstrations did: the extent of each channel and the top speed
/// and acceleration of the path (the Euclidean norm over the channels), sampled every `dt`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Envelope {
    pub channels: Vec<String>,
    pub lower: Vec<f64>,
    pub upper: Vec<f64>,
    /// The largest distance between consecutive samples over `dt` (units/s).
    pub max_speed: f64,
    /// The largest change of that velocity over `dt`, from rest at the first sample (units/s^2).
    pub max_acceleration: f64,
    /// Seconds between samples (the policy's tick).
    pub dt: f64,
}

/// Distance between two points of the same channels.
fn distance(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt()
}

impl Envelope {
    /// The envelope of `paths`, each row-major with one value per channel per sample.
    /// `None` when there is no sample or `dt` is not a positive number.
    pub fn of_paths<'a>(channels: Vec<String>, dt: f64, paths: impl IntoIterator<Item = &'a [f64]>) -> Option<Self> {
        let m = channels.len();
        if m == 0 || dt.is_nan() || dt <= 0.0 {
            return None;
        }
        let (mut lower, mut upper) = (vec![f64::INFINITY; m], vec![f64::NEG_INFINITY; m]);
        let (mut max_speed, mut max_acceleration) = (0.0f64, 0.0f64);
        for path in paths {
            let rows: Vec<&[f64]> = path.chunks_exact(m).collect();
            for row in &rows {
                for c in 0..m {
                    lower[c] = lower[c].min(row[c]);
                    upper[c] = upper[c].max(row[c]);
                }
            }
            let mut velocity = vec![0.0; m];
            for pair in rows.windows(2) {
                let next: Vec<f64> = (0..m).map(|c| (pair[1][c] - pair[0][c]) / dt).collect();
                max_speed = max_speed.max(distance(&next, &vec![0.0; m]));
                max_acceleration = max_acceleration.max(distance(&next, &velocity) / dt);
                velocity = next;
            }
        }
        lower[0].is_finite().then_some(Envelope { channels, lower, upper, max_speed, max_acceleration, dt })
    }

    /// The widest channel's range.
    fn widest_range(&self) -> f64 {
        self.lower.iter().zip(&self.upper).map(|(l, u)| u - l).fold(0.0, f64::max)
    }
}

/// The box commands and measured positions must stay in.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Workspace {
    pub lower: Vec<f64>,
    pub upper: Vec<f64>,
}

/// Sustained oscillation of the measured path (the simulation's monitor, on what the
/// arm reports): more than `max_reversals` reversals of its step within `window` seconds,
/// counting only steps longer than `min_step`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OscillationLimit {
    pub window: f64,
    pub max_reversals: usize,
    pub min_step: f64,
}

/// The guard's limits: one file (`tvsyn serve --safety FILE`), every field in the
/// policy's channels and units.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafetyLimits {
    /// The policy's channels, in order: a file for another policy is refused.
    pub channels: Vec<String>,
    /// The positions' unit (for messages).
    pub units: String,
    pub workspace: Workspace,
    /// The largest commanded speed: the distance between consecutive commands over the
    /// policy tick.
    pub max_speed: f64,
    /// The largest commanded acceleration: the change of that velocity over the tick
    /// (from rest at the start).
    pub max_acceleration: f64,
    /// The farthest a measured position may be from the last command (following error).
    pub max_following_error: f64,
    pub oscillation: OscillationLimit,
}

/// The margins of the default limits over the training demonstrations' envelope.
pub mod margins {
    /// The workspace extends each channel's range by this share of the widest channel's
    /// range on either side (a share of the widest, so a flat channel keeps room too).
    pub const WORKSPACE: f64 = 0.25;
    /// Commanded speed and acceleration may reach these multiples of the demonstrations'
    /// top values.
    pub const SPEED: f64 = 2.0;
    pub const ACCELERATION: f64 = 3.0;
    /// The following error may reach the distance covered in this many policy ticks at
    /// the demonstrations' top speed.
    pub const FOLLOWING_TICKS: f64 = 3.0;
    /// Measured steps shorter than this share of one tick at the top speed are sensor
    /// noise to the oscillation monitor.
    pub const OSCILLATION_MIN_STEP: f64 = 0.05;
}

impl SafetyLimits {
    /// The defaults over the training demonstrations' envelope, with the [`margins`];
    /// the oscillation window and count are the simulation's (12 reversals in 1 s).
    pub fn from_envelope(e: &Envelope, units: &str) -> Self {
        let room = margins::WORKSPACE * e.widest_range();
        let tick_at_top_speed = e.max_speed * e.dt;
        SafetyLimits {
            channels: e.channels.clone(),
            units: units.to_string(),
            workspace: Workspace {
                lower: e.lower.iter().map(|v| v - room).collect(),
                upper: e.upper.iter().map(|v| v + room).collect(),
            },
            max_speed: margins::SPEED * e.max_speed,
            max_acceleration: margins::ACCELERATION * e.max_acceleration,
            max_following_error: margins::FOLLOWING_TICKS * tick_at_top_speed,
            oscillation: OscillationLimit {
                window: 1.0,
                max_reversals: 12,
                min_step: margins::OSCILLATION_MIN_STEP * tick_at_top_speed,
            },
        }
    }

    /// Refuses limits that cannot guard `channels` (the policy's): another channel list,
    /// a box of another size or upside down, a limit that is not a positive number.
    pub fn validate(&self, channels: &[String]) -> Result<(), String> {
        if self.channels != channels {
            return Err(format!(
                "the limits are for channels {}, the policy's are {}",
                self.channels.join(","),
                channels.join(",")
            ));
        }
        let m = channels.len();
        let w = &self.workspace;
        if w.lower.len() != m || w.upper.len() != m {
            return Err(format!("the workspace needs {m} lower and {m} upper values"));
        }
        if let Some(c) = (0..m).find(|&c| !w.lower[c].is_finite() || !w.upper[c].is_finite() || w.lower[c] > w.upper[c])
        {
            return Err(format!("the workspace of {} is [{}, {}]: not a range", channels[c], w.lower[c], w.upper[c]));
        }
        for (name, value) in [
            ("max_speed", self.max_speed),
            ("max_acceleration", self.max_acceleration),
            ("max_following_error", self.max_following_error),
            ("oscillation.window", self.oscillation.window),
        ] {
            if value.is_nan() || value <= 0.0 || value.is_infinite() {
                return Err(format!("{name} is {value}: a positive number is needed"));
            }
        }
        if !self.oscillation.min_step.is_finite() || self.oscillation.min_step < 0.0 {
            return Err(format!("oscillation.min_step is {}: 0 or more is needed", self.oscillation.min_step));
        }
        Ok(())
    }
}

/// Which value broke a limit.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Source {
    Start,
    Measured,
    Command,
}

impl fmt::Display for Source {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Source::Start => "start",
            Source::Measured => "measured position",
            Source::Command => "command",
        })
    }
}

/// Why the guard stopped a word.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "reason")]
pub enum SafetyStop {
    /// A position of another number of values than the policy's channels.
    Channels {
        source: Source,
        got: usize,
        expected: usize,
    },
    NotFinite {
        source: Source,
        channel: String,
    },
    /// Outside the workspace: for a measured position, implausible (a sensor fault or an
    /// arm that left the workspace).
    Outside {
        source: Source,
        channel: String,
        value: f64,
        lower: f64,
        upper: f64,
    },
    Speed {
        speed: f64,
        limit: f64,
    },
    Acceleration {
        acceleration: f64,
        limit: f64,
    },
    FollowingError {
        distance: f64,
        limit: f64,
    },
    Oscillation {
        reversals: usize,
        window: f64,
    },
}

impl SafetyStop {
    /// A short name of the check that fired (for tallies and tests).
    pub fn check(&self) -> &'static str {
        match self {
            SafetyStop::Channels { .. } => "channels",
            SafetyStop::NotFinite { .. } => "not_finite",
            SafetyStop::Outside { .. } => "workspace",
            SafetyStop::Speed { .. } => "speed",
            SafetyStop::Acceleration { .. } => "acceleration",
            SafetyStop::FollowingError { .. } => "following_error",
            SafetyStop::Oscillation { .. } => "oscillation",
        }
    }

    fn describe(&self, units: &str) -> String {
        match self {
            SafetyStop::Channels { source, got, expected } => {
                format!("the {source} has {got} values, the policy's positions have {expected}")
            }
            SafetyStop::NotFinite { source, channel } => format!("the {source}'s {channel} is not a finite number"),
            SafetyStop::Outside { source, channel, value, lower, upper } => {
                let what = if *source == Source::Measured { "implausible measured position: " } else { "" };
                format!("{what}the {source}'s {channel} = {value} {units} is outside the workspace [{lower}, {upper}]")
            }
            SafetyStop::Speed { speed, limit } => {
                format!("the command moves at {speed:.4} {units}/s, over the limit of {limit:.4} {units}/s")
            }
            SafetyStop::Acceleration { acceleration, limit } => {
                format!("the command accelerates at {acceleration:.4} {units}/s^2, over the limit of {limit:.4} {units}/s^2")
            }
            SafetyStop::FollowingError { distance, limit } => format!(
                "following error: the measured position is {distance:.4} {units} from the last command, over the limit of {limit:.4} {units}"
            ),
            SafetyStop::Oscillation { reversals, window } => {
                format!("oscillation: the measured path reversed {reversals} times within {window} s")
            }
        }
    }
}

/// The guard of one word: built on its start, then fed each measured position and each
/// command in turn.
pub struct Guard {
    limits: SafetyLimits,
    dt: f64,
    last_command: Vec<f64>,
    velocity: Vec<f64>,
    last_measured: Option<Vec<f64>>,
    monitor: OscillationMonitor,
    ticks: usize,
}

/// A stop with the units to say it in.
#[derive(Clone, Debug, PartialEq)]
pub struct Stopped {
    pub stop: SafetyStop,
    pub units: String,
}

impl fmt::Display for Stopped {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.stop.describe(&self.units))
    }
}

impl Guard {
    /// A word from `start` with a policy tick of `dt` seconds; refuses a start that is
    /// not a position inside the workspace. `limits` must have passed
    /// [`SafetyLimits::validate`].
    pub fn new(limits: SafetyLimits, dt: f64, start: &[f64]) -> Result<Self, Stopped> {
        let m = limits.channels.len();
        let monitor = OscillationMonitor::new(limits.oscillation.min_step);
        let guard = Guard {
            limits,
            dt,
            last_command: start.to_vec(),
            velocity: vec![0.0; m],
            last_measured: None,
            monitor,
            ticks: 0,
        };
        guard.position(Source::Start, start)?;
        Ok(guard)
    }

    fn stopped(&self, stop: SafetyStop) -> Stopped {
        Stopped { stop, units: self.limits.units.clone() }
    }

    /// A position of the policy's channels, finite, inside the workspace.
    fn position(&self, source: Source, p: &[f64]) -> Result<(), Stopped> {
        let channels = &self.limits.channels;
        if p.len() != channels.len() {
            return Err(self.stopped(SafetyStop::Channels { source, got: p.len(), expected: channels.len() }));
        }
        let w = &self.limits.workspace;
        for (c, &value) in p.iter().enumerate() {
            let channel = channels[c].clone();
            if !value.is_finite() {
                return Err(self.stopped(SafetyStop::NotFinite { source, channel }));
            }
            if value < w.lower[c] || value > w.upper[c] {
                return Err(self.stopped(SafetyStop::Outside {
                    source,
                    channel,
                    value,
                    lower: w.lower[c],
                    upper: w.upper[c],
                }));
            }
        }
        Ok(())
    }

    /// Checks the position the arm measured this tick: a position inside the workspace,
    /// within the following error of the last command, its path not oscillating.
    pub fn check_measured(&mut self, measured: &[f64]) -> Result<(), Stopped> {
        self.position(Source::Measured, measured)?;
        let distance = distance(measured, &self.last_command);
        if distance > self.limits.max_following_error {
            return Err(self.stopped(SafetyStop::FollowingError { distance, limit: self.limits.max_following_error }));
        }
        self.ticks += 1;
        if let Some(last) = &self.last_measured {
            let step: Vec<f64> = measured.iter().zip(last).map(|(a, b)| a - b).collect();
            let window = self.limits.oscillation.window;
            let reversals = self.monitor.push(self.ticks as f64 * self.dt, &step, window);
            if reversals > self.limits.oscillation.max_reversals {
                return Err(self.stopped(SafetyStop::Oscillation { reversals, window }));
            }
        }
        self.last_measured = Some(measured.to_vec());
        Ok(())
    }

    /// Checks the policy's next command: inside the workspace, no faster and
    /// accelerating no harder than the limits. A command that passes becomes the last
    /// safe one.
    pub fn check_command(&mut self, command: &[f64]) -> Result<(), Stopped> {
        self.position(Source::Command, command)?;
        let velocity: Vec<f64> = command.iter().zip(&self.last_command).map(|(a, b)| (a - b) / self.dt).collect();
        let speed = distance(&velocity, &vec![0.0; velocity.len()]);
        if speed > self.limits.max_speed {
            return Err(self.stopped(SafetyStop::Speed { speed, limit: self.limits.max_speed }));
        }
        let acceleration = distance(&velocity, &self.velocity) / self.dt;
        if acceleration > self.limits.max_acceleration {
            return Err(self.stopped(SafetyStop::Acceleration { acceleration, limit: self.limits.max_acceleration }));
        }
        self.velocity = velocity;
        self.last_command = command.to_vec();
        Ok(())
    }

    /// The last command that passed (the start before any did): what the arm holds on a stop.
    pub fn last_safe(&self) -> &[f64] {
        &self.last_command
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn xy() -> Vec<String> {
        vec!["x".into(), "y".into()]
    }

    /// A 10 cm x 4 cm box, top speed 0.1 m/s, top acceleration 1 m/s^2, at 20 Hz.
    fn envelope() -> Envelope {
        Envelope {
            channels: xy(),
            lower: vec![0.0, -0.02],
            upper: vec![0.1, 0.02],
            max_speed: 0.1,
            max_acceleration: 1.0,
            dt: 0.05,
        }
    }

    fn guard() -> Guard {
        let limits = SafetyLimits::from_envelope(&envelope(), "m");
        limits.validate(&xy()).unwrap();
        Guard::new(limits, 0.05, &[0.05, 0.0]).unwrap()
    }

    fn check(result: Result<(), Stopped>) -> Option<&'static str> {
        result.err().map(|s| s.stop.check())
    }

    #[test]
    fn the_envelope_of_a_path_is_its_box_top_speed_and_acceleration_from_rest() {
        // Rest, then 1 cm a tick (0.2 m/s at 20 Hz), then 3 cm a tick.
        let path = [0.0, 0.0, 0.0, 0.0, 0.01, 0.0, 0.02, 0.0, 0.05, 0.0];
        let e = Envelope::of_paths(xy(), 0.05, [&path[..]]).unwrap();
        assert_eq!((e.lower.clone(), e.upper.clone()), (vec![0.0, 0.0], vec![0.05, 0.0]));
        assert!((e.max_speed - 0.6).abs() < 1e-12, "{}", e.max_speed);
        // From 0.2 to 0.6 m/s in one tick: 8 m/s^2.
        assert!((e.max_acceleration - 8.0).abs() < 1e-9, "{}", e.max_acceleration);
        assert!(Envelope::of_paths(xy(), 0.05, std::iter::empty()).is_none());
    }

    #[test]
    fn the_default_limits_are_the_envelope_with_its_margins() {
        let l = SafetyLimits::from_envelope(&envelope(), "m");
        // 25 % of the widest range (10 cm) on each side of every channel.
        let near = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-15);
        assert!(near(&l.workspace.lower, &[-0.025, -0.045]), "{:?}", l.workspace.lower);
        assert!(near(&l.workspace.upper, &[0.125, 0.045]), "{:?}", l.workspace.upper);
        assert_eq!((l.max_speed, l.max_acceleration), (0.2, 3.0));
        assert!((l.max_following_error - 0.015).abs() < 1e-15);
        let mut other = l.clone();
        other.channels = vec!["x".into(), "z".into()];
        assert!(other.validate(&xy()).unwrap_err().contains("x,z"));
        let mut flipped = l.clone();
        flipped.workspace.lower[1] = 1.0;
        assert!(flipped.validate(&xy()).unwrap_err().contains("not a range"));
        let mut zero = l;
        zero.max_speed = 0.0;
        assert!(zero.validate(&xy()).unwrap_err().contains("max_speed"));
    }

    #[test]
    fn a_command_outside_the_workspace_stops_and_the_last_safe_one_is_held() {
        let mut g = guard();
        assert_eq!(check(g.check_command(&[0.054, 0.0])), None);
        assert_eq!(check(g.check_command(&[0.054, 0.05])), Some("workspace"));
        assert_eq!(g.last_safe(), [0.054, 0.0]);
        let stop = g.check_command(&[0.054, 0.05]).unwrap_err().to_string();
        assert!(stop.contains("command's y = 0.05 m is outside the workspace"), "{stop}");
    }

    #[test]
    fn a_command_too_fast_or_accelerating_too_hard_stops() {
        // 0.2 m/s is the limit: 0.9 cm a tick passes, 1.2 cm does not (after a ramp).
        let mut g = guard();
        for x in [0.052, 0.056, 0.062, 0.07, 0.079] {
            assert_eq!(check(g.check_command(&[x, 0.0])), None, "{x}");
        }
        assert_eq!(check(g.check_command(&[0.091, 0.0])), Some("speed"));
        assert_eq!(g.last_safe(), [0.079, 0.0]);
        // From rest to 0.16 m/s in one tick is 3.2 m/s^2, over the 3 m/s^2 limit.
        let mut g = guard();
        assert_eq!(check(g.check_command(&[0.058, 0.0])), Some("acceleration"));
        assert_eq!(g.last_safe(), [0.05, 0.0]);
        let mut g = guard();
        assert_eq!(check(g.check_command(&[0.057, 0.0])), None, "2.8 m/s^2 passes");
    }

    #[test]
    fn a_measured_position_far_from_the_command_stops_on_the_following_error() {
        let mut g = guard();
        assert_eq!(check(g.check_measured(&[0.064, 0.0])), None, "1.4 cm off: inside 1.5 cm");
        assert_eq!(check(g.check_measured(&[0.066, 0.0])), Some("following_error"));
    }

    #[test]
    fn a_non_finite_wrong_length_or_implausible_measurement_stops() {
        let mut g = guard();
        assert_eq!(check(g.check_measured(&[f64::NAN, 0.0])), Some("not_finite"));
        assert_eq!(check(g.check_measured(&[0.05, f64::INFINITY])), Some("not_finite"));
        assert_eq!(check(g.check_measured(&[0.05])), Some("channels"));
        let e = g.check_measured(&[1e9, -1e9]).unwrap_err().to_string();
        assert!(e.starts_with("implausible measured position"), "{e}");
        assert!(Guard::new(SafetyLimits::from_envelope(&envelope(), "m"), 0.05, &[1e9, 0.0]).is_err(), "a start");
    }

    #[test]
    fn an_oscillating_measured_path_stops_and_a_smooth_one_does_not() {
        let mut g = guard();
        let mut stopped = None;
        for i in 0..40 {
            let x = if i % 2 == 0 { 0.05 } else { 0.054 };
            if let Err(s) = g.check_measured(&[x, 0.0]) {
                stopped = Some((i, s.stop.check()));
                break;
            }
        }
        assert_eq!(stopped, Some((14, "oscillation")), "the 13th reversal within 1 s");
        let mut g = guard();
        for i in 0..40 {
            let x = 0.05 + 0.004 * (i as f64 / 10.0).sin();
            assert_eq!(check(g.check_measured(&[x, 0.0])), None, "tick {i}");
        }
    }
}
