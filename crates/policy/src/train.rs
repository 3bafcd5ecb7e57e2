//! The training loop: shuffled mini-batches, a validation loss, checkpoints, resume.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

use tvsyn_rng::Rng;

use crate::adam::{Adam, AdamConfig};
use crate::checkpoint::{save_checkpoint, Checkpoint};
use crate::{EpochRecord, Error, Kept, Model, Padding, Result, TrainConfig, TrainState, TrainingSet};
use candle_nn::Optimizer;

/// Adam's state and the kept weights: what a run needs besides the model to go on
/// exactly where it stopped (a checkpoint holds both).
pub struct Resume {
    pub adam_step: u64,
    pub adam_m: Vec<candle_core::Tensor>,
    pub adam_v: Vec<candle_core::Tensor>,
    /// The values of [`TrainState::kept`], one tensor per `Model::named_vars`.
    pub kept: Option<Vec<candle_core::Tensor>>,
}

/// A copy of every parameter's current values.
fn snapshot(model: &Model) -> Result<Vec<candle_core::Tensor>> {
    Ok(model.named_vars().iter().map(|(_, v)| v.as_tensor().copy()).collect::<candle_core::Result<_>>()?)
}

/// Sequences of similar length per bucket, in batches: with [`Padding::Batch`], a batch
/// is drawn from one bucket of this many batches' worth of neighbouring lengths.
/// Measured on the committed corpus (48 learned demonstrations of 144 to 262 steps,
/// mean 195): one batch per bucket pads to 199 steps on average, two to 202, four to
/// 208, no buckets to 221; two keep 70 ways to fill each batch.
const BUCKET_BATCHES: usize = 2;

/// The batches of `epoch`, drawn from (seed, epoch) alone, so that a resumed run
/// shuffles as the uninterrupted one did. [`Padding::Longest`]: a permutation cut into
/// batches. [`Padding::Batch`]: the permutation grouped by length bucket (its order kept
/// within each), cut into batches, and the batches shuffled.
fn epoch_batches(seed: u64, epoch: usize, lengths: &[usize], batch: usize, padding: Padding) -> Vec<Vec<usize>> {
    let mut rng = Rng::new(seed).fork(epoch as u64);
    let mut order: Vec<usize> = (0..lengths.len()).collect();
    rng.shuffle(&mut order);
    if padding == Padding::Batch {
        let mut by_length: Vec<usize> = (0..lengths.len()).collect();
        by_length.sort_by_key(|&i| (lengths[i], i));
        let mut bucket = vec![0; lengths.len()];
        for (rank, &i) in by_length.iter().enumerate() {
            bucket[i] = rank / (BUCKET_BATCHES * batch);
        }
        order.sort_by_key(|&i| bucket[i]);
    }
    let mut batches: Vec<Vec<usize>> = order.chunks(batch).map(<[usize]>::to_vec).collect();
    if padding == Padding::Batch {
        rng.shuffle(&mut batches);
    }
    batches
}

fn mean_loss(model: &Model, set: &TrainingSet, batch: usize, mask: bool, padding: Padding) -> Result<f64> {
    let mut total = 0.0;
    let indices: Vec<usize> = (0..set.len()).collect();
    for chunk in indices.chunks(batch) {
        let b = set.batch(chunk, padding, model.dtype, &model.device)?;
        let fwd = model.forward(&b.inputs, &b.anchors)?;
        let loss = model.loss(&fwd, &b.targets, mask.then_some(&b.mask))?;
        total += loss.to_dtype(candle_core::DType::F64)?.to_scalar::<f64>()? * chunk.len() as f64;
    }
    Ok(total / set.len() as f64)
}

