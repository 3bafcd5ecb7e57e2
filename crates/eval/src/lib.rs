//! Evaluation (docs/method.md, sections 3, 5 and 7): the paper's Table 3 (synergy
//! reconstruction R2 per pattern) and the
//! success of generated words by the paper's rule (Table 4), with both readings of the
//! rule, counts, and the confusion between commanded and best-matching patterns.
//!
//! Boundary: scores what others produced. Knows demonstrations and synergy encodings;
//! never trains, never plots, never reads files.

use serde::Serialize;
use tvsyn_decoder::SynergyDecoder;
use tvsyn_demos::preprocess::from_nonnegative;
use tvsyn_demos::similarity::{is_success, rank, rank_by, Comparison, TopTwoRule};
use tvsyn_demos::{Corpus, Demonstration, Pattern, Positions, Split};
pub use tvsyn_run::report::{over_seeds, LengthBreakdown, LengthCounts, Misses, OverSeeds, SuccessRates};
use tvsyn_run::MeanSd;
use tvsyn_synergy::{r2, Encoding, R2Definition, Signals, Synergies};

#[derive(Clone, Debug, Serialize)]
pub struct PatternR2 {
    pub pattern: String,
    pub split: Split,
    pub r2_paper: f64,
    pub r2_grand_mean: f64,
}

/// The paper's Table 3: R2 per pattern (its trials pooled), then mean and sd over the
/// learned and over the unlearned patterns, under both R2 definitions.
#[derive(Clone, Debug, Serialize)]
pub struct Table3 {
    pub n: usize,
    pub k: usize,
    pub learned_paper: MeanSd,
    pub unlearned_paper: MeanSd,
    pub learned_grand_mean: MeanSd,
    pub unlearned_grand_mean: MeanSd,
    pub patterns: Vec<PatternR2>,
}

pub fn table3(corpus: &Corpus, signals: &Signals, encodings: &[Encoding], synergies: &Synergies) -> Table3 {
    let residuals: Vec<Vec<f64>> =
        encodings.iter().enumerate().map(|(m, e)| e.residual(signals.get(m), synergies)).collect();
    let mut patterns = Vec::new();
    for p in corpus.patterns() {
        let idx: Vec<usize> = (0..corpus.len()).filter(|&i| corpus.demos()[i].pattern == p).collect();
        let xs: Vec<&[f64]> = idx.iter().map(|&i| signals.get(i)).collect();
        let rs: Vec<&[f64]> = idx.iter().map(|&i| residuals[i].as_slice()).collect();
        patterns.push(PatternR2 {
            pattern: p.to_string(),
            split: corpus.demos()[idx[0]].split,
            r2_paper: r2(&xs, &rs, signals.channels(), R2Definition::Paper),
            r2_grand_mean: r2(&xs, &rs, signals.channels(), R2Definition::GrandMean),
        });
    }
    let pick = |split: Split, paper: bool| {
        let v: Vec<f64> = patterns
            .iter()
            .filter(|p| p.split == split)
            .map(|p| if paper { p.r2_paper } else { p.r2_grand_mean })
            .collect();
        if v.is_empty() {
            MeanSd { mean: f64::NAN, sd: f64::NAN }
        } else {
            MeanSd::of_population(&v)
        }
    };
    Table3 {
        n: synergies.n(),
        k: synergies.k(),
        learned_paper: pick(Split::Learned, true),
        unlearned_paper: pick(Split::Unlearned, true),
        learned_grand_mean: pick(Split::Learned, false),
        unlearned_grand_mean: pick(Split::Unlearned, false),
        patterns,
    }
}

