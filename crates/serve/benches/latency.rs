//! The server's round trip on loopback: a client that plays a perfect arm (each command
//! becomes the next measured position) sends measured positions to `Server::serve`
//! word after word; each request's time from sending it to reading its command is
//! recorded. The paper's sizes (proposed N4 K25, 1 x 256; baseline-B, 3 x 256), untrained
//! weights (a step costs the same), the committed corpus's card and the guard on.
//!
//! cargo bench -p tvsyn-serve --bench latency   (part of `cargo xtask bench`)
//!
//! Prints p50, p99 and the largest round trip over at least 10 000 requests per model,
//! and the process's peak and current resident memory after 10 and after 1 000 words.

use std::net::TcpListener;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use candle_core::{DType, Device, Tensor};
use tvsyn_demos::Split;
use tvsyn_experiment::card::{PolicyCard, DEFAULT_UNITS};
use tvsyn_experiment::{load_policy, LoadedPolicy};
use tvsyn_files::TempDir;
use tvsyn_policy::{save_checkpoint, Checkpoint, Model, ModelConfig, ModelKind, TrainConfig, TrainState};
use tvsyn_serve::{Client, Server, Settings};
use tvsyn_synergy::Synergies;

const REQUESTS: usize = 10_000;
const WORDS: usize = 1_000;

/// A policy of `kind` at the paper's sizes with untrained weights, through a checkpoint
/// file as `tvsyn serve` loads one.
fn policy(kind: ModelKind, dir: &Path) -> LoadedPolicy {
    let corpus = tvsyn_demos::files::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../../datasets/jqk-synthetic"))
        .expect("the committed corpus");
    let (n, k) = if kind == ModelKind::Proposed { (4, 25) } else { (0, 0) };
    let config = ModelConfig { task: corpus.task_width(), ..ModelConfig::paper(kind, n, k) };
    // Non-negative unit synergies from a fixed pattern: the decoder's cost is their shape's.
    let synergies = (kind == ModelKind::Proposed).then(|| {
        let values: Vec<f64> = (0..n * k * 4).map(|i| ((i * 37 % 11) as f64 + 1.0) / 11.0).collect();
        Synergies::new(n, k, 4, values).expect("synergies")
    });
    let model = Model::new(config.clone(), synergies, 0, DType::F32, &Device::Cpu).expect("a model");
    let zeros: Vec<Tensor> = model.named_vars().iter().map(|(_, v)| v.as_tensor().zeros_like().unwrap()).collect();
    assert!(corpus.with_split(Split::Learned).count() > 0);
    let card = PolicyCard::new(&corpus, "datasets/jqk-synthetic", &config, None, DEFAULT_UNITS).expect("a card");
    let train = TrainConfig {
        epochs: 1,
        batch: 4,
        lr: 1e-3,
        seed: 0,
        mask_padding: false,
        padding: Default::default(),
        checkpoint_every: 1,
        validation_every: 1,
        lr_final: None,
        keep_lowest_every: None,
    };
    let checkpoint = Checkpoint {
        model: &model,
        adam_step: 0,
        adam_m: &zeros,
        adam_v: &zeros,
        kept: None,
        train: &train,
        state: &TrainState::default(),
        card: &card.to_json(),
    };
    save_checkpoint(dir, &checkpoint).expect("a checkpoint");
    load_policy(dir).expect("the checkpoint loads")
}

/// (peak, current) resident memory of this process in MiB (Linux; zeros elsewhere).
fn memory() -> (f64, f64) {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let field = |name: &str| {
        status
            .lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|kb| kb.parse::<f64>().ok())
            .map_or(0.0, |kb| kb / 1024.0)
    };
    (field("VmHWM:"), field("VmRSS:"))
}

/// One word from the first demonstration's start as a perfect arm; its round trips.
fn word(address: &str, start: &[f64], round_trips: &mut Vec<Duration>) {
    let mut client = Client::connect(address, start, "jqk", Duration::from_secs(10)).expect("the server answers");
    let mut measured = start.to_vec();
    while client.ending().is_none() {
        measured = client.step(&measured).expect("a command").to_vec();
        round_trips.push(client.last_round_trip);
    }
}

fn percentile(sorted: &[Duration], p: f64) -> f64 {
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[i].as_secs_f64() * 1e3
}

fn main() {
    // `cargo bench` passes --bench; nothing to select here.
    println!("round trip of tvsyn serve on loopback, {REQUESTS} requests and {WORDS} words per model, guard on");
    for kind in [ModelKind::Proposed, ModelKind::BaselineB] {
        let dir = TempDir::new("latency").expect("a scratch folder");
        let policy = policy(kind, dir.path());
        let start = policy.card.envelope.lower.iter().zip(&policy.card.envelope.upper).map(|(l, u)| 0.5 * (l + u));
        let start: Vec<f64> = start.collect();
        let listener = TcpListener::bind("127.0.0.1:0").expect("a loopback port");
        let address = listener.local_addr().unwrap().to_string();
        let server = Server::new(&policy, Settings::defaults(&policy)).expect("the default limits");
        let shutdown = AtomicBool::new(false);
        /// Stops the server however the client side ends (a panic would leave it serving).
        struct ShutdownOnDrop<'a>(&'a AtomicBool);
        impl Drop for ShutdownOnDrop<'_> {
            fn drop(&mut self) {
                self.0.store(true, Ordering::SeqCst);
            }
        }
        std::thread::scope(|scope| {
            scope.spawn(|| server.serve(&listener, false, &shutdown, &|_| {}).expect("serving"));
            let _stop_server = ShutdownOnDrop(&shutdown);
            let mut round_trips = Vec::new();
            let mut words = 0;
            let mut early = None;
            let started = Instant::now();
            while round_trips.len() < REQUESTS || words < WORDS {
                word(&address, &start, &mut round_trips);
                words += 1;
                if words == 10 {
                    early = Some(memory());
                }
            }
            let seconds = started.elapsed().as_secs_f64();
            let late = memory();
            round_trips.sort();
            let (early_peak, early_rss) = early.expect("10 words");
            println!(
                "{kind:?}: {} requests in {words} words ({seconds:.1} s): round trip p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms",
                round_trips.len(),
                percentile(&round_trips, 0.5),
                percentile(&round_trips, 0.99),
                percentile(&round_trips, 1.0)
            );
            println!(
                "{kind:?}: resident memory after 10 words: peak {early_peak:.1} MiB, now {early_rss:.1} MiB; after {words} words: peak {:.1} MiB, now {:.1} MiB",
                late.0, late.1
            );
        });
    }
}
