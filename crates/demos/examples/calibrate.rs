//! Prints the synthetic corpus's figures for the default configuration.
fn main() {
    let config = tvsyn_demos::synth::SynthConfig::default();
    let corpus = tvsyn_demos::synth::generate_corpus(&config).unwrap();
    let stats = tvsyn_demos::stats::CorpusStats::of(&corpus);
    println!("{}", serde_json::to_string_pretty(&stats).unwrap());
}
