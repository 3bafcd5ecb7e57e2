//! `tvsyn train` and `tvsyn generate` end to end, at a tiny size, on the committed corpus.

use tvsyn_e2e::{movements_corpus, root, tvsyn, tvsyn_error, TempDir};

fn corpus() -> String {
    root().join("datasets/jqk-synthetic").display().to_string()
}

fn log_lines(dir: &str) -> Vec<String> {
    std::fs::read_to_string(format!("{dir}/log.csv")).unwrap().lines().skip(1).map(str::to_string).collect()
}

#[test]
fn train_resume_and_generate() {
    let dir = TempDir::new("policy-cli");
    let synergies = dir.join("n3k10.safetensors");
    tvsyn(&[
        "synergy",
        "extract",
        "--demos",
        &corpus(),
        "--n",
        "3",
        "--k",
        "10",
        "--max-iterations",
        "20",
        "--out",
        &synergies,
    ])
    .unwrap();
    let straight = dir.join("straight");
    let args = |out: &str, epochs: &str, resume: bool| -> Vec<String> {
        let mut a: Vec<String> = ["train", "--model", "proposed", "--demos", &corpus(), "--synergies", &synergies]
            .iter()
            .chain(&["--epochs", epochs, "--out", out, "--hidden", "8", "--lr", "0.01", "--seed", "4"])
            .map(|s| s.to_string())
            .collect();
        if resume {
            a.push("--resume".into());
        }
        a
    };
    let run = |a: Vec<String>| tvsyn(&a.iter().map(String::as_str).collect::<Vec<_>>());
    run(args(&straight, "2", false)).unwrap();
    let resumed = dir.join("resumed");
    run(args(&resumed, "1", false)).unwrap();
    run(args(&resumed, "2", true)).unwrap();
    assert_eq!(log_lines(&straight).len(), 2);
    // Same losses (the log's seconds column differs).
    let losses =
        |d: &str| log_lines(d).iter().map(|l| l.split(',').take(4).collect::<Vec<_>>().join(",")).collect::<Vec<_>>();
    assert_eq!(losses(&straight), losses(&resumed));
    assert!(std::path::Path::new(&format!("{straight}/loss.png")).exists());

    let e = format!("{:#}", run(args(&straight, "2", false)).unwrap_err());
    assert!(e.contains("already holds a run") && e.contains("--resume"), "{e}");

    let generated = dir.join("generated");
    tvsyn(&["generate", "--checkpoint", &straight, "--demos", &corpus(), "--out", &generated]).unwrap();
    let trajectories =
        tvsyn_demos::files::load(std::path::Path::new(&format!("{generated}/trajectories.mcap"))).unwrap();
    assert_eq!(trajectories.len(), 81);
    let longest = tvsyn_demos::files::load(std::path::Path::new(&corpus())).unwrap().max_len();
    assert!(trajectories.demos().iter().all(|t| t.len() == longest));
    assert!(std::path::Path::new(&format!("{generated}/generated.png")).exists());
}

#[test]
fn the_thread_count_does_not_change_the_training() {
    // 32 units: enough work per op (about 4 million multiply-adds) for two threads.
    let dir = TempDir::new("policy-threads");
    let train = |threads: &str| {
        let out = dir.join(&format!("threads{threads}"));
        let args = ["train", "--model", "baseline-a", "--demos", &corpus(), "--hidden", "32", "--epochs", "1"];
        tvsyn(&[&args[..], &["--lr", "0.01", "--threads", threads, "--out", &out]].concat()).unwrap();
        log_lines(&out).iter().map(|l| l.split(',').take(4).collect::<Vec<_>>().join(",")).collect::<Vec<_>>()
    };
    assert_eq!(train("1"), train("2"));
    let e = format!(
        "{:#}",
        tvsyn(&["train", "--model", "baseline-a", "--demos", &corpus(), "--threads", "0", "--out", &dir.join("zero")])
            .unwrap_err()
    );
    assert!(e.contains("--threads") || e.contains("zero"), "{e}");
}

