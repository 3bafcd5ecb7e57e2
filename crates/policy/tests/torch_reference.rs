//! tvsyn's policies against an independent PyTorch model (`tests/reference/policy_reference.py`
//! at the workspace root) on identical weights and inputs: the teacher-forced positions
//! and loss, every parameter's gradient, one Adam step and an autoregressive rollout, for
//! the proposed model and both baselines, in f64 and in f32.
//!
//! `cargo test` checks the committed small fixture (`tests/fixtures/torch-reference-small.safetensors`,
//! hidden 12, 24 steps, batch 2). `cargo xtask torch-reference` writes the paper's sizes
//! (hidden 256, 262 steps, batch 4) with PyTorch and runs the ignored test on them.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::Optimizer;
use safetensors::SafeTensors;
use serde::Deserialize;
use sha2::{Digest, Sha256};
use tvsyn_policy::{rollout, Adam, AdamConfig, Model, ModelConfig, ModelKind};
use tvsyn_synergy::Synergies;

#[derive(Deserialize)]
struct Meta {
    format: String,
    torch: String,
    hidden: usize,
    steps: usize,
    batch: usize,
    rollout_steps: usize,
    n: usize,
    k: usize,
    offset: f64,
    alpha: f64,
    lr: f64,
    seed: u64,
    script_sha256: String,
    inputs_sha256: String,
}

struct Fixture {
    meta: Meta,
    tensors: HashMap<String, (Vec<usize>, Vec<f64>)>,
    /// SHA-256 of the drawn tensors (weights, synergies, batch) as the script hashes them:
    /// in name order, each name and then its little-endian bytes as stored.
    inputs_sha256: String,
}

impl Fixture {
    fn load(path: &Path) -> Fixture {
        let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let (_, header) = SafeTensors::read_metadata(&bytes).expect("a safetensors file");
        let meta: Meta = serde_json::from_str(&header.metadata().as_ref().expect("metadata")["tvsyn"]).unwrap();
        assert_eq!(meta.format, "tvsyn-torch-reference/1", "{}", path.display());
        let file = SafeTensors::deserialize(&bytes).unwrap();
        let mut drawn: Vec<_> = file.tensors().into_iter().filter(|(name, _)| is_drawn(name)).collect();
        drawn.sort_by(|a, b| a.0.cmp(&b.0));
        let mut hash = Sha256::new();
        for (name, view) in &drawn {
            hash.update(name.as_bytes());
            hash.update(view.data());
        }
        let inputs_sha256 = hex(&hash.finalize());
        let tensors = file
            .tensors()
            .into_iter()
            .map(|(name, view)| {
                let values = match view.dtype() {
                    safetensors::Dtype::F64 => {
                        view.data().chunks_exact(8).map(|b| f64::from_le_bytes(b.try_into().unwrap())).collect()
                    }
                    safetensors::Dtype::F32 => {
                        view.data().chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap()) as f64).collect()
                    }
                    other => panic!("{name}: {other:?}"),
                };
                (name, (view.shape().to_vec(), values))
            })
            .collect();
        Fixture { meta, tensors, inputs_sha256 }
    }

    fn get(&self, name: &str) -> &(Vec<usize>, Vec<f64>) {
        self.tensors.get(name).unwrap_or_else(|| panic!("the fixture has no {name}"))
    }

    fn tensor(&self, name: &str, dtype: DType) -> Tensor {
        let (shape, values) = self.get(name);
        Tensor::from_vec(values.clone(), shape.as_slice(), &Device::Cpu).unwrap().to_dtype(dtype).unwrap()
    }
}

