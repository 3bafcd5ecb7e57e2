//! The policy crate's tests: gradients against finite differences, the candle decoder
//! against the plain one, determinism, resume, overfitting, generation, bad input.

use std::sync::atomic::AtomicBool;

use candle_core::{DType, Device, Tensor};
use tvsyn_decoder::SynergyDecoder;
use tvsyn_rng::Rng;
use tvsyn_synergy::Synergies;

use crate::*;

fn tiny(kind: ModelKind, layers: usize) -> ModelConfig {
    ModelConfig {
        kind,
        layers,
        hidden: 5,
        task: 3,
        m: 2,
        n: 3,
        k: 4,
        offset: -1.0,
        alpha: if kind == ModelKind::Proposed { 0.1 } else { 0.0 },
        learnable_state: kind == ModelKind::Proposed,
        position_scale: 100.0,
    }
}

fn synergies() -> Synergies {
    Synergies::random(3, 4, 4, 5).unwrap()
}

/// A wiggly line written in `samples` steps.
fn sequence(rng: &mut Rng, samples: usize, task: Vec<f64>) -> Sequence {
    let phase = rng.uniform_in(0.0, 6.0);
    let positions = (0..samples).map(|t| {
        let s = t as f64 / samples as f64;
        [0.1 * s, 0.01 * (12.0 * s + phase).sin()]
    });
    Sequence::from_rows(positions, task)
}

fn model(kind: ModelKind, layers: usize, dtype: DType) -> Model {
    let syn = (kind == ModelKind::Proposed).then(synergies);
    Model::new(tiny(kind, layers), syn, 3, dtype, &Device::Cpu).unwrap()
}

fn loss_value(model: &Model, batch: &Batch, mask: bool) -> f64 {
    let fwd = model.forward(&batch.inputs, &batch.anchors).unwrap();
    let loss = model.loss(&fwd, &batch.targets, mask.then_some(&batch.mask)).unwrap();
    loss.to_dtype(DType::F64).unwrap().to_scalar::<f64>().unwrap()
}

#[test]
fn every_gradient_matches_finite_differences() {
    let mut rng = Rng::new(1);
    let seqs = vec![sequence(&mut rng, 7, vec![-1.0, 0.0, 1.0]), sequence(&mut rng, 5, vec![1.0, 1.0, 0.0])];
    for (kind, layers) in [(ModelKind::Proposed, 1), (ModelKind::BaselineA, 1), (ModelKind::BaselineB, 2)] {
        for mask in [false, true] {
            let model = model(kind, layers, DType::F64);
            let set = TrainingSet::new(&seqs, model.config.position_scale, None).unwrap();
            let batch = set.batch(&[0, 1], Padding::Longest, DType::F64, &Device::Cpu).unwrap();
            let fwd = model.forward(&batch.inputs, &batch.anchors).unwrap();
            let grads = model.loss(&fwd, &batch.targets, mask.then_some(&batch.mask)).unwrap().backward().unwrap();
            for (name, var) in model.named_vars() {
                let analytic: Vec<f64> = grads.get(var.as_tensor()).unwrap().flatten_all().unwrap().to_vec1().unwrap();
                let original = var.as_tensor().copy().unwrap();
                let values: Vec<f64> = original.flatten_all().unwrap().to_vec1().unwrap();
                let h = 1e-6;
                for i in (0..values.len()).step_by(values.len().div_ceil(6)) {
                    let probe = |delta: f64| {
                        let mut v = values.clone();
                        v[i] += delta;
                        var.set(&Tensor::from_vec(v, original.dims(), &Device::Cpu).unwrap()).unwrap();
                        loss_value(&model, &batch, mask)
                    };
                    let numeric = (probe(h) - probe(-h)) / (2.0 * h);
                    var.set(&original).unwrap();
                    let tolerance = 1e-6 * (1.0 + numeric.abs().max(analytic[i].abs()));
                    assert!(
                        (numeric - analytic[i]).abs() < tolerance,
                        "{kind:?} mask={mask} {name}[{i}]: numeric {numeric} analytic {}",
                        analytic[i]
                    );
                }
            }
        }
    }
}

#[test]
fn candle_decoder_matches_the_plain_decoder_for_two_and_three_position_channels() {
    for m in [2, 3] {
        let synergies = Synergies::random(3, 4, 2 * m, 5).unwrap();
        let config = ModelConfig { m, ..tiny(ModelKind::Proposed, 1) };
        let model = Model::new(config, Some(synergies.clone()), 3, DType::F64, &Device::Cpu).unwrap();
        let mut rng = Rng::new(4);
        let (b, t, n) = (2, 30, 3);
        let gamma: Vec<f64> = (0..b * t * n).map(|_| if rng.uniform() < 0.2 { rng.uniform() } else { 0.0 }).collect();
        let positions = model.integrate(&Tensor::from_vec(gamma.clone(), (b, t, n), &Device::Cpu).unwrap()).unwrap();
        let positions: Vec<Vec<Vec<f64>>> = positions.to_vec3().unwrap();
        let plain = SynergyDecoder::new(synergies).unwrap();
        for (i, ours) in positions.iter().enumerate() {
            let p = plain.decode(&gamma[i * t * n..(i + 1) * t * n], &vec![0.0; m]);
            for (s, q) in ours.iter().enumerate() {
                assert_eq!(q.len(), m);
                for d in 0..m {
                    assert!((q[d] - p[m * s + d]).abs() < 1e-12, "M {m}: batch {i} step {s} channel {d}");
                }
            }
        }
    }
}

