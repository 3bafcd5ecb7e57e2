//! A generator of human-like cursive j-q-k demonstrations (docs/demonstrations.md, "The
//! synthetic corpus"), and in
//! [`tool`] a second synthetic task of 3-D tool paths.
//!
//! Each word is planned as one pen-down path through the Hershey via-points of its
//! letters and the connectors between them; every segment of that path becomes one
//! sigma-lognormal stroke, and consecutive strokes overlap in time, so corners are cut
//! smoothly and neighbouring letters shape each other. A trial perturbs the plan the
//! way one writer varies (a shared speed factor and per-stroke jitter within a
//! fraction of the published intra-writer ranges), a 30 Hz camera samples it with
//! marker jitter and dropped frames, and the paper's preprocessing brings it to 20 Hz.

pub mod glyphs;
pub mod lognormal;
pub mod tool;

use serde::{Deserialize, Serialize};
use tvsyn_rng::Rng;

pub use lognormal::{Lognormal, Stroke};

use crate::preprocess::RawCapture;
use crate::{Corpus, Demonstration, Error, Letter, Pattern, Provenance, Vocabulary, SAMPLE_PERIOD};

/// Everything that shapes the synthetic corpus. The defaults make the canonical corpus.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SynthConfig {
    pub seed: u64,
    pub trials_per_pattern: u32,
    /// Horizontal and vertical scale, metres per font unit (the font's letters are 21
    /// units tall; cursive is written wider than the font draws it).
    pub scale_x: f64,
    pub scale_y: f64,
    /// Horizontal font units from one letter's exit to the next letter's entry; q's
    /// entry sits on the right of its bowl, so it needs more room.
    pub connector_units: f64,
    pub q_connector_units: f64,
    /// Time scale of a stroke of `reference_length` metres: exp(mu).
    pub stroke_time: f64,
    pub reference_length: f64,
    /// Stroke time grows with length to this power (longer strokes take longer, less than
    /// proportionally).
    pub length_exponent: f64,
    pub sigma: f64,
    /// Time between the speed peaks of consecutive strokes, as a multiple of their
    /// mean exp(mu); longer at a cusp, where the pen nearly stops to reverse.
    pub onset_spacing: f64,
    pub cusp_spacing: f64,
    /// Fraction of the published Gaussian intra-writer spreads a trial draws from
    /// (sd 10 % for D, mu, sigma; 0.025 s for t0; 0.1 rad for angles; clipped at 2 sd).
    pub variability: f64,
    /// Standard deviations of the speed factor shared by all strokes of a word: one
    /// drawn per pattern (its trials were written in one sitting, at one pace) and one
    /// per trial on top of it.
    pub session_speed_sd: f64,
    pub speed_sd: f64,
    /// Standard deviations of the start point (metres) and baseline angle (radians) of a trial.
    pub start_sd: f64,
    pub rotation_sd: f64,
    /// Capture: camera rate, marker jitter (metres, per axis), probability that a
    /// frame loses the pen marker, and probability that a burst of 2-4 losses starts.
    pub capture_hz: f64,
    pub jitter: f64,
    pub drop_probability: f64,
    pub burst_probability: f64,
    /// Stillness recorded before the first stroke and after the last.
    pub rest: f64,
}

impl Default for SynthConfig {
    fn default() -> Self {
        SynthConfig {
            seed: 2024,
            trials_per_pattern: 3,
            scale_x: 0.0019,
            scale_y: 0.0013,
            connector_units: 14.0,
            q_connector_units: 20.0,
            stroke_time: 0.177,
            reference_length: 0.005,
            length_exponent: 0.7,
            sigma: 0.35,
            onset_spacing: 0.7,
            cusp_spacing: 1.1,
            variability: 0.35,
            session_speed_sd: 0.10,
            speed_sd: 0.04,
            start_sd: 0.003,
            rotation_sd: 0.01,
            capture_hz: 30.0,
            jitter: 0.0003,
            drop_probability: 0.02,
            burst_probability: 0.004,
            rest: 0.15,
        }
    }
}

