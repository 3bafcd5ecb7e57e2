//! The pipeline as a library (`tvsyn_experiment`), driven as a program would: a
//! cancelled run stops with its synergies saved and no training done, the same call
//! then finishes, its typed report is what report.json holds, a second seed continues
//! the run, and another experiment into the same folder is refused with the variant a
//! caller matches.

use std::sync::atomic::AtomicBool;

use tvsyn_demos::files::mcap_corpus;
use tvsyn_demos::synth::{generate_corpus, SynthConfig};
use tvsyn_e2e::TempDir;
use tvsyn_experiment::{run, Cancel, Error, Experiment, FolderState, Profile, Quiet, Report, Threads};

#[test]
fn a_program_runs_cancels_resumes_and_reads_the_typed_report() {
    let dir = TempDir::new("experiment-lib");
    let demos = dir.path().join("corpus.mcap");
    let corpus = generate_corpus(&SynthConfig { seed: 5, trials_per_pattern: 1, ..SynthConfig::default() }).unwrap();
    mcap_corpus::write_corpus(&corpus, &demos).unwrap();
    let out = dir.path().join("results");
    let experiment = Experiment { seeds: Some(1), out: Some(out.clone()), ..Experiment::new(Profile::Smoke, &demos) };
    let threads = Threads { jobs: 2, cores: 2, per_training: None };

    let cancelled = AtomicBool::new(true);
    let err = run(&experiment, &threads, &Quiet, Cancel::new(&cancelled)).unwrap_err();
    assert!(matches!(err, Error::Stopped), "{err}");
    assert_eq!(tvsyn_experiment::folder_state(&experiment, &corpus), FolderState::ThisRun);
    assert!(out.join("synergies/N4_K25.safetensors").exists(), "the synergies are kept");
    let prepared = tvsyn_experiment::prepare(&experiment, &Quiet).unwrap();
    let trainings = prepared.trainings();
    // A prepared folder is held: another run of it waits until it is let go.
    assert!(matches!(run(&experiment, &threads, &Quiet, Cancel::never()), Err(Error::InUse(_))));
    drop(prepared);
    assert_eq!(trainings.len(), 5, "five models, one seed");
    assert!(trainings.iter().all(|t| !t.done), "no training ran after the cancel");

    let report = run(&experiment, &threads, &Quiet, Cancel::never()).unwrap();
    assert_eq!(report.profile, "smoke");
    assert_eq!(report.demos.count, 27);
    assert_eq!(report.table4.autoregressive.len(), 5);
    for (model, entry) in &report.table4.autoregressive {
        let r = &entry.rates;
        assert_eq!((r.seeds, r.n_learned, r.n_unlearned), (1, 16, 11), "{model}");
        assert!(((16.0 * r.learned + 11.0 * r.unlearned) / 27.0 - r.total).abs() < 1e-9, "{model}");
    }
    assert!(!report.table4.robot.contains_key("baseline_a"));
    let on_disk: Report = serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    let value = |r: &Report| serde_json::to_value((&r.table3, &r.table4, &r.parameters, &r.schedules)).unwrap();
    assert_eq!(value(&on_disk), value(&report), "report.json is the returned report");

    let default_seeds = Experiment { seeds: None, ..experiment.clone() };
    assert!(
        matches!(tvsyn_experiment::folder_state(&default_seeds, &corpus), FolderState::Other(_)),
        "the profile's default count (2) does not silently change a folder of 1 seed"
    );
    let more_seeds = Experiment { seeds: Some(2), ..experiment.clone() };
    assert_eq!(
        tvsyn_experiment::folder_state(&more_seeds, &corpus),
        FolderState::ThisRun,
        "another seed count, asked for, continues the run"
    );
    let trainings = tvsyn_experiment::prepare(&more_seeds, &Quiet).unwrap().trainings();
    let done: Vec<u64> = trainings.iter().filter(|t| t.done).map(|t| t.seed).collect();
    assert_eq!((trainings.len(), done), (10, vec![0; 5]), "seed 0's trainings are kept, seed 1's to do");
    let job_of_one_seed = tvsyn_experiment::open_prepared(&experiment, &Quiet).unwrap();
    assert_eq!(job_of_one_seed.trainings().len(), 5, "a job submitted with the earlier count still opens the run");

    let other = Experiment { profile: Profile::Regression, ..experiment.clone() };
    match run(&other, &threads, &Quiet, Cancel::never()) {
        Err(Error::ForeignFolder { folder, holds }) => {
            assert_eq!(folder, out);
            assert!(holds.contains("profile smoke"), "{holds}");
        }
        other => panic!("another run's folder was not refused: {:?}", other.map(|r| r.profile)),
    }
}