/// The card these tests' checkpoints carry (the policy crate stores it as given).
fn card() -> serde_json::Value {
    serde_json::json!({"written by": "the policy crate's tests"})
}

/// Trains a fresh model (no optimiser state, no history) into `dir`.
fn train_fresh(
    model: &Model,
    set: &TrainingSet,
    config: &TrainConfig,
    dir: &std::path::Path,
    stop: bool,
) -> Result<TrainState> {
    train(model, None, set, None, config, TrainState::default(), dir, &card(), &AtomicBool::new(stop), |_| {})
}

fn train_run(kind: ModelKind, epochs: usize, dir: &std::path::Path, resume: bool) -> TrainState {
    let mut rng = Rng::new(2);
    let seqs: Vec<Sequence> = (0..5).map(|i| sequence(&mut rng, 12 + i, vec![-1.0, 0.0, 1.0])).collect();
    let config = TrainConfig {
        epochs,
        batch: 2,
        lr: 1e-2,
        seed: 9,
        mask_padding: false,
        padding: Padding::Longest,
        checkpoint_every: 1,
        validation_every: 1,
        lr_final: None,
        keep_lowest_every: None,
    };
    let (model, adam, state) = if resume {
        let loaded = load_checkpoint(dir, DType::F32, &Device::Cpu).unwrap();
        assert_eq!(loaded.card, card(), "the card comes back as it was stored");
        (loaded.model, Some(loaded.resume), loaded.state)
    } else {
        let syn = (kind == ModelKind::Proposed).then(synergies);
        (Model::new(tiny(kind, 1), syn, 11, DType::F32, &Device::Cpu).unwrap(), None, TrainState::default())
    };
    let set = TrainingSet::new(&seqs, model.config.position_scale, None).unwrap();
    train(&model, adam, &set, None, &config, state, dir, &card(), &AtomicBool::new(false), |_| {}).unwrap()
}

/// A scratch folder removed on drop.
fn temp_dir(name: &str) -> tvsyn_files::TempDir {
    tvsyn_files::TempDir::new(&format!("policy-{name}")).expect("a temporary folder")
}

#[test]
fn training_is_deterministic_and_resumes_exactly() {
    for kind in [ModelKind::Proposed, ModelKind::BaselineA] {
        let (a, b, c) = (temp_dir("a"), temp_dir("b"), temp_dir("c"));
        let straight = train_run(kind, 4, a.path(), false);
        let again = train_run(kind, 4, b.path(), false);
        let losses = |s: &TrainState| s.history.iter().map(|r| (r.epoch, r.step, r.loss)).collect::<Vec<_>>();
        assert_eq!(losses(&straight), losses(&again), "{kind:?}: same seed, same losses");
        train_run(kind, 2, c.path(), false);
        let resumed = train_run(kind, 4, c.path(), true);
        assert_eq!(losses(&straight), losses(&resumed), "{kind:?}: resumed run differs");
        let pa = std::fs::read(a.path().join(CHECKPOINT_FILE)).unwrap();
        let load = |d: &std::path::Path| load_checkpoint(d, DType::F32, &Device::Cpu).unwrap();
        let (ma, mc) = (load(a.path()).model, load(c.path()).model);
        for ((_, x), (_, y)) in ma.named_vars().iter().zip(mc.named_vars().iter()) {
            let (x, y): (Vec<f32>, Vec<f32>) = (
                x.as_tensor().flatten_all().unwrap().to_vec1().unwrap(),
                y.as_tensor().flatten_all().unwrap().to_vec1().unwrap(),
            );
            assert_eq!(x, y);
        }
        assert!(!pa.is_empty());
    }
}

#[test]
fn training_does_not_depend_on_the_thread_count() {
    // 64 units, 40 steps, batch 4: enough work per op for a team of two (a million
    // multiply-adds per member), two layers so the input gradient is split as well.
    let mut rng = Rng::new(5);
    let seqs: Vec<Sequence> = (0..4).map(|i| sequence(&mut rng, 38 + i, vec![1.0, 0.0, -1.0])).collect();
    let config = TrainConfig {
        epochs: 2,
        batch: 4,
        lr: 1e-2,
        seed: 1,
        mask_padding: false,
        padding: Padding::Longest,
        checkpoint_every: 2,
        validation_every: 1,
        lr_final: None,
        keep_lowest_every: None,
    };
    let run = |threads: usize| {
        let model =
            Model::new(ModelConfig { hidden: 64, ..tiny(ModelKind::BaselineB, 2) }, None, 4, DType::F32, &Device::Cpu)
                .unwrap();
        let set = TrainingSet::new(&seqs, model.config.position_scale, None).unwrap();
        let dir = temp_dir(&format!("threads{threads}"));
        ThreadBudget::new(threads).enter(|| train_fresh(&model, &set, &config, dir.path(), false)).unwrap();
        let values: Vec<Vec<f32>> =
            model.named_vars().iter().map(|(_, v)| v.as_tensor().flatten_all().unwrap().to_vec1().unwrap()).collect();
        values
    };
    let (one, two) = (run(1), run(2));
    assert!(one == two, "parameters after training at 1 and 2 threads differ");
}

