//! Patterns (a sequence of symbols: the paper's words of the letters j, q, k), the
//! paper's letters, and the learned/unlearned split of its Table 1.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::{Error, Split};

/// One of the three cursive letters of the paper's task (the synthetic handwriting writes them).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum Letter {
    J,
    Q,
    K,
}

impl Letter {
    pub const ALL: [Letter; 3] = [Letter::J, Letter::Q, Letter::K];

    pub fn as_char(self) -> char {
        match self {
            Letter::J => 'j',
            Letter::Q => 'q',
            Letter::K => 'k',
        }
    }

    pub fn from_char(c: char) -> Option<Letter> {
        match c.to_ascii_lowercase() {
            'j' => Some(Letter::J),
            'q' => Some(Letter::Q),
            'k' => Some(Letter::K),
            _ => None,
        }
    }
}

/// A sequence of symbols written as one movement, e.g. the word `jqk`. Written as its
/// symbols' names joined by dashes (`up-loop-down`), or, when every symbol is one
/// character, with or without them (`jqk` = `j-q-k`). Symbols are lower-case names of
/// letters, digits and underscores; which ones a corpus may use is its [`crate::Vocabulary`].
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Pattern(Vec<String>);

/// Whether `s` can name a symbol.
pub(crate) fn is_symbol(s: &str) -> bool {
    !s.is_empty() && s.chars().all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_')
}

impl Pattern {
    /// A pattern of the given symbols (each checked to be a symbol name).
    pub fn new(symbols: Vec<String>) -> Result<Self, Error> {
        if symbols.is_empty() {
            return Err(Error::EmptyPattern);
        }
        if let Some(bad) = symbols.iter().find(|s| !is_symbol(s)) {
            return Err(Error::BadSymbol { symbol: bad.clone(), pattern: symbols.join("-") });
        }
        Ok(Pattern(symbols))
    }

    pub fn symbols(&self) -> &[String] {
        &self.0
    }

    pub fn len(&self) -> usize {
        self.0.len()
    }

    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// The paper's letters of this pattern, when it is written in them.
    pub fn letters(&self) -> Option<Vec<Letter>> {
        self.0.iter().map(|s| s.chars().next().filter(|_| s.len() == 1).and_then(Letter::from_char)).collect()
    }

    /// All 27 three-letter words over {j, q, k}, in the order j < q < k.
    pub fn all_three_letter() -> Vec<Pattern> {
        let mut out = Vec::with_capacity(27);
        for a in Letter::ALL {
            for b in Letter::ALL {
                for c in Letter::ALL {
                    out.push(Pattern([a, b, c].iter().map(|l| l.as_char().to_string()).collect()));
                }
            }
        }
        out
    }

    /// The paper's Table 1 split for this pattern. Patterns that Table 1 does not
    /// list (other lengths) are `Learned`: a user's own corpus trains on everything
    /// unless it says otherwise.
    pub fn default_split(&self) -> Split {
        if UNLEARNED.contains(&self.to_string().as_str()) {
            Split::Unlearned
        } else {
            Split::Learned
        }
    }
}

/// Table 1 of the paper: the 11 patterns held out of extraction and training.
pub const UNLEARNED: [&str; 11] = ["jjq", "jqk", "jkj", "qjj", "qqj", "qkq", "qkk", "kjk", "kqj", "kqq", "kkk"];

impl fmt::Display for Pattern {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let separator = if self.0.iter().all(|s| s.len() == 1) { "" } else { "-" };
        f.write_str(&self.0.join(separator))
    }
}

impl FromStr for Pattern {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self, Error> {
        let text = s.trim().to_ascii_lowercase();
        let symbols: Vec<String> = if text.contains('-') {
            text.split('-').map(|p| p.trim().to_string()).collect()
        } else {
            text.chars().map(String::from).collect()
        };
        Pattern::new(symbols)
    }
}

impl Serialize for Pattern {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&self.to_string())
    }
}

impl<'de> Deserialize<'de> for Pattern {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        s.parse().map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table1_has_16_learned_and_11_unlearned() {
        let all = Pattern::all_three_letter();
        assert_eq!(all.len(), 27);
        let unlearned = all.iter().filter(|p| p.default_split() == Split::Unlearned).count();
        assert_eq!(unlearned, 11);
        assert_eq!(Pattern::from_str("j-q-k").unwrap().default_split(), Split::Unlearned);
        assert_eq!(Pattern::from_str("jqj").unwrap().default_split(), Split::Learned);
    }

    #[test]
    fn patterns_are_written_with_or_without_dashes_and_read_back() {
        let p: Pattern = "J-q-K".parse().unwrap();
        assert_eq!(p.to_string(), "jqk");
        assert_eq!(p.letters(), Some(vec![Letter::J, Letter::Q, Letter::K]));
        let q: Pattern = "up-loop_2-down".parse().unwrap();
        assert_eq!((q.len(), q.to_string()), (3, "up-loop_2-down".to_string()));
        assert_eq!(q.letters(), None, "not the paper's letters");
        assert_eq!(q.to_string().parse::<Pattern>().unwrap(), q);
    }

    #[test]
    fn a_bad_symbol_and_an_empty_pattern_are_errors() {
        let e = "up--down".parse::<Pattern>().unwrap_err().to_string();
        assert!(e.contains("\"\""), "{e}");
        let e = "a b".parse::<Pattern>().unwrap_err().to_string();
        assert!(e.contains("\" \""), "{e}");
        assert!("".parse::<Pattern>().is_err());
    }
}
