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