#[test]
fn each_model_overfits_one_demonstration() {
    let mut rng = Rng::new(3);
    let seq = vec![sequence(&mut rng, 40, vec![0.0, 1.0, -1.0])];
    for (kind, layers, lr) in
        [(ModelKind::Proposed, 1, 2e-2), (ModelKind::BaselineA, 1, 2e-2), (ModelKind::BaselineB, 2, 1e-2)]
    {
        // Four synergies that move the pen along +x, +y, -x and -y over 3 samples span
        // every displacement with non-negative activities. The activity penalty is off:
        // with it the loss cannot reach zero.
        let config = ModelConfig { hidden: 24, n: 4, k: 3, alpha: 0.0, ..tiny(kind, layers) };
        let cardinal: Vec<f64> = (0..4)
            .flat_map(|i| (0..3).flat_map(move |_| (0..4).map(move |c| if c == i { 1.0 } else { 0.0 })))
            .collect();
        let syn = (kind == ModelKind::Proposed).then(|| Synergies::new(4, 3, 4, cardinal.clone()).unwrap());
        let model = Model::new(config, syn, 1, DType::F32, &Device::Cpu).unwrap();
        let set = TrainingSet::new(&seq, model.config.position_scale, None).unwrap();
        let dir = temp_dir("overfit");
        let train_config = TrainConfig {
            epochs: 400,
            batch: 1,
            lr,
            seed: 1,
            mask_padding: false,
            padding: Padding::Longest,
            checkpoint_every: 1000,
            validation_every: 1,
            lr_final: None,
            keep_lowest_every: None,
        };
        let state = train_fresh(&model, &set, &train_config, dir.path(), false).unwrap();
        let first = state.history[0].loss;
        let last = state.history.last().unwrap().loss;
        // Positions are in centimetres: the word is 10 cm long, so an rms error of 1 mm is 0.01.
        assert!(last < 0.01 && last < first / 50.0, "{kind:?}: loss {first} -> {last}");
    }
}

#[test]
fn a_stepper_fed_the_teachers_positions_writes_the_teacher_forced_positions() {
    // Generation and training run the same model through different code (one op per step
    // against one op per sequence): fed the demonstration's own positions, the policy's
    // commands must be the positions forward() predicts from them, for every model kind.
    let mut rng = Rng::new(4);
    let seq = sequence(&mut rng, 12, vec![1.0, -1.0, 0.0]);
    for (kind, layers) in [(ModelKind::Proposed, 1), (ModelKind::BaselineA, 1), (ModelKind::BaselineB, 2)] {
        let model = model(kind, layers, DType::F64);
        let set = TrainingSet::new(std::slice::from_ref(&seq), model.config.position_scale, None).unwrap();
        let batch = set.batch(&[0], Padding::Longest, DType::F64, &Device::Cpu).unwrap();
        let forward = model.forward(&batch.inputs, &batch.anchors).unwrap();
        let predicted: Vec<Vec<f64>> = forward.positions.get(0).unwrap().to_vec2().unwrap();
        let scale = model.config.position_scale;
        let rows: Vec<&[f64]> = seq.positions.chunks_exact(2).collect();
        let mut stepper = Stepper::new(&model, rows[0], seq.task.clone()).unwrap();
        for (t, p) in predicted.iter().enumerate() {
            let command = stepper.step(rows[t]).unwrap();
            for d in 0..2 {
                assert!((command[d] * scale - p[d]).abs() < 1e-10, "{kind:?} step {t}: {command:?} vs {p:?}");
            }
        }
    }
}

#[test]
fn stepper_fed_its_own_commands_equals_the_rollout() {
    for (kind, layers) in [(ModelKind::Proposed, 1), (ModelKind::BaselineA, 1), (ModelKind::BaselineB, 2)] {
        let model = model(kind, layers, DType::F64);
        let starts = [vec![0.01, 0.02], vec![-0.03, 0.0]];
        let tasks = vec![vec![-1.0, 0.0, 1.0], vec![1.0, 1.0, 1.0]];
        let batch = rollout(&model, &starts, &tasks, 25).unwrap();
        for (i, trajectory) in batch.iter().enumerate() {
            assert_eq!(trajectory.len(), 26 * 2);
            assert_eq!(trajectory[..2], starts[i]);
            let mut stepper = Stepper::new(&model, &starts[i], tasks[i].clone()).unwrap();
            let mut p = starts[i].clone();
            for expected in trajectory.chunks_exact(2).skip(1) {
                p = stepper.step(&p).unwrap();
                assert!((p[0] - expected[0]).abs() < 1e-12 && (p[1] - expected[1]).abs() < 1e-12);
            }
            assert_eq!(stepper.output().len(), model.config.output_size());
        }
    }
}

#[test]
fn paper_sizes_have_the_expected_parameter_counts() {
    // PyTorch's LSTM: 4H(I + H + 2) per layer; the proposed model adds h0 and c0.
    let count = |kind, n| {
        let syn = (kind == ModelKind::Proposed).then(|| Synergies::random(n, 25, 4, 1).unwrap());
        Model::new(ModelConfig { k: 25, ..ModelConfig::paper(kind, n, 25) }, syn, 0, DType::F32, &Device::Cpu)
            .unwrap()
            .parameter_count()
    };
    assert_eq!(count(ModelKind::Proposed, 4), 4 * 256 * (5 + 256 + 2) + 2 * 256 + 256 * 4 + 4);
    assert_eq!(count(ModelKind::BaselineA, 4), 4 * 256 * (5 + 256 + 2) + 256 * 2 + 2);
    assert_eq!(count(ModelKind::BaselineB, 4), 4 * 256 * (5 + 256 + 2) + 2 * 4 * 256 * (256 + 256 + 2) + 256 * 2 + 2);
}

