//! `report.json` and `report.md`: Tables 3 and 4 beside the paper's, the schedules,
//! the time, the confusions and a reading that states an ordering only where every seed
//! shows it.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::{SystemTime, UNIX_EPOCH};

use tvsyn_demos::files::mcap_corpus;
use tvsyn_demos::similarity::{corpus_chance_level, TopTwoRule};
use tvsyn_demos::{Corpus, Pattern};
use tvsyn_figures::{self as figures, CorpusFigure, ProgressFigure};
use tvsyn_files::write_json;
use tvsyn_run::paper::{PaperMeanSd, PaperSuccess, PaperTables};
use tvsyn_run::report::{
    over_seeds, DemosJson, Evaluation, LengthBreakdown, Misses, OverSeeds, Report, SuccessRates, Table4Entry,
    Table4Json,
};
use tvsyn_run::report::{Invocation, Made};
use tvsyn_run::{
    paper_schedule, MeanSd, ModelConfig, ModelKey, ModelKind, Padding, ProposedTargets, SynergySet, TABLE4,
};

use crate::arm::RobotConfig;
use crate::claim::read_stage;
use crate::training::{Run, Threads};
use crate::{Cancel, Error, Prepared, Progress, Result};

fn fmt_paper(v: Option<f64>) -> String {
    v.map_or("-".to_string(), |v| format!("{v:.1}"))
}

/// A rate over seeds: "mean +- sd (seed 0, seed 1, ...)", or the one value.
fn over_seeds_text(e: &OverSeeds, rate: fn(&SuccessRates) -> f64, mean: f64, sd: f64) -> String {
    if e.seeds <= 1 {
        return format!("{mean:.1}");
    }
    let each: Vec<String> = e.per_seed.iter().map(|r| format!("{:.1}", rate(r))).collect();
    format!("{mean:.1} +- {sd:.1} ({})", each.join(", "))
}

/// Learned, unlearned and total, each ours then, for the paper's task (`paper` is
/// `Some`), the paper's: three or six cells of a table row.
fn rates_beside_paper(e: &OverSeeds, paper: Option<Option<&PaperSuccess>>) -> String {
    let ours = [
        over_seeds_text(e, |r| r.learned, e.learned, e.sd_learned),
        over_seeds_text(e, |r| r.unlearned, e.unlearned, e.sd_unlearned),
        over_seeds_text(e, |r| r.total, e.total, e.sd_total),
    ];
    let Some(theirs) = paper else { return ours.join(" | ") };
    let theirs = [theirs.map(|t| t.learned), theirs.map(|t| t.unlearned), theirs.map(|t| t.total)];
    ours.iter().zip(theirs).flat_map(|(o, t)| [o.clone(), fmt_paper(t)]).collect::<Vec<_>>().join(" | ")
}

/// A table's header and rule: `first`, then each of `rates` as "(ours)" and, for the
/// paper's task, "(paper)", then `last`.
fn header(first: &str, rates: &[&str], last: &[&str], paper: bool) -> String {
    let mut cells = vec![first.to_string()];
    for r in rates {
        cells.push(if paper { format!("{r} (ours)") } else { r.to_string() });
        if paper {
            cells.push(format!("{r} (paper)"));
        }
    }
    cells.extend(last.iter().map(|c| c.to_string()));
    format!("| {} |\n|{}\n", cells.join(" | "), "---|".repeat(cells.len()))
}

/// The models the report holds (an experiment may name fewer than Table 4's five, or
/// others), Table 4's in its order first.
fn models_in(report: &Report) -> Vec<ModelKey> {
    let mut models: Vec<ModelKey> = report.table4.autoregressive.keys().filter_map(|k| k.parse().ok()).collect();
    models.sort_by_key(|m| m.rank());
    models
}

