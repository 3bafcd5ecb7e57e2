//! The extraction loop (docs/method.md, section 3): matching pursuit on every signal, a
//! synergy update, R2, until R2 changes by less than the tolerance.

use std::time::Instant;

use crate::matching_pursuit::{MatchingPursuit, Workspace};
use crate::{refit, update, Encoding, Error, Event, ExtractionConfig, R2Definition, Signals, Synergies, SynergyUpdate};

/// One iteration's figures.
#[derive(Clone, Debug, PartialEq)]
pub struct IterationRecord {
    pub iteration: usize,
    pub r2_paper: f64,
    pub r2_grand_mean: f64,
    /// Change of the convergence R2 from the previous iteration (none at the first).
    pub delta_r2: Option<f64>,
    pub events: usize,
    pub seconds: f64,
}

/// The result of [`extract`].
#[derive(Clone, Debug, PartialEq)]
pub struct Extraction {
    pub synergies: Synergies,
    /// The initialisation the fit started from.
    pub start: Synergies,
    /// The encodings of the fitted signals under the final synergies.
    pub encodings: Vec<Encoding>,
    pub history: Vec<IterationRecord>,
    pub converged: bool,
    /// The absolute amplitude threshold used, to encode new signals alike.
    pub threshold: f64,
}

/// R2 of a reconstruction of `signals` whose residuals (signal minus reconstruction) are given.
pub fn r2(signals: &[&[f64]], residuals: &[&[f64]], channels: usize, definition: R2Definition) -> f64 {
    let sse: f64 = residuals.iter().map(|r| r.iter().map(|v| v * v).sum::<f64>()).sum();
    let sst: f64 = match definition {
        R2Definition::GrandMean => {
            let count: usize = signals.iter().map(|s| s.len()).sum();
            let mean = signals.iter().map(|s| s.iter().sum::<f64>()).sum::<f64>() / count as f64;
            signals.iter().map(|s| s.iter().map(|v| (v - mean).powi(2)).sum::<f64>()).sum()
        }
        R2Definition::Paper => signals
            .iter()
            .map(|s| {
                let samples = (s.len() / channels) as f64;
                (0..channels)
                    .map(|ch| {
                        let mean = s.iter().skip(ch).step_by(channels).sum::<f64>() / samples;
                        s.iter().skip(ch).step_by(channels).map(|v| (v - mean).powi(2)).sum::<f64>()
                    })
                    .sum::<f64>()
            })
            .sum(),
    };
    1.0 - sse / sst
}

/// Per-signal state kept across iterations.
struct SignalState {
    workspace: Workspace,
    events: Vec<Event>,
}

/// Matching pursuit (and the optional refit) on every signal, split over `threads`
/// workers in contiguous blocks; each signal's result depends only on that signal.
fn pursue_all(
    mp: &MatchingPursuit,
    signals: &Signals,
    states: &mut [SignalState],
    refit_amplitudes: bool,
    threads: usize,
) {
    let run = |m: usize, state: &mut SignalState| {
        mp.run(signals.get(m), &mut state.workspace, &mut state.events);
        if refit_amplitudes {
            refit::refit_amplitudes(mp, signals.get(m), &mut state.events, &mut state.workspace.residual);
        }
    };
    if threads <= 1 || states.len() < 2 {
        for (m, state) in states.iter_mut().enumerate() {
            run(m, state);
        }
        return;
    }
    let block = states.len().div_ceil(threads);
    std::thread::scope(|scope| {
        for (b, chunk) in states.chunks_mut(block).enumerate() {
            let run = &run;
            scope.spawn(move || {
                for (i, state) in chunk.iter_mut().enumerate() {
                    run(b * block + i, state);
                }
            });
        }
    });
}