#[test]
fn bad_input_is_refused() {
    let wrong = Synergies::random(3, 4, 6, 1).unwrap();
    let e =
        Model::new(tiny(ModelKind::Proposed, 1), Some(wrong), 0, DType::F32, &Device::Cpu).err().unwrap().to_string();
    assert!(e.contains("6 channels") && e.contains("expects"), "{e}");
    assert!(matches!(
        Model::new(tiny(ModelKind::Proposed, 1), None, 0, DType::F32, &Device::Cpu),
        Err(Error::NoSynergies)
    ));
    let e = TrainingSet::new(&[], 100.0, None).err().unwrap();
    assert!(matches!(e, Error::NoSequences) && e.to_string().contains("no sequences"), "{e}");
    let dir = temp_dir("bad");
    std::fs::write(dir.path().join(CHECKPOINT_FILE), b"garbage").unwrap();
    let e = load_checkpoint(dir.path(), DType::F32, &Device::Cpu).err().unwrap().to_string();
    assert!(e.contains("not a tvsyn checkpoint"), "{e}");
    // A NaN in the data stops training with a clear error and writes nothing.
    let mut rng = Rng::new(1);
    let mut seq = sequence(&mut rng, 10, vec![0.0, 0.0, 0.0]);
    seq.positions[3 * 2] = f64::NAN;
    let model = model(ModelKind::BaselineA, 1, DType::F32);
    let set = TrainingSet::new(&[seq], 100.0, None).unwrap();
    let config = TrainConfig {
        epochs: 2,
        batch: 1,
        lr: 1e-3,
        seed: 0,
        mask_padding: false,
        padding: Padding::Longest,
        checkpoint_every: 1,
        validation_every: 1,
        lr_final: None,
        keep_lowest_every: None,
    };
    let out = temp_dir("nan");
    let e = train_fresh(&model, &set, &config, out.path(), false).err().unwrap();
    assert!(matches!(e, Error::NonFiniteLoss { epoch: 1, step: 1, .. }), "{e}");
    let e = e.to_string();
    assert!(e.contains("NaN") && e.contains("last good checkpoint"), "{e}");
    assert!(!out.path().join(CHECKPOINT_FILE).exists());
}

#[test]
fn a_stop_request_ends_the_run_with_a_checkpoint_after_the_epoch() {
    let mut rng = Rng::new(5);
    let seqs: Vec<Sequence> = (0..3).map(|_| sequence(&mut rng, 10, vec![0.0, 0.0, 0.0])).collect();
    let model = model(ModelKind::BaselineA, 1, DType::F32);
    let set = TrainingSet::new(&seqs, 100.0, None).unwrap();
    let config = TrainConfig {
        epochs: 50,
        batch: 2,
        lr: 1e-3,
        seed: 0,
        mask_padding: true,
        padding: Padding::Longest,
        checkpoint_every: 1000,
        validation_every: 1,
        lr_final: None,
        keep_lowest_every: None,
    };
    let dir = temp_dir("stop");
    let state = train_fresh(&model, &set, &config, dir.path(), true).unwrap();
    assert_eq!(state.epochs_done, 1);
    let loaded = load_checkpoint(dir.path(), DType::F32, &Device::Cpu).unwrap();
    assert_eq!(loaded.state.epochs_done, 1);
    assert_eq!(loaded.resume.adam_step, 2, "two steps of batch 2 over three sequences");
    let config: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("config.json")).unwrap()).unwrap();
    assert_eq!(config["model"]["kind"], "baseline-a");
    assert_eq!(config["epochs_done"], 1);
}

#[test]
fn fused_lstm_matches_the_plain_one_in_outputs_and_every_gradient() {
    let mut rng = Rng::new(8);
    let seqs = vec![
        sequence(&mut rng, 9, vec![-1.0, 0.0, 1.0]),
        sequence(&mut rng, 6, vec![0.0, 1.0, 1.0]),
        sequence(&mut rng, 8, vec![1.0, -1.0, 0.0]),
        sequence(&mut rng, 7, vec![0.0, 0.0, 1.0]),
        sequence(&mut rng, 9, vec![1.0, 0.0, 0.0]),
    ];
    // f64 with 5 units runs the kernels' remainder paths, with 40 units (160 gate
    // columns: full tiles of 32, 16 and 8) the vectorised tiles, against libm's exp; f32
    // with 40 units and 5 rows the tiles with the fast exp. Each value against its own
    // (1 + |value|), not against the tensor's largest.
    for (dtype, hidden, tolerance) in [(DType::F64, 5, 1e-10), (DType::F64, 40, 1e-10), (DType::F32, 40, 2e-4)] {
        for (kind, layers) in [(ModelKind::Proposed, 1), (ModelKind::BaselineA, 1), (ModelKind::BaselineB, 3)] {
            let syn = (kind == ModelKind::Proposed).then(synergies);
            let model = Model::new(ModelConfig { hidden, ..tiny(kind, layers) }, syn, 3, dtype, &Device::Cpu).unwrap();
            let set = TrainingSet::new(&seqs, model.config.position_scale, None).unwrap();
            let batch = set.batch(&[0, 1, 2, 3, 4], Padding::Longest, dtype, &Device::Cpu).unwrap();
            let run = |plain: bool| {
                let fwd = if plain {
                    model.forward_plain(&batch.inputs, &batch.anchors)
                } else {
                    model.forward(&batch.inputs, &batch.anchors)
                }
                .unwrap();
                let loss = model.loss(&fwd, &batch.targets, Some(&batch.mask)).unwrap();
                let grads = loss.backward().unwrap();
                let values = |t: &Tensor| -> Vec<f64> {
                    t.to_dtype(DType::F64).unwrap().flatten_all().unwrap().to_vec1().unwrap()
                };
                let g: Vec<Vec<f64>> =
                    model.named_vars().iter().map(|(_, v)| values(grads.get(v.as_tensor()).unwrap())).collect();
                (values(&fwd.positions), g)
            };
            let (fused, plain) = (run(false), run(true));
            for (a, b) in fused.0.iter().zip(&plain.0) {
                assert!((a - b).abs() < tolerance * (1.0 + b.abs()), "{dtype:?} {kind:?}: positions {a} vs {b}");
            }
            for ((name, _), (ga, gb)) in model.named_vars().iter().zip(fused.1.iter().zip(&plain.1)) {
                for (a, b) in ga.iter().zip(gb) {
                    assert!(
                        (a - b).abs() < tolerance * (1.0 + b.abs()),
                        "{dtype:?} {hidden} units {kind:?} {name}: gradient {a} vs {b}"
                    );
                }
            }
        }
    }
}