/// Why words could not be written or compared.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Two collections that pair one to one differ in length.
    #[error("{got} {what} for {expected} demonstrations")]
    Count { what: &'static str, got: usize, expected: usize },
    /// A demonstration's displacement series is not 2D values per position.
    #[error(
        "{pattern} trial {trial}: {values} values of displacement for {positions} positions (expected {per_position} per position)"
    )]
    SeriesLength { pattern: Pattern, trial: u32, values: usize, positions: usize, per_position: usize },
    /// Synergies of another number of channels than the demonstrations' 2D.
    #[error("the synergies have {channels} channels, the demonstrations' {dims} position channels need {}", 2 * dims)]
    SynergyChannels { channels: usize, dims: usize },
    #[error(transparent)]
    Decoder(#[from] tvsyn_decoder::Error),
    /// The words do not make a corpus.
    #[error(transparent)]
    Demos(#[from] tvsyn_demos::Error),
}

/// The words that displacement series write: each series (`T x 2D`, the non-negative form
/// of a demonstration's displacements, x[t] = p[t+1] - p[t], as synergies are fitted to)
/// turned back into displacements (phi^-1) and summed from its demonstration's start.
/// With an encoding's reconstruction (eq. 9) they are the words the synergies write with
/// the extraction's own activities; with the synergy input itself, the demonstrations as
/// the displacement filter leaves them.
pub fn written_words(corpus: &Corpus, displacements: &[Vec<f64>]) -> Result<Corpus, Error> {
    if displacements.len() != corpus.len() {
        return Err(Error::Count { what: "displacement series", got: displacements.len(), expected: corpus.len() });
    }
    let dims = corpus.dims();
    let words = corpus.demos().iter().zip(displacements).map(|(demo, series)| {
        if series.len() != 2 * dims * demo.positions.len() {
            return Err(Error::SeriesLength {
                pattern: demo.pattern.clone(),
                trial: demo.trial,
                values: series.len(),
                positions: demo.positions.len(),
                per_position: 2 * dims,
            });
        }
        let steps = from_nonnegative(series, dims);
        let mut position = demo.positions[0].to_vec();
        let mut values = position.clone();
        // The last displacement leads past the last position.
        for step in steps.chunks_exact(dims).take(demo.positions.len() - 1) {
            for (p, s) in position.iter_mut().zip(step) {
                *p += s;
            }
            values.extend_from_slice(&position);
        }
        Ok(Demonstration { positions: demo.positions.with_values(values), provenance: None, ..demo.clone() })
    });
    Ok(corpus.derived(words.collect::<Result<_, _>>()?)?)
}

/// One generated word against every demonstration.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Outcome {
    pub commanded: Pattern,
    pub split: Split,
    /// The pattern of the closest demonstration (the paper's comparison, truncated to
    /// the shorter path).
    pub nearest: Pattern,
    /// The pattern of the closest demonstration over the whole word, the shorter path
    /// held at its end (`tvsyn_demos::similarity::held_end_mse`).
    pub nearest_held: Pattern,
    pub at_least_one: bool,
    pub both: bool,
}

/// Scores each generated word (its pattern and split are the commanded ones) against all
/// demonstrations by the paper's rule.
pub fn score(generated: &Corpus, demos: &Corpus) -> Vec<Outcome> {
    let refs: Vec<&Positions> = demos.demos().iter().map(|d| &d.positions).collect();
    let patterns: Vec<&Pattern> = demos.demos().iter().map(|d| &d.pattern).collect();
    generated
        .demos()
        .iter()
        .map(|g| {
            let ranking = rank(&g.positions, &refs, None);
            let held = rank_by(&g.positions, &refs, None, Comparison::HeldEnd);
            Outcome {
                commanded: g.pattern.clone(),
                split: g.split,
                nearest: patterns[ranking[0].0].clone(),
                nearest_held: patterns[held[0].0].clone(),
                at_least_one: is_success(&g.pattern, &ranking, &patterns, TopTwoRule::AtLeastOne),
                both: is_success(&g.pattern, &ranking, &patterns, TopTwoRule::Both),
            }
        })
        .collect()
}

