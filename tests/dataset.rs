//! The committed canonical corpus is exactly what `cargo xtask gen-dataset` makes.

use tvsyn_demos::files::write_generated;
use tvsyn_demos::synth::tool::ToolConfig;
use tvsyn_demos::synth::SynthConfig;
use tvsyn_e2e::{root, TempDir};

fn files_under(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            out.extend(files_under(&path));
        } else {
            out.push(path);
        }
    }
    out.sort();
    out
}

#[test]
fn committed_corpus_regenerates_byte_for_byte() {
    let fresh = TempDir::new("dataset");
    let config = SynthConfig::default();
    write_generated(&tvsyn_demos::synth::generate_corpus(&config).unwrap(), &config, fresh.path(), false).unwrap();
    let made = files_under(fresh.path());
    assert!(made.len() > 80, "expected corpus.mcap, synth.json and 82 CSV files, got {}", made.len());
    same_as_committed(fresh.path(), made, "datasets/jqk-synthetic");
}

#[test]
fn committed_tool_path_corpus_regenerates_byte_for_byte() {
    let fresh = TempDir::new("tool-dataset");
    let config = ToolConfig::default();
    write_generated(&tvsyn_demos::synth::tool::generate_corpus(&config).unwrap(), &config, fresh.path(), false)
        .unwrap();
    let made = files_under(fresh.path());
    assert!(made.len() > 40, "expected corpus.mcap, synth.json, vocabulary.json and the CSV files, got {}", made.len());
    same_as_committed(fresh.path(), made, "datasets/tool-paths");
}

fn same_as_committed(fresh: &std::path::Path, made: Vec<std::path::PathBuf>, dataset: &str) {
    let committed = root().join(dataset);
    for path in made {
        let relative = path.strip_prefix(fresh).unwrap();
        let expected = std::fs::read(committed.join(relative))
            .unwrap_or_else(|e| panic!("{} is not committed ({e}); run `cargo xtask gen-dataset`", relative.display()));
        assert!(
            std::fs::read(&path).unwrap() == expected,
            "{} differs from the committed file; run `cargo xtask gen-dataset` if the change is intended",
            relative.display()
        );
    }
}

#[test]
fn both_committed_forms_hold_the_same_corpus() {
    let dir = root().join("datasets/jqk-synthetic");
    let mcap = tvsyn_demos::files::load(&dir.join("corpus.mcap")).unwrap();
    let csv = tvsyn_demos::files::load(&dir.join("csv")).unwrap();
    assert_eq!(mcap.len(), 81);
    for (a, b) in mcap.demos().iter().zip(csv.demos()) {
        assert_eq!((&a.pattern, a.trial, a.split), (&b.pattern, b.trial, b.split));
        assert_eq!(a.positions, b.positions);
    }
}

/// The success rule's comparison between paths of different lengths, on the committed
/// tool paths' own demonstrations (each ranked against all the others): truncated to the
/// shorter path, as the paper compares, 3 of the 17 learned four-symbol demonstrations
/// best match their own two-symbol prefix, a human-like word taken for half of itself;
/// over the whole word, the shorter path held at its end, none does and every one best
/// matches its own pattern. Words written by a policy drift more with time than a
/// demonstration does, so the truncation favours the shorter reference more for them.
#[test]
fn the_papers_comparison_takes_long_demonstrations_for_their_prefix_and_the_whole_word_does_not() {
    use tvsyn_demos::similarity::{rank_by, Comparison};
    use tvsyn_demos::Split;
    let corpus = tvsyn_demos::files::load(&root().join("datasets/tool-paths")).unwrap();
    let refs: Vec<&tvsyn_demos::Positions> = corpus.demos().iter().map(|d| &d.positions).collect();
    let best = |i: usize, comparison| &corpus.demos()[rank_by(refs[i], &refs, Some(i), comparison)[0].0].pattern;
    let long: Vec<usize> = (0..corpus.len())
        .filter(|&i| corpus.demos()[i].pattern.len() == 4 && corpus.demos()[i].split == Split::Learned)
        .collect();
    assert_eq!(long.len(), 17);
    let prefix_of = |i: usize, comparison| {
        let (own, nearest) = (corpus.demos()[i].pattern.symbols(), best(i, comparison).symbols());
        nearest.len() < own.len() && own.starts_with(nearest)
    };
    let truncated = long.iter().filter(|&&i| prefix_of(i, Comparison::Truncated)).count();
    let whole = long.iter().filter(|&&i| prefix_of(i, Comparison::HeldEnd)).count();
    let own = long.iter().filter(|&&i| best(i, Comparison::HeldEnd) == &corpus.demos()[i].pattern).count();
    assert_eq!((truncated, whole, own), (3, 0, 17));
}