/// Batch 4, lr 1e-3 falling to 1e-5 along the cosine, a checkpoint and validation every epoch.
fn cosine_schedule() -> TrainConfig {
    TrainConfig {
        epochs: 3,
        batch: 4,
        lr: 1e-3,
        seed: 0,
        mask_padding: false,
        padding: Padding::Longest,
        checkpoint_every: 1,
        validation_every: 1,
        lr_final: Some(1e-5),
        keep_lowest_every: None,
    }
}

#[test]
fn the_cosine_schedule_starts_at_lr_ends_at_lr_final_and_falls_monotonically() {
    let config = TrainConfig { epochs: 11, ..cosine_schedule() };
    assert_eq!(config.lr_at(0), 1e-3);
    assert!((config.lr_at(10) - 1e-5).abs() < 1e-15);
    assert!((config.lr_at(5) - (1e-5 + 0.5 * (1e-3 - 1e-5))).abs() < 1e-12, "half way at the middle");
    assert!((1..11).all(|e| config.lr_at(e) < config.lr_at(e - 1)));
    assert_eq!(TrainConfig { lr_final: None, ..config }.lr_at(7), 1e-3);
}

#[test]
fn the_generation_step_matches_the_plain_cell() {
    let mut rng = Rng::new(12);
    for (dtype, hidden, tolerance) in [(DType::F64, 5, 1e-12), (DType::F32, 40, 1e-5)] {
        let model =
            Model::new(ModelConfig { hidden, ..tiny(ModelKind::BaselineA, 1) }, None, 2, dtype, &Device::Cpu).unwrap();
        let layer = &model.layers[0];
        let b = 6;
        let random = |rng: &mut Rng, n: usize, cols: usize| {
            let v: Vec<f64> = (0..n * cols).map(|_| rng.uniform_in(-2.0, 2.0)).collect();
            Tensor::from_vec(v, (n, cols), &Device::Cpu).unwrap().to_dtype(dtype).unwrap()
        };
        let inputs = model.config.input_size();
        let (x, h, c) = (random(&mut rng, b, inputs), random(&mut rng, b, hidden), random(&mut rng, b, hidden));
        let state = Tensor::stack(&[&h, &c], 0).unwrap();
        let next = layer.step(&crate::fused::LstmStep::new(), &layer.packed().unwrap(), &x, &state).unwrap();
        let proj = x.matmul(layer.w_ih.as_tensor()).unwrap().broadcast_add(layer.b_ih.as_tensor()).unwrap();
        let (h2, c2) = layer.step_plain(&proj, &h, &c).unwrap();
        for (a, e) in [(next.get(0).unwrap(), h2), (next.get(1).unwrap(), c2)] {
            let (a, e): (Vec<f64>, Vec<f64>) = (
                a.to_dtype(DType::F64).unwrap().flatten_all().unwrap().to_vec1().unwrap(),
                e.to_dtype(DType::F64).unwrap().flatten_all().unwrap().to_vec1().unwrap(),
            );
            for (a, e) in a.iter().zip(&e) {
                assert!((a - e).abs() < tolerance * (1.0 + e.abs()), "{dtype:?}: {a} vs {e}");
            }
        }
    }
}

/// A checkpoint of a tiny model after one epoch, in `dir`; its bytes.
fn one_epoch_checkpoint(dir: &std::path::Path) -> Vec<u8> {
    train_run(ModelKind::Proposed, 1, dir, false);
    std::fs::read(dir.join(CHECKPOINT_FILE)).unwrap()
}