/// Tables 3 and 4, ours beside the paper's (for the paper's task).
pub fn tables_markdown(report: &Report) -> String {
    // The paper's numbers beside ours only where the task is the paper's.
    let paper = report.paper_task.then(PaperTables::get);
    let mut s = String::new();
    s += "### Table 3: R2 of the reconstruction (eq. 17), mean +- sd over patterns\n\n";
    let extraction = [
        "update",
        "kept seed (of restarts)",
        "iterations",
        "synergies used",
        "best activity writes: learned / unlearned %, loss floor (cm^2)",
        "seconds",
    ];
    s += &header("N, K", &["learned", "unlearned"], &extraction, report.paper_task);
    for set in models_in(report).iter().filter_map(|m| m.synergies()) {
        let (n, k, key) = (set.n, set.k, set.to_string());
        let Some(ours) = report.table3.get(&key) else { continue };
        let theirs = paper.as_ref().and_then(|p| p.table3_r2.get(&key));
        // Ours, then the paper's where the task is the paper's.
        let cell = |ours: &MeanSd, theirs: Option<&PaperMeanSd>| {
            let ours = format!("{:.3} +- {:.3}", ours.mean, ours.sd);
            match (report.paper_task, theirs) {
                (false, _) => ours,
                (true, Some(t)) => format!("{ours} | {:.3} +- {:.3}", t.0, t.1),
                (true, None) => format!("{ours} | -"),
            }
        };
        s += &format!(
            "| {n}, {k} | {} | {} | {} | {} ({}) | {} | {} of {n} | {} | {:.1} |\n",
            cell(&ours.learned, theirs.map(|t| &t.learned)),
            cell(&ours.unlearned, theirs.map(|t| &t.unlearned)),
            ours.algorithm,
            ours.seed,
            ours.restarts,
            ours.iterations,
            ours.used,
            ours.best_activity
                .as_ref()
                .map_or("-".to_string(), |b| format!("{:.1} / {:.1}, {:.4}", b.learned, b.unlearned, b.position_floor)),
            ours.seconds
        );
    }
    let seeds = report.table4.autoregressive.values().map(|e| e.rates.seeds).max().unwrap_or(1);
    let per_seed =
        if seeds > 1 { format!(": mean +- sd over {seeds} seeds (each seed's value)") } else { String::new() };
    s += &format!("\n### Table 4 (autoregressive): success %{per_seed}; at least one of the two nearest demonstrations has the commanded pattern\n\n");
    let rates = ["learned", "unlearned", "total"];
    s += &header("model", &rates, &["both-rule total"], report.paper_task);
    for model in models_in(report) {
        let key = model.to_string();
        let (e, both) = (&report.table4.autoregressive[&key].rates, &report.table4.autoregressive[&key].both_rule);
        let theirs = paper.as_ref().map(|p| p.table4_success_percent.autoregressive.get(&key));
        s += &format!(
            "| {} | {} | {} |\n",
            key,
            rates_beside_paper(e, theirs),
            over_seeds_text(both, |r| r.total, both.total, both.sd_total),
        );
    }
    for skipped in &report.skipped_models {
        s += &format!("\n{} was not trained: {}\n", skipped.model, skipped.reason);
    }
    if let Some(why) = &report.table4.robot_skipped {
        return s + &format!("\n### Table 4 (robot, simulated arm): not run\n\n{why}\n");
    }
    s += &format!("\n### Table 4 (robot, simulated arm): success %{per_seed}; one trial per pattern and seed\n\n");
    s += &header("model", &rates, &["stopped"], report.paper_task);
    for model in models_in(report) {
        let key = &model.to_string();
        let Some(entry) = report.table4.robot.get(key) else { continue };
        let (e, stopped) = (&entry.rates, entry.stopped);
        let theirs = paper.as_ref().map(|p| p.table4_success_percent.robot.get(key));
        s += &format!(
            "| {key} | {} | {} of {} |\n",
            rates_beside_paper(e, theirs),
            stopped,
            (e.n_learned + e.n_unlearned) * e.seeds,
        );
    }
    s
}

/// `report.md`: the header, the tables, schedules, deviations and times, the seed-0
/// confusions (`confusions`: each model's counts[commanded][nearest], in the order of
/// `patterns`), the figures in the folder (`figures`: their file names) and the reading.
fn report_markdown(
    report: &Report,
    patterns: &[Pattern],
    confusions: &[(&str, &[Vec<usize>])],
    figures: &[String],
) -> String {
    let mut s = format!(
        "# tvsyn {}: profile {}\n\n{} demonstrations from `{}`; chance level of the success rule {:.1} %.\n\n",
        if report.paper_task { "reproduce-paper" } else { "experiment" },
        report.profile,
        report.demos.count,
        report.demos.source,
        report.chance_percent,
    );
    s += &made_markdown(report);
    s += &tables_markdown(report);
    if let Some(e) = report.table4.autoregressive.values().next() {
        s += &format!(
            "\nAutoregressive: {} learned and {} unlearned trajectories per seed (one from each demonstration's start); the arm: one trial per pattern. With several seeds, ours is the mean +- sd (sample) over seeds, each seed's value in brackets.\n",
            e.rates.n_learned, e.rates.n_unlearned
        );
    }
    s += &schedules_markdown(report);
    s += &deviations_markdown(report);
    s += "\n### Time (compute seconds per stage)\n\n";
    for (stage, secs) in report.seconds.iter().filter(|(stage, _)| *stage != WALL_THIS_INVOCATION) {
        s += &format!("- {stage}: {secs:.0} s\n");
    }
    if let Some(made) = &report.made {
        s += &format!(
            "\nWall time of the run: {:.0} s over {} invocation{} (this one {:.0} s).\n",
            made.wall_seconds(),
            made.invocations.len(),
            if made.invocations.len() == 1 { "" } else { "s" },
            made.invocations.last().map_or(0.0, |i| i.wall_seconds)
        );
    } else if let Some(wall) = report.seconds.get(WALL_THIS_INVOCATION) {
        s += &format!("- wall time of the invocation that made the report: {wall:.0} s\n");
    }
    s += &lengths_markdown(report);
    s += "\n### Confusion (seed 0): commanded pattern -> best-matching pattern, misses only\n\n";
    for (model, confusion) in confusions {
        let misses: Vec<String> = confusion
            .iter()
            .enumerate()
            .flat_map(|(c, row)| {
                row.iter()
                    .enumerate()
                    .filter(move |(n, &count)| *n != c && count > 0)
                    .map(move |(n, count)| format!("{}->{} x{count}", patterns[c], patterns[n]))
            })
            .collect();
        s += &format!("- {model}: {}\n", if misses.is_empty() { "none".to_string() } else { misses.join(", ") });
    }
    if !figures.is_empty() {
        let named: Vec<String> = figures.iter().map(|f| format!("`figures/{f}`")).collect();
        s += &format!(
            "\nFigures (each also as SVG): {} (Fig. 4: the demonstrations; 8: the synergies; 9: the autoregressive words; 10: distance over time; 11 and 12: the arm's traces and ink).\n",
            named.join(", ")
        );
    }
    s += "\n### Reading\n\n";
    s += &reading(report);
    s
}

