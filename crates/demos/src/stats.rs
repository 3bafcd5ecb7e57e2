//! Corpus figures: counts, durations, sizes, speeds, and how readable the words are
//! by the paper's own success rule.

use serde::{Deserialize, Serialize};

use tvsyn_run::MeanSd;

use crate::similarity::{is_success, rank, TopTwoRule};
use crate::{Corpus, Demonstration, Pattern, Positions, Split};

/// A figure over demonstrations: its mean and sample sd, smallest and largest.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Spread {
    #[serde(flatten)]
    pub mean_sd: MeanSd,
    pub min: f64,
    pub max: f64,
}

impl Spread {
    /// `values` must not be empty.
    pub fn of(values: &[f64]) -> Spread {
        Spread {
            mean_sd: MeanSd::of_sample(values),
            min: values.iter().copied().fold(f64::INFINITY, f64::min),
            max: values.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        }
    }
}

/// Success rates, in [0, 1], of one readability test under both readings of the rule.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Readability {
    pub trials: usize,
    pub at_least_one: f64,
    pub both: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CorpusStats {
    pub demos: usize,
    pub patterns: usize,
    pub learned: usize,
    pub unlearned: usize,
    pub sample_hz: f64,
    pub samples: Spread,
    pub duration_s: Spread,
    /// Per channel, in the corpus's order, the extent of a demo (its largest value less
    /// its smallest): for a pen on paper the word width (x) and the letter height (y,
    /// ascender to descender), metres.
    pub extents: Vec<ChannelExtent>,
    /// Peak speed per demo (over all channels; for a pen, metres per second).
    pub peak_speed_m_s: Spread,
    /// Root-mean-square distance between two trials of one pattern (start-aligned),
    /// and between demos of different patterns, metres: trials must differ visibly
    /// but less than words do.
    pub rms_same_pattern_m: f64,
    pub rms_other_pattern_m: f64,
    /// Each pattern's mean trial, started at each demo's start point, against all demos.
    pub ceiling: Readability,
    /// Each demo against all the others.
    pub leave_one_out: Readability,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ChannelExtent {
    pub channel: String,
    pub extent: Spread,
}

fn extent(d: &Demonstration, axis: usize) -> f64 {
    let (lo, hi) =
        d.positions.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| (lo.min(p[axis]), hi.max(p[axis])));
    hi - lo
}

fn peak_speed(d: &Demonstration) -> f64 {
    let p = &d.positions;
    let step = |(a, b): (&[f64], &[f64])| a.iter().zip(b).map(|(a, b)| (b - a) * (b - a)).sum::<f64>().sqrt();
    p.iter().zip(p.iter().skip(1)).map(|w| step(w) / d.dt).fold(0.0, f64::max)
}

/// Linear resampling of a start-relative trajectory onto `len` points spread over
/// the same normalised time.
fn time_normalised(d: &Demonstration, len: usize) -> Positions {
    let p = &d.positions;
    let last = (p.len() - 1) as f64;
    let values = (0..len)
        .flat_map(|k| {
            let u = if len > 1 { k as f64 / (len - 1) as f64 * last } else { 0.0 };
            let i = (u.floor() as usize).min(p.len() - 2);
            let w = u - i as f64;
            (0..p.dims()).map(move |c| p[i][c] + w * (p[i + 1][c] - p[i][c]) - p[0][c])
        })
        .collect();
    p.with_values(values)
}

/// A pattern's mean trial: its trials averaged after normalising their duration to
/// the mean length; starts at the origin.
pub fn mean_trial(trials: &[&Demonstration]) -> Positions {
    let len = (trials.iter().map(|d| d.len()).sum::<usize>() as f64 / trials.len() as f64).round() as usize;
    let normalised: Vec<Positions> = trials.iter().map(|d| time_normalised(d, len)).collect();
    let n = trials.len() as f64;
    let dims = trials[0].positions.dims();
    let values = (0..len)
        .flat_map(|k| (0..dims).map(move |c| (k, c)))
        .map(|(k, c)| normalised.iter().map(|t| t[k][c]).sum::<f64>() / n)
        .collect();
    trials[0].positions.with_values(values)
}

fn readability(corpus: &Corpus, leave_one_out: bool) -> Readability {
    let demos = corpus.demos();
    let refs: Vec<&Positions> = demos.iter().map(|d| &d.positions).collect();
    let patterns: Vec<&Pattern> = demos.iter().map(|d| &d.pattern).collect();
    let means: Vec<(Pattern, Positions)> = corpus
        .patterns()
        .into_iter()
        .map(|p| {
            let trials: Vec<&Demonstration> = demos.iter().filter(|d| d.pattern == p).collect();
            let m = mean_trial(&trials);
            (p, m)
        })
        .collect();
    let (mut one, mut both) = (0, 0);
    for (i, d) in demos.iter().enumerate() {
        let ranking = if leave_one_out {
            rank(&d.positions, &refs, Some(i))
        } else {
            let mean = &means.iter().find(|(p, _)| *p == d.pattern).expect("pattern of a demo").1;
            let start = &d.positions[0];
            let g = mean.with_values(mean.iter().flat_map(|q| q.iter().zip(start).map(|(q, s)| q + s)).collect());
            rank(&g, &refs, None)
        };
        one += is_success(&d.pattern, &ranking, &patterns, TopTwoRule::AtLeastOne) as usize;
        both += is_success(&d.pattern, &ranking, &patterns, TopTwoRule::Both) as usize;
    }
    let n = demos.len();
    Readability { trials: n, at_least_one: one as f64 / n as f64, both: both as f64 / n as f64 }
}

impl CorpusStats {
    pub fn of(corpus: &Corpus) -> CorpusStats {
        let demos = corpus.demos();
        let collect = |f: &dyn Fn(&Demonstration) -> f64| Spread::of(&demos.iter().map(f).collect::<Vec<_>>());
        let (mut same, mut same_n, mut other, mut other_n) = (0.0, 0usize, 0.0, 0usize);
        for (i, a) in demos.iter().enumerate() {
            for b in &demos[i + 1..] {
                let mse = crate::similarity::aligned_mse(&a.positions, &b.positions) * corpus.dims() as f64;
                if a.pattern == b.pattern {
                    same += mse;
                    same_n += 1;
                } else {
                    other += mse;
                    other_n += 1;
                }
            }
        }
        CorpusStats {
            demos: demos.len(),
            patterns: corpus.patterns().len(),
            learned: corpus.with_split(Split::Learned).count(),
            unlearned: corpus.with_split(Split::Unlearned).count(),
            sample_hz: 1.0 / corpus.dt(),
            samples: collect(&|d| d.len() as f64),
            duration_s: collect(&|d| d.duration()),
            extents: corpus
                .channels()
                .iter()
                .enumerate()
                .map(|(c, channel)| ChannelExtent { channel: channel.clone(), extent: collect(&|d| extent(d, c)) })
                .collect(),
            peak_speed_m_s: collect(&peak_speed),
            rms_same_pattern_m: (same / same_n.max(1) as f64).sqrt(),
            rms_other_pattern_m: (other / other_n.max(1) as f64).sqrt(),
            ceiling: readability(corpus, false),
            leave_one_out: readability(corpus, true),
        }
    }
}