/// The checkpoint `bytes` rewritten: `edit` changes its metadata JSON and its tensors.
fn rewrite_checkpoint(
    bytes: &[u8],
    edit: impl FnOnce(&mut serde_json::Value, &mut Vec<(String, Vec<usize>, Vec<u8>)>),
) -> Vec<u8> {
    let (_, header) = safetensors::SafeTensors::read_metadata(bytes).unwrap();
    let mut meta: serde_json::Value = serde_json::from_str(&header.metadata().as_ref().unwrap()["tvsyn"]).unwrap();
    let file = safetensors::SafeTensors::deserialize(bytes).unwrap();
    let mut tensors: Vec<(String, Vec<usize>, Vec<u8>)> =
        file.tensors().into_iter().map(|(n, v)| (n, v.shape().to_vec(), v.data().to_vec())).collect();
    edit(&mut meta, &mut tensors);
    let views: Vec<(String, safetensors::tensor::TensorView)> = tensors
        .iter()
        .map(|(n, s, d)| {
            (n.clone(), safetensors::tensor::TensorView::new(safetensors::Dtype::F64, s.clone(), d).unwrap())
        })
        .collect();
    let info = std::collections::HashMap::from([("tvsyn".to_string(), meta.to_string())]);
    safetensors::serialize(views, Some(info)).unwrap()
}

#[test]
fn damaged_or_foreign_checkpoints_are_refused_with_the_file_and_the_reason() {
    let dir = temp_dir("refused");
    let good = one_epoch_checkpoint(dir.path());
    let path = dir.path().join(CHECKPOINT_FILE);
    let refusal = |bytes: &[u8]| {
        std::fs::write(&path, bytes).unwrap();
        let e = load_checkpoint(dir.path(), DType::F32, &Device::Cpu).err().expect("refused").to_string();
        assert!(e.contains(&path.display().to_string()), "the error names the file: {e}");
        e
    };
    let e = refusal(&rewrite_checkpoint(&good, |meta, _| meta["format"] = "tvsyn-checkpoint/1".into()));
    assert!(
        e.contains("\"tvsyn-checkpoint/1\"") && e.contains(CHECKPOINT_FORMAT) && e.contains("train the model again"),
        "{e}"
    );
    // A version-1 document (no card) is refused by its version, not by its missing field.
    let e = refusal(&rewrite_checkpoint(&good, |meta, _| {
        meta["format"] = "tvsyn-checkpoint/1".into();
        meta.as_object_mut().unwrap().remove("card");
    }));
    assert!(e.contains("\"tvsyn-checkpoint/1\""), "{e}");
    let e = refusal(&rewrite_checkpoint(&good, |meta, _| meta["model"]["hidden"] = 6.into()));
    assert!(e.contains("param.lstm.0.w_ih has shape") && e.contains("the model needs"), "{e}");
    let e = refusal(&rewrite_checkpoint(&good, |_, tensors| tensors.retain(|t| t.0 != "adam_v.head.bias")));
    assert!(e.contains("adam_v.head.bias"), "{e}");
    let e = refusal(&good[..good.len() / 2]);
    assert!(e.contains("not a tvsyn checkpoint, or damaged"), "{e}");
    let e = refusal(&rewrite_checkpoint(&good, |meta, _| {
        meta.as_object_mut().unwrap().remove("train");
    }));
    assert!(e.contains("train"), "{e}");
    // And the untouched file still loads.
    std::fs::write(&path, &good).unwrap();
    assert!(load_checkpoint(dir.path(), DType::F32, &Device::Cpu).is_ok());
}

#[test]
fn a_run_stopped_and_resumed_on_a_decaying_rate_ends_as_the_uninterrupted_one() {
    let mut rng = Rng::new(7);
    let seqs: Vec<Sequence> = (0..5).map(|i| sequence(&mut rng, 10 + i, vec![1.0, -1.0, 0.0])).collect();
    let config = TrainConfig {
        epochs: 5,
        batch: 2,
        lr: 1e-2,
        seed: 4,
        mask_padding: false,
        padding: Padding::Batch,
        checkpoint_every: 100,
        validation_every: 1,
        lr_final: Some(1e-4),
        keep_lowest_every: None,
    };
    let fresh = || model(ModelKind::Proposed, 1, DType::F32);
    let set = TrainingSet::new(&seqs, 100.0, None).unwrap();
    let (straight_dir, stopped_dir) = (temp_dir("straight"), temp_dir("stopped"));
    let straight = train_fresh(&fresh(), &set, &config, straight_dir.path(), false).unwrap();
    // Stopped (as Ctrl-C does) after its first epoch, then resumed from the checkpoint.
    let first = train_fresh(&fresh(), &set, &config, stopped_dir.path(), true).unwrap();
    assert_eq!(first.epochs_done, 1);
    let resumed = resume_to_the_end(stopped_dir.path(), &set);
    let losses = |s: &TrainState| s.history.iter().map(|r| (r.epoch, r.step, r.loss)).collect::<Vec<_>>();
    assert_eq!(losses(&straight), losses(&resumed));
    assert_eq!(checkpoint_params(straight_dir.path()), checkpoint_params(stopped_dir.path()));
    // The seconds go on from the earlier invocations': a part that had trained 1000 s.
    let mut loaded = load_checkpoint(straight_dir.path(), DType::F32, &Device::Cpu).unwrap();
    loaded.state.history.last_mut().unwrap().seconds = 1000.0;
    let more = TrainConfig { epochs: 6, ..loaded.train.clone() };
    let never = AtomicBool::new(false);
    let state = train(
        &loaded.model,
        Some(loaded.resume),
        &set,
        None,
        &more,
        loaded.state,
        straight_dir.path(),
        &card(),
        &never,
        |_| {},
    )
    .unwrap();
    assert!(state.history.last().unwrap().seconds > 1000.0, "{:?}", state.history.last());
}