/// How far written words stray from the demonstrations they were written for: the mean
/// over demonstrations of the mean squared position difference per channel (m^2), the
/// quantity the policy's loss measures. `words[i]` is compared with `demos[i]` over their
/// common length. Unlike R2 on the displacements, it weighs an early error by every later
/// position it moves, as a policy's rollout does.
pub fn position_error(words: &Corpus, demos: &Corpus) -> Result<f64, Error> {
    if words.len() != demos.len() || demos.is_empty() {
        return Err(Error::Count { what: "written words", got: words.len(), expected: demos.len() });
    }
    let per_demo = words.demos().iter().zip(demos.demos()).map(|(w, d)| {
        let steps = w.positions.len().min(d.positions.len());
        let sum: f64 = w
            .positions
            .iter()
            .zip(d.positions.iter())
            .take(steps)
            .map(|(p, q)| p.iter().zip(q).map(|(p, q)| (p - q).powi(2)).sum::<f64>())
            .sum();
        sum / (demos.dims() * steps) as f64
    });
    Ok(per_demo.sum::<f64>() / demos.len() as f64)
}

/// The best a policy can write with `synergies`: for each demonstration the activity
/// gamma >= 0 whose decoded positions come closest to it, padded as training pads it (to
/// the longest of `demos`, its last position repeated), positions times `scale` (the
/// model's unit), after `iterations` steps of the convex fit, the demonstrations split
/// over `threads`. Returns the words those activities write (each its demonstration's
/// length, in the demonstrations' unit) and each one's mean squared position error per
/// channel over the padded steps, in the model's unit squared: over the training
/// set, their mean is the floor of the proposed model's training loss without its
/// activity term. [`position_error`] of an extraction's encodings is one sparse activity
/// among all; this is the least error of any.
pub fn best_written_words(
    demos: &Corpus,
    synergies: &Synergies,
    scale: f64,
    iterations: usize,
    threads: usize,
) -> Result<(Corpus, Vec<f64>), Error> {
    let decoder = SynergyDecoder::new(synergies.clone())?;
    let dims = demos.dims();
    if decoder.m() != dims {
        return Err(Error::SynergyChannels { channels: synergies.channels(), dims });
    }
    let steps = demos.demos().iter().map(|d| d.positions.len()).max().unwrap_or(1) - 1;
    let best = |d: &Demonstration| {
        let p = &d.positions;
        let targets: Vec<f64> = (1..=steps).flat_map(|t| &p[t.min(p.len() - 1)]).map(|v| v * scale).collect();
        let p0: Vec<f64> = p[0].iter().map(|v| v * scale).collect();
        let fit = decoder.fit_activity(&targets, &p0, 0.0, iterations);
        let decoded = decoder.decode(&fit.gamma, &p0);
        let values = p[0].iter().copied().chain(decoded.iter().map(|v| v / scale)).take(p.len() * dims).collect();
        (Demonstration { positions: p.with_values(values), provenance: None, ..d.clone() }, fit.mse)
    };
    let chunk = demos.len().div_ceil(threads.max(1)).max(1);
    let fits: Vec<(Demonstration, f64)> = std::thread::scope(|s| {
        let handles: Vec<_> = demos
            .demos()
            .chunks(chunk)
            .map(|part| s.spawn(move || part.iter().map(best).collect::<Vec<_>>()))
            .collect();
        handles.into_iter().flat_map(|h| h.join().expect("a fitting thread panicked")).collect()
    });
    let (words, errors) = fits.into_iter().unzip();
    Ok((demos.derived(words)?, errors))
}

pub fn success_rates(outcomes: &[Outcome], rule: TopTwoRule) -> SuccessRates {
    let hit = |o: &Outcome| match rule {
        TopTwoRule::AtLeastOne => o.at_least_one,
        TopTwoRule::Both => o.both,
    };
    let rate = |split: Option<Split>| {
        let picked: Vec<&Outcome> = outcomes.iter().filter(|o| split.is_none_or(|s| o.split == s)).collect();
        let pct = 100.0 * picked.iter().filter(|o| hit(o)).count() as f64 / picked.len().max(1) as f64;
        (pct, picked.len())
    };
    let ((learned, n_learned), (unlearned, n_unlearned), (total, _)) =
        (rate(Some(Split::Learned)), rate(Some(Split::Unlearned)), rate(None));
    SuccessRates { learned, unlearned, total, n_learned, n_unlearned }
}

