//! The two file forms of a corpus (written atomically through `tvsyn_files`).
//!
//! - MCAP (`*.mcap`), the native form: one JSON-encoded channel per demonstration
//!   with a JSON schema, so Foxglove plots the pen positions over time.
//! - A CSV folder, for interchange and for bringing one's own demonstrations:
//!   `index.csv` (`file,pattern,trial[,split]`) and one `t,x,y` file per demonstration.
//!
//! [`load`] takes either: an `.mcap` file, a folder with `index.csv`, or a folder with
//! a `corpus.mcap` (what `tvsyn demos generate` writes).

pub mod csv;
pub mod mcap_corpus;

use std::path::Path;

use crate::{Corpus, Error};

/// The generator's configuration in a generated corpus's folder.
pub const SYNTH_CONFIG: &str = "synth.json";

/// Writes a generated corpus into `dir` in both forms (`corpus.mcap`, `csv/`) with its
/// generator's configuration (`synth.json`); an earlier corpus there is replaced only
/// when `replace` says so.
pub fn write_generated(
    corpus: &Corpus,
    config: &impl serde::Serialize,
    dir: &Path,
    replace: bool,
) -> Result<(), Error> {
    if !replace && (dir.join(mcap_corpus::CORPUS_FILE).exists() || dir.join("csv").exists()) {
        return Err(Error::CorpusExists { dir: dir.to_path_buf() });
    }
    let config_json = serde_json::to_string_pretty(config).expect("a generator's configuration serialises") + "\n";
    tvsyn_files::write_bytes(&dir.join(SYNTH_CONFIG), config_json.as_bytes())?;
    mcap_corpus::write_corpus(corpus, &dir.join(mcap_corpus::CORPUS_FILE))?;
    csv::write_corpus(corpus, &dir.join("csv"))
}

/// Reads a corpus from an MCAP file or a folder (see the module docs).
pub fn load(path: &Path) -> Result<Corpus, Error> {
    if path.is_dir() {
        if path.join(csv::INDEX).is_file() {
            return csv::read_corpus(path);
        }
        if path.join(mcap_corpus::CORPUS_FILE).is_file() {
            return mcap_corpus::read_corpus(&path.join(mcap_corpus::CORPUS_FILE));
        }
        return Err(Error::file(
            path,
            format!("folder has neither {} nor {}: not a corpus", csv::INDEX, mcap_corpus::CORPUS_FILE),
        ));
    }
    if !path.exists() {
        return Err(Error::file(path, "no such file or folder"));
    }
    mcap_corpus::read_corpus(path)
}

#[cfg(test)]
mod tests;
