//! A second synthetic task, unlike the paper's on every axis it can differ in: 3-D tool
//! paths (x, y, z in metres) built from six motion primitives, patterns of two and of
//! four primitives in a one-hot task code, a few trials per pattern drawn unevenly, and
//! an uneven split. Nothing in the pipeline was tuned to it.
//!
//! Each primitive is a few via-points; every segment between two via-points becomes one
//! lognormal stroke along its chord (the handwriting model's speed profile,
//! docs/demonstrations.md, in 3-D), and
//! consecutive strokes overlap in time so that corners round off and neighbouring
//! primitives shape each other. A trial perturbs amplitudes, directions, timing and the
//! start; a 60 Hz tracker samples the path with jitter; the paper's preprocessing
//! resamples it to 20 Hz.

use serde::{Deserialize, Serialize};
use tvsyn_rng::Rng;

use super::lognormal::Lognormal;
use crate::preprocess::resample;
use crate::SAMPLE_PERIOD;
use crate::{Corpus, Demonstration, Error, Pattern, Positions, Provenance, Split, TaskEncoding, Vocabulary};

/// The primitives and their via-points in centimetres from the primitive's start (the
/// last is where it ends): movements along and around all three axes.
pub const PRIMITIVES: [(&str, &[[f64; 3]]); 6] = [
    ("reach", &[[4.0, 0.0, 1.5], [8.0, 0.0, 0.0]]),
    ("lift", &[[0.0, 0.8, 2.5], [0.0, 0.0, 5.0]]),
    ("lower", &[[1.5, 0.0, -2.0], [1.5, 0.0, -5.0]]),
    ("sweep", &[[2.0, 3.0, 0.0], [0.0, 6.0, 0.0]]),
    ("circle", &[[2.0, 0.0, 2.0], [0.0, 0.0, 4.0], [-2.0, 0.0, 2.0], [0.5, 0.0, 0.0]]),
    ("shake", &[[1.0, 1.5, 0.0], [2.0, -1.5, 0.0], [3.0, 1.5, 0.0], [4.0, 0.0, 0.0]]),
];

/// The tracked coordinates.
pub const CHANNELS: [&str; 3] = ["x", "y", "z"];

/// Everything that shapes the tool-path corpus.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ToolConfig {
    pub seed: u64,
    /// Patterns of two primitives and of four, drawn without repeats.
    pub pairs: usize,
    pub quads: usize,
    /// Patterns held out of training; every primitive stays in some learned pattern.
    pub unlearned: usize,
    /// Trials of a pattern, drawn uniformly in this range.
    pub min_trials: u32,
    pub max_trials: u32,
    /// exp(mu) of a stroke of `reference_length` metres, how it grows with length, and sigma.
    pub stroke_time: f64,
    pub reference_length: f64,
    pub length_exponent: f64,
    pub sigma: f64,
    /// Time between consecutive strokes' speed peaks, as a multiple of their mean exp(mu),
    /// within a primitive and from one primitive to the next.
    pub onset_spacing: f64,
    pub primitive_spacing: f64,
    /// Standard deviations of a trial: relative amplitude and speed, direction (relative
    /// to the chord's length), timing (seconds) and start point (metres, per axis).
    pub amplitude_sd: f64,
    pub speed_sd: f64,
    pub direction_sd: f64,
    pub timing_sd: f64,
    pub start_sd: f64,
    /// Tracker rate and jitter (metres, per axis), and stillness before and after.
    pub capture_hz: f64,
    pub jitter: f64,
    pub rest: f64,
}

impl Default for ToolConfig {
    fn default() -> Self {
        ToolConfig {
            seed: 7,
            pairs: 8,
            quads: 8,
            unlearned: 5,
            min_trials: 2,
            max_trials: 4,
            stroke_time: 0.30,
            reference_length: 0.03,
            length_exponent: 0.5,
            sigma: 0.30,
            onset_spacing: 0.8,
            primitive_spacing: 1.2,
            amplitude_sd: 0.06,
            speed_sd: 0.06,
            direction_sd: 0.06,
            timing_sd: 0.02,
            start_sd: 0.004,
            capture_hz: 60.0,
            jitter: 0.0002,
            rest: 0.3,
        }
    }
}

/// One straight lognormal stroke in 3-D.
#[derive(Clone, Copy, Debug, PartialEq)]
struct StraightStroke {
    timing: Lognormal,
    chord: [f64; 3],
}

impl StraightStroke {
    fn displacement(&self, t: f64) -> [f64; 3] {
        let f = self.timing.progress(t);
        self.chord.map(|c| c * f)
    }
}

/// The vocabulary of the task: the primitives' names, one-hot.
pub fn vocabulary() -> Vocabulary {
    Vocabulary {
        symbols: PRIMITIVES.iter().map(|(name, _)| name.to_string()).collect(),
        encoding: TaskEncoding::OneHot,
    }
}