/// Adam for `vars` at the schedule's rate, and the kept weights: fresh, or as a
/// checkpoint left them (which must agree with the state's record of kept weights).
fn optimiser(
    vars: &[&candle_core::Var],
    config: &TrainConfig,
    resume: Option<Resume>,
    state: &TrainState,
) -> Result<(Adam, Option<Vec<candle_core::Tensor>>)> {
    let mut adam = Adam::from_slice(vars, AdamConfig::new(config.lr))?;
    let mut kept_weights = None;
    if let Some(r) = resume {
        adam.steps = r.adam_step;
        adam.m = r.adam_m;
        adam.v = r.adam_v;
        kept_weights = r.kept;
    }
    if state.kept.is_some() != kept_weights.is_some() {
        return Err(Error::KeptWeights);
    }
    Ok((adam, kept_weights))
}

/// One epoch's steps, as [`train`] takes them; returns the sum over sequences of their
/// batches' losses. A non-finite loss ends it with an error before its step is taken.
/// Public for the benchmark of the real step (`crates/experiment/benches/real_step.rs`).
pub fn train_epoch(
    model: &Model,
    adam: &mut Adam,
    train_set: &TrainingSet,
    config: &TrainConfig,
    epoch: usize,
    out: &Path,
) -> Result<f64> {
    let batches = epoch_batches(config.seed, epoch, train_set.lengths(), config.batch, config.padding);
    let mut total = 0.0;
    for chunk in &batches {
        let b = train_set.batch(chunk, config.padding, model.dtype, &model.device)?;
        let fwd = model.forward(&b.inputs, &b.anchors)?;
        let loss = model.loss(&fwd, &b.targets, config.mask_padding.then_some(&b.mask))?;
        let value = loss.to_dtype(candle_core::DType::F64)?.to_scalar::<f64>()?;
        if !value.is_finite() {
            let (epoch, step, checkpoint_dir) = (epoch + 1, adam.steps + 1, out.to_path_buf());
            return Err(Error::NonFiniteLoss { loss: value, epoch, step, checkpoint_dir });
        }
        adam.backward_step(&loss)?;
        total += value * chunk.len() as f64;
    }
    Ok(total)
}

/// The losses measured after `epoch`: on the validation set every `validation_every`
/// epochs, on the whole training set every `keep_lowest_every`, both after the last.
pub fn losses_due(
    model: &Model,
    train_set: &TrainingSet,
    validation: Option<&TrainingSet>,
    config: &TrainConfig,
    epoch: usize,
) -> Result<(Option<f64>, Option<f64>)> {
    let (last, done) = (epoch + 1 == config.epochs, epoch + 1);
    // One batch of up to 64: forward only, so a large batch is cheap per sequence.
    let loss = |set: &TrainingSet| mean_loss(model, set, 64, config.mask_padding, config.padding);
    let validate = last || done.is_multiple_of(config.validation_every.max(1));
    let validation_loss = match validation {
        Some(v) if !v.is_empty() && validate => Some(loss(v)?),
        _ => None,
    };
    let measure = config.keep_lowest_every.is_some_and(|every| last || done.is_multiple_of(every.max(1)));
    Ok((validation_loss, if measure { Some(loss(train_set)?) } else { None }))
}