/// A word's motor plan: where the pen starts and the strokes that move it.
#[derive(Clone, Debug, PartialEq)]
pub struct WordPlan {
    pub start: [f64; 2],
    pub strokes: Vec<Stroke>,
    /// Index of the first stroke of each letter (connectors belong to the letter they lead into).
    pub letter_starts: Vec<usize>,
}

impl WordPlan {
    pub fn position(&self, t: f64) -> [f64; 2] {
        let mut p = self.start;
        for s in &self.strokes {
            let d = s.displacement(t);
            p[0] += d[0];
            p[1] += d[1];
        }
        p
    }

    pub fn velocity(&self, t: f64) -> [f64; 2] {
        self.strokes.iter().fold([0.0, 0.0], |v, s| {
            let w = s.velocity(t);
            [v[0] + w[0], v[1] + w[1]]
        })
    }

    pub fn first_onset(&self) -> f64 {
        self.strokes.iter().map(|s| s.timing.t0).fold(f64::INFINITY, f64::min)
    }

    pub fn end_time(&self) -> f64 {
        self.strokes.iter().map(|s| s.timing.end_time()).fold(f64::NEG_INFINITY, f64::max)
    }
}

/// The word's via-points in metres, starting at the origin, and where each letter starts.
/// Panics unless the pattern is written in the paper's letters ([`generate_demo`] checks).
pub fn word_path(pattern: &Pattern, config: &SynthConfig) -> (Vec<[f64; 2]>, Vec<usize>) {
    let mut path: Vec<[f64; 2]> = Vec::new();
    let mut letter_starts = Vec::new();
    let letters =
        pattern.letters().expect("the synthetic handwriting writes the paper's letters (generate_demo checks)");
    for letter in letters {
        let mut glyph = glyphs::letter_path(letter);
        if letter == Letter::Q && !path.is_empty() {
            // After another letter, the joining stroke rises to the top right of q's
            // bowl before the bowl turns left, as a hand does, instead of cutting
            // through the bowl's middle to the font's starting point.
            glyph[0] = [glyph[0][0] + 0.5, glyph[0][1] + 2.5];
        }
        let offset = match path.last() {
            None => [-glyph[0][0], -glyph[0][1]],
            Some(exit) => {
                let gap = if letter == Letter::Q { config.q_connector_units } else { config.connector_units };
                [exit[0] + gap - glyph[0][0], 0.0]
            }
        };
        letter_starts.push(path.len().saturating_sub(1));
        path.extend(glyph.iter().map(|p| [p[0] + offset[0], p[1] + offset[1]]));
    }
    let origin = path[0];
    let metres =
        path.iter().map(|p| [(p[0] - origin[0]) * config.scale_x, (p[1] - origin[1]) * config.scale_y]).collect();
    (metres, letter_starts)
}

/// Signed angle from direction `a` to direction `b`, in (-pi, pi].
fn turn(a: f64, b: f64) -> f64 {
    let d = (b - a).rem_euclid(std::f64::consts::TAU);
    if d > std::f64::consts::PI {
        d - std::f64::consts::TAU
    } else {
        d
    }
}

/// Turns sharper than this are cusps (the pen reverses): strokes run straight into them.
const CUSP: f64 = 2.0;

