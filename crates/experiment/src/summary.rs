//! Results as the terminal shows them: the plain-text summaries that `tvsyn` prints of an
//! extraction, a corpus, a trained policy and its generated words.

use std::fmt::Write as _;

use tvsyn_demos::similarity::TopTwoRule;
use tvsyn_demos::stats::{CorpusStats, Spread};
use tvsyn_demos::Corpus;
use tvsyn_eval::{score, success_rates, written_words, Outcome, Table3};
use tvsyn_policy::ModelKind;
use tvsyn_run::report::{BestActivityJson, RobotResult};
use tvsyn_synergy::{Encoding, Signals, Synergies};

use crate::card::LoadedPolicy;
use crate::synergy_file::{SynergyMetadata, SynergyUseJson};
use crate::Result;

/// How well the synergies can write at all: the success (the paper's rule, against the
/// demonstrations) of the words that the extraction's own encodings write, and of the
/// demonstrations rebuilt from the synergy input (what the displacement filter leaves of
/// them). A policy is trained on the unfiltered positions, so neither bounds it exactly,
/// but a policy's failures that the encodings share are the synergies' (docs/notes/2026-12-22-reproduction-studies.md).
pub fn words_text(
    corpus: &Corpus,
    signals: &Signals,
    encodings: &[Encoding],
    synergies: &Synergies,
    best: &BestActivityJson,
) -> Result<String> {
    let rates = |series: Vec<Vec<f64>>| -> Result<String> {
        let r = success_rates(&score(&written_words(corpus, &series)?, corpus), TopTwoRule::AtLeastOne);
        Ok(format!("learned {:.1} %, unlearned {:.1} %, total {:.1} %", r.learned, r.unlearned, r.total))
    };
    let encoded = rates(encodings.iter().map(|e| e.reconstruct(synergies)).collect())?;
    let filtered = rates((0..signals.len()).map(|i| signals.get(i).to_vec()).collect())?;
    Ok(format!(
        "success of the words the encodings write: {encoded}\n  (the filtered demonstrations: {filtered})\n  \
         (the best non-negative activity through these synergies: learned {:.1} %, unlearned {:.1} %, total {:.1} %; \
         floor of the training loss {:.4} cm^2)\n",
        best.learned, best.unlearned, best.total, best.position_floor
    ))
}

/// Which restart was kept, and every restart's figures (the position error in cm^2).
pub fn restarts_text(m: &SynergyMetadata) -> String {
    let each: Vec<String> = m
        .restarts
        .iter()
        .map(|r| format!("seed {} {:.3} (R2 {:.3})", r.seed, 1e4 * r.position_error, r.r2_grand_mean))
        .collect();
    format!(
        "kept seed {} of {} restart(s), the lowest position error of the written learned words (cm^2): {}\n",
        m.seed,
        m.restarts.len(),
        each.join(", ")
    )
}

/// One line per synergy: how often the fit uses it and whether it left its start.
pub fn usage_text(usage: &[SynergyUseJson]) -> String {
    usage
        .iter()
        .enumerate()
        .map(|(i, u)| {
            format!(
                "synergy {}: {} activations, {:.1} % of the reconstruction energy, cosine to its random start {:.3}\n",
                i + 1,
                u.events,
                100.0 * u.share,
                u.cosine_to_start
            )
        })
        .collect()
}

pub fn table3_text(t: &Table3) -> String {
    format!(
        "Table 3, N={} K={}: R2 per pattern (trials pooled), mean +- sd over patterns\n\
         {:<28} {:>18} {:>18}\n\
         {:<28} {:>9.3} +- {:<6.4} {:>9.3} +- {:<6.4}\n\
         {:<28} {:>9.3} +- {:<6.4} {:>9.3} +- {:<6.4}\n",
        t.n,
        t.k,
        "",
        "learned",
        "unlearned",
        "paper eq. 17 (per-demo mean)",
        t.learned_paper.mean,
        t.learned_paper.sd,
        t.unlearned_paper.mean,
        t.unlearned_paper.sd,
        "grand mean (implementation)",
        t.learned_grand_mean.mean,
        t.learned_grand_mean.sd,
        t.unlearned_grand_mean.mean,
        t.unlearned_grand_mean.sd,
    )
}

/// The success of generated words by both readings of the rule, and per pattern length
/// where the corpus's patterns differ in length.
pub fn success_text(outcomes: &[Outcome]) -> String {
    let mut t = String::new();
    for (name, rule) in
        [("at least one of the top two", TopTwoRule::AtLeastOne), ("both of the top two", TopTwoRule::Both)]
    {
        let r = tvsyn_eval::success_rates(outcomes, rule);
        let _ = writeln!(
            t,
            "success ({name}): learned {:.1} % of {}, unlearned {:.1} % of {}, total {:.1} % of {}",
            r.learned,
            r.n_learned,
            r.unlearned,
            r.n_unlearned,
            r.total,
            r.n_learned + r.n_unlearned
        );
    }
    let breakdown = tvsyn_eval::by_length(outcomes);
    if breakdown.lengths.iter().any(|r| r.symbols != breakdown.lengths[0].symbols) {
        for r in &breakdown.lengths {
            let percent = |count: usize| 100.0 * count as f64 / r.words.max(1) as f64;
            let _ = writeln!(
t,                 "patterns of {} symbols, {}: {} words, success {:.1} %, best match its own pattern {:.1} % (the paper's comparison), {:.1} % (the whole word)",
                r.symbols,
                r.split,
                r.words,
                percent(r.successes),
                percent(r.best_own),
                percent(r.best_own_held)
            );
        }
        for (split, paper, whole) in [
            ("learned", &breakdown.learned, &breakdown.learned_held),
            ("unlearned", &breakdown.unlearned, &breakdown.unlearned_held),
        ] {
            let _ = writeln!(
t,                 "{split} misses: {} ({} of them a prefix, {} a suffix of the commanded pattern) by the paper's comparison, {} ({}, {}) over the whole word",
                paper.misses, paper.prefix, paper.suffix, whole.misses, whole.prefix, whole.suffix
            );
        }
    }
    t
}

