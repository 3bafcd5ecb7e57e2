//! Extracts synergies from the learned demos of the canonical corpus and prints the history.
use tvsyn_synergy::*;
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let (n, k): (usize, usize) = (args[1].parse().unwrap(), args[2].parse().unwrap());
    let update = match args.get(3).map(String::as_str) {
        Some("mult") => SynergyUpdate::Multiplicative,
        Some("ls") => SynergyUpdate::LeastSquares,
        _ => SynergyUpdate::Gradient { step: DEFAULT_GRADIENT_STEP },
    };
    let refit = args.get(4).map(String::as_str) == Some("refit");
    let threads: usize = args.get(5).map(|s| s.parse().unwrap()).unwrap_or(2);
    let corpus = tvsyn_demos::files::load(std::path::Path::new("datasets/jqk-synthetic/corpus.mcap")).unwrap();
    let data: Vec<Vec<f64>> = corpus
        .with_split(tvsyn_demos::Split::Learned)
        .map(|d| tvsyn_demos::preprocess::synergy_input(&d.positions, d.dt, Default::default()))
        .collect();
    let signals = Signals::new(4, data).unwrap();
    let config = ExtractionConfig { update, refit_amplitudes: refit, threads, ..ExtractionConfig::new(n, k) };
    let t = std::time::Instant::now();
    let ex = extract(&signals, &config, |r| {
        if r.iteration % 25 == 0 {
            eprintln!("{r:?}")
        }
    })
    .unwrap();
    let last = ex.history.last().unwrap();
    println!("N={n} K={k} {update:?} refit={refit}: {} iterations, converged {}, R2 grand {:.4} paper {:.4}, events {}, {:.3} s ({:.2} ms/iter)",
        ex.history.len(), ex.converged, last.r2_grand_mean, last.r2_paper, last.events, t.elapsed().as_secs_f64(), 1000.0 * t.elapsed().as_secs_f64() / ex.history.len() as f64);
}