/// Whether `part` is `whole`'s first (or last) symbols and shorter.
fn proper_part(part: &Pattern, whole: &Pattern, at_start: bool) -> bool {
    let (p, w) = (part.symbols(), whole.symbols());
    p.len() < w.len() && if at_start { w.starts_with(p) } else { w.ends_with(p) }
}

pub fn by_length(outcomes: &[Outcome]) -> LengthBreakdown {
    let mut lengths: Vec<LengthCounts> = Vec::new();
    let (mut misses, mut misses_held) =
        ([Misses::default(), Misses::default()], [Misses::default(), Misses::default()]);
    for o in outcomes {
        let symbols = o.commanded.len();
        let row = match lengths.iter().position(|r| r.symbols == symbols && r.split == o.split) {
            Some(i) => &mut lengths[i],
            None => {
                lengths.push(LengthCounts {
                    symbols,
                    split: o.split,
                    words: 0,
                    successes: 0,
                    best_own: 0,
                    best_own_held: 0,
                });
                lengths.last_mut().expect("just pushed")
            }
        };
        row.words += 1;
        row.successes += o.at_least_one as usize;
        row.best_own += (o.nearest == o.commanded) as usize;
        row.best_own_held += (o.nearest_held == o.commanded) as usize;
        let split = (o.split == Split::Unlearned) as usize;
        for (tally, nearest) in [(&mut misses[split], &o.nearest), (&mut misses_held[split], &o.nearest_held)] {
            if *nearest != o.commanded {
                tally.misses += 1;
                if proper_part(nearest, &o.commanded, true) {
                    tally.prefix += 1;
                } else if proper_part(nearest, &o.commanded, false) {
                    tally.suffix += 1;
                }
            }
        }
    }
    lengths.sort_by_key(|r| (r.symbols, r.split == Split::Unlearned));
    let [learned, unlearned] = misses;
    let [learned_held, unlearned_held] = misses_held;
    LengthBreakdown { lengths, learned, unlearned, learned_held, unlearned_held }
}

/// counts[commanded][nearest] over `patterns` (in their order).
pub fn confusion(outcomes: &[Outcome], patterns: &[Pattern]) -> Vec<Vec<usize>> {
    let index = |p: &Pattern| patterns.iter().position(|q| q == p);
    let mut counts = vec![vec![0; patterns.len()]; patterns.len()];
    for o in outcomes {
        if let (Some(c), Some(n)) = (index(&o.commanded), index(&o.nearest)) {
            counts[c][n] += 1;
        }
    }
    counts
}

#[cfg(test)]
mod tests {
    use super::*;
    use tvsyn_demos::preprocess::DisplacementFilter;
    use tvsyn_demos::{Demonstration, SAMPLE_PERIOD};

    #[test]
    fn words_of_different_lengths_are_counted_per_length_with_their_prefix_and_suffix_misses() {
        let p = |text: &str| text.parse::<Pattern>().unwrap();
        let outcome = |commanded: &str, split, nearest: &str, nearest_held: &str, at_least_one| Outcome {
            commanded: p(commanded),
            split,
            nearest: p(nearest),
            nearest_held: p(nearest_held),
            at_least_one,
            both: false,
        };
        let outcomes = [
            // A long learned word best matching its prefix, its own pattern over the held ends.
            outcome("a-b-c-d", Split::Learned, "a-b", "a-b-c-d", true),
            outcome("a-b-c-d", Split::Learned, "a-b-c-d", "a-b-c-d", true),
            // Its suffix, and another word.
            outcome("a-b-c-d", Split::Learned, "c-d", "b-b", false),
            // A short word best matching a longer one (neither prefix nor suffix of it).
            outcome("a-b", Split::Learned, "a-b-c-d", "a-b", true),
            outcome("c-d", Split::Unlearned, "c-d", "a-b-c-d", false),
        ];
        let b = by_length(&outcomes);
        let row = |symbols, split| b.lengths.iter().find(|r| r.symbols == symbols && r.split == split).unwrap().clone();
        let long = row(4, Split::Learned);
        assert_eq!((long.words, long.successes, long.best_own, long.best_own_held), (3, 2, 1, 2));
        let short = row(2, Split::Learned);
        assert_eq!((short.words, short.successes, short.best_own, short.best_own_held), (1, 1, 0, 1));
        assert_eq!(
            b.lengths.iter().map(|r| r.symbols).collect::<Vec<_>>(),
            [2, 2, 4],
            "sorted by length, learned first"
        );
        assert_eq!(b.learned, Misses { misses: 3, prefix: 1, suffix: 1 });
        assert_eq!(b.learned_held, Misses { misses: 1, prefix: 0, suffix: 0 });
        assert_eq!(b.unlearned, Misses::default());
        assert_eq!(b.unlearned_held, Misses { misses: 1, prefix: 0, suffix: 0 }, "a longer best match is no prefix");
    }