fn record(
    signals: &Signals,
    states: &[SignalState],
    iteration: usize,
    previous: Option<f64>,
    convergence: R2Definition,
    started: Instant,
) -> IterationRecord {
    let xs: Vec<&[f64]> = signals.iter().collect();
    let rs: Vec<&[f64]> = states.iter().map(|s| s.workspace.residual.as_slice()).collect();
    let r2_paper = r2(&xs, &rs, signals.channels(), R2Definition::Paper);
    let r2_grand_mean = r2(&xs, &rs, signals.channels(), R2Definition::GrandMean);
    let current = match convergence {
        R2Definition::Paper => r2_paper,
        R2Definition::GrandMean => r2_grand_mean,
    };
    IterationRecord {
        iteration,
        r2_paper,
        r2_grand_mean,
        delta_r2: previous.map(|p| current - p),
        events: states.iter().map(|s| s.events.len()).sum(),
        seconds: started.elapsed().as_secs_f64(),
    }
}

/// Extracts synergies from `signals`. `progress` sees every iteration as it ends.
pub fn extract(
    signals: &Signals,
    config: &ExtractionConfig,
    mut progress: impl FnMut(&IterationRecord),
) -> Result<Extraction, Error> {
    config.validate(signals)?;
    let started = Instant::now();
    let scale = signals.rms();
    if scale == 0.0 {
        return Err(Error::AllZero);
    }
    let threshold = config.amplitude_threshold * scale;
    let start = Synergies::random(config.n, config.k, signals.channels(), config.seed)?;
    let mut synergies = start.clone();
    let mut states: Vec<SignalState> = (0..signals.len())
        .map(|_| SignalState { workspace: Workspace::default(), events: Vec::with_capacity(config.max_events) })
        .collect();
    let mut history: Vec<IterationRecord> = Vec::new();
    let mut converged = false;
    let current = |r: &IterationRecord| match config.convergence {
        R2Definition::Paper => r.r2_paper,
        R2Definition::GrandMean => r.r2_grand_mean,
    };
    for iteration in 1..=config.max_iterations {
        {
            let mp = MatchingPursuit::new(
                &synergies,
                config.max_events,
                threshold,
                config.refractory_onsets(),
                config.onset_range,
            );
            pursue_all(&mp, signals, &mut states, config.refit_amplitudes, config.threads);
        }
        let rec = record(signals, &states, iteration, history.last().map(current), config.convergence, started);
        progress(&rec);
        let done = rec.delta_r2.is_some_and(|d| d.abs() < config.tolerance);
        history.push(rec);
        if done {
            converged = true;
            break;
        }
        let picks: Vec<(&[f64], &[f64], &[Event])> = states
            .iter()
            .enumerate()
            .map(|(m, s)| (signals.get(m), s.workspace.residual.as_slice(), s.events.as_slice()))
            .collect();
        match config.update {
            SynergyUpdate::Gradient => {
                update::gradient_step(&mut synergies, &picks, config.gradient_step / (scale * scale))
            }
            SynergyUpdate::ScaledGradient => update::scaled_gradient_step(&mut synergies, &picks, config.step_fraction),
            SynergyUpdate::Multiplicative => update::multiplicative(&mut synergies, &picks, scale),
            SynergyUpdate::LeastSquares => update::least_squares(&mut synergies, &picks),
        }
        synergies.normalise();
    }
    let encodings = states
        .iter()
        .enumerate()
        .map(|(m, s)| Encoding { samples: signals.samples(m), events: s.events.clone() })
        .collect();
    Ok(Extraction { synergies, start, encodings, history, converged, threshold })
}