/// The key of `seconds` that holds the invocation's wall time (kept in reports for the
/// tools that read them; the header's invocations supersede it).
const WALL_THIS_INVOCATION: &str = "wall_this_invocation";

/// The header: which build made the report, when, on what (absent before it was kept).
fn made_markdown(report: &Report) -> String {
    let Some(made) = &report.made else { return format!("Made on: {}.\n\n", report.cpu) };
    let threads = match made.threads_per_training {
        Some(t) => format!("{t} thread{} each", if t == 1 { "" } else { "s" }),
        None => "the cores shared among those running".to_string(),
    };
    format!(
        "| made | |\n|---|---|\n| commit | `{}` |\n| build | {} |\n| date | {} |\n| CPU | {} |\n| cores | {} |\n| trainings side by side | {} ({threads}) |\n| wall time of the run | {:.0} s |\n\n",
        made.commit,
        made.build,
        made.date,
        report.cpu,
        made.cores,
        made.trainings_side_by_side,
        made.wall_seconds()
    )
}

/// The schedules and model sizes, each beside Table 2's.
fn schedules_markdown(report: &Report) -> String {
    let mut s = format!(
        "\n### Schedules (Table 2's values in brackets)\n\nThe proposed models were trained on {}; the baselines on the demonstrations.\n\n| model | epochs | batch | lr | alpha | LSTM | weights evaluated | parameters |\n|---|---|---|---|---|---|---|---|\n",
        match report.proposed_targets {
            ProposedTargets::Demonstrations => "the learned demonstrations (the paper's)",
            ProposedTargets::Reachable =>
                "reachable targets: the learned demonstrations projected onto what each one's synergies write (`--proposed-targets reachable`)",
        }
    );
    for model in models_in(report) {
        let key = model.to_string();
        let (c, paper) = (&report.schedules[&key], paper_schedule(model.kind()));
        let config = report.model_configs.get(&key);
        let alpha = match (config, paper.alpha) {
            (Some(c), Some(p)) => format!("{} ({p})", c.alpha),
            (Some(c), None) if c.alpha != 0.0 => format!("{} (-)", c.alpha),
            _ => "-".to_string(),
        };
        let lstm = config.map_or("-".to_string(), |c| {
            format!("{} x {} ({} x {})", c.layers, c.hidden, paper.lstm_layers, paper.lstm_units)
        });
        let kept = match c.keep_lowest_every {
            Some(every) => format!("lowest loss, measured every {} (the last)", epochs(every)),
            None => "the last epoch's (the last)".to_string(),
        };
        s += &format!(
            "| {key} | {} ({}) | {} ({}) | {} ({}) | {alpha} | {lstm} | {kept} | {} |\n",
            c.epochs, paper.epochs, c.batch, paper.batch, c.lr, paper.lr, report.parameters[&key]
        );
    }
    s
}

/// "1 epoch", "10 epochs".
fn epochs(n: usize) -> String {
    format!("{n} epoch{}", if n == 1 { "" } else { "s" })
}