    fn demo(pattern: &str, trial: u32, offset: f64) -> Demonstration {
        let pattern: Pattern = pattern.parse().unwrap();
        Demonstration {
            split: pattern.default_split(),
            pattern,
            trial,
            dt: SAMPLE_PERIOD,
            positions: Positions::planar((0..10).map(|t| [t as f64 * 0.01, offset * t as f64])),
            provenance: None,
        }
    }

    #[test]
    fn table3_on_a_hand_computed_case() {
        // One synergy of one sample and one channel, W = [1]; two-sample signals.
        // jjj trial 1: x = [0, 4], picked at 1 with 3: residual [0, 1], SSE 1, SST about its
        // mean 2 is 8. jjj trial 2: x = [2, 6], picked at 1 with 6: residual [2, 0], SSE 4,
        // SST 8. Pooled, eq. 17: 1 - 5/16; about the grand mean 3 of [0, 4, 2, 6] (SST 20):
        // 1 - 5/20. jqj: x = [1, 3], picked at 1 with 3: residual [1, 0]: both 1 - 1/2.
        // kkk (unlearned): x = [2, 0], no pick: SSE 4, SST 2: both -1.
        let corpus =
            Corpus::new(vec![demo("jjj", 1, 0.01), demo("jjj", 2, 0.01), demo("jqj", 1, 0.0), demo("kkk", 1, 0.0)])
                .unwrap();
        let signals = Signals::new(1, vec![vec![0.0, 4.0], vec![2.0, 6.0], vec![1.0, 3.0], vec![2.0, 0.0]]).unwrap();
        let synergies = Synergies::new(1, 1, 1, vec![1.0]).unwrap();
        let pick = |amplitude: f64| Encoding {
            samples: 2,
            events: vec![tvsyn_synergy::Event { synergy: 0, onset: 1, amplitude }],
        };
        let encodings = vec![pick(3.0), pick(6.0), pick(3.0), Encoding { samples: 2, events: vec![] }];
        let t = table3(&corpus, &signals, &encodings, &synergies);
        let r2: Vec<(String, f64, f64)> =
            t.patterns.iter().map(|p| (p.pattern.clone(), p.r2_paper, p.r2_grand_mean)).collect();
        assert_eq!(r2, vec![("jjj".into(), 0.6875, 0.75), ("jqj".into(), 0.5, 0.5), ("kkk".into(), -1.0, -1.0)]);
        // Learned: mean and population sd of [0.6875, 0.5] and of [0.75, 0.5].
        assert_eq!((t.learned_paper.mean, t.learned_paper.sd), (0.59375, 0.09375));
        assert_eq!((t.learned_grand_mean.mean, t.learned_grand_mean.sd), (0.625, 0.125));
        assert_eq!((t.unlearned_paper.mean, t.unlearned_paper.sd), (-1.0, 0.0));
    }

    #[test]
    fn over_seeds_gives_mean_and_sample_sd() {
        let rates = |total: f64| SuccessRates { learned: total, unlearned: 0.0, total, n_learned: 48, n_unlearned: 33 };
        let s = over_seeds(&[rates(40.0), rates(50.0), rates(60.0)]);
        assert_eq!((s.total, s.sd_total, s.sd_unlearned, s.seeds, s.n_learned), (50.0, 10.0, 0.0, 3, 48));
        assert_eq!(over_seeds(&[rates(40.0)]).sd_total, 0.0);
    }

