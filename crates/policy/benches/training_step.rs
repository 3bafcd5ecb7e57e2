//! Training-step and generation speed of the fused LSTM against candle_nn's LSTM, in
//! one run, with the achieved GFLOP/s against a large matrix product on one core.
//!
//! cargo xtask bench   (or: cargo bench -p tvsyn-policy --bench training_step)
//!
//! A training step is forward, loss, backward and the Adam update, at 190 samples.
//! Arguments select cases for profiling one: `-- Proposed/4 --fused-only` runs only the
//! fused training step of the proposed model at batch 4 (the matrix-product reference
//! always runs); `-- BaselineB --generate-only` only the generation of 81 x 280.
//!
//! Each figure is the median of repeated runs after a warm-up. Threads: the fused ops
//! use `tvsyn_policy::threads()` (TVSYN_THREADS, else every core); candle's own ops
//! whatever CANDLE_NUM_THREADS / RAYON_NUM_THREADS say (the xtask sets 1: docs/notes/2026-12-22-training-studies.md).
//! It prints the CPU it ran on and the instruction set the fused ops chose first; with
//! TVSYN_BENCH_JSON set it also writes the fused step times there (for the xtask's
//! comparison with PyTorch).

use std::time::{Duration, Instant};

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::rnn::{LSTMConfig, RNN};
use candle_nn::{Optimizer, VarBuilder, VarMap};
use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, Par};
use tvsyn_policy::{
    rollout, Adam, AdamConfig, Batch, Model, ModelConfig, ModelKind, Padding, Sequence, ThreadBudget, TrainingSet,
};
use tvsyn_synergy::Synergies;

const SAMPLES: usize = 190;

