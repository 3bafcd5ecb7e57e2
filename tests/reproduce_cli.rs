//! `tvsyn reproduce-paper` end to end: a small corpus through the smoke profile (the
//! report's schema, and a rerun that reuses every stage), and bad input.

use std::path::Path;

use tvsyn_e2e::{tvsyn, tvsyn_error, TempDir};
use tvsyn_experiment::{ProposedTargets, Report};
use tvsyn_run::TABLE4;

fn modified(path: &Path) -> std::time::SystemTime {
    std::fs::metadata(path).unwrap().modified().unwrap()
}

#[test]
fn a_small_corpus_runs_through_and_a_rerun_reuses_every_stage() {
    let dir = TempDir::new("reproduce");
    let demos = dir.join("demos");
    tvsyn(&["demos", "generate", "--seed", "3", "--trials", "1", "--out", &demos]).unwrap();
    let out = dir.join("results");
    let args = [
        "reproduce-paper",
        "--profile",
        "smoke",
        "--demos",
        &demos,
        "--seeds",
        "1",
        "--synergy-restarts",
        "2",
        "--out",
        &out,
    ];
    tvsyn(&args).unwrap();
    let report_path = Path::new(&out).join("report.json");
    let read_report = || -> Report { serde_json::from_slice(&std::fs::read(&report_path).unwrap()).unwrap() };
    let report = read_report();
    assert_eq!(report.profile, "smoke");
    assert_eq!(report.demos.count, 27);
    for set in ["N4_K25", "N6_K10", "N3_K80"] {
        let t = &report.table3[set];
        assert!(t.learned.mean > 0.0 && t.learned.mean <= 1.0, "{set}: R2 {}", t.learned.mean);
        assert!(t.iterations > 0);
        assert_eq!(t.restarts, 2, "{set}");
        assert!(t.seed < 2, "{set}");
    }
    for key in TABLE4 {
        let model = &key.to_string();
        let e = &report.table4.autoregressive[model].rates;
        assert_eq!((e.n_learned, e.n_unlearned, e.seeds), (16, 11, 1), "{model}");
        assert!(
            ((16.0 * e.learned + 11.0 * e.unlearned) / 27.0 - e.total).abs() < 1e-9,
            "{model}: total is the weighted mean"
        );
        assert!(report.parameters[model] > 100_000);
    }
    assert_eq!(report.parameters["baseline_b"], 1_322_498);
    for model in ["proposed_N4_K25", "proposed_N6_K10", "proposed_N3_K80", "baseline_b"] {
        let e = &report.table4.robot[model];
        assert_eq!((e.rates.n_learned, e.rates.n_unlearned), (16, 11), "{model} on the arm");
        assert!(e.stopped <= 27);
    }
    assert!(!report.table4.robot.contains_key("baseline_a"), "baseline-A is not put on the arm, as in the paper");
    let markdown = std::fs::read_to_string(Path::new(&out).join("report.md")).unwrap();
    assert!(markdown.contains("| proposed_N4_K25 |") && markdown.contains("82.7"), "Table 4 with the paper's column");
    assert!(markdown.contains("| model | learned (ours) | learned (paper) | unlearned (ours) |"), "{markdown}");
    assert!(markdown.contains("reachable targets"), "the report says what the proposed models learned");
    for figure in
        ["fig4-demonstrations.png", "fig8-synergies-N4_K25.svg", "fig9-baseline_b.png", "fig12-proposed_N6_K10.png"]
    {
        assert!(Path::new(&out).join("figures").join(figure).exists(), "{figure}");
    }

    let stages = [
        Path::new(&out).join("synergies/N4_K25.stage.json"),
        Path::new(&out).join("runs/baseline_b-seed0/stage.json"),
        Path::new(&out).join("runs/baseline_b-seed0/robot.json"),
        Path::new(&out).join("runs/proposed_N3_K80-seed0/checkpoint.safetensors"),
    ];
    let before: Vec<_> = stages.iter().map(|p| modified(p)).collect();
    tvsyn(&args).unwrap();
    let after: Vec<_> = stages.iter().map(|p| modified(p)).collect();
    assert_eq!(before, after, "the rerun recomputed a finished stage");
    let again = read_report();
    // The header: the whole run's wall time is both invocations'.
    let (made, first) = (again.made.as_ref().unwrap(), report.made.as_ref().unwrap());
    assert_eq!(made.invocations.len(), 2, "{made:?}");
    assert_eq!(made.invocations[0], first.invocations[0]);
    assert!(made.commit.len() == 40 || made.commit == "unknown", "{made:?}");
    assert!(made.build.starts_with("debug") && made.cores >= 1 && made.date.ends_with('Z'), "{made:?}");
    let markdown = std::fs::read_to_string(Path::new(&out).join("report.md")).unwrap();
    let wall = format!("| wall time of the run | {:.0} s |", made.wall_seconds());
    assert!(markdown.contains(&wall) && markdown.contains("over 2 invocations"), "{wall} in\n{markdown}");
    assert!(markdown.contains("### Deviations from the paper\n\n- The demonstrations are synthetic"), "{markdown}");
    // The figures named are the figures written.
    let named: Vec<&str> = markdown.split('`').filter(|s| s.starts_with("figures/")).collect();
    assert!(named.len() >= 13, "{named:?}");
    for figure in named {
        assert!(Path::new(&out).join(figure).exists(), "{figure} named, not written");
    }
    let tables = |r: &Report| serde_json::to_value((&r.table3, &r.table4)).unwrap();
    assert_eq!(tables(&report), tables(&again));
    assert_eq!(report.proposed_targets, ProposedTargets::Reachable, "the smoke profile's default");

    // The demonstrations as targets retrain the proposed models only, on other targets.
    let paper_targets = [&args[..args.len() - 2], &["--proposed-targets", "demonstrations", "--out", &out]].concat();
    tvsyn(&paper_targets).unwrap();
    let third = read_report();
    assert_eq!(third.proposed_targets, ProposedTargets::Demonstrations);
    assert_eq!(before[..3], stages[..3].iter().map(|p| modified(p)).collect::<Vec<_>>()[..], "baselines are cached");
    assert_ne!(before[3], modified(&stages[3]), "the proposed model was retrained");
    for model in ["baseline_a", "baseline_b"] {
        let entry = |r: &Report| serde_json::to_value(&r.table4.autoregressive[model]).unwrap();
        assert_eq!(entry(&report), entry(&third), "{model}");
    }
    for model in ["proposed_N4_K25", "proposed_N6_K10", "proposed_N3_K80"] {
        let loss = |r: &Report| r.table4.autoregressive[model].final_loss.clone();
        assert_ne!(loss(&report), loss(&third), "{model} trained on the same targets");
    }
    let markdown = std::fs::read_to_string(Path::new(&out).join("report.md")).unwrap();
    assert!(
        markdown.contains("learned demonstrations (the paper's)"),
        "the report says what the proposed models learned"
    );

    // Another profile into the same folder is refused, then allowed with --force.
    let quick = ["reproduce-paper", "--profile", "paper", "--demos", &demos, "--out", &out];
    let err = tvsyn_error(&quick);
    assert!(err.contains("another run (profile smoke") && err.contains("--force"), "{err}");
}

