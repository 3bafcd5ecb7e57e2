//! The symbols a corpus's patterns are written in, and how a pattern becomes the
//! policy's task signal. The paper's vocabulary (j, q, k; one value per position, j = -1,
//! q = 0, k = +1) is the default; a corpus declares another in `vocabulary.json` (CSV
//! form) or a `/vocabulary` channel (MCAP form).

use serde::{Deserialize, Serialize};

use crate::{Error, Pattern};

/// How a pattern becomes a task signal: one slot per position of the longest pattern.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TaskEncoding {
    /// One value per position: the symbols evenly spaced over [-1, +1] in the vocabulary's
    /// order (the paper's j = -1, q = 0, k = +1). Every pattern must then have one length:
    /// no value is left to mark a position a shorter pattern lacks.
    Scalar,
    /// One value per symbol and position: 1 for the position's symbol, 0 elsewhere; the
    /// positions past a shorter pattern's end are all zero.
    OneHot,
    /// [`TaskEncoding::OneHot`] and one value more: the pattern's length over the longest
    /// pattern's, the word's length stated outright rather than by its empty slots.
    OneHotLength,
}

/// The symbols of a corpus and their task encoding.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Vocabulary {
    pub symbols: Vec<String>,
    #[serde(default = "one_hot")]
    pub encoding: TaskEncoding,
}

fn one_hot() -> TaskEncoding {
    TaskEncoding::OneHot
}

impl Default for Vocabulary {
    fn default() -> Self {
        Vocabulary::paper()
    }
}

impl Vocabulary {
    /// The paper's letters j, q, k and its task code.
    pub fn paper() -> Self {
        Vocabulary { symbols: ["j", "q", "k"].map(String::from).to_vec(), encoding: TaskEncoding::Scalar }
    }

    pub fn is_paper(&self) -> bool {
        *self == Vocabulary::paper()
    }

    /// Checks the symbols: at least one, each a valid symbol name, none twice, and no
    /// name of several characters spelled by one-character symbols of the vocabulary (a
    /// pattern `ab` of the symbols `a`, `b` and `ab` would read two ways).
    pub fn validate(&self) -> Result<(), Error> {
        let problem = |problem: String| Err(Error::Vocabulary { problem });
        if self.symbols.is_empty() {
            return problem("it has no symbols".to_string());
        }
        for (i, s) in self.symbols.iter().enumerate() {
            if !crate::pattern::is_symbol(s) {
                return problem(format!("symbol {s:?} is not a lower-case name of letters, digits and underscores"));
            }
            if self.symbols[..i].contains(s) {
                return problem(format!("symbol {s:?} appears twice"));
            }
            if s.chars().count() > 1 && s.chars().all(|c| self.symbols.contains(&c.to_string())) {
                return problem(format!(
                    "symbol {s:?} is spelled by the vocabulary's one-character symbols, so the pattern {s:?} \
                     would read two ways; rename it"
                ));
            }
        }
        Ok(())
    }

    /// Reads a pattern written in this vocabulary: symbols joined by dashes (`lift-reach`),
    /// one symbol's name alone (`reach`), or, where each symbol is one character, the
    /// characters run together (`jqk`). Refuses a symbol outside the vocabulary.
    pub fn parse(&self, text: &str) -> Result<Pattern, Error> {
        let text = text.trim().to_ascii_lowercase();
        let pattern = if text.contains('-') || !self.symbols.contains(&text) {
            text.parse::<Pattern>()?
        } else {
            Pattern::new(vec![text])?
        };
        self.check(&pattern)?;
        Ok(pattern)
    }

    /// Refuses a pattern with a symbol outside the vocabulary.
    pub fn check(&self, pattern: &Pattern) -> Result<(), Error> {
        match pattern.symbols().iter().find(|s| !self.symbols.contains(s)) {
            Some(symbol) => Err(Error::UnknownSymbol {
                symbol: symbol.clone(),
                pattern: pattern.to_string(),
                vocabulary: self.symbols.join(", "),
            }),
            None => Ok(()),
        }
    }

    /// The task signal of `pattern` for patterns of at most `positions` symbols.
    pub fn task_signal(&self, pattern: &Pattern, positions: usize) -> Vec<f64> {
        let index = |s: &String| self.symbols.iter().position(|v| v == s).expect("a checked pattern");
        match self.encoding {
            TaskEncoding::Scalar => {
                let spread = (self.symbols.len().max(2) - 1) as f64;
                let mut signal: Vec<f64> =
                    pattern.symbols().iter().map(|s| -1.0 + 2.0 * index(s) as f64 / spread).collect();
                signal.resize(positions, 0.0);
                signal
            }
            TaskEncoding::OneHot | TaskEncoding::OneHotLength => {
                let mut signal = vec![0.0; positions * self.symbols.len()];
                for (position, s) in pattern.symbols().iter().enumerate() {
                    signal[position * self.symbols.len() + index(s)] = 1.0;
                }
                if self.encoding == TaskEncoding::OneHotLength {
                    signal.push(pattern.len() as f64 / positions.max(1) as f64);
                }
                signal
            }
        }
    }