/// The writer's nominal plan for a word: one stroke per segment of its path, each an
/// arc that turns by the mean of the path's turns at its two ends (so neighbouring
/// strokes meet tangentially, except at cusps) while its chord stays the segment.
pub fn plan_word(pattern: &Pattern, config: &SynthConfig) -> WordPlan {
    let (path, letter_points) = word_path(pattern, config);
    let directions: Vec<f64> = path.windows(2).map(|w| (w[1][1] - w[0][1]).atan2(w[1][0] - w[0][0])).collect();
    let is_cusp = |i: usize, j: usize| turn(directions[i], directions[j]).abs() > CUSP;
    let turn_at = |i: usize, j: usize| if is_cusp(i, j) { 0.0 } else { turn(directions[i], directions[j]) };
    let mut strokes: Vec<Stroke> = Vec::with_capacity(directions.len());
    for (k, w) in path.windows(2).enumerate() {
        let chord = (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]);
        let before = if k > 0 { turn_at(k - 1, k) } else { 0.0 };
        let after = if k + 1 < directions.len() { turn_at(k, k + 1) } else { 0.0 };
        let bend = 0.5 * (before + after);
        // An arc turning by `bend` with this chord has length chord * (bend/2) / sin(bend/2).
        let d = if bend.abs() < 1e-9 { chord } else { chord * (0.5 * bend) / (0.5 * bend).sin() };
        let tau = config.stroke_time * (d / config.reference_length).powf(config.length_exponent);
        let mut stroke = Stroke {
            timing: Lognormal { t0: 0.0, mu: tau.ln(), sigma: config.sigma },
            d,
            theta_s: directions[k] - 0.5 * bend,
            theta_e: directions[k] + 0.5 * bend,
        };
        if let Some(prev) = strokes.last() {
            let spacing = if is_cusp(k - 1, k) { config.cusp_spacing } else { config.onset_spacing };
            stroke.timing.t0 = stroke.timing.command_for_peak(prev.timing.next_peak(spacing, tau));
        }
        strokes.push(stroke);
    }
    WordPlan { start: [0.0, 0.0], strokes, letter_starts: letter_points }
}

/// One trial of the writer: the nominal plan perturbed within a fraction of the
/// published intra-writer ranges, sped up or slowed down as a whole, placed on the page.
pub fn perturb(plan: &WordPlan, session_speed: f64, config: &SynthConfig, rng: &mut Rng) -> WordPlan {
    let v = config.variability;
    let speed = session_speed * (1.0 + rng.normal_clipped(config.speed_sd, 2.0));
    let rotation = rng.normal_clipped(config.rotation_sd, 2.0);
    let start = [rng.normal_clipped(config.start_sd, 2.0), rng.normal_clipped(config.start_sd, 2.0)];
    let strokes = plan
        .strokes
        .iter()
        .map(|s| {
            // The draws in this order: t0, d, mu, sigma, the two directions.
            let Lognormal { t0, mu, sigma } = s.timing;
            let t0 = t0 * speed + rng.normal_clipped(0.025 * v, 2.0);
            let d = s.d * (1.0 + rng.normal_clipped(0.10 * v, 2.0));
            let mu = (mu + speed.ln()) + rng.normal_clipped(0.10 * v * mu.abs(), 2.0);
            let sigma = sigma * (1.0 + rng.normal_clipped(0.10 * v, 2.0));
            Stroke {
                timing: Lognormal { t0, mu, sigma },
                d,
                theta_s: s.theta_s + rotation + rng.normal_clipped(0.1 * v, 2.0),
                theta_e: s.theta_e + rotation + rng.normal_clipped(0.1 * v, 2.0),
            }
        })
        .collect();
    WordPlan { start, strokes, letter_starts: plan.letter_starts.clone() }
}