#[test]
fn bad_input_is_refused_before_any_work() {
    let dir = TempDir::new("reproduce-bad");
    // Demonstrations of only some patterns.
    let partial = dir.join("partial");
    tvsyn(&["demos", "generate", "--trials", "1", "--out", &partial]).unwrap();
    let csv = dir.join("csv");
    tvsyn(&["demos", "export", "--demos", &partial, "--csv", &csv]).unwrap();
    let index = Path::new(&csv).join("index.csv");
    let text = std::fs::read_to_string(&index).unwrap();
    let kept: Vec<&str> = text.lines().filter(|l| !l.contains("kkk") && !l.contains("qjq")).collect();
    std::fs::write(&index, kept.join("\n") + "\n").unwrap();
    let out = dir.join("out");
    let err = tvsyn_error(&["reproduce-paper", "--profile", "smoke", "--demos", &csv, "--out", &out]);
    assert!(err.contains("lacks demonstrations of 2 of the 27 patterns") && err.contains("kkk"), "{err}");
    assert!(!Path::new(&out).exists(), "nothing written for refused input");

    // A split with no learned demonstration: refused before any work.
    let rows: Vec<String> = text
        .lines()
        .map(|l| if l.starts_with("file,") { l.to_string() } else { l.replace(",learned", ",unlearned") })
        .collect();
    std::fs::write(&index, rows.join("\n") + "\n").unwrap();
    let err = tvsyn_error(&["experiment", "--profile", "smoke", "--demos", &csv, "--out", &out]);
    assert!(err.contains("no learned demonstrations"), "{err}");
    assert!(!Path::new(&out).exists(), "nothing written for refused input");

    // A corrupt corpus file.
    let corrupt = dir.join("corrupt.mcap");
    let mut bytes = std::fs::read(Path::new(&partial).join("corpus.mcap")).unwrap();
    let middle = bytes.len() / 2;
    bytes.truncate(middle);
    std::fs::write(&corrupt, bytes).unwrap();
    let err = tvsyn_error(&["reproduce-paper", "--profile", "smoke", "--demos", &corrupt, "--out", &out]);
    assert!(err.contains("corrupt.mcap"), "{err}");

    // An unknown profile: clap names the possible values.
    let err = tvsyn_error(&["reproduce-paper", "--profile", "fast", "--out", &out]);
    assert!(err.contains("invalid value 'fast'") && err.contains("smoke"), "{err}");

    // A folder holding something that is not a run.
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(Path::new(&out).join("notes.txt"), "mine").unwrap();
    let err = tvsyn_error(&["reproduce-paper", "--profile", "smoke", "--demos", &partial, "--out", &out]);
    assert!(err.contains("files that are not a tvsyn run") && err.contains("--force"), "{err}");
    assert!(Path::new(&out).join("notes.txt").exists(), "nothing deleted without --force");
}

