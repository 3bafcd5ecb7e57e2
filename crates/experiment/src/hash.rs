//! Hashes that name inputs: a stage's inputs and configuration, a corpus, a file.

use serde::Serialize;
use tvsyn_demos::Corpus;

/// A 64-bit FNV-1a hash, printed in hex: stable across runs, platforms and versions.
#[derive(Clone, Copy)]
pub(crate) struct Hash(u64);

impl Hash {
    pub(crate) fn new() -> Self {
        Hash(0xcbf2_9ce4_8422_2325)
    }

    pub(crate) fn bytes(mut self, data: &[u8]) -> Self {
        for &b in data {
            self.0 = (self.0 ^ b as u64).wrapping_mul(0x100_0000_01b3);
        }
        self
    }

    pub(crate) fn json(self, value: &impl Serialize) -> Self {
        self.bytes(&serde_json::to_vec(value).expect("serialisable"))
    }

    pub(crate) fn hex(self) -> String {
        format!("{:016x}", self.0)
    }
}

/// The corpus's hash: its demonstrations' patterns, trials, splits, sample periods,
/// channels (where not a pen's x, y) and every position's bits.
pub fn corpus_hash(corpus: &Corpus) -> String {
    let mut h = Hash::new();
    for d in corpus.demos() {
        h = h.json(&(d.pattern.to_string(), d.trial, d.split, d.dt));
        if !d.positions.is_planar() {
            h = h.json(&d.positions.channels());
        }
        for v in d.positions.values() {
            h = h.bytes(&v.to_le_bytes());
        }
    }
    h.hex()
}