/// The chords of a pattern's strokes (metres) and, per stroke, whether it begins a
/// primitive.
fn chords(pattern: &Pattern) -> Vec<([f64; 3], bool)> {
    let mut out = Vec::new();
    for symbol in pattern.symbols() {
        let (_, points) = PRIMITIVES.iter().find(|(name, _)| name == symbol).expect("a symbol of the vocabulary");
        let mut previous = [0.0; 3];
        for (i, p) in points.iter().enumerate() {
            let chord = [0, 1, 2].map(|c| (p[c] - previous[c]) * 0.01);
            out.push((chord, i == 0));
            previous = *p;
        }
    }
    out
}

/// One trial's strokes: the nominal chords perturbed, timed by their lengths, the
/// whole sped up or slowed down.
fn plan(pattern: &Pattern, config: &ToolConfig, rng: &mut Rng) -> Vec<StraightStroke> {
    let speed = 1.0 + rng.normal_clipped(config.speed_sd, 2.0);
    let mut strokes: Vec<StraightStroke> = Vec::new();
    for (chord, begins_primitive) in chords(pattern) {
        let length = chord.iter().map(|c| c * c).sum::<f64>().sqrt();
        let scale = 1.0 + rng.normal_clipped(config.amplitude_sd, 2.0);
        let chord = chord.map(|c| c * scale + rng.normal_clipped(config.direction_sd * length, 2.0));
        let tau = speed * config.stroke_time * (length / config.reference_length).powf(config.length_exponent);
        let mut stroke = StraightStroke { timing: Lognormal { t0: 0.0, mu: tau.ln(), sigma: config.sigma }, chord };
        if let Some(prev) = strokes.last() {
            let spacing = if begins_primitive { config.primitive_spacing } else { config.onset_spacing };
            let peak = prev.timing.next_peak(spacing, tau);
            stroke.timing.t0 = stroke.timing.command_for_peak(peak) + rng.normal_clipped(config.timing_sd, 2.0);
        }
        strokes.push(stroke);
    }
    strokes
}

/// One demonstration: the trial's path tracked at `capture_hz` and resampled to 20 Hz.
pub fn generate_demo(pattern: &Pattern, trial: u32, split: Split, config: &ToolConfig) -> Result<Demonstration, Error> {
    vocabulary().check(pattern)?;
    let key = pattern
        .symbols()
        .iter()
        .fold(0u64, |k, s| k * 8 + 1 + PRIMITIVES.iter().position(|(name, _)| name == s).expect("checked") as u64);
    let mut rng = Rng::new(config.seed).fork(key * 100 + trial as u64);
    let strokes = plan(pattern, config, &mut rng);
    let start = [0, 1, 2].map(|_| rng.normal_clipped(config.start_sd, 2.0));
    let t_end = strokes.iter().map(|s| s.timing.end_time()).fold(0.0, f64::max) + config.rest;
    let frames = ((t_end + config.rest) * config.capture_hz).ceil() as usize + 1;
    let mut times = Vec::with_capacity(frames);
    let mut values = Vec::with_capacity(3 * frames);
    for i in 0..frames {
        let t = i as f64 / config.capture_hz - config.rest;
        let mut p = start;
        for s in &strokes {
            let d = s.displacement(t);
            for c in 0..3 {
                p[c] += d[c];
            }
        }
        times.push(t + config.rest);
        values.extend(p.map(|v| v + rng.normal_clipped(config.jitter, 3.0)));
    }
    let resampled = resample(&times, &values, 3, SAMPLE_PERIOD)?;
    let channels = CHANNELS.iter().map(|c| c.to_string()).collect();
    Ok(Demonstration {
        pattern: pattern.clone(),
        trial,
        split,
        dt: SAMPLE_PERIOD,
        positions: Positions::new(channels, resampled)?,
        provenance: Some(Provenance {
            source: format!("synthetic tool paths, seed {}", config.seed),
            capture_hz: Some(config.capture_hz),
            raw_frames: Some(frames),
            dropped_frames: Some(0),
        }),
    })
}

/// `count` distinct patterns of `length` primitives.
fn draw_patterns(count: usize, length: u32, rng: &mut Rng) -> Vec<Pattern> {
    let names: Vec<&str> = PRIMITIVES.iter().map(|(name, _)| *name).collect();
    let mut out: Vec<Pattern> = Vec::new();
    let possible = names.len().pow(length);
    while out.len() < count.min(possible) {
        let symbols = (0..length).map(|_| names[rng.below(names.len())].to_string()).collect();
        let pattern = Pattern::new(symbols).expect("primitive names are symbols");
        if !out.contains(&pattern) {
            out.push(pattern);
        }
    }
    out
}