/// `tvsyn experiment`: the pipeline on a corpus of its own vocabulary (three movements,
/// patterns of two and three), the smoke schedule; the report has its patterns and split,
/// and none of the paper's numbers. `reproduce-paper` refuses the same corpus.
#[test]
fn the_general_experiment_runs_on_a_corpus_of_its_own_vocabulary() {
    let dir = TempDir::new("experiment-general");
    // One trial of each pattern, as the smoke test of the paper's corpus: a quick run.
    let all = tvsyn_e2e::movements_corpus();
    let movements = all.derived(all.demos().iter().filter(|d| d.trial == 1).cloned().collect()).unwrap();
    let demos = dir.join("movements");
    tvsyn_demos::files::csv::write_corpus(&movements, Path::new(&demos)).unwrap();
    let out = dir.join("results");
    tvsyn(&["experiment", "--profile", "smoke", "--seeds", "1", "--demos", &demos, "--out", &out]).unwrap();
    let report: Report = serde_json::from_slice(&std::fs::read(Path::new(&out).join("report.json")).unwrap()).unwrap();
    assert!(!report.paper_task);
    let learned = movements.with_split(tvsyn_demos::Split::Learned).count();
    for key in TABLE4 {
        let e = &report.table4.autoregressive[&key.to_string()].rates;
        assert_eq!((e.n_learned, e.n_unlearned), (learned, movements.len() - learned), "{key}");
    }
    let patterns = movements.pattern_set().len();
    let arm = &report.table4.robot["baseline_b"].rates;
    assert_eq!(arm.n_learned + arm.n_unlearned, patterns, "one trial per pattern on the arm");
    let markdown = std::fs::read_to_string(Path::new(&out).join("report.md")).unwrap();
    assert!(markdown.starts_with("# tvsyn experiment: profile smoke"), "{markdown}");
    assert!(!markdown.contains("82.7") && !markdown.contains("the paper: 65.4"), "no paper numbers: {markdown}");
    let err = tvsyn_error(&["reproduce-paper", "--profile", "smoke", "--demos", &demos, "--out", &dir.join("paper")]);
    assert!(err.contains("up, loop, down") && err.contains("j, q, k"), "{err}");
}

