//! Round trips and bad input for both file forms.

use std::path::Path;

use super::*;
use crate::synth::{generate_demo, SynthConfig};
use crate::{Demonstration, Pattern, Split};

/// A scratch folder removed on drop.
fn temp_dir(name: &str) -> tvsyn_files::TempDir {
    tvsyn_files::TempDir::new(&format!("files-{name}")).expect("a temporary folder")
}

fn small_corpus() -> Corpus {
    let config = SynthConfig::default();
    let demos: Vec<Demonstration> = ["jqk", "kkj"]
        .iter()
        .flat_map(|p| {
            let pattern: Pattern = p.parse().unwrap();
            let config = &config;
            (1..=2).map(move |t| generate_demo(&pattern, t, config).unwrap().0)
        })
        .collect();
    Corpus::new(demos).unwrap()
}

fn error_of(result: Result<Corpus, Error>) -> String {
    result.expect_err("expected an error").to_string()
}

/// Two demonstrations in a vocabulary of the user's, patterns of two and three symbols.
fn own_vocabulary_corpus() -> Corpus {
    let demo = |pattern: &str, trial: u32, split: Split| {
        let mut d = small_corpus().demos()[0].clone();
        (d.pattern, d.trial, d.split) = (pattern.parse().unwrap(), trial, split);
        d
    };
    let vocabulary = crate::Vocabulary {
        symbols: ["up", "down", "loop"].map(String::from).to_vec(),
        encoding: crate::TaskEncoding::OneHot,
    };
    let demos = vec![demo("up-loop", 1, Split::Learned), demo("down-up-loop", 1, Split::Unlearned)];
    Corpus::with_vocabulary(demos, vocabulary).unwrap()
}

#[test]
fn a_corpus_of_its_own_vocabulary_reads_back_in_both_forms() {
    let dir = temp_dir("vocabulary-rt");
    let corpus = own_vocabulary_corpus();
    assert_eq!(corpus.task_width(), 9, "one-hot: 3 symbols x 3 positions");
    let path = dir.path().join("c.mcap");
    mcap_corpus::write_corpus(&corpus, &path).unwrap();
    assert_eq!(load(&path).unwrap(), corpus);
    let folder = dir.path().join("csv");
    csv::write_corpus(&corpus, &folder).unwrap();
    let back = load(&folder).unwrap();
    assert_eq!(back.vocabulary(), corpus.vocabulary());
    assert_eq!(back.task_signal(&"down-up-loop".parse().unwrap()), vec![0., 1., 0., 1., 0., 0., 0., 0., 1.]);
    // The paper's corpus writes no vocabulary: its files are what they were.
    csv::write_corpus(&small_corpus(), &dir.path().join("paper")).unwrap();
    assert!(!dir.path().join("paper").join(csv::VOCABULARY).exists());
}

/// Patterns of one symbol whose name has several letters (`reach`) beside a pattern of two.
#[test]
fn patterns_of_one_multi_letter_symbol_read_back_in_both_forms() {
    let dir = temp_dir("one-symbol-rt");
    let vocabulary = crate::Vocabulary {
        symbols: ["reach", "lift"].map(String::from).to_vec(),
        encoding: crate::TaskEncoding::OneHot,
    };
    let demo = |symbols: &[&str], trial: u32| {
        let mut d = small_corpus().demos()[0].clone();
        d.pattern = Pattern::new(symbols.iter().map(|s| s.to_string()).collect()).unwrap();
        d.trial = trial;
        d
    };
    let demos = vec![demo(&["reach"], 1), demo(&["lift"], 1), demo(&["lift", "reach"], 1)];
    let corpus = Corpus::with_vocabulary(demos, vocabulary).unwrap();
    let path = dir.path().join("c.mcap");
    mcap_corpus::write_corpus(&corpus, &path).unwrap();
    assert_eq!(load(&path).unwrap(), corpus, "MCAP");
    let folder = dir.path().join("csv");
    csv::write_corpus(&corpus, &folder).unwrap();
    let back = load(&folder).unwrap();
    assert_eq!(back.patterns(), corpus.patterns(), "CSV");
    assert_eq!(back.demos()[0].pattern.symbols(), ["reach"]);
}