/// What the camera sees: the pen and paper markers at `capture_hz` with jitter, the
/// pen marker sometimes lost. The first and last frames are always kept.
pub fn capture(plan: &WordPlan, config: &SynthConfig, rng: &mut Rng) -> RawCapture {
    let t_start = plan.first_onset() - config.rest;
    let t_end = plan.end_time() + config.rest;
    let frames = ((t_end - t_start) * config.capture_hz).ceil() as usize + 1;
    // The paper lies somewhere in the camera's view; positions are taken relative to it.
    let paper_origin = [0.3 + rng.uniform_in(-0.05, 0.05), 0.2 + rng.uniform_in(-0.05, 0.05)];
    let word_origin = [-0.06, 0.0];
    let mut raw = RawCapture {
        times: Vec::with_capacity(frames),
        pen: Vec::with_capacity(frames),
        paper: Vec::with_capacity(frames),
    };
    let mut burst = 0;
    for i in 0..frames {
        let t = t_start + i as f64 / config.capture_hz;
        let p = plan.position(t);
        let lost = if i == 0 || i + 1 == frames {
            false
        } else if burst > 0 {
            burst -= 1;
            true
        } else if rng.uniform() < config.burst_probability {
            burst = 1 + rng.below(3);
            true
        } else {
            rng.uniform() < config.drop_probability
        };
        let jitter = |rng: &mut Rng| [rng.normal() * config.jitter, rng.normal() * config.jitter];
        let pen_noise = jitter(rng);
        let paper_noise = jitter(rng);
        raw.times.push(t - t_start);
        raw.pen.push((!lost).then(|| {
            [
                paper_origin[0] + word_origin[0] + p[0] + pen_noise[0],
                paper_origin[1] + word_origin[1] + p[1] + pen_noise[1],
            ]
        }));
        raw.paper.push(Some([paper_origin[0] + paper_noise[0], paper_origin[1] + paper_noise[1]]));
    }
    raw
}

/// One synthetic demonstration, with the trial's plan for figures and checks.
pub fn generate_demo(pattern: &Pattern, trial: u32, config: &SynthConfig) -> Result<(Demonstration, WordPlan), Error> {
    Vocabulary::paper().check(pattern)?;
    let letters = pattern.letters().expect("a pattern of the paper's vocabulary");
    let key = letters.iter().fold(0u64, |k, l| k * 4 + 1 + *l as u64);
    let session_speed = 1.0 + Rng::new(config.seed).fork(key * 1000).normal_clipped(config.session_speed_sd, 2.0);
    let mut rng = Rng::new(config.seed).fork(key * 1000 + trial as u64);
    let plan = perturb(&plan_word(pattern, config), session_speed, config, &mut rng);
    let raw = capture(&plan, config, &mut rng);
    let (positions, mut provenance) = raw.to_positions(SAMPLE_PERIOD)?;
    provenance = Provenance { source: format!("synthetic sigma-lognormal, seed {}", config.seed), ..provenance };
    let demo = Demonstration {
        split: pattern.default_split(),
        pattern: pattern.clone(),
        trial,
        dt: SAMPLE_PERIOD,
        positions,
        provenance: Some(provenance),
    };
    Ok((demo, plan))
}

