//! Training sequences: inputs o[t] = [p[t], z], targets p[t+1], padded by repeating the
//! last value (docs/method.md, section 4), with a mask of the real steps for those who want
//! the padding out of the loss. A batch is padded to the longest training sequence (the
//! paper's rule) or to its own longest ([`Padding`]).

use candle_core::{DType, Device, Tensor};

use crate::{Error, Padding, Result};

/// One demonstration as the policy sees it: positions (M channels; metres for a pen)
/// and the task signal.
#[derive(Clone, Debug, PartialEq)]
pub struct Sequence {
    /// One row of `dims` values per sample.
    pub positions: Vec<f64>,
    /// M, the position channels.
    pub dims: usize,
    pub task: Vec<f64>,
}

impl Sequence {
    /// A sequence of rows of D channels.
    pub fn from_rows<const D: usize>(rows: impl IntoIterator<Item = [f64; D]>, task: Vec<f64>) -> Self {
        Sequence { positions: rows.into_iter().flatten().collect(), dims: D, task }
    }

    /// Number of samples.
    pub fn samples(&self) -> usize {
        self.positions.len() / self.dims.max(1)
    }
}

/// Sequences ready for batching, all of one padded length, in model units.
#[derive(Clone, Debug)]
pub struct TrainingSet {
    /// Per sequence: inputs (L x I), targets (L x M), anchor p[0] (M), mask (L).
    inputs: Vec<Vec<f64>>,
    targets: Vec<Vec<f64>>,
    anchors: Vec<Vec<f64>>,
    masks: Vec<Vec<f64>>,
    /// Real steps of each sequence (its samples - 1).
    lengths: Vec<usize>,
    /// The padded length: the longest sequence's steps, or more when asked.
    pub steps: usize,
    pub input_size: usize,
    pub m: usize,
}

/// A batch as tensors: inputs (B, L, I), targets (B, L, M), anchors (B, M), mask (B, L).
pub struct Batch {
    pub inputs: Tensor,
    pub targets: Tensor,
    pub anchors: Tensor,
    pub mask: Tensor,
}

impl TrainingSet {
    /// `steps`: the padded length; at least the longest sequence's T - 1.
    pub fn new(sequences: &[Sequence], position_scale: f64, steps: Option<usize>) -> Result<Self> {
        if sequences.is_empty() {
            return Err(Error::NoSequences);
        }
        let task = sequences[0].task.len();
        if let Some(s) = sequences.iter().find(|s| s.task.len() != task) {
            return Err(Error::TaskSignal { expected: task, got: s.task.len() });
        }
        let m = sequences[0].dims;
        if let Some(s) = sequences.iter().find(|s| s.dims != m || m == 0 || !s.positions.len().is_multiple_of(m)) {
            return Err(Error::PositionChannels { expected: m, got: s.dims, values: s.positions.len() });
        }
        if let Some(s) = sequences.iter().find(|s| s.samples() < 2) {
            return Err(Error::SequenceTooShort { samples: s.samples() });
        }
        let longest = sequences.iter().map(|s| s.samples() - 1).max().unwrap_or(0);
        let steps = steps.unwrap_or(longest).max(longest);
        let mut set = TrainingSet {
            inputs: vec![],
            targets: vec![],
            anchors: vec![],
            masks: vec![],
            lengths: sequences.iter().map(|s| s.samples() - 1).collect(),
            steps,
            input_size: m + task,
            m,
        };
        for s in sequences {
            let p: Vec<&[f64]> = s.positions.chunks_exact(m).collect();
            let scaled = |row: &[f64]| row.iter().map(|v| v * position_scale).collect::<Vec<f64>>();
            let real = p.len() - 1;
            let (mut inputs, mut targets, mut mask) = (Vec::new(), Vec::new(), Vec::new());
            for t in 0..steps {
                // Padding repeats the last input and the last target.
                let (i, j) = (t.min(real - 1), (t + 1).min(real));
                inputs.extend(scaled(p[i]));
                inputs.extend_from_slice(&s.task);
                targets.extend(scaled(p[j]));
                mask.push(if t < real { 1.0 } else { 0.0 });
            }
            set.inputs.push(inputs);
            set.targets.push(targets);
            set.anchors.push(scaled(p[0]));
            set.masks.push(mask);
        }
        Ok(set)
    }

    pub fn len(&self) -> usize {
        self.inputs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.inputs.is_empty()
    }

    /// Real steps of each sequence, in order.
    pub fn lengths(&self) -> &[usize] {
        &self.lengths
    }