/// What the script draws a model with (`{kind}/{dtype}/{what}/...`), as opposed to what
/// PyTorch computes from it.
fn is_drawn(name: &str) -> bool {
    let what = name.split('/').nth(2).unwrap_or("");
    ["weights", "synergies", "inputs", "targets", "anchors", "tasks"].contains(&what)
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Where the fixture no longer says what made it: the script it records is not the
/// committed script, or its drawn tensors are not the ones it recorded.
fn provenance_errors(fx: &Fixture) -> Vec<String> {
    let script = workspace().join("tests/reference/policy_reference.py");
    let bytes = std::fs::read(&script).unwrap_or_else(|e| panic!("{}: {e}", script.display()));
    let script_sha256 = hex(&Sha256::digest(&bytes));
    let mut errors = Vec::new();
    if script_sha256 != fx.meta.script_sha256 {
        errors.push(format!(
            "made by a script of SHA-256 {}, the committed one is {script_sha256}: rewrite it with `cargo xtask torch-reference --fixture`",
            fx.meta.script_sha256
        ));
    }
    if fx.inputs_sha256 != fx.meta.inputs_sha256 {
        errors.push(format!(
            "its drawn tensors hash to {}, it records {} (seed {}): the file was changed after the script wrote it",
            fx.inputs_sha256, fx.meta.inputs_sha256, fx.meta.seed
        ));
    }
    errors
}

/// One comparison: the largest difference relative to the reference tensor's largest
/// magnitude, and the relative difference of their norms.
struct Row {
    what: String,
    max_relative: f64,
    norm_relative: f64,
}

fn compare(what: String, ours: &[f64], theirs: &[f64]) -> Row {
    assert_eq!(ours.len(), theirs.len(), "{what}: {} values against {}", ours.len(), theirs.len());
    assert!(ours.iter().all(|v| v.is_finite()), "{what}: not finite");
    let scale = theirs.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(f64::MIN_POSITIVE);
    let max_diff = ours.iter().zip(theirs).fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    let diff_norm = ours.iter().zip(theirs).map(|(a, b)| (a - b).powi(2)).sum::<f64>().sqrt();
    let norm = theirs.iter().map(|b| b * b).sum::<f64>().sqrt().max(f64::MIN_POSITIVE);
    Row { what, max_relative: max_diff / scale, norm_relative: diff_norm / norm }
}

fn values(t: &Tensor) -> Vec<f64> {
    t.to_dtype(DType::F64).unwrap().flatten_all().unwrap().to_vec1().unwrap()
}

/// Every comparison of one model kind in one dtype.
fn check_model(fx: &Fixture, kind: ModelKind, dtype: DType) -> Vec<Row> {
    let (key, layers) = match kind {
        ModelKind::Proposed => ("proposed", 1),
        ModelKind::BaselineA => ("baseline-a", 1),
        ModelKind::BaselineB => ("baseline-b", 3),
    };
    let prefix = format!("{key}/{}", if dtype == DType::F64 { "float64" } else { "float32" });
    let m = &fx.meta;
    let config = ModelConfig {
        kind,
        layers,
        hidden: m.hidden,
        task: 3,
        m: 2,
        n: m.n,
        k: m.k,
        offset: m.offset,
        alpha: if kind == ModelKind::Proposed { m.alpha } else { 0.0 },
        learnable_state: kind == ModelKind::Proposed,
        position_scale: 100.0,
    };
    let synergies = (kind == ModelKind::Proposed).then(|| {
        let (shape, v) = fx.get(&format!("{prefix}/synergies"));
        Synergies::new(shape[0], shape[1], shape[2], v.clone()).unwrap()
    });
    let model = Model::new(config, synergies, 0, dtype, &Device::Cpu).unwrap();
    for (name, var) in model.named_vars() {
        var.set(&fx.tensor(&format!("{prefix}/weights/{name}"), dtype)).unwrap();
    }
    let (inputs, targets, anchors) = (
        fx.tensor(&format!("{prefix}/inputs"), dtype),
        fx.tensor(&format!("{prefix}/targets"), dtype),
        fx.tensor(&format!("{prefix}/anchors"), dtype),
    );
    let label = |what: &str| format!("{key} {dtype:?} {what}");
    let mut rows = Vec::new();
    let fwd = model.forward(&inputs, &anchors).unwrap();
    rows.push(compare(label("positions"), &values(&fwd.positions), &fx.get(&format!("{prefix}/positions")).1));
    rows.push(compare(label("head output"), &values(&fwd.output), &fx.get(&format!("{prefix}/output")).1));
    let loss = model.loss(&fwd, &targets, None).unwrap();
    rows.push(compare(label("loss"), &values(&loss), &fx.get(&format!("{prefix}/loss")).1));
    let grads = loss.backward().unwrap();
    for (name, var) in model.named_vars() {
        let g = grads.get(var.as_tensor()).unwrap_or_else(|| panic!("no gradient for {name}"));
        rows.push(compare(label(&format!("grad {name}")), &values(g), &fx.get(&format!("{prefix}/grad/{name}")).1));
    }
    // One Adam step from PyTorch's own gradient: the loss sum(p * g) has gradient g
    // exactly. (From tvsyn's gradient instead, f32 rounding of the gradients near Adam's
    // eps = 1e-8 moves those elements' first update, lr g / (|g| + eps), by up to a tenth
    // of lr: a property of f32, not of either implementation; the f64 rows show it.)
    let vars: Vec<&Var> = model.named_vars().into_iter().map(|(_, v)| v).collect();
    let initial: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().copy().unwrap()).collect();
    let mut adam = Adam::from_slice(&vars, AdamConfig::new(m.lr)).unwrap();
    let mut surrogate = Tensor::zeros((), dtype, &Device::Cpu).unwrap();
    for (name, var) in model.named_vars() {
        let g = fx.tensor(&format!("{prefix}/grad/{name}"), dtype);
        surrogate = (surrogate + (var.as_tensor() * g).unwrap().sum_all().unwrap()).unwrap();
    }
    adam.backward_step(&surrogate).unwrap();
    for (name, var) in model.named_vars() {
        let after = values(var.as_tensor());
        rows.push(compare(label(&format!("adam {name}")), &after, &fx.get(&format!("{prefix}/adam/{name}")).1));
    }
    // The same step from tvsyn's own gradient, shown for f64 only (see above).
    if dtype == DType::F64 {
        for (var, start) in vars.iter().zip(&initial) {
            var.set(start).unwrap();
        }
        let mut adam = Adam::from_slice(&vars, AdamConfig::new(m.lr)).unwrap();
        adam.backward_step(&loss).unwrap();
        for (name, var) in model.named_vars() {
            let after = values(var.as_tensor());
            let what = label(&format!("adam from our gradient {name}"));
            rows.push(compare(what, &after, &fx.get(&format!("{prefix}/adam/{name}")).1));
        }
    }
    // The rollout starts from the batch's first positions (model units; tvsyn takes metres).
    let scale = model.config.position_scale;
    let starts: Vec<Vec<f64>> = values(&anchors).chunks(2).map(|p| vec![p[0] / scale, p[1] / scale]).collect();
    let tasks: Vec<Vec<f64>> = fx.get(&format!("{prefix}/tasks")).1.chunks(3).map(<[f64]>::to_vec).collect();
    let trajectories = rollout(&model, &starts, &tasks, m.rollout_steps).unwrap();
    let ours: Vec<f64> = trajectories.iter().flatten().map(|v| v * scale).collect();
    rows.push(compare(label("rollout"), &ours, &fx.get(&format!("{prefix}/rollout")).1));
    rows
}