/// The synthetic corpus: every three-letter pattern, `trials_per_pattern` trials each,
/// split as the paper's Table 1.
pub fn generate_corpus(config: &SynthConfig) -> Result<Corpus, Error> {
    let mut demos = Vec::new();
    for pattern in Pattern::all_three_letter() {
        for trial in 1..=config.trials_per_pattern {
            demos.push(generate_demo(&pattern, trial, config)?.0);
        }
    }
    Corpus::new(demos)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stats::CorpusStats;

    #[test]
    fn same_seed_same_corpus_other_seed_other_corpus() {
        let config = SynthConfig::default();
        let p: Pattern = "kqj".parse().unwrap();
        let a = generate_demo(&p, 2, &config).unwrap().0;
        assert_eq!(a, generate_demo(&p, 2, &config).unwrap().0);
        let other = SynthConfig { seed: config.seed + 1, ..config.clone() };
        assert_ne!(a.positions, generate_demo(&p, 2, &other).unwrap().0.positions);
    }

    #[test]
    fn nominal_plan_ends_where_the_path_ends() {
        let config = SynthConfig::default();
        let p: Pattern = "jqk".parse().unwrap();
        let (path, _) = word_path(&p, &config);
        let plan = plan_word(&p, &config);
        let end = plan.position(plan.end_time() * 10.0);
        let last = path[path.len() - 1];
        assert!((end[0] - last[0]).abs() < 1e-9 && (end[1] - last[1]).abs() < 1e-9);
    }

    /// Height of each letter of a trial: the y extent of the pen from the first
    /// command of the letter's body until its last stroke is done.
    fn letter_heights(plan: &WordPlan) -> Vec<f64> {
        let mut bounds = plan.letter_starts.clone();
        bounds.push(plan.strokes.len());
        bounds
            .windows(2)
            .map(|w| {
                // Skip the joining stroke: the letter's body starts with its second stroke.
                let strokes = &plan.strokes[w[0] + usize::from(w[0] > 0)..w[1]];
                let (t_a, t_b) = (strokes[0].timing.t0, strokes[strokes.len() - 1].timing.end_time());
                let ys: Vec<f64> = (0..=400).map(|i| plan.position(t_a + (t_b - t_a) * i as f64 / 400.0)[1]).collect();
                ys.iter().copied().fold(f64::NEG_INFINITY, f64::max) - ys.iter().copied().fold(f64::INFINITY, f64::min)
            })
            .collect()
    }

    #[test]
    fn letters_are_two_to_three_centimetres_tall() {
        let config = SynthConfig::default();
        for p in Pattern::all_three_letter() {
            for trial in 1..=3 {
                let (_, plan) = generate_demo(&p, trial, &config).unwrap();
                for h in letter_heights(&plan) {
                    assert!((0.02..=0.03).contains(&h), "{p}#{trial}: letter height {h}");
                }
            }
        }
    }

    /// The canonical corpus must match the paper's corpus figures and be readable by
    /// the paper's success rule (issue: foundation).
    #[test]
    fn canonical_corpus_matches_the_paper_and_is_readable() {
        let corpus = generate_corpus(&SynthConfig::default()).unwrap();
        let s = CorpusStats::of(&corpus);
        assert_eq!((s.demos, s.patterns, s.learned, s.unlearned), (81, 27, 48, 33));
        assert!((s.duration_s.mean_sd.mean - 9.57).abs() < 0.3, "duration mean {}", s.duration_s.mean_sd.mean);
        assert!((s.duration_s.mean_sd.sd - 1.69).abs() < 0.4, "duration sd {}", s.duration_s.mean_sd.sd);
        let width = &s.extents[0].extent;
        assert!(width.min >= 0.10 && width.max <= 0.15, "widths {width:?}");
        // Human peak speeds: tens of mm/s (70-100 typical).
        assert!(s.peak_speed_m_s.mean_sd.mean > 0.04 && s.peak_speed_m_s.max < 0.2, "{:?}", s.peak_speed_m_s);
        assert!(s.ceiling.at_least_one >= 0.98, "ceiling {:?}", s.ceiling);
        assert!(s.leave_one_out.at_least_one >= 0.75, "leave-one-out {:?}", s.leave_one_out);
        // Trials differ visibly (millimetres, not copies) yet less than words do.
        assert!(s.rms_same_pattern_m > 0.003, "same-pattern rms {}", s.rms_same_pattern_m);
        assert!(s.rms_same_pattern_m < 0.6 * s.rms_other_pattern_m);
    }

    #[test]
    fn capture_drops_frames_and_preprocessing_brings_it_to_20_hz() {
        let corpus = generate_corpus(&SynthConfig::default()).unwrap();
        let dropped: usize =
            corpus.demos().iter().map(|d| d.provenance.as_ref().unwrap().dropped_frames.unwrap()).sum();
        let frames: usize = corpus.demos().iter().map(|d| d.provenance.as_ref().unwrap().raw_frames.unwrap()).sum();
        let rate = dropped as f64 / frames as f64;
        assert!((0.01..0.06).contains(&rate), "dropped-frame rate {rate}");
        assert!(corpus.demos().iter().all(|d| d.dt == SAMPLE_PERIOD));
    }
}