/// The patterns of the corpus and their split: `pairs` of two primitives and `quads`
/// of four; `unlearned` of them held out, drawn again until every primitive is in
/// some learned pattern (so that a held-out pattern is a new combination, not a new
/// primitive).
pub fn patterns(config: &ToolConfig) -> Vec<(Pattern, Split)> {
    let mut rng = Rng::new(config.seed);
    let mut all = draw_patterns(config.pairs, 2, &mut rng);
    all.extend(draw_patterns(config.quads, 4, &mut rng));
    let unlearned = config.unlearned.min(all.len().saturating_sub(1));
    for _ in 0..1000 {
        let mut order: Vec<usize> = (0..all.len()).collect();
        rng.shuffle(&mut order);
        let held: Vec<usize> = order[..unlearned].to_vec();
        let learned_symbols: Vec<&String> =
            (0..all.len()).filter(|i| !held.contains(i)).flat_map(|i| all[i].symbols()).collect();
        if PRIMITIVES.iter().all(|(name, _)| learned_symbols.iter().any(|s| s == name)) {
            let split = |i: usize| if held.contains(&i) { Split::Unlearned } else { Split::Learned };
            return all.into_iter().enumerate().map(|(i, p)| (p, split(i))).collect();
        }
    }
    // Too few learned patterns to hold every primitive: nothing held out.
    all.into_iter().map(|p| (p, Split::Learned)).collect()
}

/// The tool-path corpus.
pub fn generate_corpus(config: &ToolConfig) -> Result<Corpus, Error> {
    if config.min_trials == 0 || config.max_trials < config.min_trials {
        return Err(Error::Samples(format!(
            "trials per pattern {}..={} is not a range of at least one",
            config.min_trials, config.max_trials
        )));
    }
    let mut rng = Rng::new(config.seed).fork(1);
    let mut demos = Vec::new();
    for (pattern, split) in patterns(config) {
        let trials = config.min_trials + rng.below((config.max_trials - config.min_trials + 1) as usize) as u32;
        for trial in 1..=trials {
            demos.push(generate_demo(&pattern, trial, split, config)?);
        }
    }
    Corpus::with_vocabulary(demos, vocabulary())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stats::CorpusStats;

    #[test]
    fn the_corpus_differs_from_the_papers_on_every_axis() {
        let corpus = generate_corpus(&ToolConfig::default()).unwrap();
        assert_eq!(corpus.channels(), CHANNELS);
        assert_eq!(corpus.vocabulary().symbols.len(), 6);
        let lengths: Vec<usize> = corpus.patterns().iter().map(Pattern::len).collect();
        assert!(lengths.contains(&2) && lengths.contains(&4) && lengths.iter().all(|&l| l == 2 || l == 4));
        let counts: Vec<usize> =
            corpus.patterns().iter().map(|p| corpus.demos().iter().filter(|d| &d.pattern == p).count()).collect();
        assert!(counts.iter().min() < counts.iter().max(), "uneven trials: {counts:?}");
        let s = CorpusStats::of(&corpus);
        assert_eq!((s.patterns, s.unlearned > 0, s.learned > s.unlearned), (16, true, true));
        // Every axis moves by centimetres.
        for e in &s.extents {
            assert!(e.extent.max > 0.02, "{}: {:?}", e.channel, e.extent);
        }
    }

    #[test]
    fn every_primitive_is_learned_and_the_draw_is_seeded() {
        let config = ToolConfig::default();
        let drawn = patterns(&config);
        for (name, _) in PRIMITIVES {
            assert!(drawn.iter().any(|(p, s)| *s == Split::Learned && p.symbols().iter().any(|x| x == name)), "{name}");
        }
        assert_eq!(drawn, patterns(&config));
        assert_ne!(drawn, patterns(&ToolConfig { seed: 8, ..config }));
    }

    #[test]
    fn trials_differ_less_than_patterns_and_are_readable_by_the_success_rule() {
        let s = CorpusStats::of(&generate_corpus(&ToolConfig::default()).unwrap());
        assert!(s.rms_same_pattern_m > 0.001, "trials are not copies: {}", s.rms_same_pattern_m);
        assert!(
            s.rms_same_pattern_m < 0.5 * s.rms_other_pattern_m,
            "{} vs {}",
            s.rms_same_pattern_m,
            s.rms_other_pattern_m
        );
        assert!(s.ceiling.at_least_one >= 0.95, "ceiling {:?}", s.ceiling);
    }

    #[test]
    fn a_primitive_ends_where_its_via_points_say() {
        // No variability, no jitter: the path ends at the sum of the chords.
        let still = ToolConfig {
            amplitude_sd: 0.0,
            speed_sd: 0.0,
            direction_sd: 0.0,
            timing_sd: 0.0,
            start_sd: 0.0,
            jitter: 0.0,
            ..ToolConfig::default()
        };
        let d = generate_demo(&"reach-lift".parse().unwrap(), 1, Split::Learned, &still).unwrap();
        let end = d.positions.last().unwrap();
        let expected = [0.08, 0.0, 0.05];
        for c in 0..3 {
            assert!((end[c] - expected[c]).abs() < 2e-4, "{end:?}");
        }
        assert_eq!(&d.positions[0], &[0.0, 0.0, 0.0]);
        assert!(generate_demo(&"reach-jump".parse().unwrap(), 1, Split::Learned, &still).is_err());
    }
}
