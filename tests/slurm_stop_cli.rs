//! A stop asked for while the submitting command fits the synergies (Ctrl-C, SIGTERM)
//! submits nothing. Its own test binary: the stop flag is one per process.

use std::path::Path;
use std::sync::atomic::Ordering;

use tvsyn_e2e::{tvsyn, tvsyn_error, TempDir};

#[test]
fn a_stop_during_the_synergy_fit_submits_no_job() {
    let dir = TempDir::new("slurm-stop");
    let demos = dir.join("demos");
    tvsyn(&["demos", "generate", "--seed", "5", "--trials", "1", "--out", &demos]).unwrap();
    let out = dir.join("run");
    // Asked for before the command polls: it is there when the fit is done.
    tvsyn_cli::stop_flag().store(true, Ordering::SeqCst);
    let e = tvsyn_error(&[
        "reproduce-paper",
        "--profile",
        "smoke",
        "--demos",
        &demos,
        "--seeds",
        "1",
        "--executor",
        "slurm",
        "--out",
        &out,
    ]);
    tvsyn_cli::stop_flag().store(false, Ordering::SeqCst);
    assert!(e.contains("stopped"), "{e}");
    assert!(!Path::new(&out).join("slurm").exists(), "something was submitted");
    assert!(Path::new(&out).join("synergies").exists(), "the fit was kept for the next run");
}