/// "Deviations from the paper": every setting of the run that is not Table 2's or the
/// paper's, from the configuration the report holds, each with why (docs/method.md).
fn deviations_markdown(report: &Report) -> String {
    let mut found: Vec<(String, Vec<String>)> = Vec::new();
    let mut note = |text: String, model: &str| match found.iter_mut().find(|(t, _)| *t == text) {
        Some((_, models)) => models.push(model.to_string()),
        None => found.push((text, vec![model.to_string()])),
    };
    for model in models_in(report) {
        let key = model.to_string();
        let (c, paper) = (&report.schedules[&key], paper_schedule(model.kind()));
        if c.epochs != paper.epochs {
            note(format!("{} epochs, not {}: Table 2's schedule takes days on a CPU", c.epochs, paper.epochs), &key);
        }
        if c.batch != paper.batch {
            note(format!("batches of {}, not {}", c.batch, paper.batch), &key);
        }
        if c.lr != paper.lr {
            note(
                format!(
                    "learning rate {}, not {}: the paper's rate learns too little in a short schedule",
                    c.lr, paper.lr
                ),
                &key,
            );
        }
        if let Some(every) = c.keep_lowest_every {
            note(format!("the weights evaluated are those of lowest training loss, measured every {}, not the last epoch's: Adam at a constant rate spikes now and then, and a run that ends in a spike writes far worse", epochs(every)), &key);
        }
        if let Some(lr_final) = c.lr_final {
            note(format!("the learning rate falls to {lr_final} along a half cosine; the paper's is constant"), &key);
        }
        if c.mask_padding {
            note("the padding is left out of the loss; the paper's loss covers it".to_string(), &key);
        }
        if c.padding != Padding::Longest {
            note("batches padded to their own longest sequence, not the training set's".to_string(), &key);
        }
        let Some(config) = report.model_configs.get(&key) else { continue };
        let set = model.synergies().unwrap_or(SynergySet { n: 0, k: 0 });
        let theirs = ModelConfig { task: config.task, m: config.m, ..ModelConfig::paper(model.kind(), set.n, set.k) };
        if config.alpha != theirs.alpha {
            note(format!("activity penalty alpha = {}, not {}: its weight depends on the position unit, which the paper leaves unstated", config.alpha, theirs.alpha), &key);
        }
        if (config.layers, config.hidden) != (theirs.layers, theirs.hidden) {
            note(
                format!("an LSTM of {} x {}, not {} x {}", config.layers, config.hidden, theirs.layers, theirs.hidden),
                &key,
            );
        }
        if (config.offset, config.learnable_state, config.position_scale)
            != (theirs.offset, theirs.learnable_state, theirs.position_scale)
        {
            note(
                format!(
                    "output offset {}, learnable state {}, position scale {} (the paper's: {}, {}, {})",
                    config.offset,
                    config.learnable_state,
                    config.position_scale,
                    theirs.offset,
                    theirs.learnable_state,
                    theirs.position_scale
                ),
                &key,
            );
        }
    }
    let mut s = String::from("\n### Deviations from the paper\n\n");
    if report.paper_task {
        s += "- The demonstrations are synthetic words of the paper's vocabulary: the paper's recordings were never published.\n";
    }
    if report.proposed_targets == ProposedTargets::Reachable {
        s += "- The proposed models learn reachable targets, not the demonstrations: the words the best non-negative activity through their own synergies writes, the nearest the fixed decoder can reach; on the demonstrations themselves the short schedules write fewer learned words.\n";
    }
    if !report.table4.robot.is_empty() {
        s += "- The arm is simulated (a 5-joint series-elastic arm with pen friction), not the paper's robot.\n";
    }
    let all = models_in(report).len();
    for (text, models) in &found {
        let whom = if models.len() == all && all > 1 { "every model".to_string() } else { models.join(", ") };
        s += &format!("- {whom}: {text}.\n");
    }
    s + "\nEach is explained in docs/method.md.\n"
}

