//! The README's worked example as a newcomer runs it: its synergy extraction, proposed
//! training and generation lines, taken from README.md and run in a fresh folder (the
//! committed corpus in place of the relative `datasets/`); the words generated must beat the
//! success rule's chance level three times over. Its own test binary: it changes the
//! process's working directory.

use std::path::Path;

use tvsyn_demos::similarity::{corpus_chance_level, TopTwoRule};
use tvsyn_e2e::{tvsyn, TempDir};

/// The README's line running `tvsyn <command>` through `cargo run ... --`, as arguments.
fn readme_line(command: &str) -> Vec<String> {
    let readme = std::fs::read_to_string(tvsyn_e2e::root().join("README.md")).unwrap();
    let datasets = tvsyn_e2e::root().join("datasets").display().to_string();
    let line = readme
        .lines()
        .find(|l| l.contains(&format!("-p tvsyn-cli -- {command}")))
        .unwrap_or_else(|| panic!("README.md has no `tvsyn {command}` line"));
    let args = line.split(" -- ").nth(1).unwrap().split(" #").next().unwrap();
    args.split_whitespace().map(|a| a.replace("datasets", &datasets)).collect()
}

#[test]
fn the_readmes_training_example_writes_above_chance() {
    let dir = TempDir::new("readme");
    std::env::set_current_dir(Path::new(&dir.join("."))).unwrap();
    for command in ["synergy extract", "train --model proposed", "generate --checkpoint runs/proposed"] {
        let args = readme_line(command);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        tvsyn(&args).unwrap_or_else(|e| panic!("tvsyn {}: {e:#}", args.join(" ")));
    }
    let corpus = tvsyn_demos::files::load(&tvsyn_e2e::root().join("datasets/jqk-synthetic")).unwrap();
    let words = tvsyn_demos::files::load(Path::new("runs/proposed/generated/trajectories.mcap")).unwrap();
    let rates = tvsyn_eval::success_rates(&tvsyn_eval::score(&words, &corpus), TopTwoRule::AtLeastOne);
    let chance = 100.0 * corpus_chance_level(&corpus, TopTwoRule::AtLeastOne);
    println!("the README's example: {rates:?}, chance {chance:.1} %");
    assert!(rates.total > 3.0 * chance, "total {:.1} % against chance {chance:.1} %: {rates:?}", rates.total);
}