    /// The sequences `indices` as one batch, padded as `padding` says.
    pub fn batch(&self, indices: &[usize], padding: Padding, dtype: DType, device: &Device) -> Result<Batch> {
        let b = indices.len();
        let steps = match padding {
            Padding::Longest => self.steps,
            Padding::Batch => indices.iter().map(|&i| self.lengths[i]).max().unwrap_or(0),
        };
        // Every sequence is stored padded to `self.steps`: a shorter padding is its
        // beginning. `gather(v, n)` takes the first n values of each.
        let gather =
            |v: &Vec<Vec<f64>>, n: usize| indices.iter().flat_map(|&i| v[i][..n].iter().copied()).collect::<Vec<f64>>();
        let tensor = |data: Vec<f64>, shape: &[usize]| -> Result<Tensor> {
            Ok(Tensor::from_vec(data, shape, device)?.to_dtype(dtype)?)
        };
        Ok(Batch {
            inputs: tensor(gather(&self.inputs, steps * self.input_size), &[b, steps, self.input_size])?,
            targets: tensor(gather(&self.targets, steps * self.m), &[b, steps, self.m])?,
            anchors: tensor(gather(&self.anchors, self.m), &[b, self.m])?,
            mask: tensor(gather(&self.masks, steps), &[b, steps])?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn padding_repeats_the_last_values_and_masks_them() {
        let a = Sequence::from_rows([[0.0, 0.0], [0.01, 0.0], [0.02, 0.01]], vec![-1.0, 0.0, 1.0]);
        let b = Sequence::from_rows([[0.0, 0.0], [0.0, 0.01]], vec![1.0, 1.0, 1.0]);
        let set = TrainingSet::new(&[a, b], 100.0, None).unwrap();
        assert_eq!(set.steps, 2);
        // b has one real step; its second input repeats the first, its target repeats p[1].
        assert_eq!(set.inputs[1], vec![0.0, 0.0, 1.0, 1.0, 1.0, 0.0, 0.0, 1.0, 1.0, 1.0]);
        assert_eq!(set.targets[1], vec![0.0, 1.0, 0.0, 1.0]);
        assert_eq!(set.masks[1], vec![1.0, 0.0]);
        assert_eq!(set.targets[0], vec![1.0, 0.0, 2.0, 1.0]);
        assert!(TrainingSet::new(&[], 1.0, None).is_err());
    }

    #[test]
    fn the_position_channels_come_from_the_sequences() {
        let one = Sequence::from_rows([[0.0], [0.01], [0.03]], vec![1.0]);
        let set = TrainingSet::new(std::slice::from_ref(&one), 100.0, None).unwrap();
        assert_eq!((set.m, set.input_size), (1, 2));
        assert_eq!(set.inputs[0], vec![0.0, 1.0, 1.0, 1.0]);
        assert_eq!(set.targets[0], vec![1.0, 3.0]);
        let two = Sequence::from_rows([[0.0, 0.0], [0.01, 0.0]], vec![1.0]);
        assert!(matches!(
            TrainingSet::new(&[one, two], 1.0, None),
            Err(Error::PositionChannels { expected: 1, got: 2, .. })
        ));
    }

    #[test]
    fn a_batch_is_padded_to_the_longest_sequence_or_to_its_own() {
        let line = |samples: usize| Sequence::from_rows((0..samples).map(|t| [t as f64, 0.0]), vec![0.0, 0.0, 0.0]);
        let set = TrainingSet::new(&[line(6), line(3), line(4)], 1.0, None).unwrap();
        assert_eq!((set.steps, set.lengths()), (5, &[5, 2, 3][..]));
        let dims = |indices: &[usize], padding| {
            let b = set.batch(indices, padding, DType::F64, &Device::Cpu).unwrap();
            (b.inputs.dims().to_vec(), b.targets.dims().to_vec(), b.mask.dims().to_vec())
        };
        assert_eq!(dims(&[1, 2], Padding::Longest), (vec![2, 5, 5], vec![2, 5, 2], vec![2, 5]));
        assert_eq!(dims(&[1, 2], Padding::Batch), (vec![2, 3, 5], vec![2, 3, 2], vec![2, 3]));
        // The shorter padding is the beginning of the longer one.
        let short = set.batch(&[1, 2], Padding::Batch, DType::F64, &Device::Cpu).unwrap();
        let long = set.batch(&[1, 2], Padding::Longest, DType::F64, &Device::Cpu).unwrap();
        let head = long.targets.narrow(1, 0, 3).unwrap().flatten_all().unwrap().to_vec1::<f64>().unwrap();
        assert_eq!(short.targets.flatten_all().unwrap().to_vec1::<f64>().unwrap(), head);
        // Sequence 1 (2 steps) padded to 3: its last target repeated, masked out.
        assert_eq!(short.targets.get(0).unwrap().to_vec2::<f64>().unwrap(), vec![[1.0, 0.0], [2.0, 0.0], [2.0, 0.0]]);
        assert_eq!(short.mask.to_vec2::<f64>().unwrap(), vec![vec![1.0, 1.0, 0.0], vec![1.0, 1.0, 1.0]]);
        assert_eq!(short.anchors.to_vec2::<f64>().unwrap(), vec![vec![0.0, 0.0], vec![0.0, 0.0]]);
    }
}
