//! `tvsyn synergy ...` end to end on the committed corpus, and bad input.

use std::path::Path;

use tvsyn_e2e::{root, tvsyn, tvsyn_error, TempDir};

fn corpus() -> String {
    root().join("datasets/jqk-synthetic").display().to_string()
}

#[test]
fn extract_encode_plot_round_trip() {
    let dir = TempDir::new("synergy-cli");
    let out = dir.join("n4k25.safetensors");
    tvsyn(&["synergy", "extract", "--demos", &corpus(), "--n", "4", "--k", "25", "--out", &out]).unwrap();
    let (synergies, meta) = tvsyn_experiment::synergy_file::read_synergies(Path::new(&out)).unwrap();
    assert_eq!((synergies.n(), synergies.k(), synergies.channels()), (4, 25, 4));
    assert_eq!((meta.fitted_demos, meta.algorithm.to_string().as_str()), (48, "scaled-gradient"));
    assert_eq!(meta.iterations, meta.r2_grand_mean_history.len());
    // Every synergy is used and none is left at its random start (the default update's point).
    assert_eq!(meta.usage.len(), 4);
    assert!(meta.usage.iter().all(|u| u.share >= 0.01 && u.cosine_to_start < 0.95), "{:?}", meta.usage);
    // The synergies are unit norm and non-negative.
    for i in 0..4 {
        let norm: f64 = synergies.get(i).iter().map(|v| v * v).sum::<f64>().sqrt();
        assert!((norm - 1.0).abs() < 1e-12 && synergies.get(i).iter().all(|&v| v >= 0.0));
    }
    // Table 3 has the 27 patterns and a sensible R2.
    let table: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("n4k25.table3.json")).unwrap()).unwrap();
    assert_eq!(table["patterns"].as_array().unwrap().len(), 27);
    let learned = table["learned_paper"]["mean"].as_f64().unwrap();
    assert!((0.6..1.0).contains(&learned), "learned R2 {learned}");
    // The activity file has one channel per demonstration.
    let messages = tvsyn_files::mcap_json::read_json_messages(Path::new(&dir.join("n4k25.activity.mcap"))).unwrap();
    let topics: std::collections::BTreeSet<&str> = messages.iter().map(|m| m.topic.as_str()).collect();
    assert_eq!(topics.len(), 81);

    tvsyn(&["synergy", "encode", "--synergies", &out, "--demos", &corpus(), "--out", &dir.join("again.mcap")]).unwrap();
    tvsyn(&["synergy", "plot", "--synergies", &out, "--demos", &corpus(), "--out", &dir.join("fig8.png")]).unwrap();
    assert!(std::fs::metadata(dir.join("fig8.png")).unwrap().len() > 10_000);
}

#[test]
fn restarts_keep_the_extraction_whose_written_words_are_closest() {
    let dir = TempDir::new("synergy-restarts");
    let kept = dir.join("kept.safetensors");
    let extract_and_read = |seed: &str, restarts: &str, out: &str| {
        tvsyn(&[
            "synergy",
            "extract",
            "--demos",
            &corpus(),
            "--n",
            "3",
            "--k",
            "80",
            "--seed",
            seed,
            "--restarts",
            restarts,
            "--out",
            out,
        ])
        .unwrap();
        tvsyn_experiment::synergy_file::read_synergies(Path::new(out)).unwrap()
    };
    let (synergies, meta) = extract_and_read("2", "3", &kept);
    assert_eq!(meta.restarts.iter().map(|r| r.seed).collect::<Vec<_>>(), [2, 3, 4]);
    let lowest = meta.restarts.iter().min_by(|a, b| a.position_error.total_cmp(&b.position_error)).unwrap().clone();
    assert_eq!(meta.seed, lowest.seed);
    // The restarts are different draws, so the choice is a real one.
    assert!(meta.restarts.iter().any(|r| r.position_error > 1.2 * lowest.position_error), "{:?}", meta.restarts);
    // What is kept is that seed's extraction, exactly.
    let (alone, alone_meta) = extract_and_read(&lowest.seed.to_string(), "1", &dir.join("alone.safetensors"));
    assert_eq!(alone.as_slice(), synergies.as_slice());
    assert_eq!(alone_meta.restarts, [lowest]);
}

#[test]
fn sweep_writes_a_table_and_a_figure() {
    let dir = TempDir::new("synergy-sweep");
    let out = dir.join("sweep");
    tvsyn(&[
        "synergy",
        "sweep",
        "--demos",
        &corpus(),
        "--n",
        "2,3",
        "--k",
        "10",
        "--seeds",
        "2",
        "--max-iterations",
        "30",
        "--out",
        &out,
    ])
    .unwrap();
    let cells: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("sweep/sweep.json")).unwrap()).unwrap();
    assert_eq!(cells.as_array().unwrap().len(), 2);
    assert_eq!(cells[0]["learned"].as_array().unwrap().len(), 2);
    assert!(dir.path().join("sweep/sweep.png").exists() && dir.path().join("sweep/sweep.md").exists());
}

#[test]
fn bad_synergy_input_is_refused() {
    let dir = TempDir::new("synergy-bad");
    let e = tvsyn_error(&["synergy", "extract", "--demos", &corpus(), "--n", "0", "--out", &dir.join("x.safetensors")]);
    assert!(e.contains("N (the number of synergies)"), "{e}");
    let e =
        tvsyn_error(&["synergy", "extract", "--demos", &corpus(), "--k", "400", "--out", &dir.join("x.safetensors")]);
    // Named by the demonstration (the shortest learned word) and the corpus.
    assert!(
        e.contains("too few for a synergy of K = 400 samples") && e.contains("#") && e.contains("jqk-synthetic"),
        "{e}"
    );
    let e = tvsyn_error(&[
        "synergy",
        "extract",
        "--demos",
        &corpus(),
        "--restarts",
        "0",
        "--out",
        &dir.join("x.safetensors"),
    ]);
    assert!(e.contains("synergy restarts must be at least 1 (--restarts)"), "{e}");
    std::fs::write(dir.path().join("junk.safetensors"), b"not a safetensors file").unwrap();
    let e = tvsyn_error(&["synergy", "encode", "--synergies", &dir.join("junk.safetensors"), "--demos", &corpus()]);
    assert!(e.contains("junk.safetensors") && e.contains("not a tvsyn synergy file"), "{e}");
    assert!(!dir.path().join("x.safetensors").exists(), "a failed extraction left a file");
}