    #[test]
    fn copies_of_the_demonstrations_all_succeed_and_a_swapped_word_fails() {
        // jjj (learned) rises, kkk (unlearned) falls, jqk (unlearned) stays flat.
        let demos = Corpus::new(vec![
            demo("jjj", 1, 0.01),
            demo("jjj", 2, 0.011),
            demo("kkk", 1, -0.01),
            demo("kkk", 2, -0.011),
            demo("jqk", 1, 0.0),
            demo("jqk", 2, 0.001),
        ])
        .unwrap();
        let outcomes = score(&demos, &demos);
        assert!(outcomes.iter().all(|o| o.at_least_one && o.commanded == o.nearest));
        let rates = success_rates(&outcomes, TopTwoRule::AtLeastOne);
        assert_eq!(
            (rates.learned, rates.unlearned, rates.total, rates.n_learned, rates.n_unlearned),
            (100.0, 100.0, 100.0, 2, 4)
        );
        // A "kkk" that draws jjj's line is a failure, and the confusion matrix says so.
        let mut wrong = demo("kkk", 3, 0.0105);
        wrong.split = Split::Learned;
        let outcomes = score(&Corpus::new(vec![wrong]).unwrap(), &demos);
        assert!(!outcomes[0].at_least_one && !outcomes[0].both);
        let patterns: Vec<Pattern> = ["jjj", "kkk", "jqk"].iter().map(|p| p.parse().unwrap()).collect();
        assert_eq!(confusion(&outcomes, &patterns)[1], vec![1, 0, 0]);
    }

    #[test]
    fn written_words_sum_the_displacements_from_the_start() {
        // One synergy of one sample, the displacement (+1, -0.5) in the non-negative form
        // [x+, y+, x-, y-]; picked at 0 with 1 and at 2 with 2: displacements (1, -0.5),
        // (0, 0), (2, -1), then none, from the start (0, 0).
        let corpus = Corpus::new(vec![demo("jjj", 1, 0.25)]).unwrap();
        let synergies = Synergies::new(1, 1, 4, vec![1.0, 0.0, 0.0, 0.5]).unwrap();
        let events = [(0, 1.0), (2, 2.0)]
            .map(|(onset, amplitude)| tvsyn_synergy::Event { synergy: 0, onset, amplitude })
            .to_vec();
        let reconstruction = Encoding { samples: 10, events }.reconstruct(&synergies);
        let words = written_words(&corpus, &[reconstruction]).unwrap();
        let word = &words.demos()[0];
        let mut expected = vec![[0.0, 0.0], [1.0, -0.5], [1.0, -0.5]];
        expected.extend([[3.0, -1.5]; 7]);
        assert_eq!(word.positions, Positions::planar(expected));
        assert_eq!((word.pattern.to_string(), word.trial, word.split), ("jjj".to_string(), 1, Split::Learned));
        // The demonstration's own displacements give it back; a series of another length is refused.
        let demo_positions = &corpus.demos()[0].positions;
        let own = tvsyn_demos::preprocess::synergy_input(demo_positions, SAMPLE_PERIOD, DisplacementFilter::None);
        let back = written_words(&corpus, &[own]).unwrap();
        for (p, q) in back.demos()[0].positions.iter().zip(demo_positions.iter()) {
            assert!((p[0] - q[0]).abs() < 1e-12 && (p[1] - q[1]).abs() < 1e-12, "{p:?} {q:?}");
        }
        assert!(written_words(&corpus, &[vec![0.0; 36]]).is_err());
    }

