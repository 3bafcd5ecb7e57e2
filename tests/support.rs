//! Helpers for the end-to-end tests: temporary folders and running the CLI in process.

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The repository root.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("tests/ is inside the workspace").to_path_buf()
}

/// A scratch folder (`tvsyn_files::TempDir`, removed when dropped) whose paths come as
/// the strings the CLI's arguments are.
pub struct TempDir(tvsyn_files::TempDir);

impl TempDir {
    pub fn new(name: &str) -> Self {
        TempDir(tvsyn_files::TempDir::new(&format!("e2e-{name}")).expect("creating a temporary folder"))
    }

    pub fn path(&self) -> &Path {
        self.0.path()
    }

    pub fn join(&self, p: &str) -> String {
        self.0.join(p).display().to_string()
    }
}

/// A free loopback port (bound and released: nothing else on this machine takes ports).
pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// `tvsyn serve ARGS --listen 127.0.0.1:PORT --once` on a thread; returns when it listens.
pub fn serve_once(args: &[&str]) -> (String, std::thread::JoinHandle<anyhow::Result<()>>) {
    let port = free_port();
    let address = format!("127.0.0.1:{port}");
    let mut full: Vec<String> = ["serve", "--listen", &address, "--once"].iter().map(|s| s.to_string()).collect();
    full.extend(args.iter().map(|s| s.to_string()));
    let server = std::thread::spawn(move || {
        let args: Vec<&str> = full.iter().map(String::as_str).collect();
        tvsyn(&args)
    });
    // Listening once the port cannot be bound (probing by connecting would use up `--once`).
    let deadline = Instant::now() + Duration::from_secs(60);
    while TcpListener::bind(&address).is_ok() {
        if server.is_finished() {
            panic!("the server ended before it listened: {:?}", server.join());
        }
        assert!(Instant::now() < deadline, "the server did not start listening");
        std::thread::sleep(Duration::from_millis(20));
    }
    (address, server)
}

/// Runs `tvsyn ARGS...` in process.
pub fn tvsyn(args: &[&str]) -> anyhow::Result<()> {
    tvsyn_cli::run(std::iter::once("tvsyn").chain(args.iter().copied()))
}

/// The error `tvsyn ARGS...` fails with, with its causes, as the binary prints it.
pub fn tvsyn_error(args: &[&str]) -> String {
    match tvsyn(args) {
        Ok(()) => panic!("tvsyn {args:?} succeeded but should have failed"),
        Err(e) => format!("{e:#}"),
    }
}

/// A corpus in a vocabulary of its own (three movements, patterns of two and three of
/// them): the committed words renamed, j -> up, q -> loop, k -> down, the words starting
/// with k cut to their last two letters (the first of a (pattern, trial) pair kept), the
/// splits the committed ones.
pub fn movements_corpus() -> tvsyn_demos::Corpus {
    let paper = tvsyn_demos::files::load(&root().join("datasets/jqk-synthetic")).expect("the committed corpus");
    let name = |c: char| match c {
        'j' => "up",
        'q' => "loop",
        _ => "down",
    };
    let mut demos: Vec<tvsyn_demos::Demonstration> = Vec::new();
    for d in paper.demos() {
        let word = d.pattern.to_string();
        let kept = word.strip_prefix('k').unwrap_or(&word);
        let pattern: tvsyn_demos::Pattern =
            kept.chars().map(name).collect::<Vec<_>>().join("-").parse().expect("a pattern");
        if !demos.iter().any(|k| k.pattern == pattern && k.trial == d.trial) {
            demos.push(tvsyn_demos::Demonstration { pattern, ..d.clone() });
        }
    }
    let vocabulary = serde_json::from_str(r#"{"symbols": ["up", "loop", "down"]}"#).expect("a vocabulary");
    tvsyn_demos::Corpus::with_vocabulary(demos, vocabulary).expect("a corpus")
}

/// A corpus whose patterns include one symbol of several letters: the vocabulary reach,
/// lift; the committed jjj written as `reach`, qqq as `lift`, jqj as `lift-reach` (its
/// third trial held out).
pub fn reach_lift_corpus() -> tvsyn_demos::Corpus {
    let paper = tvsyn_demos::files::load(&root().join("datasets/jqk-synthetic")).expect("the committed corpus");
    let named = [("jjj", vec!["reach"]), ("qqq", vec!["lift"]), ("jqj", vec!["lift", "reach"])];
    let mut demos = Vec::new();
    for d in paper.demos() {
        let Some((_, symbols)) = named.iter().find(|(word, _)| d.pattern.to_string() == *word) else { continue };
        let pattern = tvsyn_demos::Pattern::new(symbols.iter().map(|s| s.to_string()).collect()).expect("a pattern");
        let split = if symbols.len() == 2 && d.trial == 3 {
            tvsyn_demos::Split::Unlearned
        } else {
            tvsyn_demos::Split::Learned
        };
        demos.push(tvsyn_demos::Demonstration { pattern, split, ..d.clone() });
    }
    let vocabulary = serde_json::from_str(r#"{"symbols": ["reach", "lift"]}"#).expect("a vocabulary");
    tvsyn_demos::Corpus::with_vocabulary(demos, vocabulary).expect("a corpus")
}

/// A checkpoint's bytes with its JSON document changed by `edit` (the tensors as they were).
pub fn rewrite_checkpoint_metadata(bytes: &[u8], edit: impl FnOnce(&mut serde_json::Value)) -> Vec<u8> {
    let (_, header) = safetensors::SafeTensors::read_metadata(bytes).expect("a checkpoint");
    let mut meta: serde_json::Value =
        serde_json::from_str(&header.metadata().as_ref().expect("metadata")["tvsyn"]).expect("JSON");
    edit(&mut meta);
    let file = safetensors::SafeTensors::deserialize(bytes).expect("a checkpoint");
    let tensors: Vec<(String, safetensors::tensor::TensorView)> = file.tensors();
    let info = std::collections::HashMap::from([("tvsyn".to_string(), meta.to_string())]);
    safetensors::serialize(tensors, Some(info)).expect("serialises")
}