/// Median seconds of `f` over repeats filling about `budget` (at least 3, at most 25).
fn median_seconds(budget: Duration, mut f: impl FnMut()) -> f64 {
    f();
    let mut times = Vec::new();
    let start = Instant::now();
    while times.len() < 3 || (start.elapsed() < budget && times.len() < 25) {
        let t = Instant::now();
        f();
        times.push(t.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}

fn sequences(count: usize) -> Vec<Sequence> {
    (0..count)
        .map(|i| {
            Sequence::from_rows(
                (0..=SAMPLES).map(|t| [0.0005 * t as f64, 0.01 * (0.1 * t as f64 + i as f64).sin()]),
                vec![-1.0, 0.0, 1.0],
            )
        })
        .collect()
}

/// candle_nn's LSTM stack with the model's head, decoder and loss: the "plain" step.
struct PlainLstm {
    layers: Vec<candle_nn::LSTM>,
    vars: Vec<Var>,
}

impl PlainLstm {
    fn new(model: &Model) -> Self {
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let c = &model.config;
        let layers = (0..c.layers)
            .map(|l| {
                let input = if l == 0 { c.input_size() } else { c.hidden };
                let config = LSTMConfig { layer_idx: l, ..Default::default() };
                candle_nn::lstm(input, c.hidden, config, vb.pp("lstm")).unwrap()
            })
            .collect();
        let mut vars = varmap.all_vars();
        vars.extend(model.named_vars().into_iter().filter(|(n, _)| n.starts_with("head")).map(|(_, v)| v.clone()));
        PlainLstm { layers, vars }
    }

    fn loss(&self, model: &Model, batch: &Batch) -> Tensor {
        let mut features = batch.inputs.clone();
        for layer in &self.layers {
            let states = layer.seq(&features).unwrap();
            features = layer.states_to_tensor(&states).unwrap();
        }
        let fwd = model.finish(&features, &batch.anchors).unwrap();
        model.loss(&fwd, &batch.targets, None).unwrap()
    }

    /// Generation's work with candle_nn's cell: `steps` steps of `count` rows, each
    /// through every layer and the head, its output read back as ours is.
    fn generate(&self, model: &Model, count: usize, steps: usize) {
        let mut states: Vec<_> = self.layers.iter().map(|l| l.zero_state(count).unwrap()).collect();
        let input = Tensor::zeros((count, model.config.input_size()), DType::F32, &Device::Cpu).unwrap();
        for _ in 0..steps {
            let mut x = input.clone();
            for (layer, state) in self.layers.iter().zip(states.iter_mut()) {
                *state = layer.step(&x, state).unwrap();
                x = state.h().clone();
            }
            let head = x.matmul(model.w_out.as_tensor()).unwrap().broadcast_add(model.b_out.as_tensor()).unwrap();
            std::hint::black_box(head.to_vec2::<f32>().unwrap());
        }
    }
}

/// Multiply-adds x 2 of one training step's LSTM work: forward, then backward (the
/// input and recurrent gradients and the weight gradients: twice the forward).
fn lstm_flops(config: &ModelConfig, batch: usize) -> f64 {
    let per_step: usize = (0..config.layers)
        .map(|l| {
            let input = if l == 0 { config.input_size() } else { config.hidden };
            2 * batch * (input + config.hidden) * 4 * config.hidden
        })
        .sum();
    3.0 * (per_step * SAMPLES) as f64
}

/// One training step of the fused model: forward, loss, backward, Adam.
fn fused_step(model: &Model, batch: &Batch, adam: &mut Adam) {
    let fwd = model.forward(&batch.inputs, &batch.anchors).unwrap();
    adam.backward_step(&model.loss(&fwd, &batch.targets, None).unwrap()).unwrap();
}

fn adam_for(model: &Model) -> Adam {
    let vars: Vec<&Var> = model.named_vars().into_iter().map(|(_, v)| v).collect();
    Adam::from_slice(&vars, AdamConfig::new(1e-4)).unwrap()
}

fn new_model(kind: ModelKind) -> Model {
    let synergies = (kind == ModelKind::Proposed).then(|| Synergies::random(4, 25, 4, 1).unwrap());
    Model::new(ModelConfig::paper(kind, 4, 25), synergies, 0, DType::F32, &Device::Cpu).unwrap()
}

fn batch_of(model: &Model, size: usize) -> Batch {
    let set = TrainingSet::new(&sequences(size), model.config.position_scale, None).unwrap();
    set.batch(&(0..size).collect::<Vec<_>>(), Padding::Longest, DType::F32, &Device::Cpu).unwrap()
}

/// Generation of `count` trajectories of `steps` steps, all in one batch.
fn generate_seconds(model: &Model, budget: Duration, count: usize, steps: usize) -> f64 {
    let starts = vec![vec![0.0, 0.0]; count];
    let tasks = vec![vec![-1.0, 0.0, 1.0]; count];
    median_seconds(budget, || {
        rollout(model, &starts, &tasks, steps).unwrap();
    })
}

/// The CPU's model name and its L2 cache per core, as Linux reports them.
fn cpu() -> String {
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let model = info
        .lines()
        .find_map(|l| l.strip_prefix("model name").and_then(|r| r.split(':').nth(1)))
        .map_or("unknown CPU".to_string(), |m| m.trim().to_string());
    let l2 = std::fs::read_to_string("/sys/devices/system/cpu/cpu0/cache/index2/size").unwrap_or_default();
    format!("{model}, {} cores, L2 {} per core", std::thread::available_parallelism().map_or(1, |n| n.get()), l2.trim())
}

fn main() {
    tvsyn_policy::keep_freed_memory();
    let simd = tvsyn_policy::simd();
    let calibration: Vec<String> = simd.calibration_us.iter().map(|(isa, us)| format!("{isa:?} {us:.1} us")).collect();
    println!(
        "CPU: {}\nfused ops: {:?} (instruction sets on this CPU: {:?}; calibration product: {})",
        cpu(),
        simd.isa,
        tvsyn_policy::Isa::available(),
        if calibration.is_empty() { "not run".to_string() } else { calibration.join(", ") }
    );
    let mut fused_times = Vec::new();
    let args: Vec<String> = std::env::args().skip(1).collect();
    let fused_only = args.iter().any(|a| a == "--fused-only");
    let generate_only = args.iter().any(|a| a == "--generate-only");
    let filter = args.iter().find(|a| !a.starts_with('-'));
    let wanted = |kind: ModelKind, batch: usize| {
        filter.is_none_or(|f| *f == format!("{kind:?}") || *f == format!("{kind:?}/{batch}"))
    };
    let budget = Duration::from_secs(3);
    let n = 1024;
    let (a, b) = (
        Mat::<f32>::from_fn(n, n, |i, j| ((i + j) % 7) as f32),
        Mat::<f32>::from_fn(n, n, |i, j| ((i * j) % 5) as f32),
    );
    let mut c = Mat::<f32>::zeros(n, n);
    let matmul_seconds =
        median_seconds(budget, || matmul(c.as_mut(), Accum::Replace, a.as_ref(), b.as_ref(), 1.0, Par::Seq));
    let peak = 2.0 * (n * n * n) as f64 / matmul_seconds / 1e9;
    let threads = tvsyn_policy::threads();
    println!("large matmul (1024^3 f32, faer, one core): {:.1} ms, {peak:.1} GFLOP/s", matmul_seconds * 1e3);
    println!("fused ops: {threads} thread(s); GFLOP/s per core in brackets as % of the matmul\n");
    println!("| model | batch | fused step ms | GFLOP/s (% of matmul x threads) | candle_nn LSTM step ms | speed-up | generate 190 steps ms (candle_nn) |");
    println!("|---|---|---|---|---|---|---|");
    let mut generation = Vec::new();
    for kind in [ModelKind::Proposed, ModelKind::BaselineB] {
        if !wanted(kind, 4) && !wanted(kind, 48) {
            continue;
        }
        let model = new_model(kind);
        let plain = PlainLstm::new(&model);
        if !fused_only {
            generation.push((kind, generate_seconds(&model, budget, 81, 280)));
        }
        for batch_size in [4, 48].into_iter().filter(|&b| wanted(kind, b) && !generate_only) {
            let batch = batch_of(&model, batch_size);
            let mut adam = adam_for(&model);
            let fused = median_seconds(budget, || fused_step(&model, &batch, &mut adam));
            let (plain_step, generate, plain_generate) = if fused_only {
                (f64::NAN, f64::NAN, f64::NAN)
            } else {
                let plain_vars: Vec<&Var> = plain.vars.iter().collect();
                let mut plain_adam = Adam::from_slice(&plain_vars, AdamConfig::new(1e-4)).unwrap();
                let plain_step = median_seconds(budget, || {
                    plain_adam.backward_step(&plain.loss(&model, &batch)).unwrap();
                });
                let plain_generate = median_seconds(budget, || plain.generate(&model, batch_size, SAMPLES));
                (plain_step, generate_seconds(&model, budget, batch_size, SAMPLES), plain_generate)
            };
            let gflops = lstm_flops(&model.config, batch_size) / fused / 1e9;
            fused_times.push(serde_json::json!({"model": format!("{kind:?}"), "batch": batch_size, "ms": fused * 1e3}));
            println!(
                "| {kind:?} {}x{} | {batch_size} | {:.1} | {gflops:.1} ({:.0} %) | {:.0} | {:.1} x | {:.0} ({:.0}) |",
                model.config.layers,
                model.config.hidden,
                fused * 1e3,
                100.0 * gflops / (peak * threads as f64),
                plain_step * 1e3,
                plain_step / fused,
                generate * 1e3,
                plain_generate * 1e3,
            );
        }
    }
    for (kind, seconds) in generation {
        println!("\ngeneration of 81 trajectories x 280 steps, {kind:?}: {seconds:.2} s");
    }
    if let Some(path) = std::env::var_os("TVSYN_BENCH_JSON") {
        let json = serde_json::json!({"cpu": cpu(), "isa": simd.isa, "threads": threads, "steps": fused_times});
        std::fs::write(&path, json.to_string()).expect("writing TVSYN_BENCH_JSON");
    }
    if !fused_only && !generate_only && wanted(ModelKind::Proposed, 4) {
        side_by_side(budget);
    }
}

/// The pipeline's arrangement: two trainings at once, one thread each, against one
/// training with every thread.
fn side_by_side(budget: Duration) {
    let models = [new_model(ModelKind::Proposed), new_model(ModelKind::Proposed)];
    let batch = batch_of(&models[0], 4);
    let all = tvsyn_policy::threads();
    let one = ThreadBudget::new(1);
    let mut adam = adam_for(&models[0]);
    let alone = one.enter(|| median_seconds(budget, || fused_step(&models[0], &batch, &mut adam)));
    let pair: Vec<f64> = std::thread::scope(|scope| {
        let runs: Vec<_> = models
            .iter()
            .map(|m| {
                let batch = &batch;
                let one = one.clone();
                scope.spawn(move || {
                    let mut adam = adam_for(m);
                    one.enter(|| median_seconds(budget, || fused_step(m, batch, &mut adam)))
                })
            })
            .collect();
        runs.into_iter().map(|r| r.join().unwrap()).collect()
    });
    println!(
        "\nthreads, proposed at batch 4: one training at {all} thread(s) above; at 1 thread alone {:.1} ms; \
         two side by side at 1 thread each {:.1} and {:.1} ms (throughput {:.1} ms per step)",
        alone * 1e3,
        pair[0] * 1e3,
        pair[1] * 1e3,
        1e3 / (1.0 / pair[0] + 1.0 / pair[1]),
    );
}
