//! One whole extraction on the 48 learned demos of the canonical corpus, for the
//! paper's three (N, K), with the default (scaled gradient), the paper's gradient and
//! least squares with the amplitude refit.
//! Before timing, prints iterations, R2 and ms per iteration of one run.
//!
//! cargo bench -p tvsyn-synergy --bench extraction

use std::path::Path;
use std::time::Instant;

use criterion::{criterion_group, criterion_main, Criterion};
use tvsyn_demos::preprocess::synergy_input;
use tvsyn_demos::Split;
use tvsyn_synergy::{extract, ExtractionConfig, Signals, SynergyUpdate};

fn learned_signals() -> Signals {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../datasets/jqk-synthetic/corpus.mcap");
    let corpus = tvsyn_demos::files::load(&path).expect("the committed corpus");
    let data =
        corpus.with_split(Split::Learned).map(|d| synergy_input(&d.positions, d.dt, Default::default())).collect();
    Signals::new(4, data).expect("valid signals")
}

fn bench(c: &mut Criterion) {
    let signals = learned_signals();
    let mut group = c.benchmark_group("extraction");
    group.sample_size(10);
    for (n, k) in [(4, 25), (6, 10), (3, 80)] {
        for (name, update, refit) in [
            ("scaled-gradient", ExtractionConfig::new(n, k).update, false),
            ("paper", SynergyUpdate::Gradient, false),
            ("least-squares+refit", SynergyUpdate::LeastSquares, true),
        ] {
            for threads in [1, 2] {
                let config =
                    ExtractionConfig { update, refit_amplitudes: refit, threads, ..ExtractionConfig::new(n, k) };
                let started = Instant::now();
                let ex = extract(&signals, &config, |_| {}).unwrap();
                let seconds = started.elapsed().as_secs_f64();
                let last = ex.history.last().unwrap();
                eprintln!(
                    "N={n} K={k} {name} threads={threads}: {} iterations, R2 {:.4} (grand mean) {:.4} (eq. 17), {:.1} ms total, {:.2} ms/iteration",
                    ex.history.len(),
                    last.r2_grand_mean,
                    last.r2_paper,
                    seconds * 1e3,
                    seconds * 1e3 / ex.history.len() as f64
                );
                group.bench_function(format!("N{n}_K{k}/{name}/threads{threads}"), |b| {
                    b.iter(|| extract(&signals, &config, |_| {}).unwrap())
                });
            }
        }
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