/// Checks every model in both dtypes; prints the table; returns the worst row of each dtype.
fn check(path: &Path, f64_tolerance: f64, f32_tolerance: f64) {
    let fx = Fixture::load(path);
    println!(
        "{}: PyTorch {}, hidden {}, {} steps, batch {}, rollout {} steps",
        path.display(),
        fx.meta.torch,
        fx.meta.hidden,
        fx.meta.steps,
        fx.meta.batch,
        fx.meta.rollout_steps
    );
    println!("| what | max |diff| / max |reference| | ||diff|| / ||reference|| |\n|---|---|---|");
    let mut failures = Vec::new();
    for dtype in [DType::F64, DType::F32] {
        let tolerance = if dtype == DType::F64 { f64_tolerance } else { f32_tolerance };
        for kind in [ModelKind::Proposed, ModelKind::BaselineA, ModelKind::BaselineB] {
            for row in check_model(&fx, kind, dtype) {
                println!("| {} | {:.2e} | {:.2e} |", row.what, row.max_relative, row.norm_relative);
                if row.max_relative > tolerance {
                    failures.push(format!("{}: {:.2e} > {tolerance:.0e}", row.what, row.max_relative));
                }
            }
        }
    }
    assert!(failures.is_empty(), "differences above the tolerance:\n{}", failures.join("\n"));
}

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

#[test]
fn the_committed_fixture_was_made_by_the_committed_script_from_the_inputs_it_holds() {
    let fx = Fixture::load(&workspace().join("tests/fixtures/torch-reference-small.safetensors"));
    let errors = provenance_errors(&fx);
    assert!(errors.is_empty(), "tests/fixtures/torch-reference-small.safetensors: {}", errors.join("; "));
}

#[test]
fn the_policies_match_the_pytorch_reference_on_the_committed_fixture() {
    check(&workspace().join("tests/fixtures/torch-reference-small.safetensors"), 1e-10, 1e-5);
}

/// The paper's sizes: `cargo xtask torch-reference` writes the file with PyTorch and
/// runs this with TVSYN_TORCH_REFERENCE set to it.
#[test]
#[ignore = "needs a file written by PyTorch: cargo xtask torch-reference"]
fn the_policies_match_the_pytorch_reference_at_the_papers_sizes() {
    let path = std::env::var_os("TVSYN_TORCH_REFERENCE").expect("TVSYN_TORCH_REFERENCE names the reference file");
    check(Path::new(&path), 1e-10, 1e-5);
}
