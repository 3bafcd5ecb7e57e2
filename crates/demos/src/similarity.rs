//! The paper's success rule (docs/method.md, section 5): a trajectory is compared with every
//! demonstration by the mean squared difference after aligning the starts and
//! truncating to the shorter one; it succeeds when the two closest demonstrations
//! have the commanded pattern (one of them, or both, see [`TopTwoRule`]).

use serde::{Deserialize, Serialize};

use crate::{Corpus, Pattern, Positions};

/// Mean over samples and channels (both coordinates of a pen) of the squared
/// difference between `g`, shifted so that it starts where `d` starts, and `d`, over
/// the shorter length.
pub fn aligned_mse(g: &Positions, d: &Positions) -> f64 {
    assert_eq!(g.dims(), d.dims(), "aligned_mse: paths of different channels");
    let n = g.len().min(d.len());
    if n == 0 {
        return f64::INFINITY;
    }
    let shift: Vec<f64> = d[0].iter().zip(&g[0]).map(|(d0, g0)| d0 - g0).collect();
    let mut sum = 0.0;
    for (a, b) in g.iter().zip(d.iter()).take(n) {
        // A sample's squared distance first, then the sum over samples (the order of the
        // additions is part of the result's bits).
        let row: f64 = a.iter().zip(b).zip(&shift).map(|((a, b), s)| (a + s - b) * (a + s - b)).sum();
        sum += row;
    }
    sum / (g.dims() * n) as f64
}

/// The mean squared difference of [`aligned_mse`], over the longer of the two paths, the
/// shorter one held at its last position: as training pads a shorter sequence, and as an
/// arm holds the last command once a word ends. The paper's rule truncates instead
/// ([`aligned_mse`]); between paths of different lengths the truncation favours the
/// shorter reference (an autoregressive word's error grows with time, and a shorter
/// reference averages over its early samples only) and never sees what a word does
/// after the reference ended.
pub fn held_end_mse(g: &Positions, d: &Positions) -> f64 {
    assert_eq!(g.dims(), d.dims(), "held_end_mse: paths of different channels");
    let n = g.len().max(d.len());
    if g.is_empty() || d.is_empty() {
        return f64::INFINITY;
    }
    let shift: Vec<f64> = d[0].iter().zip(&g[0]).map(|(d0, g0)| d0 - g0).collect();
    let mut sum = 0.0;
    for t in 0..n {
        let (a, b) = (&g[t.min(g.len() - 1)], &d[t.min(d.len() - 1)]);
        let row: f64 = a.iter().zip(b).zip(&shift).map(|((a, b), s)| (a + s - b) * (a + s - b)).sum();
        sum += row;
    }
    sum / (g.dims() * n) as f64
}

/// How a path is compared with a demonstration of another length.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Comparison {
    /// Over the shorter of the two ([`aligned_mse`]): the paper's rule.
    Truncated,
    /// Over the longer, the shorter held at its end ([`held_end_mse`]).
    HeldEnd,
}

/// The two readings of "more than half of the top-two similarity demonstrations are correct".
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TopTwoRule {
    /// At least one of the two nearest has the commanded pattern: the authors'
    /// implementation, and the project's default.
    AtLeastOne,
    /// Both of the two nearest do: the paper's words read literally.
    Both,
}

/// Indices of `references` sorted by increasing [`aligned_mse`] from `g`, skipping `exclude`.
pub fn rank(g: &Positions, references: &[&Positions], exclude: Option<usize>) -> Vec<(usize, f64)> {
    rank_by(g, references, exclude, Comparison::Truncated)
}

/// [`rank`] under either comparison.
pub fn rank_by(
    g: &Positions,
    references: &[&Positions],
    exclude: Option<usize>,
    comparison: Comparison,
) -> Vec<(usize, f64)> {
    let distance = match comparison {
        Comparison::Truncated => aligned_mse,
        Comparison::HeldEnd => held_end_mse,
    };
    let mut scores: Vec<(usize, f64)> =
        references.iter().enumerate().filter(|(i, _)| Some(*i) != exclude).map(|(i, d)| (i, distance(g, d))).collect();
    // Ties are broken by index so that the ranking is deterministic.
    scores.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
    scores
}