/// Encodes `signals` with `synergies` held fixed (matching pursuit only, plus the refit
/// if `config` asks for it). `threshold` is absolute: pass [`Extraction::threshold`]
/// to encode new signals exactly as the fitted ones were.
pub fn encode(
    synergies: &Synergies,
    signals: &Signals,
    config: &ExtractionConfig,
    threshold: f64,
) -> Result<Vec<Encoding>, Error> {
    if synergies.channels() != signals.channels() {
        return Err(Error::Channels { synergies: synergies.channels(), signals: signals.channels() });
    }
    let config = ExtractionConfig { n: synergies.n(), k: synergies.k(), ..config.clone() };
    config.validate(signals)?;
    let mp =
        MatchingPursuit::new(synergies, config.max_events, threshold, config.refractory_onsets(), config.onset_range);
    let mut states: Vec<SignalState> =
        (0..signals.len()).map(|_| SignalState { workspace: Workspace::default(), events: Vec::new() }).collect();
    pursue_all(&mp, signals, &mut states, config.refit_amplitudes, config.threads);
    Ok(states
        .into_iter()
        .enumerate()
        .map(|(m, s)| Encoding { samples: signals.samples(m), events: s.events })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use tvsyn_rng::Rng;

    /// Two distinct unit-norm synergies (K = 10, C = 4): a bump on channels 0 and 1,
    /// and a ramp on channels 2 and 3.
    fn known_synergies() -> Synergies {
        let k = 10;
        let mut data = Vec::new();
        for tau in 0..k {
            let bump = (std::f64::consts::PI * (tau as f64 + 0.5) / k as f64).sin();
            data.extend([bump, 0.5 * bump, 0.0, 0.05]);
        }
        for tau in 0..k {
            let ramp = (tau + 1) as f64 / k as f64;
            data.extend([0.02, 0.0, ramp, 1.0 - 0.5 * ramp]);
        }
        let mut s = Synergies::new(2, k, 4, data).unwrap();
        s.normalise();
        s
    }

    /// Signals made of the known synergies at well separated known onsets.
    fn known_signals(truth: &Synergies, rng: &mut Rng) -> (Signals, Vec<Vec<Event>>) {
        let mut all = Vec::new();
        let mut data = Vec::new();
        for _ in 0..6 {
            let mut events = Vec::new();
            let mut onset = rng.below(5);
            while onset + 10 < 150 {
                events.push(Event { synergy: rng.below(2), onset, amplitude: rng.uniform_in(1.0, 2.0) });
                onset += 12 + rng.below(6);
            }
            data.push(Encoding { samples: 150, events: events.clone() }.reconstruct(truth));
            all.push(events);
        }
        (Signals::new(4, data).unwrap(), all)
    }

    #[test]
    fn known_synergies_encode_known_onsets_exactly() {
        let truth = known_synergies();
        let (signals, events) = known_signals(&truth, &mut Rng::new(1));
        let config = ExtractionConfig { amplitude_threshold: 1e-6, ..ExtractionConfig::new(2, 10) };
        let encodings = encode(&truth, &signals, &config, 1e-6 * signals.rms()).unwrap();
        for (enc, expected) in encodings.iter().zip(&events) {
            let mut got: Vec<(usize, usize, f64)> =
                enc.events.iter().map(|e| (e.onset, e.synergy, e.amplitude)).collect();
            got.sort_by_key(|g| g.0);
            assert_eq!(got.len(), expected.len());
            for (g, e) in got.iter().zip(expected) {
                assert_eq!((g.0, g.1), (e.onset, e.synergy));
                assert!((g.2 - e.amplitude).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn extraction_recovers_known_synergies_from_a_random_start() {
        let truth = known_synergies();
        let (signals, events) = known_signals(&truth, &mut Rng::new(2));
        let config = ExtractionConfig {
            update: SynergyUpdate::LeastSquares,
            refit_amplitudes: true,
            amplitude_threshold: 0.05,
            seed: 3,
            ..ExtractionConfig::new(2, 10)
        };
        let ex = extract(&signals, &config, |_| {}).unwrap();
        let last = ex.history.last().unwrap();
        assert!(last.r2_paper > 0.99 && last.r2_grand_mean > 0.99, "{last:?}");
        // Match each true synergy to the extracted one it correlates with most.
        let similarity = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
        let order: Vec<usize> = (0..2)
            .map(|t| {
                (0..2)
                    .max_by(|&a, &b| {
                        similarity(truth.get(t), ex.synergies.get(a))
                            .total_cmp(&similarity(truth.get(t), ex.synergies.get(b)))
                    })
                    .unwrap()
            })
            .collect();
        assert_ne!(order[0], order[1], "both true synergies matched the same extracted one");
        for (t, &o) in order.iter().enumerate() {
            let s = similarity(truth.get(t), ex.synergies.get(o));
            assert!(s > 0.99, "synergy {t}: cosine similarity {s}");
        }
        // Onsets exact: every true event is found at its onset with its synergy.
        for (enc, expected) in ex.encodings.iter().zip(&events) {
            for e in expected {
                let found = enc.events.iter().find(|f| f.onset == e.onset && f.synergy == order[e.synergy]);
                let f = found.unwrap_or_else(|| panic!("event {e:?} not recovered"));
                assert!((f.amplitude - e.amplitude).abs() < 0.05 * e.amplitude, "{f:?} vs {e:?}");
            }
        }
    }

    fn corpus_like_signals(seed: u64, scale: f64) -> Signals {
        let mut rng = Rng::new(seed);
        let truth = Synergies::random(3, 8, 4, seed).unwrap();
        let data = (0..5)
            .map(|_| {
                let events: Vec<Event> = (0..15)
                    .map(|_| Event { synergy: rng.below(3), onset: rng.below(90), amplitude: rng.uniform_in(0.1, 1.0) })
                    .collect();
                let mut x = Encoding { samples: 100, events }.reconstruct(&truth);
                x.iter_mut().for_each(|v| *v = (*v + 0.05 * rng.uniform()) * scale);
                x
            })
            .collect();
        Signals::new(4, data).unwrap()
    }

    #[test]
    fn scaling_the_data_by_100_changes_nothing() {
        for update in SynergyUpdate::ALL {
            let config = ExtractionConfig {
                update,
                gradient_step: 1e-3,
                step_fraction: 0.5,
                max_iterations: 60,
                ..ExtractionConfig::new(3, 8)
            };
            let a = extract(&corpus_like_signals(4, 1e-3), &config, |_| {}).unwrap();
            let b = extract(&corpus_like_signals(4, 1e-1), &config, |_| {}).unwrap();
            assert_eq!(a.history.len(), b.history.len(), "{update:?}");
            for (x, y) in a.history.iter().zip(&b.history) {
                assert!((x.r2_paper - y.r2_paper).abs() < 1e-9 && (x.r2_grand_mean - y.r2_grand_mean).abs() < 1e-9);
            }
            for (x, y) in a.synergies.as_slice().iter().zip(b.synergies.as_slice()) {
                assert!((x - y).abs() < 1e-9, "{update:?}: synergy shapes differ");
            }
            for (ea, eb) in a.encodings.iter().zip(&b.encodings) {
                assert_eq!(ea.events.len(), eb.events.len());
                for (x, y) in ea.events.iter().zip(&eb.events) {
                    assert_eq!((x.synergy, x.onset), (y.synergy, y.onset));
                    assert!((x.amplitude * 100.0 - y.amplitude).abs() < 1e-9 * y.amplitude);
                }
            }
        }
    }

    #[test]
    fn results_do_not_depend_on_the_thread_count() {
        let signals = corpus_like_signals(6, 1.0);
        let run = |threads| {
            let config = ExtractionConfig { threads, max_iterations: 20, ..ExtractionConfig::new(3, 8) };
            extract(&signals, &config, |_| {}).unwrap()
        };
        let one = run(1);
        for other in [run(2), run(3)] {
            assert!(one.synergies == other.synergies, "synergies differ");
            assert!(one.encodings == other.encodings, "encodings differ");
            let r2s = |e: &Extraction| e.history.iter().map(|r| (r.r2_paper, r.r2_grand_mean)).collect::<Vec<_>>();
            assert!(r2s(&one) == r2s(&other), "R2 histories differ");
        }
    }

    #[test]
    fn r2_definitions_agree_on_hand_checkable_cases() {
        // Signal [1, 3] (one channel, two samples), residual [1, -1]: SSE 2, SST about 2 is 2.
        let (x, r) = (vec![1.0, 3.0], vec![1.0, -1.0]);
        assert_eq!(r2(&[&x], &[&r], 1, R2Definition::Paper), 0.0);
        assert_eq!(r2(&[&x], &[&[0.0, 0.0]], 1, R2Definition::GrandMean), 1.0);
        // Two signals [0, 2] and [4, 6]: per-signal means 1 and 5 give SST 4; the grand
        // mean 3 gives SST 20. A residual of SSE 2 gives 0.5 and 0.9.
        let (a, b) = (vec![0.0, 2.0], vec![4.0, 6.0]);
        let (ra, rb) = (vec![1.0, 0.0], vec![0.0, 1.0]);
        assert!((r2(&[&a, &b], &[&ra, &rb], 1, R2Definition::Paper) - 0.5).abs() < 1e-15);
        assert!((r2(&[&a, &b], &[&ra, &rb], 1, R2Definition::GrandMean) - 0.9).abs() < 1e-15);
    }

    #[test]
    fn bad_input_is_refused_with_a_reason() {
        let signals = Signals::new(2, vec![vec![0.1; 40]]).unwrap();
        let err = |config: ExtractionConfig| extract(&signals, &config, |_| {}).unwrap_err().to_string();
        assert!(err(ExtractionConfig::new(0, 5)).contains("N"));
        assert!(err(ExtractionConfig::new(2, 0)).contains("K"));
        let e = err(ExtractionConfig::new(2, 20));
        assert!(e.contains("too long") && e.contains("20 samples"), "{e}");
        let e = Signals::new(2, vec![vec![0.1, f64::NAN]]).unwrap_err().to_string();
        assert!(e.contains("finite"), "{e}");
        let e = Signals::new(2, vec![vec![0.1, f64::INFINITY]]).unwrap_err().to_string();
        assert!(e.contains("finite"), "{e}");
        let e = Signals::new(2, vec![vec![0.1, -0.2]]).unwrap_err().to_string();
        assert!(e.contains("non-negative"), "{e}");
        let e = Signals::new(2, vec![vec![0.1, 0.2, 0.3]]).unwrap_err().to_string();
        assert!(e.contains("whole number"), "{e}");
        assert!(Signals::new(2, vec![]).unwrap_err().to_string().contains("empty"));
        let four = Synergies::random(2, 5, 4, 1).unwrap();
        let e = encode(&four, &signals, &ExtractionConfig::new(2, 5), 0.0).unwrap_err().to_string();
        assert!(e.contains("4 channels") && e.contains("have 2"), "{e}");
        assert!(Synergies::random(0, 5, 4, 1).is_err());
        let zeros = Signals::new(2, vec![vec![0.0; 40]]).unwrap();
        assert!(extract(&zeros, &ExtractionConfig::new(1, 5), |_| {}).unwrap_err().to_string().contains("zeros"));
    }

    /// Signals of 4 known synergies (K = 12) at random onsets, with a little noise.
    fn four_synergy_signals() -> Signals {
        let truth = Synergies::random(4, 12, 4, 77).unwrap();
        let mut rng = Rng::new(5);
        let data = (0..12)
            .map(|_| {
                let events: Vec<Event> = (0..25)
                    .map(|_| Event {
                        synergy: rng.below(4),
                        onset: rng.below(190),
                        amplitude: rng.uniform_in(0.2, 1.0),
                    })
                    .collect();
                let mut x = Encoding { samples: 200, events }.reconstruct(&truth);
                x.iter_mut().for_each(|v| *v += 0.02 * rng.uniform());
                x
            })
            .collect();
        Signals::new(4, data).unwrap()
    }

    #[test]
    fn the_scaled_gradient_leaves_no_synergy_at_its_random_start_where_the_papers_does() {
        let signals = four_synergy_signals();
        let dead = |update: SynergyUpdate, seed: u64| {
            let ex =
                extract(&signals, &ExtractionConfig { seed, update, ..ExtractionConfig::new(4, 12) }, |_| {}).unwrap();
            let usage = crate::usage(&ex.encodings, 4);
            (0..4).filter(|&i| ex.synergies.cosine(&ex.start, i) > 0.95 || usage[i].share < 0.01).count()
        };
        let seeds = 0..6;
        let paper: usize = seeds.clone().map(|s| dead(SynergyUpdate::Gradient, s)).sum();
        assert!(
            paper > 0,
            "the paper's gradient should leave some synergy at its start here (the failure this guards)"
        );
        for seed in seeds {
            assert_eq!(dead(SynergyUpdate::ScaledGradient, seed), 0, "seed {seed}");
        }
    }
}
