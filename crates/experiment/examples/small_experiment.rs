//! A small experiment from Rust: the smoke profile (a few epochs per model, one seed) on
//! a corpus, reported quietly, then Table 4 from the typed report.
//!
//! cargo run --release -p tvsyn-experiment --example small_experiment [DEMOS [OUT]]

use tvsyn_experiment::{run, Cancel, Experiment, Profile, Quiet, Threads};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let demos = args.next().unwrap_or_else(|| "datasets/jqk-synthetic".to_string());
    let out = args.next().unwrap_or_else(|| "results/small-experiment".to_string());
    let experiment =
        Experiment { seeds: Some(1), out: Some(out.into()), force: true, ..Experiment::new(Profile::Smoke, demos) };
    let report = run(&experiment, &Threads::all_cores(), &Quiet, Cancel::never())?;
    for (model, entry) in &report.table4.autoregressive {
        let r = &entry.rates;
        println!("{model}: learned {:.1} %, unlearned {:.1} %, total {:.1} %", r.learned, r.unlearned, r.total);
    }
    Ok(())
}