#[test]
fn bad_policy_input_is_refused() {
    let dir = TempDir::new("policy-bad");
    let e = tvsyn_error(&["train", "--model", "proposed", "--demos", &corpus(), "--out", &dir.join("x")]);
    assert!(e.contains("needs a synergy file") && e.contains("--synergies FILE"), "{e}");
    std::fs::create_dir_all(dir.path().join("broken")).unwrap();
    std::fs::write(dir.path().join("broken/checkpoint.safetensors"), b"\x08\x00\x00\x00\x00\x00\x00\x00{}").unwrap();
    let e =
        tvsyn_error(&["generate", "--checkpoint", &dir.join("broken"), "--demos", &corpus(), "--out", &dir.join("g")]);
    assert!(e.contains("not a tvsyn checkpoint"), "{e}");
    let e = tvsyn_error(&[
        "train",
        "--model",
        "baseline-a",
        "--demos",
        &corpus(),
        "--out",
        &dir.join("broken"),
        "--resume",
    ]);
    assert!(e.contains("resuming") && e.contains("not a tvsyn checkpoint"), "{e}");
    // A checkpoint of another model kind is refused on resume.
    let a = dir.join("a");
    tvsyn(&["train", "--model", "baseline-a", "--demos", &corpus(), "--hidden", "4", "--epochs", "1", "--out", &a])
        .unwrap();
    let e = tvsyn_error(&["train", "--model", "baseline-b", "--demos", &corpus(), "--out", &a, "--resume"]);
    assert!(e.contains("BaselineA") && e.contains("not BaselineB"), "{e}");
}

/// `tvsyn train` takes the one-hot task signal of a corpus in a vocabulary of its own
/// (3 symbols x 3 positions) and `tvsyn generate` writes every pattern of it.
#[test]
fn a_corpus_of_its_own_vocabulary_trains_and_generates() {
    let dir = TempDir::new("policy-vocabulary");
    let movements = movements_corpus();
    assert_eq!(movements.task_width(), 9);
    let folder = dir.join("movements");
    tvsyn_demos::files::csv::write_corpus(&movements, std::path::Path::new(&folder)).unwrap();
    let run = dir.join("run");
    let train = ["train", "--model", "baseline-a", "--demos", &folder, "--epochs", "2", "--hidden", "8", "--out", &run];
    tvsyn(&train).unwrap();
    let config: serde_json::Value =
        serde_json::from_slice(&std::fs::read(format!("{run}/config.json")).unwrap()).unwrap();
    assert_eq!(config["model"]["task"], 9, "the model takes the corpus's one-hot task signal");
    let generated = dir.join("generated");
    tvsyn(&["generate", "--checkpoint", &run, "--demos", &folder, "--out", &generated]).unwrap();
    let words = tvsyn_demos::files::load(&std::path::Path::new(&generated).join("trajectories.mcap")).unwrap();
    assert_eq!(words.len(), movements.len());
    assert_eq!(words.vocabulary(), movements.vocabulary(), "the words keep their corpus's vocabulary");
    // The paper's corpus and this policy do not fit: refused, not misread.
    let err = tvsyn_error(&["generate", "--checkpoint", &run, "--demos", &corpus(), "--out", &generated]);
    assert!(err.contains("vocabulary j, q, k") && err.contains("card says up, loop, down"), "{err}");
}

/// Words of different lengths (docs/notes/2026-12-19-words-of-different-lengths.md): a
/// small baseline-A trained on the committed tool paths writes its learned four-symbol
/// words in full: over the whole word every one best matches its own pattern, while the
/// paper's comparison, truncated to the shorter path, takes several for their two-symbol
/// prefix. With the whole-word comparison turned into the truncated one, this fails.
#[test]
fn a_small_training_writes_its_long_learned_words_in_full() {
    let dir = TempDir::new("long-words");
    let run = dir.join("run");
    let demos = root().join("datasets/tool-paths").display().to_string();
    let train = ["train", "--model", "baseline-a", "--demos", &demos, "--hidden", "64", "--epochs", "150"];
    tvsyn(&[&train[..], &["--lr", "1e-3", "--threads", "1", "--out", &run]].concat()).unwrap();
    let policy = tvsyn_experiment::load_policy(std::path::Path::new(&run)).unwrap();
    let corpus = tvsyn_demos::files::load(std::path::Path::new(&demos)).unwrap();
    let words = tvsyn_experiment::generation::generate_from_every_start(&policy.model, &policy.card, &corpus).unwrap();
    let breakdown = tvsyn_eval::by_length(&tvsyn_eval::score(&words, &corpus));
    let long = breakdown.lengths.iter().find(|r| r.symbols == 4 && r.split == tvsyn_demos::Split::Learned).unwrap();
    assert_eq!(long.words, 17);
    assert!(long.best_own_held * 10 >= long.words * 9, "{} of 17 long words written in full", long.best_own_held);
    assert!(breakdown.learned.prefix > 0, "the paper's comparison takes none for its prefix here: {breakdown:?}");
    assert_eq!(breakdown.learned_held.prefix, 0);
}
