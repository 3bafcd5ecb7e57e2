//! Letters, patterns (words) and the learned/unlearned split of the paper's Table 1.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::Error;

/// One of the three cursive letters of the task.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum Letter {
    J,
    Q,
    K,
}

impl Letter {
    pub const ALL: [Letter; 3] = [Letter::J, Letter::Q, Letter::K];

    /// The task-signal value of this letter: j = -1, q = 0, k = +1.
    pub fn task_value(self) -> f64 {
        match self {
            Letter::J => -1.0,
            Letter::Q => 0.0,
            Letter::K => 1.0,
        }
    }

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

/// A word written in one stroke, e.g. `jqk`. Written with or without dashes (`j-q-k`).
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Pattern(Vec<Letter>);

impl Pattern {
    pub fn new(letters: Vec<Letter>) -> Result<Self, Error> {
        if letters.is_empty() {
            return Err(Error::EmptyPattern);
        }
        Ok(Pattern(letters))
    }

    pub fn letters(&self) -> &[Letter] {
        &self.0
    }

    /// The task signal z: one value per letter (j = -1, q = 0, k = +1).
    pub fn task_signal(&self) -> Vec<f64> {
        self.0.iter().map(|l| l.task_value()).collect()
    }

    /// All 27 three-letter words over {j, q, k}, in the order j < q < k.
    pub fn all_three_letter() -> Vec<Pattern> {
        let mut out = Vec::with_capacity(27);
        for a in Letter::ALL {
            for b in Letter::ALL {
                for c in Letter::ALL {
                    out.push(Pattern(vec![a, b, c]));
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
        for l in &self.0 {
            write!(f, "{}", l.as_char())?;
        }
        Ok(())
    }
}

impl FromStr for Pattern {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self, Error> {
        let mut letters = Vec::new();
        for c in s.trim().chars().filter(|&c| c != '-') {
            match Letter::from_char(c) {
                Some(l) => letters.push(l),
                None => return Err(Error::UnknownLetter { letter: c, pattern: s.to_string() }),
            }
        }
        Pattern::new(letters)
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

/// Whether a demonstration is used for synergy extraction and training (`Learned`)
/// or held out to test generalisation (`Unlearned`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Learned,
    Unlearned,
}

impl fmt::Display for Split {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Split::Learned => "learned",
            Split::Unlearned => "unlearned",
        })
    }
}

impl FromStr for Split {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self, Error> {
        match s.trim() {
            "learned" => Ok(Split::Learned),
            "unlearned" => Ok(Split::Unlearned),
            other => Err(Error::UnknownSplit(other.to_string())),
        }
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
    fn task_signal_follows_letters() {
        let p: Pattern = "jqk".parse().unwrap();
        assert_eq!(p.task_signal(), vec![-1.0, 0.0, 1.0]);
        let p: Pattern = "qkq".parse().unwrap();
        assert_eq!(p.task_signal(), vec![0.0, 1.0, 0.0]);
    }

    #[test]
    fn unknown_letter_and_empty_are_errors() {
        let e = "jxk".parse::<Pattern>().unwrap_err().to_string();
        assert!(e.contains("'x'"), "{e}");
        assert!("".parse::<Pattern>().is_err());
    }
}