/// Resumes the run checkpointed in `dir` with its own configuration, to its last epoch.
fn resume_to_the_end(dir: &std::path::Path, set: &TrainingSet) -> TrainState {
    let loaded = load_checkpoint(dir, DType::F32, &Device::Cpu).unwrap();
    let never = AtomicBool::new(false);
    train(&loaded.model, Some(loaded.resume), set, None, &loaded.train, loaded.state, dir, &loaded.card, &never, |_| {})
        .unwrap()
}

/// The parameters of the checkpoint in `dir`.
fn checkpoint_params(dir: &std::path::Path) -> Vec<Vec<f32>> {
    let m = load_checkpoint(dir, DType::F32, &Device::Cpu).unwrap().model;
    m.named_vars().iter().map(|(_, v)| v.as_tensor().flatten_all().unwrap().to_vec1().unwrap()).collect()
}

#[test]
fn a_run_keeping_its_lowest_loss_weights_ends_with_them_and_resumes_exactly() {
    // A learning rate that rises far too high for this model: its loss falls, then
    // climbs, so the lowest measured weights are an early epoch's, not the last.
    let mut rng = Rng::new(3);
    let seqs: Vec<Sequence> = (0..6).map(|i| sequence(&mut rng, 10 + i, vec![0.0, 1.0, -1.0])).collect();
    let config = TrainConfig {
        epochs: 12,
        batch: 2,
        lr: 0.03,
        seed: 8,
        mask_padding: false,
        padding: Padding::Longest,
        checkpoint_every: 100,
        validation_every: 1,
        lr_final: Some(3.0),
        keep_lowest_every: Some(2),
    };
    let set = TrainingSet::new(&seqs, 100.0, None).unwrap();
    let (straight_dir, stopped_dir) = (temp_dir("kept-straight"), temp_dir("kept-stopped"));
    let fresh = || model(ModelKind::BaselineA, 1, DType::F32);
    let straight = train_fresh(&fresh(), &set, &config, straight_dir.path(), false).unwrap();
    let measured: Vec<(usize, f64)> =
        straight.history.iter().filter_map(|r| r.training_set_loss.map(|l| (r.epoch, l))).collect();
    assert_eq!(measured.iter().map(|m| m.0).collect::<Vec<_>>(), [2, 4, 6, 8, 10, 12]);
    let lowest = measured.iter().copied().min_by(|a, b| a.1.total_cmp(&b.1)).unwrap();
    let kept = straight.kept.unwrap();
    assert_eq!((kept.epoch, kept.loss), lowest);
    assert!(kept.epoch < 12 && kept.loss < measured[5].1 / 2.0, "the case needs a late rise: {measured:?}");
    // The checkpoint holds the kept weights: their loss is the one measured at that epoch.
    let loaded = load_checkpoint(straight_dir.path(), DType::F32, &Device::Cpu).unwrap();
    let b = set.batch(&(0..set.len()).collect::<Vec<_>>(), Padding::Longest, DType::F32, &Device::Cpu).unwrap();
    assert!((loss_value(&loaded.model, &b, false) - kept.loss).abs() <= 1e-6 * kept.loss);

    // Stopped after epoch 7 (weights of epoch 6 or earlier kept), then resumed.
    let stop = AtomicBool::new(false);
    let stopped =
        train(&fresh(), None, &set, None, &config, TrainState::default(), stopped_dir.path(), &card(), &stop, |r| {
            if r.epoch == 7 {
                stop.store(true, std::sync::atomic::Ordering::SeqCst);
            }
        })
        .unwrap();
    assert_eq!(stopped.epochs_done, 7);
    assert!(stopped.kept.is_some());
    let resumed = resume_to_the_end(stopped_dir.path(), &set);
    let losses =
        |s: &TrainState| s.history.iter().map(|r| (r.epoch, r.step, r.loss, r.training_set_loss)).collect::<Vec<_>>();
    assert_eq!(losses(&resumed), losses(&straight));
    assert_eq!(resumed.kept, straight.kept);
    assert_eq!(checkpoint_params(straight_dir.path()), checkpoint_params(stopped_dir.path()));
}

#[test]
fn candle_users_get_a_module_a_var_map_and_the_checkpoints_weights_through_a_var_builder() {
    use candle_nn::Module;
    let mut rng = Rng::new(8);
    let seqs: Vec<Sequence> = (0..3).map(|i| sequence(&mut rng, 20 + 3 * i, vec![1.0, 0.0, -1.0])).collect();
    for kind in [ModelKind::Proposed, ModelKind::BaselineB] {
        let model = model(kind, 2, DType::F64);
        let set = TrainingSet::new(&seqs, model.config.position_scale, None).unwrap();
        let batch = set.batch(&[0, 1, 2], Padding::Longest, DType::F64, &Device::Cpu).unwrap();
        // The module's positions are the teacher-forced forward's, anchored as the set anchors.
        let by_module =
            Module::forward(&model, &batch.inputs).unwrap().flatten_all().unwrap().to_vec1::<f64>().unwrap();
        let fwd = model.forward(&batch.inputs, &batch.anchors).unwrap();
        assert_eq!(by_module, fwd.positions.flatten_all().unwrap().to_vec1::<f64>().unwrap(), "{kind:?}");
        // The var map holds the model's own variables under their names.
        let map = model.var_map();
        assert_eq!(map.all_vars().len(), model.named_vars().len());
        let head = map.data().lock().unwrap()["head.bias"].clone();
        head.set(&head.as_tensor().ones_like().unwrap()).unwrap();
        assert!(model.b_out.as_tensor().to_vec1::<f64>().unwrap().iter().all(|&v| v == 1.0));
    }
    // A checkpoint's weights, read the candle way, are the model's.
    let dir = temp_dir("var-builder");
    train_run(ModelKind::Proposed, 1, dir.path(), false);
    let loaded = load_checkpoint(dir.path(), DType::F64, &Device::Cpu).unwrap();
    let bytes = std::fs::read(dir.path().join(CHECKPOINT_FILE)).unwrap();
    let vb = candle_nn::VarBuilder::from_buffered_safetensors(bytes, DType::F64, &Device::Cpu).unwrap();
    for (name, var) in loaded.model.named_vars() {
        let read = vb.pp("param").get(var.as_tensor().shape(), &name).unwrap();
        assert_eq!(
            read.flatten_all().unwrap().to_vec1::<f64>().unwrap(),
            var.as_tensor().flatten_all().unwrap().to_vec1::<f64>().unwrap(),
            "{name}"
        );
    }
}

