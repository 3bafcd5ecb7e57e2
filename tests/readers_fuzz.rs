//! Every file reader fed damaged and random bytes: never a panic, always an error that
//! names the file. The damage is seeded (bit flips, cut, inserted and overwritten runs,
//! bytes of another file), a few hundred cases per reader, so the run is bounded and
//! the same everywhere; a failure names the case to replay.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::Path;

use tvsyn_e2e::{root, tvsyn, TempDir};
use tvsyn_rng::Rng;

const CASES: usize = 300;

/// `bytes` damaged in one of several ways, chosen by `rng`.
fn mutate(bytes: &[u8], rng: &mut Rng) -> Vec<u8> {
    let mut out = bytes.to_vec();
    let at = |rng: &mut Rng, len: usize| if len == 0 { 0 } else { rng.below(len) };
    match rng.below(6) {
        0 => {
            for _ in 0..1 + rng.below(8) {
                let i = at(rng, out.len());
                if let Some(b) = out.get_mut(i) {
                    *b ^= 1 << rng.below(8);
                }
            }
        }
        1 => out.truncate(at(rng, out.len())),
        2 => {
            let i = at(rng, out.len());
            let run: Vec<u8> = (0..1 + rng.below(64)).map(|_| rng.below(256) as u8).collect();
            out.splice(i..i, run);
        }
        3 => {
            let i = at(rng, out.len());
            let end = (i + 1 + rng.below(256)).min(out.len());
            for b in &mut out[i..end] {
                *b = rng.below(256) as u8;
            }
        }
        4 => {
            let (i, j) = (at(rng, out.len()), at(rng, out.len()));
            let (lo, hi) = (i.min(j), i.max(j));
            out.drain(lo..hi);
        }
        _ => out = (0..rng.below(2048)).map(|_| rng.below(256) as u8).collect(),
    }
    out
}

/// Runs `read` on `CASES` damaged copies of `good` written to `path`; each must return
/// (not panic), and each error must name `named`.
fn fuzz(name: &str, good: &[u8], path: &Path, named: &Path, read: impl Fn() -> Result<(), String>) {
    let mut rng = Rng::new(0x5eed).fork(name.len() as u64);
    let mut refused = 0;
    for case in 0..CASES {
        let bytes = mutate(good, &mut rng);
        std::fs::write(path, &bytes).unwrap();
        match catch_unwind(AssertUnwindSafe(&read)) {
            Ok(Ok(())) => {}
            Ok(Err(e)) => {
                refused += 1;
                assert!(
                    e.contains(&named.display().to_string()),
                    "{name} case {case}: the error does not name the file: {e}"
                );
            }
            Err(_) => panic!("{name} case {case}: the reader panicked on {} bytes", bytes.len()),
        }
    }
    assert!(refused > CASES / 2, "{name}: only {refused} of {CASES} damaged files were refused");
    std::fs::write(path, good).unwrap();
    assert_eq!(read(), Ok(()), "{name}: the undamaged file reads");
}

#[test]
fn damaged_corpus_files_give_errors_naming_the_file() {
    let dir = TempDir::new("fuzz-corpus");
    let corpus = tvsyn_demos::files::load(&root().join("datasets/jqk-synthetic/corpus.mcap")).unwrap();
    let small = tvsyn_demos::Corpus::new(corpus.demos()[..2].to_vec()).unwrap();
    let mcap = dir.path().join("corpus.mcap");
    tvsyn_demos::files::mcap_corpus::write_corpus(&small, &mcap).unwrap();
    let good = std::fs::read(&mcap).unwrap();
    let load = |p: &Path| tvsyn_demos::files::load(p).map(|_| ()).map_err(|e| e.to_string());
    fuzz("mcap", &good, &mcap, &mcap, || load(&mcap));

    let folder = dir.path().join("csv");
    tvsyn_demos::files::csv::write_corpus(&small, &folder).unwrap();
    let index = folder.join("index.csv");
    let good_index = std::fs::read(&index).unwrap();
    fuzz("csv index", &good_index, &index, &index, || load(&folder));
    let first =
        folder.join(std::fs::read_to_string(&index).unwrap().lines().nth(1).unwrap().split(',').next().unwrap());
    let good_data = std::fs::read(&first).unwrap();
    fuzz("csv data", &good_data, &first, &first, || load(&folder));
}

#[test]
fn damaged_checkpoints_synergy_files_and_arm_configurations_give_errors_naming_the_file() {
    let dir = TempDir::new("fuzz-files");
    let demos = root().join("datasets/jqk-synthetic");
    let synergies = dir.join("s.safetensors");
    let run = dir.join("run");
    let demos = demos.display().to_string();
    tvsyn(&[
        "synergy",
        "extract",
        "--demos",
        &demos,
        "--n",
        "2",
        "--k",
        "5",
        "--max-iterations",
        "3",
        "--out",
        &synergies,
    ])
    .unwrap();
    tvsyn(&[
        "train",
        "--model",
        "proposed",
        "--demos",
        &demos,
        "--synergies",
        &synergies,
        "--epochs",
        "1",
        "--hidden",
        "4",
        "--out",
        &run,
    ])
    .unwrap();

    let synergy_file = Path::new(&synergies);
    let good = std::fs::read(synergy_file).unwrap();
    fuzz("synergy file", &good, synergy_file, synergy_file, || {
        tvsyn_experiment::synergy_file::read_synergies(synergy_file).map(|_| ()).map_err(|e| format!("{e:#}"))
    });

    let checkpoint = Path::new(&run).join(tvsyn_policy::CHECKPOINT_FILE);
    let good = std::fs::read(&checkpoint).unwrap();
    fuzz("checkpoint", &good, &checkpoint, &checkpoint, || {
        tvsyn_policy::load_checkpoint(&checkpoint, candle_core::DType::F32, &candle_core::Device::Cpu)
            .map(|_| ())
            .map_err(|e| e.to_string())
    });

    let config = dir.path().join("arm.json");
    let good = serde_json::to_vec_pretty(&tvsyn_experiment::arm::RobotConfig::default()).unwrap();
    let args = tvsyn_cli::robot::ArmArgs { config: Some(config.clone()), policy_hz: None, no_friction: false };
    fuzz("arm configuration", &good, &config, &config, || args.config().map(|_| ()).map_err(|e| format!("{e:#}")));
}