#[test]
fn a_bad_vocabulary_file_and_a_pattern_outside_it_are_refused_with_file_and_line() {
    let files = [("a.csv", GOOD)];
    let (dir, _) = csv_case("vocabulary-bad", "file,pattern,trial\na.csv,up-down,1\n", &files);
    std::fs::write(
        dir.path().join(csv::VOCABULARY),
        "{\n  \"symbols\": [\"up\", \"down\"],\n  \"encoding\": \"two-hot\"\n}\n",
    )
    .unwrap();
    let e = error_of(load(dir.path()));
    assert!(e.contains("vocabulary.json:3") && e.contains("two-hot"), "{e}");
    std::fs::write(dir.path().join(csv::VOCABULARY), r#"{"symbols": ["up", "up"]}"#).unwrap();
    let e = error_of(load(dir.path()));
    assert!(e.contains("vocabulary.json") && e.contains("twice"), "{e}");
    std::fs::write(dir.path().join(csv::VOCABULARY), r#"{"symbols": ["up", "left"]}"#).unwrap();
    let e = error_of(load(dir.path()));
    assert!(e.contains("index.csv:2") && e.contains("\"down\"") && e.contains("up, left"), "{e}");
    // The scalar code cannot mark a missing position: patterns of two lengths are refused.
    let err = Corpus::with_vocabulary(
        own_vocabulary_corpus().into_demos(),
        crate::Vocabulary { encoding: crate::TaskEncoding::Scalar, ..own_vocabulary_corpus().vocabulary().clone() },
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("one length"), "{err}");
}

#[test]
fn mcap_round_trip_is_exact() {
    let dir = temp_dir("mcap-rt");
    let corpus = small_corpus();
    let path = dir.path().join("c.mcap");
    mcap_corpus::write_corpus(&corpus, &path).unwrap();
    assert_eq!(load(&path).unwrap(), corpus);
    // No temporary is left beside it.
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
}

#[test]
fn csv_round_trip_is_exact_up_to_provenance() {
    let dir = temp_dir("csv-rt");
    let corpus = small_corpus();
    csv::write_corpus(&corpus, dir.path()).unwrap();
    let back = load(dir.path()).unwrap();
    assert_eq!(back.len(), corpus.len());
    for (a, b) in corpus.demos().iter().zip(back.demos()) {
        assert_eq!((&a.pattern, a.trial, a.split, a.dt), (&b.pattern, b.trial, b.split, b.dt));
        assert_eq!(a.positions, b.positions, "{}", a.label());
    }
}

/// Three demonstrations of a 3-D tool path in a vocabulary of the user's.
fn three_channel_corpus() -> Corpus {
    let channels: Vec<String> = ["x", "y", "z"].map(String::from).to_vec();
    let demo = |pattern: &str, trial: u32, split: Split| {
        let values = (0..8).flat_map(|t| [0.01 * t as f64, 0.1 / (1.0 + t as f64), -0.003 * (t * t) as f64]).collect();
        Demonstration {
            pattern: pattern.parse().unwrap(),
            trial,
            split,
            dt: crate::SAMPLE_PERIOD,
            positions: crate::Positions::new(channels.clone(), values).unwrap(),
            provenance: None,
        }
    };
    let vocabulary = crate::Vocabulary {
        symbols: ["lift", "push"].map(String::from).to_vec(),
        encoding: crate::TaskEncoding::OneHot,
    };
    let demos = vec![
        demo("lift-push", 1, Split::Learned),
        demo("lift-push", 2, Split::Learned),
        demo("push-push-lift-lift", 1, Split::Unlearned),
    ];
    Corpus::with_vocabulary(demos, vocabulary).unwrap()
}

#[test]
fn positions_of_three_channels_round_trip_through_both_forms() {
    let corpus = three_channel_corpus();
    let dir = temp_dir("three-channels");
    let path = dir.path().join("c.mcap");
    mcap_corpus::write_corpus(&corpus, &path).unwrap();
    assert_eq!(load(&path).unwrap(), corpus);
    csv::write_corpus(&corpus, &dir.path().join("csv")).unwrap();
    let header = std::fs::read_to_string(dir.path().join("csv").join("lift-push_1.csv")).unwrap();
    assert!(header.starts_with("t,x,y,z\n"), "{header}");
    let back = load(&dir.path().join("csv")).unwrap();
    assert_eq!((back.dims(), back.channels()), (3, corpus.channels()));
    for (a, b) in corpus.demos().iter().zip(back.demos()) {
        assert_eq!(a.positions, b.positions, "{}", a.label());
    }
}

#[test]
fn a_folders_files_share_their_channels_in_any_column_order() {
    let index = "file,pattern,trial\na.csv,jqk,1\nb.csv,jqk,2\n";
    let rows = |header: &str| format!("{header}\n0,1,2,3\n0.05,1,2,3\n0.1,1,2,3\n0.15,1,2,3\n0.2,1,2,3\n");
    let dir = temp_dir("column-order");
    std::fs::write(dir.path().join("index.csv"), index).unwrap();
    std::fs::write(dir.path().join("a.csv"), rows("t,q1,q2,q3")).unwrap();
    std::fs::write(dir.path().join("b.csv"), rows("t,q3,q1,q2")).unwrap();
    let corpus = load(dir.path()).unwrap();
    assert_eq!(corpus.channels(), ["q1", "q2", "q3"]);
    assert_eq!(&corpus.demos()[0].positions[0], &[1.0, 2.0, 3.0]);
    assert_eq!(&corpus.demos()[1].positions[0], &[2.0, 3.0, 1.0], "b's q1 is its third column");
    // A file with other channels is refused, naming it.
    let (_d, e) = csv_case("other-channels", index, &[("a.csv", &rows("t,q1,q2,q3")), ("b.csv", &rows("t,x,y,z"))]);
    assert!(e.contains("b.csv:1") && e.contains("x,y,z differ from") && e.contains("q1,q2,q3"), "{e}");
    // One channel is a path too.
    let one = "t,x\n0,0\n0.05,1\n0.1,2\n0.15,3\n0.2,4\n";
    let dir = temp_dir("one-channel");
    std::fs::write(dir.path().join("index.csv"), "file,pattern,trial\na.csv,jqk,1\n").unwrap();
    std::fs::write(dir.path().join("a.csv"), one).unwrap();
    assert_eq!(load(dir.path()).unwrap().dims(), 1);
}

#[test]
fn csv_import_resamples_any_rate_and_defaults_the_split() {
    let dir = temp_dir("csv-rate");
    // 100 Hz samples of a straight line, columns in another order, a comment line.
    let mut text = String::from("# my capture\ny,t,x\n");
    for i in 0..=100 {
        let t = i as f64 * 0.01;
        text.push_str(&format!("{},{},{}\n", -t, t, 0.5 * t));
    }
    std::fs::write(dir.path().join("a.csv"), text).unwrap();
    std::fs::write(dir.path().join("index.csv"), "file,pattern,trial\na.csv,j-q-k,1\n").unwrap();
    let corpus = load(dir.path()).unwrap();
    let d = &corpus.demos()[0];
    assert_eq!(d.len(), 21);
    assert_eq!(d.split, Split::Unlearned);
    for (k, p) in d.positions.iter().enumerate() {
        let t = k as f64 * 0.05;
        assert!((p[0] - 0.5 * t).abs() < 1e-12 && (p[1] + t).abs() < 1e-12);
    }
    let rate = d.provenance.as_ref().unwrap().capture_hz.unwrap();
    assert!((rate - 100.0).abs() < 1e-9);
}

fn csv_case(name: &str, index: &str, files: &[(&str, &str)]) -> (tvsyn_files::TempDir, String) {
    let dir = temp_dir(name);
    std::fs::write(dir.path().join("index.csv"), index).unwrap();
    for (file, text) in files {
        std::fs::write(dir.path().join(file), text).unwrap();
    }
    let e = error_of(load(dir.path()));
    (dir, e)
}

const GOOD: &str = "t,x,y\n0,0,0\n0.05,0.001,0\n0.1,0.002,0\n0.15,0.003,0\n0.2,0.004,0\n0.25,0.005,0\n";

#[test]
fn malformed_csv_names_file_and_line() {
    let (_d, e) =
        csv_case("bad-number", "file,pattern,trial\na.csv,jqk,1\n", &[("a.csv", "t,x,y\n0,0,0\n0.05,abc,0\n")]);
    assert!(e.contains("a.csv:3") && e.contains("\"abc\""), "{e}");
    let (_d, e) = csv_case("nan", "file,pattern,trial\na.csv,jqk,1\n", &[("a.csv", "t,x,y\n0,0,0\n0.05,NaN,0\n")]);
    assert!(e.contains("a.csv:3") && e.contains("finite"), "{e}");
    let (_d, e) = csv_case("fields", "file,pattern,trial\na.csv,jqk,1\n", &[("a.csv", "t,x,y\n0,0\n")]);
    assert!(e.contains("a.csv:2") && e.contains("2 fields"), "{e}");
}

#[test]
fn missing_columns_are_named() {
    let (_d, e) = csv_case("no-t", "file,pattern,trial\na.csv,jqk,1\n", &[("a.csv", "x,y\n0,0\n")]);
    assert!(e.contains("a.csv:1") && e.contains("missing column \"t\""), "{e}");
    let (_d, e) = csv_case("no-channel", "file,pattern,trial\na.csv,jqk,1\n", &[("a.csv", "t\n0\n")]);
    assert!(e.contains("a.csv:1") && e.contains("no position channels"), "{e}");
    let (_d, e) = csv_case("twice", "file,pattern,trial\na.csv,jqk,1\n", &[("a.csv", "t,x,X\n0,0,0\n")]);
    assert!(e.contains("a.csv:1") && e.contains("appears twice"), "{e}");
    let (_d, e) = csv_case("no-trial", "file,pattern\na.csv,jqk\n", &[]);
    assert!(e.contains("index.csv:1") && e.contains("\"trial\""), "{e}");
}

#[test]
fn time_must_increase() {
    let (_d, e) =
        csv_case("time", "file,pattern,trial\na.csv,jqk,1\n", &[("a.csv", "t,x,y\n0,0,0\n0.1,0,0\n0.1,0,0\n")]);
    assert!(e.contains("a.csv:4") && e.contains("does not increase"), "{e}");
}

#[test]
fn too_short_unknown_symbol_and_duplicates_are_rejected() {
    let (_d, e) = csv_case("short", "file,pattern,trial\na.csv,jqk,1\n", &[("a.csv", "t,x,y\n0,0,0\n0.05,0,0\n")]);
    assert!(e.contains("a.csv") && e.contains("fewer than"), "{e}");
    let (_d, e) = csv_case("letter", "file,pattern,trial\na.csv,jxk,1\n", &[("a.csv", GOOD)]);
    assert!(e.contains("index.csv:2") && e.contains("\"x\"") && e.contains("the vocabulary is j, q, k"), "{e}");
    let (_d, e) =
        csv_case("dup", "file,pattern,trial\na.csv,jqk,1\nb.csv,jqk,1\n", &[("a.csv", GOOD), ("b.csv", GOOD)]);
    assert!(e.contains("index.csv") && e.contains("duplicate demonstration jqk#1"), "{e}");
    let (_d, e) = csv_case("missing-file", "file,pattern,trial\nnope.csv,jqk,1\n", &[]);
    assert!(e.contains("index.csv:2") && e.contains("nope.csv"), "{e}");
    let (_d, e) = csv_case("split", "file,pattern,trial,split\na.csv,jqk,1,maybe\n", &[("a.csv", GOOD)]);
    assert!(e.contains("index.csv:2") && e.contains("maybe"), "{e}");
}

#[test]
fn truncated_and_corrupt_mcap_are_errors() {
    let dir = temp_dir("mcap-bad");
    let path = dir.path().join("c.mcap");
    mcap_corpus::write_corpus(&small_corpus(), &path).unwrap();
    let bytes = std::fs::read(&path).unwrap();

    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let e = error_of(load(&cut));
    assert!(e.contains("cut.mcap") && e.contains("truncated"), "{e}");

    // Flip bytes in the middle of the data section (inside a chunk: its CRC catches it).
    let mut damaged = bytes.clone();
    for b in &mut damaged[bytes.len() / 3..bytes.len() / 3 + 16] {
        *b ^= 0x5A;
    }
    let bad = dir.path().join("bad.mcap");
    std::fs::write(&bad, &damaged).unwrap();
    let e = error_of(load(&bad));
    assert!(e.contains("bad.mcap") && e.to_lowercase().contains("corrupt"), "{e}");

    let text = dir.path().join("text.mcap");
    std::fs::write(&text, "t,x,y\n").unwrap();
    let e = error_of(load(&text));
    assert!(e.contains("not an MCAP file"), "{e}");
}

#[test]
fn unfinished_mcap_writer_leaves_nothing() {
    let dir = temp_dir("mcap-unfinished");
    let path = dir.path().join("x.mcap");
    {
        let mut w = tvsyn_files::mcap_json::JsonMcapWriter::create(&path).unwrap();
        let c = w.add_channel("/a", "s", &serde_json::json!({}), &Default::default()).unwrap();
        w.write(c, 0.0, &serde_json::json!({"v": 1})).unwrap();
    }
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
}

/// A valid MCAP file with one channel of `samples` pen messages and this `metadata`.
fn mcap_with(path: &Path, metadata: &[(&str, &str)], samples: usize) {
    let mut w = tvsyn_files::mcap_json::JsonMcapWriter::create(path).unwrap();
    let meta = metadata.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
    let c = w.add_channel("/demos/jqk/1/pen", "tvsyn.PenSample", &serde_json::json!({}), &meta).unwrap();
    for k in 0..samples {
        let t = k as f64 * 0.05;
        w.write(c, t, &serde_json::json!({"t": t, "x": 0.001 * k as f64, "y": 0.0})).unwrap();
    }
    w.finish().unwrap();
}

#[test]
fn a_valid_mcap_file_that_is_not_a_corpus_is_refused() {
    let dir = temp_dir("mcap-foreign");
    let full = [
        ("format", "tvsyn-corpus/1"),
        ("pattern", "jqk"),
        ("trial", "1"),
        ("split", "learned"),
        ("dt", "0.05"),
        ("samples", "30"),
    ];
    let path = dir.path().join("ok.mcap");
    mcap_with(&path, &full, 30);
    assert_eq!(load(&path).unwrap().len(), 1, "the well-formed one loads");

    let bare = dir.path().join("bare.mcap");
    mcap_with(&bare, &[], 30);
    let e = error_of(load(&bare));
    assert!(
        e.contains("bare.mcap") && e.contains("no \"samples\" metadata") && e.contains("not a tvsyn corpus"),
        "{e}"
    );

    let short = dir.path().join("short.mcap");
    mcap_with(&short, &full, 20);
    let e = error_of(load(&short));
    assert!(e.contains("short.mcap") && e.contains("20 samples stored, 30 expected"), "{e}");

    let wrong = dir.path().join("wrong.mcap");
    let mut odd = full;
    odd[1] = ("pattern", "jxk");
    mcap_with(&wrong, &odd, 30);
    let e = error_of(load(&wrong));
    assert!(e.contains("wrong.mcap") && e.contains("pattern"), "{e}");

    let empty = dir.path().join("empty.mcap");
    tvsyn_files::mcap_json::JsonMcapWriter::create(&empty).unwrap().finish().unwrap();
    let e = error_of(load(&empty));
    assert!(e.contains("empty.mcap"), "{e}");
}

#[test]
fn the_pattern_set_is_in_the_vocabularys_order_whatever_the_corpus_order() {
    let corpus =
        crate::synth::generate_corpus(&SynthConfig { trials_per_pattern: 1, ..SynthConfig::default() }).unwrap();
    let reversed = corpus.derived(corpus.demos().iter().rev().cloned().collect()).unwrap();
    assert_eq!(reversed.pattern_set(), Pattern::all_three_letter());
    let own = own_vocabulary_corpus();
    let names: Vec<String> = own.pattern_set().iter().map(|p| p.to_string()).collect();
    assert_eq!(names, ["up-loop", "down-up-loop"], "up before down, as the vocabulary lists them");
}