/// "mean +- sd (each seed)" of percentages, or the one value.
fn percent_over_seeds(values: &[f64]) -> String {
    let n = values.len();
    let mean = values.iter().sum::<f64>() / n.max(1) as f64;
    if n <= 1 {
        return format!("{mean:.1}");
    }
    let sd = (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt();
    let each: Vec<String> = values.iter().map(|v| format!("{v:.1}")).collect();
    format!("{mean:.1} +- {sd:.1} ({})", each.join(", "))
}

/// The section of a corpus whose patterns differ in length: per model and commanded
/// length, the rule's success and how often the best match is the commanded pattern under
/// the paper's comparison and over the whole word; then the misses whose best match is a
/// prefix or a suffix of the commanded pattern. Empty for a corpus of one length.
fn lengths_markdown(report: &Report) -> String {
    let with_lengths: Vec<(&String, &Table4Entry)> =
        report.table4.autoregressive.iter().filter(|(_, e)| !e.lengths.is_empty()).collect();
    if with_lengths.is_empty() {
        return String::new();
    }
    let mut s = String::from(
        "\n### Words of different lengths\n\nPer commanded length (symbols), mean +- sd over seeds: the rule's success; how often the best-matching demonstration has the commanded pattern under the paper's comparison (truncated to the shorter path) and over the whole word (the shorter path held at its end, `held_end_mse`): a word that stops early best matches its prefix there too, a comparison's preference for the shorter reference does not.\n\n| model | symbols | split | words | success % | best match own % (paper's comparison) | best match own % (whole word) |\n|---|---|---|---|---|---|---|\n",
    );
    for (model, entry) in &with_lengths {
        for row in &entry.lengths[0].lengths {
            let rows: Vec<_> = entry
                .lengths
                .iter()
                .filter_map(|b| b.lengths.iter().find(|r| r.symbols == row.symbols && r.split == row.split))
                .collect();
            let percent = |count: fn(&tvsyn_eval::LengthCounts) -> usize| {
                let values: Vec<f64> = rows.iter().map(|r| 100.0 * count(r) as f64 / r.words.max(1) as f64).collect();
                percent_over_seeds(&values)
            };
            s += &format!(
                "| {model} | {} | {} | {} | {} | {} | {} |\n",
                row.symbols,
                row.split,
                row.words,
                percent(|r| r.successes),
                percent(|r| r.best_own),
                percent(|r| r.best_own_held)
            );
        }
    }
    s += "\nFig. 10 (seed 0, in figures/): each word's distance travelled over time over its demonstrations', with where its prefixes end.\n";
    s += "\nMisses (the best match is not the commanded pattern), summed over seeds (each seed's in brackets): how many best match a proper prefix or suffix of the commanded pattern.\n\n| model | split | comparison | misses | prefix | suffix |\n|---|---|---|---|---|---|\n";
    for (model, entry) in &with_lengths {
        type Pick = fn(&LengthBreakdown) -> &Misses;
        let kinds: [(&str, &str, Pick); 4] = [
            ("learned", "paper's", |b| &b.learned),
            ("learned", "whole word", |b| &b.learned_held),
            ("unlearned", "paper's", |b| &b.unlearned),
            ("unlearned", "whole word", |b| &b.unlearned_held),
        ];
        for (split, comparison, misses) in kinds {
            let count = |field: fn(&Misses) -> usize| {
                let each: Vec<usize> = entry.lengths.iter().map(|b| field(misses(b))).collect();
                let total: usize = each.iter().sum();
                if each.len() > 1 {
                    format!("{total} ({})", each.iter().map(usize::to_string).collect::<Vec<_>>().join(", "))
                } else {
                    total.to_string()
                }
            };
            s += &format!(
                "| {model} | {split} | {comparison} | {} | {} | {} |\n",
                count(|m| m.misses),
                count(|m| m.prefix),
                count(|m| m.suffix)
            );
        }
    }
    s
}

/// In how many seeds `holds(seed)` is true, as "every seed", "k of n seeds" or "no seed".
fn in_seeds(seeds: usize, holds: impl Fn(usize) -> bool) -> (bool, String) {
    let k = (0..seeds).filter(|&i| holds(i)).count();
    let text = match k {
        k if k == seeds && seeds == 1 => "the one seed".to_string(),
        k if k == seeds => "every seed".to_string(),
        0 => "no seed".to_string(),
        k => format!("{k} of {seeds} seeds"),
    };
    (k == seeds, text)
}

/// A short reading of how ours compares with the paper, from the numbers themselves: an
/// ordering is stated only when every seed shows it.
fn reading(report: &Report) -> String {
    let t4 = &report.table4.autoregressive;
    let rates = |key: &str| &t4[key].rates;
    let models = models_in(report);
    let proposed: Vec<String> =
        models.iter().filter(|m| m.kind() == ModelKind::Proposed).map(ModelKey::to_string).collect();
    let baselines: Vec<String> =
        models.iter().filter(|m| m.kind() != ModelKind::Proposed).map(ModelKey::to_string).collect();
    let seeds = models.iter().map(|m| rates(&m.to_string()).per_seed.len()).min().unwrap_or(0);
    let total = |key: &str, seed: usize| rates(key).per_seed[seed].total;
    let mut s = String::new();
    let paper = |text: &str| if report.paper_task { format!(" ({text})") } else { String::new() };
    // Beside the paper's figure, only the proposed models the paper has.
    let compared: Vec<&String> =
        proposed.iter().filter(|m| !report.paper_task || TABLE4.iter().any(|p| p.to_string() == **m)).collect();
    if !compared.is_empty() {
        let min_learned = compared.iter().map(|m| rates(m).learned).fold(f64::INFINITY, f64::min);
        s += &format!(
            "- Learned patterns{}: the lowest {}proposed model's mean here is {min_learned:.1} %.\n",
            paper("the paper: 100 % for every proposed model"),
            if compared.len() < proposed.len() { "of Table 4's " } else { "" }
        );
    }
    let than = match baselines.len() {
        2 => "both baselines".to_string(),
        _ => baselines.join(" and "),
    };
    for m in proposed.iter().filter(|_| !baselines.is_empty()) {
        let best_baseline = |i: usize| baselines.iter().map(|b| total(b, i)).fold(f64::NEG_INFINITY, f64::max);
        let (_, text) = in_seeds(seeds, |i| total(m, i) > best_baseline(i));
        s += &format!("- {m} writes more words in total than {than} in {text}.\n");
    }
    let (baseline_a, baseline_b) = (ModelKey::BaselineA.to_string(), ModelKey::BaselineB.to_string());
    if baselines.contains(&baseline_a) && models.len() > 1 {
        let (_, a_worst) = in_seeds(seeds, |i| {
            models
                .iter()
                .filter(|m| **m != ModelKey::BaselineA)
                .all(|m| total(&m.to_string(), i) > total(&baseline_a, i))
        });
        s += &format!("- Baseline-A is the worst model in {a_worst}.\n");
    }
    let robot = &report.table4.robot;
    if let Some(b) = robot.get(&baseline_b) {
        let (_, drops) =
            in_seeds(seeds.min(b.rates.per_seed.len()), |i| b.rates.per_seed[i].total < total(&baseline_b, i));
        s += &format!(
            "- Baseline-B on the simulated arm: {:.1} % against {:.1} % autoregressive{}; lower on the arm in {drops}.\n",
            b.rates.total,
            rates(&baseline_b).total,
            paper("the paper: 65.4 -> 11.1 %")
        );
    }
    for m in &proposed {
        if let Some(r) = robot.get(m) {
            s += &format!(
                "- {m} on the arm: {:.1} % total against {:.1} % autoregressive.\n",
                r.rates.total,
                rates(m).total
            );
        }
    }
    if seeds < 3 {
        s += "- Fewer than 3 seeds: one seed of a short schedule moves by 20-40 points with the seed or the rounding of a sum; these numbers carry no claim.\n";
    }
    if report.profile != "paper" {
        s += "- This profile trains for far fewer epochs than Table 2's 100 000 (see the schedules above and docs/reproduce.md, \"Profiles\"): its numbers say how far a short schedule gets, not what the method reaches.\n";
    }
    if report.paper_task {
        s += "- Table 3: our synergies come from the synthetic corpus (the paper's recordings were never published); docs/notes/2026-12-22-synergy-studies.md compares the updates.\n";
    }
    s
}

/// One model's autoregressive row over its seeds, and its seed 0's confusion.
struct ModelRows {
    entry: Table4Entry,
    confusion: Option<Vec<Vec<usize>>>,
    parameters: usize,
    training_seconds: f64,
    evaluation_seconds: f64,
}

impl Prepared {
    /// The evaluations over seeds, the robot stage, and the report: `report.json`,
    /// `report.md` and the figures in the run folder. Every training must be done.
    /// `threads`: how this invocation trained (for the report's header).
    pub fn report(&self, threads: &Threads, progress: &dyn Progress, cancel: Cancel) -> Result<Report> {
        let mut seconds = BTreeMap::new();
        seconds.insert("synergies".to_string(), self.synergy_seconds);
        let (mut autoregressive, mut parameters, mut confusions) = (BTreeMap::new(), BTreeMap::new(), Vec::new());
        let (mut training_seconds, mut evaluation_seconds) = (0.0, 0.0);
        for &model in &self.models {
            let rows = self.model_rows(model)?;
            training_seconds += rows.training_seconds;
            evaluation_seconds += rows.evaluation_seconds;
            parameters.insert(model.to_string(), rows.parameters);
            confusions.extend(rows.confusion.map(|c| (model.to_string(), c)));
            autoregressive.insert(model.to_string(), rows.entry);
        }
        seconds.insert("training".to_string(), training_seconds);
        seconds.insert("evaluation".to_string(), evaluation_seconds);
        let corpus = &self.corpus;
        let robot_skipped = (!corpus.is_planar()).then(|| {
            let channels = corpus.channels().join(",");
            format!(
                "The simulated arm writes pen paths (channels x,y); this corpus's positions have channels {channels}."
            )
        });
        let (robot, robot_seconds) = match &robot_skipped {
            Some(why) => {
                progress.message(&format!("robot stage skipped: {why}"));
                (BTreeMap::new(), 0.0)
            }
            None => self.robot_stage(&RobotConfig::of_profile(self.profile), progress, cancel)?,
        };
        seconds.insert("robot".to_string(), robot_seconds);
        self.write_figures()?;
        let wall = self.started.elapsed().as_secs_f64();
        seconds.insert(WALL_THIS_INVOCATION.to_string(), wall);
        let date = utc_date(SystemTime::now());
        let mut invocations = self.folder.read_invocations();
        invocations.push(Invocation { ended: date.clone(), wall_seconds: wall });
        write_json(&self.folder.invocations(), &invocations)?;
        let made = Made {
            commit: env!("TVSYN_COMMIT").to_string(),
            build: env!("TVSYN_BUILD").to_string(),
            date,
            cores: threads.cores,
            trainings_side_by_side: threads.jobs,
            threads_per_training: threads.per_training,
            invocations,
        };
        let model_configs = self.runs.iter().map(|r| (r.model.to_string(), r.config.clone())).collect();
        let report = Report {
            profile: self.profile.name().to_string(),
            cpu: cpu_model(),
            demos: DemosJson { source: self.source.clone(), count: corpus.len() },
            table3: self.table3.clone(),
            table4: Table4Json { autoregressive, robot, robot_skipped },
            parameters,
            seconds,
            chance_percent: 100.0 * corpus_chance_level(corpus, TopTwoRule::AtLeastOne),
            schedules: self.schedules.clone(),
            proposed_targets: self.targets,
            paper_task: self.paper_task,
            skipped_models: self.skipped_models.clone(),
            model_configs,
            made: Some(made),
        };
        write_json(&self.folder.report_json(), &report)?;
        let figures = figure_names(&self.folder.figures())?;
        let confusions: Vec<(&str, &[Vec<usize>])> =
            confusions.iter().map(|(k, c)| (k.as_str(), c.as_slice())).collect();
        let markdown = report_markdown(&report, &corpus.pattern_set(), &confusions, &figures);
        tvsyn_files::write_bytes(&self.folder.report_md(), markdown.as_bytes())?;
        Ok(report)
    }

    /// A model's evaluations over its seeds.
    fn model_rows(&self, model: ModelKey) -> Result<ModelRows> {
        let (mut at_least_one, mut both, mut losses, mut kept, mut lengths) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let (mut confusion, mut parameters, mut training_seconds, mut evaluation_seconds) = (None, 0, 0.0, 0.0);
        for run in self.runs.iter().filter(|r| r.model == model) {
            let missing = || Error::MissingEvaluation { folder: run.dir.dir().to_path_buf(), model: model.to_string() };
            let record = read_stage::<Evaluation>(&run.dir.stage(), &run.hash).ok_or_else(missing)?;
            let result = record.result;
            at_least_one.push(result.at_least_one);
            both.push(result.both);
            losses.push(result.final_loss);
            kept.extend(result.kept);
            training_seconds += result.training_seconds;
            evaluation_seconds += record.seconds - result.training_seconds;
            parameters = result.parameters;
            if of_different_lengths(&self.corpus) {
                lengths.push(match result.lengths {
                    Some(l) => l,
                    None => self.score_generated(run)?,
                });
            }
            if run.seed == 0 {
                confusion = Some(result.confusion);
            }
        }
        let entry = Table4Entry {
            rates: over_seeds(&at_least_one),
            both_rule: over_seeds(&both),
            final_loss: losses,
            kept_epoch: kept.iter().map(|k| k.epoch).collect(),
            kept_loss: kept.iter().map(|k| k.loss).collect(),
            lengths,
        };
        Ok(ModelRows { entry, confusion, parameters, training_seconds, evaluation_seconds })
    }

    /// The words per length of a run whose stage record predates them, from its generated words.
    fn score_generated(&self, run: &Run) -> Result<LengthBreakdown> {
        let generated = tvsyn_demos::files::load(&run.dir.generated())?;
        Ok(tvsyn_eval::by_length(&tvsyn_eval::score(&generated, &self.corpus)))
    }

    /// Fig. 4 (the demonstrations), each model's Fig. 9 (its seed 0's words over them) and,
    /// for a corpus of several pattern lengths, Fig. 10 (distance travelled over time).
    fn write_figures(&self) -> Result<()> {
        let dir = self.folder.figures();
        let corpus = &self.corpus;
        let title = "Fig. 4 analogue: the demonstrations".to_string();
        figures::save(&CorpusFigure { corpus, background: None, title }, &dir.join("fig4-demonstrations.png"))?;
        for run in self.runs.iter().filter(|r| r.seed == 0) {
            let generated = mcap_corpus::read_corpus(&run.dir.generated())?;
            let model = run.model;
            let title = format!("Fig. 9 analogue: {model} (colour, autoregressive) over the demonstrations (grey)");
            let figure = CorpusFigure { corpus: &generated, background: Some(corpus), title };
            figures::save(&figure, &dir.join(format!("fig9-{model}.png")))?;
            if of_different_lengths(corpus) {
                let title = format!(
                    "{model}: distance travelled over time (colour) over the demonstrations' (grey); dashed: where its prefixes end"
                );
                let figure = ProgressFigure { corpus: &generated, background: corpus, title };
                figures::save(&figure, &dir.join(format!("fig10-{model}.png")))?;
            }
        }
        Ok(())
    }
}

/// The PNG figures in `dir`, by name (the report names only what is there).
fn figure_names(dir: &Path) -> Result<Vec<String>> {
    let mut names = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(|source| tvsyn_files::Error::Io { path: dir.to_path_buf(), source })? {
        let name = entry
            .map_err(|source| tvsyn_files::Error::Io { path: dir.to_path_buf(), source })?
            .file_name()
            .to_string_lossy()
            .into_owned();
        if name.ends_with(".png") {
            names.push(name);
        }
    }
    // By figure number (fig4 before fig11), then by name.
    let number = |name: &str| name.trim_start_matches("fig").split('-').next().and_then(|n| n.parse::<u32>().ok());
    names.sort_by(|a, b| (number(a), a).cmp(&(number(b), b)));
    Ok(names)
}

/// A time as RFC 3339 UTC to the second ("2026-12-22T06:25:01Z"), from the days since
/// 1970 by the proleptic Gregorian calendar (Hinnant's `civil_from_days`).
fn utc_date(time: SystemTime) -> String {
    let secs = time.duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs());
    let (days, rest) = ((secs / 86_400) as i64, secs % 86_400);
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let day_of_era = z.rem_euclid(146_097);
    let year_of_era = (day_of_era - day_of_era / 1460 + day_of_era / 36_524 - day_of_era / 146_096) / 365;
    let day_of_year = day_of_era - (365 * year_of_era + year_of_era / 4 - year_of_era / 100);
    let mp = (5 * day_of_year + 2) / 153;
    let day = day_of_year - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = year_of_era + era * 400 + i64::from(month <= 2);
    format!("{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}Z", rest / 3600, rest / 60 % 60, rest % 60)
}