#[test]
fn configurations_that_cannot_work_are_refused_by_field_before_any_work() {
    let schedule = cosine_schedule();
    schedule.validate().unwrap();
    let field_of = |e: Error| match e {
        Error::Config(ConfigError { field, .. }) => field,
        other => panic!("not a configuration error: {other}"),
    };
    for (bad, field) in [
        (TrainConfig { epochs: 0, ..schedule.clone() }, "epochs"),
        (TrainConfig { batch: 0, ..schedule.clone() }, "batch"),
        (TrainConfig { lr: 0.0, ..schedule.clone() }, "lr"),
        (TrainConfig { lr: f64::NAN, ..schedule.clone() }, "lr"),
        (TrainConfig { lr_final: Some(-1.0), ..schedule.clone() }, "lr_final"),
    ] {
        assert_eq!(bad.validate().unwrap_err().field, field);
    }
    for kind in [ModelKind::Proposed, ModelKind::BaselineA, ModelKind::BaselineB] {
        ModelConfig::paper(kind, 4, 25).validate().unwrap();
    }
    let paper = ModelConfig::paper(ModelKind::Proposed, 4, 25);
    for (bad, field) in [
        (ModelConfig { hidden: 0, ..paper.clone() }, "hidden"),
        (ModelConfig { layers: 0, ..paper.clone() }, "layers"),
        (ModelConfig { n: 0, ..paper.clone() }, "n"),
        (ModelConfig { alpha: -0.1, ..paper.clone() }, "alpha"),
        (ModelConfig { position_scale: 0.0, ..paper.clone() }, "position_scale"),
    ] {
        assert_eq!(bad.validate().unwrap_err().field, field);
    }
    // The model refuses them too, and training refuses a bad schedule before its first
    // step: nothing is written.
    let bad_model =
        Model::new(ModelConfig { hidden: 0, ..tiny(ModelKind::BaselineA, 1) }, None, 0, DType::F32, &Device::Cpu);
    assert_eq!(field_of(bad_model.err().unwrap()), "hidden");
    let mut rng = Rng::new(1);
    let set = TrainingSet::new(&[sequence(&mut rng, 10, vec![0.0, 0.0, 0.0])], 100.0, None).unwrap();
    let out = temp_dir("bad-schedule");
    let e = train_fresh(
        &model(ModelKind::BaselineA, 1, DType::F32),
        &set,
        &TrainConfig { batch: 0, ..schedule },
        out.path(),
        false,
    );
    assert_eq!(field_of(e.err().unwrap()), "batch");
    assert!(!out.path().join(CHECKPOINT_FILE).exists());
}

#[test]
fn the_position_loss_and_the_activity_penalty_are_means_over_the_masked_entries_only() {
    // One sequence of three steps, M = 2, N = 3; the third step is padding (mask 0).
    let model = model(ModelKind::Proposed, 1, DType::F64);
    let tensor = |values: Vec<f64>, shape: &[usize]| Tensor::from_vec(values, shape, &Device::Cpu).unwrap();
    let forward = Forward {
        positions: tensor(vec![1.0, 0.0, 2.0, 0.0, 9.0, 9.0], &[1, 3, 2]),
        output: tensor(vec![1.0, 1.0, 1.0, 3.0, 3.0, 3.0, 100.0, 100.0, 100.0], &[1, 3, 3]),
    };
    let targets = tensor(vec![0.0; 6], &[1, 3, 2]);
    let mask = tensor(vec![1.0, 1.0, 0.0], &[1, 3]);
    let value = |mask: Option<&Tensor>| {
        model.loss(&forward, &targets, mask).unwrap().to_dtype(DType::F64).unwrap().to_scalar::<f64>().unwrap()
    };
    // Masked: squared errors 1 + 4 over 2 steps x 2 channels = 1.25; activity (3 x 1 + 3 x 3)
    // over 2 steps x 3 synergies = 2; alpha 0.1.
    assert!((value(Some(&mask)) - (1.25 + 0.1 * 2.0)).abs() < 1e-12, "{}", value(Some(&mask)));
    // Unmasked, the padding counts: (1 + 4 + 81 + 81) / 6 and (3 + 9 + 300) / 9.
    let whole = 167.0 / 6.0 + 0.1 * 312.0 / 9.0;
    assert!((value(None) - whole).abs() < 1e-12, "{}", value(None));
}
