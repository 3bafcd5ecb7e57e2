//! From a trained policy to an arm through `tvsyn serve`: the policy's card, the closed
//! loop of the simulated arm over TCP against the in-process run, the Python client of
//! docs/robot.md, and patterns of one multi-letter symbol from the corpus to the server.

use std::path::Path;
use std::time::Duration;

use tvsyn_e2e::{root, serve_once, tvsyn, tvsyn_error, TempDir};

fn corpus() -> String {
    root().join("datasets/jqk-synthetic").display().to_string()
}

/// Every tick of a trial log: (measured, command, pen tip).
fn ticks(log: &str) -> Vec<(serde_json::Value, serde_json::Value, serde_json::Value)> {
    tvsyn_files::mcap_json::read_json_messages(Path::new(log))
        .unwrap()
        .into_iter()
        .filter(|m| m.topic == "/robot/tick")
        .map(|m| (m.body["measured"].clone(), m.body["command"].clone(), m.body["tip"].clone()))
        .collect()
}

/// The simulated arm as `tvsyn robot client` of `tvsyn serve` writes exactly the word of
/// `tvsyn robot run` (the same policy, arm and seed in process); with the guard on, the
/// same word until the guard stops it, then the last safe command held. The policy is
/// trained for 3 epochs only: it drifts off the demonstrations' workspace mid-word, so
/// both ends show (the arm's own 0.3 m workspace stops the in-process trial later).
#[test]
fn the_arm_driven_through_the_server_writes_the_same_word_as_the_arm_in_process() {
    let dir = TempDir::new("closed-loop");
    let run = dir.join("run");
    let train = ["train", "--model", "baseline-a", "--demos", &corpus(), "--hidden", "32", "--epochs", "3"];
    tvsyn(&[&train[..], &["--lr", "1e-3", "--out", &run]].concat()).unwrap();
    let local = dir.join("local.mcap");
    tvsyn(&["robot", "run", "--checkpoint", &run, "--pattern", "jqj", "--demos", &corpus(), "--out", &local]).unwrap();
    let local = ticks(&local);
    let through_server = |guard: bool| {
        let mut args = vec!["--checkpoint", run.as_str()];
        if !guard {
            args.push("--no-guard");
        }
        let (address, server) = serve_once(&args);
        let remote = dir.join(if guard { "guarded.mcap" } else { "unguarded.mcap" });
        let client =
            ["robot", "client", "--connect", &address, "--pattern", "jqj", "--demos", &corpus(), "--out", &remote];
        tvsyn(&client).unwrap();
        server.join().unwrap().unwrap();
        ticks(&remote)
    };
    // The same numbers: the server steps the same policy on the same measured positions,
    // and JSON carries every f64 exactly (shortest round-trip printing).
    assert!(local.len() > 100, "a word of {} ticks", local.len());
    assert_eq!(local, through_server(false), "the word written through the server differs from the in-process one");
    // The guard stops the word where a command leaves the demonstrations' workspace.
    let guarded = through_server(true);
    let held = guarded.iter().rposition(|t| t.1 != guarded.last().unwrap().1).expect("a stop mid-word") + 1;
    assert!(held < local.len(), "the guard stopped the word at tick {held}, after the arm's own monitor");
    assert_eq!(guarded[..held], local[..held], "the same word until the guard's stop");
    assert!(guarded[held..].iter().all(|t| t.1 == guarded[held].1), "the last safe command held after it");
}

#[test]
fn the_card_travels_with_the_checkpoint_and_contradicting_flags_are_refused() {
    let dir = TempDir::new("card");
    let run = dir.join("run");
    tvsyn(&["train", "--model", "baseline-a", "--demos", &corpus(), "--hidden", "8", "--epochs", "1", "--out", &run])
        .unwrap();
    tvsyn(&["policy", "info", "--checkpoint", &run]).unwrap();
    let info = dir.join("card.json");
    let card: serde_json::Value = {
        let loaded = tvsyn_experiment::load_policy(Path::new(&run)).unwrap();
        std::fs::write(&info, serde_json::to_string(&loaded.card).unwrap()).unwrap();
        serde_json::to_value(&loaded.card).unwrap()
    };
    assert_eq!(card["vocabulary"]["symbols"], serde_json::json!(["j", "q", "k"]));
    assert_eq!(card["channels"], serde_json::json!(["x", "y"]));
    assert_eq!(
        (card["steps"].as_u64(), card["dt"].as_f64()),
        (Some(262), Some(0.05)),
        "the longest word less its start"
    );
    assert_eq!(card["corpus"]["learned"].as_array().unwrap().len(), 16);
    assert!(card["envelope"]["max_speed"].as_f64().unwrap() > 0.0);
    // The default limits, written to edit.
    let limits = dir.join("limits.json");
    tvsyn(&["policy", "limits", "--checkpoint", &run, "--out", &limits]).unwrap();
    let written: serde_json::Value = serde_json::from_slice(&std::fs::read(&limits).unwrap()).unwrap();
    assert_eq!(written["channels"], serde_json::json!(["x", "y"]));

    // A word longer than the card's, and limits for other channels, are refused by serve.
    let e = tvsyn_error(&["serve", "--checkpoint", &run, "--steps", "1000", "--listen", "127.0.0.1:0"]);
    assert!(e.contains("--steps 1000") && e.contains("262"), "{e}");
    let mut other = written.clone();
    other["channels"] = serde_json::json!(["x", "z"]);
    std::fs::write(&limits, other.to_string()).unwrap();
    let e = tvsyn_error(&["serve", "--checkpoint", &run, "--safety", &limits, "--listen", "127.0.0.1:0"]);
    assert!(e.contains("channels x,z") && e.contains("the policy's are x,y"), "{e}");
    // A pattern outside the card's vocabulary on the arm.
    let out = dir.join("trial.mcap");
    let e = tvsyn_error(&[
        "robot",
        "run",
        "--checkpoint",
        &run,
        "--pattern",
        "sine-leaf",
        "--demos",
        &corpus(),
        "--out",
        &out,
    ]);
    assert!(e.contains("--pattern sine-leaf") && e.contains("\"sine\""), "{e}");

    // An older checkpoint is refused by its format, in one line saying what to do.
    let file = Path::new(&run).join("checkpoint.safetensors");
    let bytes = std::fs::read(&file).unwrap();
    let old = tvsyn_e2e::rewrite_checkpoint_metadata(&bytes, |meta| {
        meta["format"] = "tvsyn-checkpoint/1".into();
        meta.as_object_mut().unwrap().remove("card");
    });
    std::fs::write(&file, old).unwrap();
    for args in [
        vec!["serve", "--checkpoint", &run],
        vec!["policy", "info", "--checkpoint", &run],
        vec!["generate", "--checkpoint", &run, "--demos", &corpus(), "--out", &out],
    ] {
        let e = tvsyn_error(&args);
        assert!(e.contains("tvsyn-checkpoint/1") && e.contains("train the model again"), "{args:?}: {e}");
        assert_eq!(e.lines().count(), 1, "{e}");
    }
}

