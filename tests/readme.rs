//! The worked examples as a newcomer runs them, their commands taken from the pages: the
//! README's synergy extraction, proposed training and generation (the words must beat the
//! success rule's chance level three times over), and docs/walkthrough.md from CSV files to
//! a dry run through the server. Their own test binary: they change the process's working
//! directory (one at a time).

use std::path::Path;
use std::sync::Mutex;

use tvsyn_demos::similarity::{corpus_chance_level, TopTwoRule};
use tvsyn_e2e::{serve_once, tvsyn, TempDir};

/// Held while a test works in a folder of its own (the working directory is the process's).
static WORKING_DIRECTORY: Mutex<()> = Mutex::new(());

/// The README's line `tvsyn <command> ...`, as arguments (its comment left out).
fn readme_line(command: &str) -> Vec<String> {
    let readme = std::fs::read_to_string(tvsyn_e2e::root().join("README.md")).unwrap();
    let datasets = tvsyn_e2e::root().join("datasets").display().to_string();
    let line = readme
        .lines()
        .find(|l| l.starts_with(&format!("tvsyn {command}")))
        .unwrap_or_else(|| panic!("README.md has no `tvsyn {command}` line"));
    let args = line.strip_prefix("tvsyn ").unwrap().split(" #").next().unwrap();
    args.split_whitespace().map(|a| a.replace("datasets", &datasets)).collect()
}

#[test]
fn the_readmes_training_example_writes_above_chance() {
    let _alone = WORKING_DIRECTORY.lock().unwrap_or_else(|e| e.into_inner());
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

/// The `tvsyn ...` lines of docs/walkthrough.md's code blocks, in order, as arguments.
fn walkthrough_commands() -> Vec<Vec<String>> {
    let page = std::fs::read_to_string(tvsyn_e2e::root().join("docs/walkthrough.md")).unwrap();
    let mut fenced = false;
    let mut commands = Vec::new();
    for line in page.lines() {
        if line.starts_with("```") {
            fenced = !fenced;
        } else if let Some(args) = line.strip_prefix("tvsyn ").filter(|_| fenced) {
            commands.push(args.split(" #").next().unwrap().split_whitespace().map(String::from).collect());
        }
    }
    commands
}

/// The value after `flag` in `args`, replaced by `value`.
fn set(args: &mut [String], flag: &str, value: &str) {
    let at = args.iter().position(|a| a == flag).unwrap_or_else(|| panic!("{flag} not in {args:?}"));
    args[at + 1] = value.to_string();
}

#[test]
fn the_walkthrough_goes_from_csv_files_to_a_dry_run_through_the_server() {
    // Its commands as written, but for a test's budget: one trial per word instead of two and
    // 10 epochs; the server on a free port, for the one client that follows.
    let _alone = WORKING_DIRECTORY.lock().unwrap_or_else(|e| e.into_inner());
    let dir = TempDir::new("walkthrough");
    std::env::set_current_dir(Path::new(&dir.join("."))).unwrap();
    let commands = walkthrough_commands();
    let names: Vec<String> = commands.iter().map(|c| c[..2].join(" ")).collect();
    assert_eq!(
        names,
        [
            "demos generate",
            "demos import",
            "demos stats",
            "demos plot",
            "synergy extract",
            "train --model",
            "generate --checkpoint",
            "policy info",
            "policy limits",
            "serve --checkpoint",
            "robot client"
        ]
    );
    let mut server = None;
    for mut args in commands {
        match (args[0].as_str(), args[1].as_str()) {
            ("demos", "generate") => set(&mut args, "--trials", "1"),
            ("train", _) => set(&mut args, "--epochs", "10"),
            ("serve", _) => {
                let at = args.iter().position(|a| a == "--listen").unwrap();
                args.drain(at..at + 2);
                let args: Vec<&str> = args[1..].iter().map(String::as_str).collect();
                server = Some(serve_once(&args));
                continue;
            }
            ("robot", "client") => set(&mut args, "--connect", &server.as_ref().expect("the server runs first").0),
            _ => {}
        }
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        tvsyn(&args).unwrap_or_else(|e| panic!("tvsyn {}: {e:#}", args.join(" ")));
    }
    let (_, server) = server.unwrap();
    server.join().unwrap().expect("the server ended without an error");
    for file in [
        "mine.mcap",
        "mine.png",
        "n4k25.safetensors",
        "run/checkpoint.safetensors",
        "run/words/generated.png",
        "limits.json",
        "dry.mcap",
        "dry.trace.png",
    ] {
        assert!(Path::new(file).exists(), "{file} was not written");
    }
    let imported = tvsyn_demos::files::load(Path::new("mine.mcap")).unwrap();
    assert_eq!(imported.len(), 27, "one trial of each of the 27 words");
}
