//! A demonstration's path: D named channels (`x, y` for a pen on paper, `x, y, z` for a
//! tool, `q1..q7` for joints) sampled at a fixed period, one row per sample.

use std::ops::{Index, IndexMut};
use std::slice::ChunksExact;

use crate::Error;

/// Samples of D channels, row-major: sample t is the D values `values[t*D..(t+1)*D]`.
/// Every consumer above this crate takes D from here, never assumes 2.
#[derive(Clone, Debug, PartialEq)]
pub struct Positions {
    channels: Vec<String>,
    values: Vec<f64>,
}

/// The channels of a pen on paper, the paper's case.
pub const PLANAR: [&str; 2] = ["x", "y"];

impl Positions {
    /// Rows of `channels.len()` values. The names must be distinct, non-empty and not
    /// `t` (the time column of the files).
    pub fn new(channels: Vec<String>, values: Vec<f64>) -> Result<Self, Error> {
        check_channels(&channels)?;
        if !values.len().is_multiple_of(channels.len()) {
            return Err(Error::Samples(format!(
                "{} values are not whole samples of the {} channels {}",
                values.len(),
                channels.len(),
                channels.join(",")
            )));
        }
        Ok(Positions { channels, values })
    }

    /// Pen positions (x, y).
    pub fn planar(rows: impl IntoIterator<Item = [f64; 2]>) -> Self {
        let channels = PLANAR.iter().map(|c| c.to_string()).collect();
        Positions { channels, values: rows.into_iter().flatten().collect() }
    }

    /// Other samples of the same channels (a generated path, a decoded one): `values`
    /// must be whole rows.
    pub fn with_values(&self, values: Vec<f64>) -> Self {
        assert!(values.len().is_multiple_of(self.dims()), "{} values are not rows of {}", values.len(), self.dims());
        Positions { channels: self.channels.clone(), values }
    }

    /// D, the number of channels.
    pub fn dims(&self) -> usize {
        self.channels.len()
    }

    pub fn channels(&self) -> &[String] {
        &self.channels
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.values.len() / self.dims()
    }

    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    /// The samples, each a row of D values.
    pub fn iter(&self) -> ChunksExact<'_, f64> {
        self.values.chunks_exact(self.dims())
    }

    pub fn iter_mut(&mut self) -> std::slice::ChunksExactMut<'_, f64> {
        let d = self.dims();
        self.values.chunks_exact_mut(d)
    }

    pub fn last(&self) -> Option<&[f64]> {
        self.len().checked_sub(1).map(|t| &self[t])
    }

    /// All values, row-major.
    pub fn values(&self) -> &[f64] {
        &self.values
    }

    pub fn into_values(self) -> Vec<f64> {
        self.values
    }

    /// Keeps the first `len` samples.
    pub fn truncate(&mut self, len: usize) {
        self.values.truncate(len * self.dims());
    }

    /// The rows as (x, y) pairs when the channels are exactly a pen's `x, y` (the
    /// figures and the simulated arm draw pen paths only).
    pub fn planar_rows(&self) -> Option<Vec<[f64; 2]>> {
        self.is_planar().then(|| self.iter().map(|p| [p[0], p[1]]).collect())
    }

    pub fn is_planar(&self) -> bool {
        self.channels == PLANAR
    }
}

impl Index<usize> for Positions {
    type Output = [f64];

    fn index(&self, t: usize) -> &[f64] {
        let d = self.dims();
        &self.values[t * d..(t + 1) * d]
    }
}

impl IndexMut<usize> for Positions {
    fn index_mut(&mut self, t: usize) -> &mut [f64] {
        let d = self.dims();
        &mut self.values[t * d..(t + 1) * d]
    }
}

/// Checks a list of channel names: at least one, distinct, each a non-empty name
/// without commas or spaces that is not `t`.
pub fn check_channels(channels: &[String]) -> Result<(), Error> {
    if channels.is_empty() {
        return Err(Error::Channels { problem: "no position channels (expected e.g. x,y)".into() });
    }
    for (i, c) in channels.iter().enumerate() {
        if c.is_empty() || c.eq_ignore_ascii_case("t") || c.contains([',', ' ', '"']) {
            return Err(Error::Channels {
                problem: format!("channel {c:?} is not a name (non-empty, not t, no commas, spaces or quotes)"),
            });
        }
        if channels[..i].iter().any(|o| o.eq_ignore_ascii_case(c)) {
            return Err(Error::Channels { problem: format!("channel {c:?} appears twice in {}", channels.join(",")) });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(n: &[&str]) -> Vec<String> {
        n.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn rows_are_the_channels_of_one_sample() {
        let p = Positions::new(names(&["x", "y", "z"]), vec![1., 2., 3., 4., 5., 6.]).unwrap();
        assert_eq!((p.dims(), p.len()), (3, 2));
        assert_eq!(&p[1], &[4., 5., 6.]);
        assert_eq!(p.iter().map(|r| r[2]).collect::<Vec<_>>(), vec![3., 6.]);
        assert_eq!(p.last(), Some(&[4., 5., 6.][..]));
        assert_eq!(p.planar_rows(), None);
        let q = Positions::planar([[1., 2.], [3., 4.]]);
        assert_eq!(q.planar_rows(), Some(vec![[1., 2.], [3., 4.]]));
    }

    #[test]
    fn bad_channels_and_partial_rows_are_refused() {
        assert!(Positions::new(names(&["x", "y"]), vec![1., 2., 3.]).is_err());
        for bad in [&[][..], &["x", "X"], &["t", "x"], &["x y"], &[""]] {
            assert!(matches!(Positions::new(names(bad), vec![]), Err(Error::Channels { .. })), "{bad:?}");
        }
    }
}