/// The Python client of docs/robot.md (the standard library only) runs one word against
/// the server and reads every command and the stop; skipped where python3 is absent.
#[test]
fn the_python_client_in_the_docs_writes_a_word_through_the_server() {
    let python = std::process::Command::new("python3").arg("--version").output();
    if !python.is_ok_and(|o| o.status.success()) {
        eprintln!("python3 is not installed: the docs' Python client is not run");
        return;
    }
    let doc = std::fs::read_to_string(root().join("docs/robot.md")).unwrap();
    let marker = "<!-- the Python client, run by tests/serve_cli.rs -->";
    let after = &doc[doc.find(marker).expect("the docs' Python client is marked") + marker.len()..];
    let code = after.split("```python\n").nth(1).and_then(|c| c.split("\n```").next()).expect("a python block");
    let dir = TempDir::new("python-client");
    let run = dir.join("run");
    tvsyn(&["train", "--model", "baseline-a", "--demos", &corpus(), "--hidden", "8", "--epochs", "1", "--out", &run])
        .unwrap();
    let script = dir.join("client.py");
    std::fs::write(&script, code).unwrap();
    let (address, server) = serve_once(&["--checkpoint", &run, "--steps", "20"]);
    let (host, port) = address.split_once(':').unwrap();
    let output = std::process::Command::new("python3").args([&script, host, port]).output().unwrap();
    server.join().unwrap().unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(output.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&output.stderr));
    assert!(stdout.contains("20 commands") && stdout.contains("stop: done"), "{stdout}");
}

/// Patterns of one symbol whose name has several letters (`reach`) train, reach the
/// report by name, and are served.
#[test]
fn patterns_of_one_multi_letter_symbol_reach_the_report_and_the_server() {
    let dir = TempDir::new("one-symbol");
    let folder = dir.join("reach-lift");
    tvsyn_demos::files::csv::write_corpus(&tvsyn_e2e::reach_lift_corpus(), Path::new(&folder)).unwrap();
    let out = dir.join("experiment");
    tvsyn(&[
        "experiment",
        "--profile",
        "smoke",
        "--demos",
        &folder,
        "--models",
        "baseline_a",
        "--seeds",
        "1",
        "--out",
        &out,
    ])
    .unwrap();
    let run = Path::new(&out).join("runs/baseline_a-seed0").display().to_string();
    // The generated words come back from MCAP as the corpus's patterns.
    let words = tvsyn_demos::files::load(&Path::new(&run).join("generated.mcap")).unwrap();
    assert_eq!(words.patterns(), tvsyn_e2e::reach_lift_corpus().patterns());
    // The report names the patterns by their symbols: every name in its confusion line.
    let report = std::fs::read_to_string(Path::new(&out).join("report.md")).unwrap();
    let line = report
        .lines()
        .skip_while(|l| !l.starts_with("### Confusion"))
        .find(|l| l.starts_with("- baseline_a: "))
        .expect("a confusion line (smoke misses)");
    for entry in line.trim_start_matches("- baseline_a: ").split(", ") {
        let (commanded, rest) = entry.split_once("->").unwrap_or_else(|| panic!("{entry:?} in {line}"));
        let nearest = rest.split(' ').next().unwrap();
        for name in [commanded, nearest] {
            assert!(["reach", "lift", "lift-reach"].contains(&name), "{name:?} in {line}");
        }
    }
    let (address, server) = serve_once(&["--checkpoint", &run, "--steps", "3"]);
    let start = tvsyn_e2e::reach_lift_corpus().demos()[0].positions[0].to_vec();
    let mut client = tvsyn_serve::Client::connect(&address, &start, "reach", Duration::from_secs(30)).unwrap();
    for _ in 0..3 {
        client.step(&start).unwrap();
    }
    assert_eq!(client.finish().unwrap().kind, tvsyn_serve::StopKind::Done);
    server.join().unwrap().unwrap();
}