/// The robot experiment of one policy: its success, its stops and its speed.
pub fn robot_text(result: &RobotResult, trials: u64) -> String {
    let r = &result.rates;
    let mut t = format!(
        "robot: learned {:.1} % of {}, unlearned {:.1} % of {}, total {:.1} %; {} of {trials} trials stopped; {:.0} x real time\n",
        r.learned, r.n_learned, r.unlearned, r.n_unlearned, r.total, result.stopped, result.real_time_factor
    );
    for s in &result.stops {
        let _ = writeln!(t, "  stopped: {s}");
    }
    t
}

/// A trained policy: its model, its training, its card and its safety defaults.
pub fn policy_text(policy: &LoadedPolicy) -> String {
    let mut t = String::new();
    let (config, train) = (&policy.model.config, &policy.train);
    let _ = writeln!(
        t,
        "model: {:?}, {} x {} LSTM, {} parameters{}",
        config.kind,
        config.layers,
        config.hidden,
        policy.model.parameter_count(),
        if config.kind == ModelKind::Proposed {
            format!(", softplus offset {}, activity penalty alpha {}", config.offset, config.alpha)
        } else {
            String::new()
        }
    );
    let _ = writeln!(
        t,
        "training: {} of {} epochs, batch {}, lr {}{}, seed {}{}",
        policy.state.epochs_done,
        train.epochs,
        train.batch,
        train.lr,
        train.lr_final.map_or(String::new(), |l| format!(" falling to {l}")),
        train.seed,
        policy.state.kept.map_or(String::new(), |k| format!("; weights of epoch {} (loss {:.4e})", k.epoch, k.loss))
    );
    let _ = writeln!(t, "{}", policy.card.describe());
    let limits = policy.card.safety_limits();
    let _ = writeln!(
t,                 "safety defaults: workspace {}; speed {:.4} {u}/s, acceleration {:.4} {u}/s^2, following error {:.4} {u}; oscillation over {} reversals in {} s",
        limits
            .channels
            .iter()
            .enumerate()
            .map(|(i, c)| format!("{c} [{:.4}, {:.4}]", limits.workspace.lower[i], limits.workspace.upper[i]))
            .collect::<Vec<_>>()
            .join(", "),
        limits.max_speed,
        limits.max_acceleration,
        limits.max_following_error,
        limits.oscillation.max_reversals,
        limits.oscillation.window,
        u = limits.units
    );
    t
}

fn row(name: &str, m: &Spread, scale: f64, unit: &str) -> String {
    format!(
        "{name:<24} {:>9.2} {:>9.2} {:>9.2} {:>9.2}  {unit}\n",
        m.mean_sd.mean * scale,
        m.mean_sd.sd * scale,
        m.min * scale,
        m.max * scale
    )
}

/// The human-readable form of [`CorpusStats`], with the paper's figures beside ours for a
/// corpus of the paper's words.
pub fn stats_table(s: &CorpusStats, paper_words: bool) -> String {
    let paper = |figure: &str| if paper_words { format!(" (paper: {figure})") } else { String::new() };
    let mut t = format!(
        "{} demonstrations of {} patterns ({} learned, {} unlearned), {} Hz\n\n",
        s.demos, s.patterns, s.learned, s.unlearned, s.sample_hz
    );
    t += &format!("{:<24} {:>9} {:>9} {:>9} {:>9}\n", "", "mean", "sd", "min", "max");
    t += &row("duration", &s.duration_s, 1.0, &format!("s  {}", paper("9.57 +- 1.69")));
    t += &row("samples", &s.samples, 1.0, "");
    let channels: Vec<&str> = s.extents.iter().map(|e| e.channel.as_str()).collect();
    if channels == tvsyn_demos::PLANAR {
        t += &row("word width", &s.extents[0].extent, 100.0, &format!("cm {}", paper("10-15")));
        t += &row("word height", &s.extents[1].extent, 100.0, "cm  (ascender to descender)");
        t += &row("peak pen speed", &s.peak_speed_m_s, 1000.0, "mm/s");
    } else {
        // Channels of unknown units: the values as they are.
        for e in &s.extents {
            t += &row(&format!("extent of {}", e.channel), &e.extent, 1.0, "");
        }
        t += &row("peak speed", &s.peak_speed_m_s, 1.0, "per s");
    }
    t += &format!(
        "\ntrial-to-trial rms distance {:.1} mm within a pattern, {:.1} mm between patterns\n",
        s.rms_same_pattern_m * 1000.0,
        s.rms_other_pattern_m * 1000.0
    );
    t += "\nreadability by the success rule (top 2 of all demos by start-aligned truncated MSE)\n";
    t += &format!("{:<40} {:>14} {:>8}\n", "", "at least one", "both");
    t += &format!(
        "{:<40} {:>13.1}% {:>7.1}%\n",
        "ceiling: pattern mean from each start",
        s.ceiling.at_least_one * 100.0,
        s.ceiling.both * 100.0
    );
    t += &format!(
        "{:<40} {:>13.1}% {:>7.1}%\n",
        "leave-one-out: each demo vs the others",
        s.leave_one_out.at_least_one * 100.0,
        s.leave_one_out.both * 100.0
    );
    t
}