    #[test]
    fn words_and_their_error_take_the_channels_from_the_data() {
        // Three channels: a displacement (1, 0, -2) once, in the form [+x, +y, +z, -x, -y, -z].
        let channels = vec!["x".to_string(), "y".into(), "z".into()];
        let still = Positions::new(channels, vec![0.0; 3 * 6]).unwrap();
        let d = Demonstration { positions: still, ..demo("jjj", 1, 0.0) };
        let corpus = Corpus::new(vec![d]).unwrap();
        let mut series = vec![0.0; 6 * 6];
        series[..6].copy_from_slice(&[1.0, 0.0, 0.0, 0.0, 0.0, 2.0]);
        let word = written_words(&corpus, &[series]).unwrap();
        assert_eq!(word.demos()[0].positions.values()[..6], [0.0, 0.0, 0.0, 1.0, 0.0, -2.0]);
        // 5 of the 6 samples off by (1, 0, -2): 5 * 5 / (3 channels * 6 samples).
        assert!((position_error(&word, &corpus).unwrap() - 25.0 / 18.0).abs() < 1e-15);
        assert!(matches!(
            written_words(&corpus, &[vec![0.0; 4 * 6]]),
            Err(Error::SeriesLength { per_position: 6, .. })
        ));
    }

    #[test]
    fn the_best_words_reach_what_the_synergies_can_write_and_stop_at_zero_activity_where_they_cannot() {
        // Synergies of one sample: +x and +y. jjj moves +x and +y: written exactly. kkk
        // (6 positions, padded to 10 by its last) moves +x and -y: its y is out of reach,
        // the pen stays at y = 0, the error is y's mean square over the 9 padded steps.
        let synergies = Synergies::new(2, 1, 4, vec![1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0]).unwrap();
        let mut down = demo("kkk", 2, -0.1);
        down.positions.truncate(6);
        let corpus = Corpus::new(vec![demo("jjj", 1, 0.25), down]).unwrap();
        let (words, errors) = best_written_words(&corpus, &synergies, 100.0, 3000, 2).unwrap();
        assert!(errors[0] < 1e-10, "{}", errors[0]);
        for (w, d) in words.demos()[0].positions.iter().zip(corpus.demos()[0].positions.iter()) {
            assert!((w[0] - d[0]).abs() < 1e-7 && (w[1] - d[1]).abs() < 1e-7, "{w:?} vs {d:?}");
        }
        let second = &words.demos()[1].positions;
        assert_eq!(second.len(), 6);
        assert!(second
            .iter()
            .zip(corpus.demos()[1].positions.iter())
            .all(|(w, d)| (w[0] - d[0]).abs() < 1e-7 && w[1] == 0.0));
        let expected = (1..=9).map(|t: i32| (10.0 * t.min(5) as f64).powi(2)).sum::<f64>() / 18.0;
        assert!((errors[1] - expected).abs() < 1e-6 * expected, "{} vs {expected}", errors[1]);
    }

    #[test]
    fn position_error_is_the_mean_squared_position_difference_per_coordinate() {
        let demos = Corpus::new(vec![demo("jjj", 1, 0.25), demo("kkk", 2, 0.25)]).unwrap();
        assert_eq!(position_error(&demos, &demos).unwrap(), 0.0);
        // The first word 0.1 off in x everywhere: (0.01 + 0) / 2 per step; the second exact.
        let mut shifted = demos.clone().into_demos();
        for p in shifted[0].positions.iter_mut() {
            p[0] += 0.1;
        }
        let words = Corpus::new(shifted).unwrap();
        let error = position_error(&words, &demos).unwrap();
        assert!((error - 0.005 / 2.0).abs() < 1e-12, "{error}");
        let e = position_error(&Corpus::new(vec![demo("jjj", 1, 0.25)]).unwrap(), &demos).unwrap_err();
        assert!(matches!(e, Error::Count { what: "written words", got: 1, expected: 2 }), "{e}");
        // A displacement series of the wrong length names the demonstration.
        let series: Vec<Vec<f64>> = demos.demos().iter().map(|d| vec![0.0; 4 * d.positions.len() - 1]).collect();
        let e = written_words(&demos, &series).unwrap_err();
        assert!(matches!(e, Error::SeriesLength { trial: 1, .. }) && e.to_string().contains("jjj trial 1"), "{e}");
    }
}
