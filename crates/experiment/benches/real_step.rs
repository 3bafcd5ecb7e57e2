//! The real training step, timed two ways in one run: `tvsyn train`'s proposed N4 K25
//! configuration (`--epochs 12 --lr 1e-3 --alpha 0.01`, validation every epoch, the
//! training-set loss every 10) on the committed corpus: its 48 learned demonstrations padded
//! to the longest, their inputs and task signals, the loss through the fixed decoder with the
//! activity penalty, Adam, and the validation on the 33 unlearned ones.
//!
//! - `bench`: ten epochs' work as the trainer does it (`tvsyn_policy::train_epoch` and
//!   `losses_due`: the steps, the validation every epoch, the training-set loss at the tenth),
//!   on the model and sets of that run's checkpoint, per step, the fastest of three rounds;
//! - `tvsyn train`: the training itself (`train_policy`, what the command runs), from its
//!   own history: epochs 2 to 11 (the first warms up, the last also saves), per step, the
//!   fastest of three runs: the same statistic on both sides, the two in turns.
//!
//! cargo bench --workspace --bench real_step   (threads: TVSYN_THREADS, else every core)

use std::path::Path;
use std::time::Instant;

use candle_core::{DType, Device};
use candle_nn::Optimizer;
use tvsyn_demos::{Demonstration, Split};
use tvsyn_experiment::extraction::{extract_to_file, AlgorithmOptions, ExtractOptions};
use tvsyn_experiment::generation::sequences;
use tvsyn_experiment::policy_training::{train_policy, TrainRequest};
use tvsyn_experiment::{Cancel, Quiet};
use tvsyn_policy::{load_checkpoint, losses_due, train_epoch, Adam, AdamConfig, ModelKind, TrainConfig, TrainingSet};

/// Epochs of the `tvsyn train` run; its figure is of the ten after the first.
const EPOCHS: usize = 12;
/// Rounds of each side's ten epochs (the fastest is kept).
const ROUNDS: usize = 3;

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let source = root.join("datasets/jqk-synthetic");
    let corpus = tvsyn_demos::files::load(&source).expect("the committed corpus");
    let dir = tvsyn_files::TempDir::new("real-step").expect("a temporary folder");
    let synergy_file = dir.path().join("n4k25.safetensors");
    let options = ExtractOptions { n: 4, k: 25, seed: 0, restarts: 1, algorithm: AlgorithmOptions::default() };
    extract_to_file(&corpus, "datasets/jqk-synthetic", &options, &synergy_file, &Quiet).expect("the synergies");

    let out = dir.path().join("run");
    let request = TrainRequest {
        synergies: Some(synergy_file),
        epochs: Some(EPOCHS),
        lr: Some(1e-3),
        alpha: 0.01,
        ..TrainRequest::new(ModelKind::Proposed, out.clone())
    };
    let train = || {
        std::fs::remove_dir_all(&out).ok();
        let trained =
            train_policy(&request, &corpus, "datasets/jqk-synthetic", &Quiet, Cancel::never()).expect("training");
        let (first, last) = (&trained.state.history[0], &trained.state.history[10]);
        1000.0 * (last.seconds - first.seconds) / (last.step - first.step) as f64
    };
    let mut train_ms = train();

    let loaded = load_checkpoint(&out, DType::F32, &Device::Cpu).expect("the run's checkpoint");
    let (model, config) = (&loaded.model, &loaded.train);
    let set = |split: Split| {
        let demos: Vec<&Demonstration> = corpus.with_split(split).collect();
        TrainingSet::new(&sequences(&corpus, &demos), model.config.position_scale, None).expect("a training set")
    };
    let (train_set, validation) = (set(Split::Learned), set(Split::Unlearned));
    let vars: Vec<&candle_core::Var> = model.named_vars().into_iter().map(|(_, v)| v).collect();
    let mut adam = Adam::from_slice(&vars, AdamConfig::new(config.lr)).expect("Adam");
    let mut bench = || {
        let (started, steps) = (Instant::now(), adam.steps);
        for epoch in 0..10 {
            train_epoch(model, &mut adam, &train_set, config, epoch, &out).expect("an epoch");
            losses_due(model, &train_set, Some(&validation), config, epoch).expect("the epoch's losses");
        }
        1000.0 * started.elapsed().as_secs_f64() / (adam.steps - steps) as f64
    };
    // The two in turns, so that a slow minute of the machine falls on both.
    let mut bench_ms = bench();
    for _ in 1..ROUNDS {
        train_ms = train_ms.min(train());
        bench_ms = bench_ms.min(bench());
    }
    report(&train_set, config, bench_ms, train_ms);
}

fn report(train_set: &TrainingSet, config: &TrainConfig, bench_ms: f64, train_ms: f64) {
    let longest = train_set.lengths().iter().max().copied().unwrap_or(0);
    println!(
        "proposed N4 K25, batch {}, {} learned demonstrations padded to {longest} steps, validation every epoch, {} threads, {}",
        config.batch,
        train_set.len(),
        tvsyn_policy::threads(),
        tvsyn_experiment::cpu_model()
    );
    println!("bench (ten epochs' work, the fastest of {ROUNDS} rounds): {bench_ms:.1} ms per step");
    println!(
        "tvsyn train (epochs 2 to 11 of its own run, the fastest of {ROUNDS} runs): {train_ms:.1} ms per step; bench / train = {:.3}",
        bench_ms / train_ms
    );
}
