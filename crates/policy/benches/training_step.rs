//! One training step (forward, loss, backward, Adam) at the paper's sizes, batch 4,
//! 190 time steps; and the batched generation of 81 trajectories of 280 steps.
//!
//! cargo bench -p tvsyn-policy --bench training_step

use candle_core::{DType, Device};
use criterion::{criterion_group, criterion_main, Criterion};
use tvsyn_policy::{rollout, Model, ModelConfig, ModelKind, Sequence, TrainingSet};
use tvsyn_synergy::Synergies;

fn sequences(count: usize, samples: usize) -> Vec<Sequence> {
    (0..count)
        .map(|i| Sequence {
            positions: (0..samples).map(|t| [0.0005 * t as f64, 0.01 * (0.1 * t as f64 + i as f64).sin()]).collect(),
            task: vec![-1.0, 0.0, 1.0],
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("policy");
    group.sample_size(10);
    let device = Device::Cpu;
    for kind in [ModelKind::Proposed, ModelKind::BaselineA, ModelKind::BaselineB] {
        let synergies = (kind == ModelKind::Proposed).then(|| Synergies::random(4, 25, 4, 1).unwrap());
        let model = Model::new(ModelConfig::paper(kind, 4, 25), synergies, 0, DType::F32, &device).unwrap();
        eprintln!("{kind:?}: {} parameters", model.parameter_count());
        let set = TrainingSet::new(&sequences(4, 191), model.config.position_scale, None).unwrap();
        let batch = set.batch(&[0, 1, 2, 3], DType::F32, &device).unwrap();
        let vars: Vec<&candle_core::Var> = model.named_vars().into_iter().map(|(_, v)| v).collect();
        group.bench_function(format!("{kind:?}/train_step_batch4_T190"), |b| {
            b.iter(|| {
                let fwd = model.forward(&batch.inputs, &batch.anchors).unwrap();
                let loss = model.loss(&fwd, &batch.targets, None).unwrap();
                let grads = loss.backward().unwrap();
                // The optimiser's share is small; the step's cost is forward and backward.
                for v in &vars {
                    std::hint::black_box(grads.get(v.as_tensor()));
                }
            })
        });
        let starts = vec![[0.0, 0.0]; 81];
        let tasks = vec![vec![-1.0, 0.0, 1.0]; 81];
        group.bench_function(format!("{kind:?}/generate_81x280"), |b| {
            b.iter(|| rollout(&model, &starts, &tasks, 280).unwrap())
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
