//! A pipeline stopped in the middle of its trainings (as Ctrl-C stops it) and run again
//! gives the report of the run that was never stopped. Its own test binary: the stop
//! flag is one per process, and no other test may see it set.

use std::path::Path;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use tvsyn_e2e::{tvsyn, TempDir};

/// The report's numbers: everything but times, the machine and the header (`made`).
fn numbers(out: &str) -> serde_json::Value {
    let mut report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(Path::new(out).join("report.json")).unwrap()).unwrap();
    let object = report.as_object_mut().unwrap();
    object.remove("seconds");
    object.remove("cpu");
    object.remove("made");
    for entry in report["table4"]["robot"].as_object_mut().unwrap().values_mut() {
        entry.as_object_mut().unwrap().remove("real_time_factor");
    }
    for entry in report["table3"].as_object_mut().unwrap().values_mut() {
        entry.as_object_mut().unwrap().remove("seconds");
    }
    report
}

#[test]
fn a_pipeline_stopped_during_its_trainings_resumes_to_the_result_of_one_never_stopped() {
    let dir = TempDir::new("interrupt");
    let demos = dir.join("demos");
    tvsyn(&["demos", "generate", "--seed", "5", "--trials", "1", "--out", &demos]).unwrap();
    let run =
        |out: &str| tvsyn(&["reproduce-paper", "--profile", "smoke", "--demos", &demos, "--seeds", "1", "--out", out]);
    let straight = dir.join("straight");
    run(&straight).unwrap();

    // Stop as soon as the first training has started (its folder holds its hash).
    let stopped = dir.join("stopped");
    let runs = Path::new(&stopped).join("runs");
    let watcher = std::thread::spawn(move || {
        let started = Instant::now();
        while started.elapsed() < Duration::from_secs(120) {
            let begun = std::fs::read_dir(&runs)
                .map(|d| d.flatten().any(|e| e.path().join("hash.txt").exists()))
                .unwrap_or(false);
            if begun {
                tvsyn_cli::stop_flag().store(true, Ordering::SeqCst);
                return true;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        false
    });
    let first = run(&stopped);
    assert!(watcher.join().unwrap(), "no training started");
    let e = format!("{:#}", first.expect_err("the stop ends the pipeline with an error"));
    assert!(e.contains("stopped") && e.contains("run the same command again"), "{e}");
    let interrupted: Vec<_> = std::fs::read_dir(Path::new(&stopped).join("runs"))
        .unwrap()
        .flatten()
        .filter(|e| e.path().join("checkpoint.safetensors").exists() && !e.path().join("stage.json").exists())
        .collect();
    assert!(!interrupted.is_empty(), "some training was left half done, with its checkpoint");

    tvsyn_cli::stop_flag().store(false, Ordering::SeqCst);
    run(&stopped).unwrap();
    assert_eq!(numbers(&straight), numbers(&stopped));
}