/// Applies the rule to a ranking given the pattern of each reference.
pub fn is_success(commanded: &Pattern, ranking: &[(usize, f64)], patterns: &[&Pattern], rule: TopTwoRule) -> bool {
    let hits = ranking.iter().take(2).filter(|(i, _)| patterns[*i] == commanded).count();
    match rule {
        TopTwoRule::AtLeastOne => hits >= 1,
        TopTwoRule::Both => hits == 2,
    }
}

/// The chance level of the rule: the probability that a random ranking of `total`
/// references, `correct` of them right, puts a right one in the top two.
pub fn chance_level(total: usize, correct: usize, rule: TopTwoRule) -> f64 {
    let (n, c) = (total as f64, correct as f64);
    match rule {
        TopTwoRule::AtLeastOne => 1.0 - ((n - c) / n) * ((n - c - 1.0) / (n - 1.0)),
        TopTwoRule::Both => (c / n) * ((c - 1.0) / (n - 1.0)),
    }
}

/// The chance level of the rule for words written from every demonstration of `corpus`
/// and ranked against all of them: the mean over the words of [`chance_level`] with
/// their own pattern's trial count (patterns may have different counts).
pub fn corpus_chance_level(corpus: &Corpus, rule: TopTwoRule) -> f64 {
    let trials = |p: &Pattern| corpus.demos().iter().filter(|d| &d.pattern == p).count();
    let counts: Vec<usize> = corpus.demos().iter().map(|d| trials(&d.pattern)).collect();
    if counts.iter().all(|&c| c == counts[0]) {
        // One count: the rule's chance itself, without the rounding of a mean.
        return chance_level(corpus.len(), counts[0], rule);
    }
    counts.iter().map(|&c| chance_level(corpus.len(), c, rule)).sum::<f64>() / corpus.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mse_aligns_starts_and_truncates() {
        let g = Positions::planar([[10.0, 10.0], [11.0, 10.0], [12.0, 10.0], [99.0, 99.0]]);
        let d = Positions::planar([[0.0, 0.0], [1.0, 0.0], [2.0, 1.0]]);
        // After shifting g by (-10, -10): differences 0, 0, (0, -1) over 3 samples.
        assert!((aligned_mse(&g, &d) - 1.0 / 6.0).abs() < 1e-15);
        assert_eq!(aligned_mse(&g, &g), 0.0);
    }

    #[test]
    fn the_held_end_mse_holds_the_shorter_path_at_its_end_over_the_longer() {
        let g = Positions::planar([[10.0, 10.0], [11.0, 10.0], [12.0, 10.0], [99.0, 99.0]]);
        let d = Positions::planar([[0.0, 0.0], [1.0, 0.0], [2.0, 1.0]]);
        // Shifted by (-10, -10): differences 0, 0, (0, -1), and (87, 89) - (2, 1) held:
        // (0 + 0 + 1 + 87^2 + 88^2) over 4 samples x 2 channels.
        let expected = (1.0 + 87.0f64.powi(2) + 88.0f64.powi(2)) / 8.0;
        assert!((held_end_mse(&g, &d) - expected).abs() < 1e-12, "{}", held_end_mse(&g, &d));
        assert_eq!(held_end_mse(&g, &d), held_end_mse(&d, &g), "symmetric but for the shift's sign");
        // A path that stops where a longer one goes on is told apart from it; truncated, not.
        let stops = Positions::planar([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 0.0]]);
        let prefix = Positions::planar([[0.0, 0.0], [1.0, 0.0]]);
        let goes_on = Positions::planar([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0]]);
        assert_eq!((aligned_mse(&goes_on, &prefix), held_end_mse(&stops, &prefix)), (0.0, 0.0));
        assert!(held_end_mse(&goes_on, &prefix) > 0.5);
    }

    #[test]
    fn mse_is_the_mean_over_every_channel() {
        let three = |rows: &[[f64; 3]]| {
            Positions::new(vec!["x".into(), "y".into(), "z".into()], rows.iter().flatten().copied().collect()).unwrap()
        };
        // Starts aligned; the second sample differs by (1, 2, 2): 9 over 2 samples x 3 channels.
        let g = three(&[[1.0, 1.0, 1.0], [2.0, 3.0, 3.0]]);
        let d = three(&[[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]);
        assert_eq!(aligned_mse(&g, &d), 9.0 / 6.0);
    }

    #[test]
    fn rule_readings_differ_when_one_of_two_is_right() {
        let (a, b): (Pattern, Pattern) = ("jjj".parse().unwrap(), "kkk".parse().unwrap());
        let patterns = [&a, &b, &a];
        let ranking = vec![(0, 0.1), (1, 0.2), (2, 0.3)];
        assert!(is_success(&a, &ranking, &patterns, TopTwoRule::AtLeastOne));
        assert!(!is_success(&a, &ranking, &patterns, TopTwoRule::Both));
        assert!(!is_success(&"qqq".parse().unwrap(), &ranking, &patterns, TopTwoRule::AtLeastOne));
    }

    #[test]
    fn the_rule_looks_at_the_second_nearest_and_no_further() {
        let (a, b): (Pattern, Pattern) = ("jjj".parse().unwrap(), "kkk".parse().unwrap());
        // The commanded pattern second: a success by the authors' reading (top two, not top one).
        let patterns = [&b, &a, &a];
        let ranking = vec![(0, 0.1), (1, 0.2), (2, 0.3)];
        assert!(is_success(&a, &ranking, &patterns, TopTwoRule::AtLeastOne));
        assert!(!is_success(&a, &ranking, &patterns, TopTwoRule::Both));
        // Both of the two nearest: a success by both readings.
        let patterns = [&a, &a, &b];
        assert!(is_success(&a, &ranking, &patterns, TopTwoRule::Both));
        assert!(is_success(&a, &ranking, &patterns, TopTwoRule::AtLeastOne));
        // Third is too far.
        let patterns = [&b, &b, &a];
        assert!(!is_success(&a, &ranking, &patterns, TopTwoRule::AtLeastOne));
    }

    #[test]
    fn ranking_excludes_and_sorts() {
        let d0 = Positions::planar([[0.0, 0.0], [1.0, 0.0]]);
        let d1 = Positions::planar([[0.0, 0.0], [3.0, 0.0]]);
        let d2 = Positions::planar([[0.0, 0.0], [1.1, 0.0]]);
        let refs: Vec<&Positions> = vec![&d0, &d1, &d2];
        let r = rank(&d0, &refs, Some(0));
        assert_eq!(r.iter().map(|x| x.0).collect::<Vec<_>>(), vec![2, 1]);
    }

    #[test]
    fn chance_level_matches_the_paper_figure() {
        // 81 demos, 3 of the commanded pattern: 1 - (78/81)(77/80) = 7.3 %.
        let p = chance_level(81, 3, TopTwoRule::AtLeastOne);
        assert!((p - 0.0731).abs() < 5e-4, "{p}");
    }

    #[test]
    fn the_corpus_chance_level_weighs_each_word_by_its_patterns_trials() {
        let demo = |pattern: &str, trial: u32| crate::Demonstration {
            pattern: pattern.parse().unwrap(),
            trial,
            split: crate::Split::Learned,
            dt: 0.05,
            positions: Positions::planar(vec![[0.0, 0.0]; crate::MIN_SAMPLES]),
            provenance: None,
        };
        // jjj 3 trials: its words always find one in the top two of 4 (1 - 1/4 * 0/3 = 1);
        // kkk 1 trial: 1 - (3/4)(2/3) = 1/2. The mean over the 4 words: 7/8.
        let uneven = Corpus::new(vec![demo("jjj", 1), demo("jjj", 2), demo("jjj", 3), demo("kkk", 1)]).unwrap();
        assert!((corpus_chance_level(&uneven, TopTwoRule::AtLeastOne) - 0.875).abs() < 1e-15);
        let even = Corpus::new(vec![demo("jjj", 1), demo("jjj", 2), demo("kkk", 1), demo("kkk", 2)]).unwrap();
        assert_eq!(corpus_chance_level(&even, TopTwoRule::Both), chance_level(4, 2, TopTwoRule::Both));
    }
}