/// The general experiment on the committed corpus of 3-D tool paths (six primitives,
/// patterns of two and four, uneven trials and split), smoke schedule: the models named,
/// positions of three channels through extraction, training and generation, the robot
/// stage skipped with its reason. A model named whose K the shortest demonstration does
/// not reach is refused before any work, naming the demonstration; a default one is left
/// out, with its reason in the report.
#[test]
fn the_general_experiment_runs_on_three_dimensional_tool_paths() {
    let dir = TempDir::new("experiment-tool-paths");
    let demos = tvsyn_e2e::root().join("datasets/tool-paths").display().to_string();
    let corpus = tvsyn_demos::files::load(Path::new(&demos)).unwrap();
    let out = dir.join("results");
    // One of Table 4's proposed models and one of synergies chosen here.
    let models = "baseline_b,proposed_N5_K12,baseline_a,proposed_N4_K25";
    let args =
        ["experiment", "--profile", "smoke", "--seeds", "1", "--demos", &demos, "--models", models, "--out", &out];
    tvsyn(&args).unwrap();
    let report: Report = serde_json::from_slice(&std::fs::read(Path::new(&out).join("report.json")).unwrap()).unwrap();
    let keys: Vec<&str> = report.table4.autoregressive.keys().map(String::as_str).collect();
    assert_eq!(keys, ["baseline_a", "baseline_b", "proposed_N4_K25", "proposed_N5_K12"]);
    assert_eq!(report.table3.keys().collect::<Vec<_>>(), ["N4_K25", "N5_K12"]);
    assert_eq!(report.table3["N5_K12"].used, 5, "{:?}", report.table3["N5_K12"]);
    let learned = corpus.with_split(tvsyn_demos::Split::Learned).count();
    let rates = &report.table4.autoregressive["proposed_N4_K25"].rates;
    assert_eq!((rates.n_learned, rates.n_unlearned), (learned, corpus.len() - learned));
    assert!(report.table4.robot.is_empty());
    assert!(report.table4.robot_skipped.as_ref().is_some_and(|why| why.contains("x,y,z")), "{report:?}");
    let words = tvsyn_demos::files::load(&Path::new(&out).join("runs/proposed_N4_K25-seed0/generated.mcap")).unwrap();
    assert_eq!((words.len(), words.channels()), (corpus.len(), corpus.channels()));
    let markdown = std::fs::read_to_string(Path::new(&out).join("report.md")).unwrap();
    assert!(markdown.contains("not run") && !markdown.contains("N3_K80"), "{markdown}");
    assert!(
        markdown.contains("| model | learned | unlearned | total |") && !markdown.contains("(paper)"),
        "{markdown}"
    );
    let table4 = &markdown[markdown.find("### Table 4").unwrap()..];
    let row = |model: &str| table4.find(&format!("| {model} |")).unwrap_or_else(|| panic!("no row {model}: {table4}"));
    assert!(row("proposed_N4_K25") < row("proposed_N5_K12") && row("proposed_N5_K12") < row("baseline_a"));
    assert!(markdown.contains("| 5, 12 |"), "Table 3 has the chosen synergies: {markdown}");

    let all = dir.join("all");
    let too_long = ["experiment", "--profile", "smoke", "--demos", &demos, "--models", "baseline_b,proposed_N3_K80"];
    let err = tvsyn_error(&[&too_long[..], &["--out", &all]].concat());
    assert!(err.contains("K = 80") && err.contains("--models"), "{err}");
    assert!(!Path::new(&all).exists(), "nothing written for a model the corpus cannot hold: {err}");
    // With no models named, the default ones the corpus cannot train are left out, with
    // the reason in the report; the others are trained.
    tvsyn(&["experiment", "--profile", "smoke", "--seeds", "1", "--demos", &demos, "--out", &all]).unwrap();
    let report: Report = serde_json::from_slice(&std::fs::read(Path::new(&all).join("report.json")).unwrap()).unwrap();
    let skipped: Vec<String> = report.skipped_models.iter().map(|s| s.model.to_string()).collect();
    assert!(skipped.contains(&"proposed_N3_K80".to_string()), "{skipped:?}");
    assert!(report.skipped_models.iter().all(|s| s.reason.contains("too few for a synergy of K")), "{skipped:?}");
    for key in TABLE4.map(|k| k.to_string()) {
        assert!(report.table4.autoregressive.contains_key(&key) != skipped.contains(&key), "{key}: {report:?}");
    }
    let markdown = std::fs::read_to_string(Path::new(&all).join("report.md")).unwrap();
    assert!(markdown.contains("proposed_N3_K80 was not trained: "), "{markdown}");
    let err =
        tvsyn_error(&["experiment", "--profile", "smoke", "--demos", &demos, "--models", "proposed", "--out", &all]);
    assert!(err.contains("unknown model \"proposed\"") && err.contains("baseline_b"), "{err}");
    let err = tvsyn_error(&[
        "experiment",
        "--profile",
        "smoke",
        "--demos",
        &demos,
        "--models",
        "proposed_N0_K12",
        "--out",
        &all,
    ]);
    assert!(err.contains("unknown model \"proposed_N0_K12\"") && err.contains("proposed_N<n>_K<k>"), "{err}");
}