/// Whether the corpus's patterns have different numbers of symbols.
fn of_different_lengths(corpus: &Corpus) -> bool {
    let lengths: Vec<usize> = corpus.pattern_set().iter().map(Pattern::len).collect();
    lengths.iter().any(|&l| l != lengths[0])
}

/// The CPU's model name as Linux reports it ("unknown CPU" elsewhere): reports name the
/// machine their figures come from.
pub fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|info| {
            info.lines().find_map(|l| {
                l.strip_prefix("model name").and_then(|r| r.split(':').nth(1)).map(str::trim).map(String::from)
            })
        })
        .unwrap_or_else(|| "unknown CPU".to_string())
}

#[cfg(test)]
mod tests {
    use super::*;
    use tvsyn_run::Profile;

    /// The committed quick report, with the configurations of `profile`'s models and
    /// schedules and the paper's targets where `profile` is the paper's.
    fn report_of(profile: Profile) -> Report {
        let mut report: Report =
            serde_json::from_str(include_str!("../../../docs/results-quick/report.json")).expect("the quick report");
        for model in models_in(&report) {
            let set = model.synergies().unwrap_or(SynergySet { n: 0, k: 0 });
            report.model_configs.insert(model.to_string(), profile.model_config(model.kind(), set.n, set.k));
            report.schedules.insert(model.to_string(), profile.schedule(model.kind()));
        }
        report.proposed_targets = profile.proposed_targets();
        report
    }

