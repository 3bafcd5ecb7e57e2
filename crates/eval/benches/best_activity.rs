//! The best-activity fit behind the reachable targets and the ceiling
//! (`tvsyn_eval::best_written_words`), on the committed corpus's 48 learned demos with the
//! synergies an N4 K25 extraction finds there: one demo's fit, and all 48 on one and two
//! threads, at the iterations `tvsyn synergy extract` uses.
//!
//! cargo bench -p tvsyn-eval --bench best_activity

use std::path::Path;

use criterion::{criterion_group, criterion_main, Criterion};
use tvsyn_decoder::SynergyDecoder;
use tvsyn_demos::preprocess::synergy_input;
use tvsyn_demos::{Corpus, Split};
use tvsyn_eval::best_written_words;
use tvsyn_synergy::{extract, ExtractionConfig, Signals, Synergies};

/// The iterations of the pipeline's fit (tvsyn-experiment's `BEST_ACTIVITY_ITERATIONS`).
const ITERATIONS: usize = 4000;
/// The proposed model's unit: positions in cm.
const SCALE: f64 = 100.0;

fn learned() -> (Corpus, Synergies) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../datasets/jqk-synthetic/corpus.mcap");
    let corpus = tvsyn_demos::files::load(&path).expect("the committed corpus");
    let learned = corpus.derived(corpus.with_split(Split::Learned).cloned().collect()).expect("a corpus");
    let data = learned.demos().iter().map(|d| synergy_input(&d.positions, d.dt, Default::default())).collect();
    let signals = Signals::new(4, data).expect("valid signals");
    let extraction = extract(&signals, &ExtractionConfig::new(4, 25), |_| {}).expect("an extraction");
    (learned, extraction.synergies)
}

fn bench(c: &mut Criterion) {
    let (demos, synergies) = learned();
    let mut group = c.benchmark_group("best-activity");
    group.sample_size(10);
    let decoder = SynergyDecoder::new(synergies.clone()).unwrap();
    let steps = demos.demos().iter().map(|d| d.positions.len()).max().unwrap() - 1;
    let p = &demos.demos()[0].positions;
    let targets: Vec<f64> = (1..=steps).flat_map(|t| &p[t.min(p.len() - 1)]).map(|v| v * SCALE).collect();
    let p0: Vec<f64> = p[0].iter().map(|v| v * SCALE).collect();
    group.bench_function(format!("one demo, {steps} steps"), |b| {
        b.iter(|| decoder.fit_activity(&targets, &p0, 0.0, ITERATIONS))
    });
    for threads in [1, 2] {
        group.bench_function(format!("{} demos, {threads} threads", demos.len()), |b| {
            b.iter(|| best_written_words(&demos, &synergies, SCALE, ITERATIONS, threads).unwrap())
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