    /// How many symbols a task signal of `width` values has slots for (the inverse of
    /// [`Vocabulary::task_width`]).
    pub fn positions(&self, width: usize) -> usize {
        match self.encoding {
            TaskEncoding::Scalar => width,
            TaskEncoding::OneHot => width / self.symbols.len(),
            TaskEncoding::OneHotLength => width.saturating_sub(1) / self.symbols.len(),
        }
    }

    /// The task signal's length for patterns of at most `positions` symbols.
    pub fn task_width(&self, positions: usize) -> usize {
        match self.encoding {
            TaskEncoding::Scalar => positions,
            TaskEncoding::OneHot => positions * self.symbols.len(),
            TaskEncoding::OneHotLength => positions * self.symbols.len() + 1,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pattern(text: &str) -> Pattern {
        text.parse().unwrap()
    }

    #[test]
    fn the_paper_code_is_minus_one_zero_plus_one() {
        let paper = Vocabulary::paper();
        assert_eq!(paper.task_signal(&pattern("jqk"), 3), vec![-1.0, 0.0, 1.0]);
        assert_eq!(paper.task_signal(&pattern("qkq"), 3), vec![0.0, 1.0, 0.0]);
        assert_eq!(paper.task_width(3), 3);
    }

    #[test]
    fn one_hot_marks_each_position_and_leaves_missing_ones_zero() {
        let v =
            Vocabulary { symbols: ["up", "down", "loop"].map(String::from).to_vec(), encoding: TaskEncoding::OneHot };
        v.validate().unwrap();
        let signal = v.task_signal(&pattern("loop-up"), 3);
        assert_eq!(signal, vec![0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        assert_eq!((v.task_width(3), v.positions(9)), (9, 3));
        // With the length stated: the same slots and 2 of 3 symbols.
        let with_length = Vocabulary { encoding: TaskEncoding::OneHotLength, ..v.clone() };
        let signal = with_length.task_signal(&pattern("loop-up"), 3);
        assert_eq!(signal[..9], [0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        assert!((signal[9] - 2.0 / 3.0).abs() < 1e-15);
        assert_eq!((with_length.task_width(3), with_length.positions(10)), (10, 3));
        // Five symbols spread evenly under the scalar code.
        let five = Vocabulary {
            symbols: ["a", "b", "c", "d", "e"].map(String::from).to_vec(),
            encoding: TaskEncoding::Scalar,
        };
        assert_eq!(five.task_signal(&pattern("aec"), 3), vec![-1.0, 1.0, 0.0]);
    }

    #[test]
    fn a_pattern_of_one_symbol_of_several_letters_reads_as_that_symbol() {
        let v = Vocabulary { symbols: ["reach", "lift"].map(String::from).to_vec(), encoding: TaskEncoding::OneHot };
        v.validate().unwrap();
        for (text, symbols) in
            [("reach", vec!["reach"]), ("lift-reach", vec!["lift", "reach"]), (" Lift ", vec!["lift"])]
        {
            let p = v.parse(text).unwrap();
            assert_eq!(p.symbols(), symbols, "{text}");
            assert_eq!(v.parse(&p.to_string()).unwrap(), p, "{text} reads back from its own text");
        }
        let e = v.parse("reac").unwrap_err().to_string();
        assert!(e.contains("\"r\"") && e.contains("reach, lift"), "{e}");
        // The paper's words still read one letter per character.
        assert_eq!(Vocabulary::paper().parse("jqk").unwrap().len(), 3);
        assert!(Vocabulary::paper().parse("jxk").is_err());
    }

    #[test]
    fn a_symbol_spelled_by_one_letter_symbols_is_refused() {
        let v = Vocabulary { symbols: ["a", "b", "ab"].map(String::from).to_vec(), encoding: TaskEncoding::OneHot };
        let e = v.validate().unwrap_err().to_string();
        assert!(e.contains("\"ab\"") && e.contains("two ways"), "{e}");
        // A symbol that only shares letters with them is fine.
        let v = Vocabulary { symbols: ["a", "b", "abc"].map(String::from).to_vec(), encoding: TaskEncoding::OneHot };
        v.validate().unwrap();
    }

    #[test]
    fn a_symbol_outside_the_vocabulary_and_a_bad_vocabulary_are_refused() {
        let err = Vocabulary::paper().check(&pattern("jxk")).unwrap_err().to_string();
        assert!(err.contains("\"x\"") && err.contains("jxk") && err.contains("j, q, k"), "{err}");
        let twice = Vocabulary { symbols: ["a", "a"].map(String::from).to_vec(), encoding: TaskEncoding::OneHot };
        assert!(twice.validate().unwrap_err().to_string().contains("twice"));
        let empty = Vocabulary { symbols: vec![], encoding: TaskEncoding::OneHot };
        assert!(empty.validate().is_err());
        let spaced = Vocabulary { symbols: vec!["a b".into()], encoding: TaskEncoding::OneHot };
        assert!(spaced.validate().is_err());
    }
}