/// Trains `model` on `train_set` (validating on `validation`, when given) from `state`
/// (and `resume`, a checkpoint's optimiser state and kept weights), writing checkpoints
/// into `out` with `card` (the policy's description, stored as given). `on_epoch` sees every epoch; `stop` ends the run at the end of the current
/// epoch with a checkpoint (Ctrl-C). A non-finite loss stops the run with an error and
/// leaves the last good checkpoint in place. When the last epoch is done, a run with
/// [`TrainConfig::keep_lowest_every`] sets the model to its kept weights (so the final
/// checkpoint holds them; extending that run later goes on from them).
#[allow(clippy::too_many_arguments)]
pub fn train(
    model: &Model,
    resume: Option<Resume>,
    train_set: &TrainingSet,
    validation: Option<&TrainingSet>,
    config: &TrainConfig,
    mut state: TrainState,
    out: &Path,
    card: &serde_json::Value,
    stop: &AtomicBool,
    mut on_epoch: impl FnMut(&EpochRecord),
) -> Result<TrainState> {
    if train_set.is_empty() {
        return Err(Error::NoSequences);
    }
    config.validate()?;
    let vars: Vec<&candle_core::Var> = model.named_vars().into_iter().map(|(_, v)| v).collect();
    let (mut adam, mut kept_weights) = optimiser(&vars, config, resume, &state)?;
    // Seconds of training over every invocation: a resumed run goes on from its history's.
    let earlier_seconds = state.history.last().map_or(0.0, |r| r.seconds);
    let started = std::time::Instant::now();
    let save = |adam: &Adam, state: &TrainState, kept: Option<&[candle_core::Tensor]>| -> Result<PathBuf> {
        save_checkpoint(
            out,
            &Checkpoint {
                model,
                adam_step: adam.steps,
                adam_m: &adam.m,
                adam_v: &adam.v,
                kept,
                train: config,
                state,
                card,
            },
        )
    };
    for epoch in state.epochs_done..config.epochs {
        adam.set_learning_rate(config.lr_at(epoch));
        let total = train_epoch(model, &mut adam, train_set, config, epoch, out)?;
        let last = epoch + 1 == config.epochs;
        let (validation_loss, training_set_loss) = losses_due(model, train_set, validation, config, epoch)?;
        if let Some(loss) = training_set_loss {
            if state.kept.is_none_or(|k| loss < k.loss) {
                kept_weights = Some(snapshot(model)?);
                state.kept = Some(Kept { epoch: epoch + 1, loss });
            }
        }
        let record = EpochRecord {
            epoch: epoch + 1,
            step: adam.steps,
            loss: total / train_set.len() as f64,
            validation_loss,
            training_set_loss,
            seconds: earlier_seconds + started.elapsed().as_secs_f64(),
        };
        on_epoch(&record);
        state.history.push(record);
        state.epochs_done = epoch + 1;
        if last {
            if let Some(weights) = &kept_weights {
                for (var, value) in vars.iter().zip(weights) {
                    var.set(value)?;
                }
            }
        }
        if last || stop.load(Ordering::SeqCst) || state.epochs_done.is_multiple_of(config.checkpoint_every.max(1)) {
            save(&adam, &state, kept_weights.as_deref())?;
        }
        if stop.load(Ordering::SeqCst) {
            break;
        }
    }
    Ok(state)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn longest_padding_cuts_one_seeded_permutation_into_batches() {
        let lengths = [5, 9, 3, 7, 4, 8, 6];
        let batches = epoch_batches(3, 2, &lengths, 3, Padding::Longest);
        let mut order: Vec<usize> = (0..7).collect();
        Rng::new(3).fork(2).shuffle(&mut order);
        assert_eq!(batches, order.chunks(3).map(<[usize]>::to_vec).collect::<Vec<_>>());
    }

    #[test]
    fn batch_padding_draws_each_batch_from_one_length_bucket() {
        // 16 sequences, batches of 2: buckets of 4 sequences of neighbouring length.
        let lengths: Vec<usize> = (0..16).map(|i| (i * 7) % 16 + 100).collect();
        let rank = |i: usize| lengths[i] - 100;
        let mut compositions = std::collections::BTreeSet::new();
        for epoch in 0..20 {
            let batches = epoch_batches(1, epoch, &lengths, 2, Padding::Batch);
            assert_eq!(batches, epoch_batches(1, epoch, &lengths, 2, Padding::Batch), "seeded");
            let mut seen: Vec<usize> = batches.iter().flatten().copied().collect();
            seen.sort();
            assert_eq!(seen, (0..16).collect::<Vec<_>>(), "every sequence once");
            for b in &batches {
                assert_eq!(b.len(), 2);
                assert_eq!(rank(b[0]) / 4, rank(b[1]) / 4, "batch {b:?} spans two buckets");
                let mut key = b.clone();
                key.sort();
                compositions.insert(key);
            }
        }
        // Each bucket of 4 can be split into pairs 3 ways: 6 pairs per bucket, 24 in all.
        assert!(compositions.len() > 16, "the shuffle varies the batches: {} seen", compositions.len());
    }
}