    #[test]
    fn dates_are_the_calendars() {
        let at = |secs| utc_date(UNIX_EPOCH + std::time::Duration::from_secs(secs));
        assert_eq!(at(0), "1970-01-01T00:00:00Z");
        assert_eq!(at(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(at(1_798_000_000), "2026-12-23T04:26:40Z");
        assert_eq!(at(4_107_542_399), "2100-02-28T23:59:59Z");
    }

    #[test]
    fn the_deviations_are_the_settings_that_are_not_the_papers() {
        let quick = deviations_markdown(&report_of(Profile::Quick));
        for expected in [
            "- every model: 600 epochs, not 100000",
            // Table 2's rates differ by model: baseline-B's is already 1e-3.
            "- proposed_N4_K25, proposed_N6_K10, proposed_N3_K80: learning rate 0.001, not 0.00005",
            "- baseline_a: learning rate 0.001, not 0.0001",
            "- every model: the weights evaluated are those of lowest training loss, measured every 10 epochs",
            "- proposed_N4_K25, proposed_N6_K10, proposed_N3_K80: activity penalty alpha = 0.01, not 0.1",
            "- The proposed models learn reachable targets",
            "- The demonstrations are synthetic",
        ] {
            assert!(quick.contains(expected), "{expected:?} not in\n{quick}");
        }
        // The paper's schedule (it keeps the lowest-loss weights too) on the paper's targets.
        let paper = deviations_markdown(&report_of(Profile::Paper));
        let per_model: Vec<&str> =
            paper.lines().filter(|l| l.starts_with("- every model") || l.starts_with("- proposed")).collect();
        assert_eq!(per_model, ["- every model: the weights evaluated are those of lowest training loss, measured every 100 epochs, not the last epoch's: Adam at a constant rate spikes now and then, and a run that ends in a spike writes far worse."]);
        assert!(!paper.contains("reachable"), "{paper}");
    }

    #[test]
    fn the_header_names_the_build_the_machine_and_the_whole_runs_wall_time() {
        let mut report = report_of(Profile::Quick);
        assert_eq!(made_markdown(&report), format!("Made on: {}.\n\n", report.cpu));
        let invocation = |wall_seconds| Invocation { ended: "2026-12-22T06:25:01Z".to_string(), wall_seconds };
        report.made = Some(Made {
            commit: "0123abc".to_string(),
            build: "release, opt-level 3".to_string(),
            date: "2026-12-22T06:25:01Z".to_string(),
            cores: 16,
            trainings_side_by_side: 15,
            threads_per_training: None,
            invocations: vec![invocation(2000.0), invocation(976.4)],
        });
        let header = made_markdown(&report);
        for row in [
            "| commit | `0123abc` |",
            "| build | release, opt-level 3 |",
            "| date | 2026-12-22T06:25:01Z |",
            "| cores | 16 |",
            "| trainings side by side | 15 (the cores shared among those running) |",
            "| wall time of the run | 2976 s |",
        ] {
            assert!(header.contains(row), "{row:?} not in\n{header}");
        }
    }
}
