//! The policies of the paper (docs/method.md section 4, Fig. 5, Table 2), in candle:
//! the proposed LSTM that emits synergy activities decoded by the fixed synergies,
//! and the two LSTM baselines that emit displacements. Training, checkpoints,
//! batched autoregressive generation, and a step-at-a-time policy for control loops.
//!
//! Boundary: knows positions, task signals and synergies, not files of demonstrations
//! (the CLI builds [`Sequence`]s) nor robots (they drive [`Stepper`] through plain
//! slices). The fixed decoder's streaming form comes from `tvsyn-decoder`.

mod adam;
mod checkpoint;
mod data;
mod fused;
mod generate;
mod integral;
mod kernels;
mod lstm;
mod model;
mod product;
mod softplus;
mod train;

pub use adam::{Adam, AdamConfig};
pub use checkpoint::{load_checkpoint, save_checkpoint, Checkpoint, Loaded, CHECKPOINT_FILE, CHECKPOINT_FORMAT};
pub use data::{Batch, Sequence, TrainingSet};
pub use generate::{rollout, Stepper};
pub use kernels::{simd, Isa, SimdChoice};
pub use model::{Forward, Model};
pub use train::{losses_due, train, train_epoch, Resume};
pub use tvsyn_team::{threads, ThreadBudget};
/// For a program's `main`, before it starts any thread: candle's own thread pool gets
/// one thread unless the user chose otherwise. The heavy work runs in the fused LSTM's
/// team of threads ([`threads`], every core by default, `TVSYN_THREADS` to
/// change), and candle's pool at two threads only spins beside it on the small ops
/// (measured: 12.8 against 14.5 ms per training step). The environment is the only way
/// to tell candle, and changing it is sound only while no other thread runs: libraries
/// and tests never call this.
pub fn one_thread_for_candle() {
    for var in ["CANDLE_NUM_THREADS", "RAYON_NUM_THREADS"] {
        if std::env::var_os(var).is_none() {
            std::env::set_var(var, "1");
        }
    }
}

pub use tvsyn_run::{ConfigError, EpochRecord, Kept, ModelConfig, ModelKind, Padding, TrainConfig, TrainState};

/// Errors of the policy crate; candle's are wrapped.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A training set, or a training's split, without sequences.
    #[error("no sequences to train on (the training split is empty)")]
    NoSequences,
    #[error("a sequence of {samples} samples: at least 2 are needed")]
    SequenceTooShort { samples: usize },
    #[error("a task signal of {got} values, {expected} expected")]
    TaskSignal { expected: usize, got: usize },
    /// Positions of another number of channels than the others (or the model's).
    #[error("positions of {got} channels ({values} values) where {expected} are expected")]
    PositionChannels { expected: usize, got: usize, values: usize },
    #[error("{starts} start points for {tasks} task signals (one each, at least one)")]
    StartsAndTasks { starts: usize, tasks: usize },
    #[error("the proposed model needs synergies")]
    NoSynergies,
    #[error("the synergies are N={n} K={k} with {channels} channels, the model expects N={expected_n} K={expected_k} with {expected_channels}")]
    SynergyShape { n: usize, k: usize, channels: usize, expected_n: usize, expected_k: usize, expected_channels: usize },
    #[error(transparent)]
    Decoder(#[from] tvsyn_decoder::Error),
    /// Training stopped: the loss stopped being finite; the last checkpoint is kept.
    #[error("the loss became {loss} at epoch {epoch} (step {step}); the last good checkpoint in {} is kept", checkpoint_dir.display())]
    NonFiniteLoss { loss: f64, epoch: usize, step: u64, checkpoint_dir: std::path::PathBuf },
    #[error("the run's state and its kept weights disagree (one is missing)")]
    KeptWeights,
    /// A configuration's field cannot work (checked before any work starts).
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
    #[error("{path}: {message}")]
    File { path: std::path::PathBuf, message: String },
    /// A checkpoint of another format version (an older tvsyn's).
    #[error("{}: a checkpoint of format {format:?}; this version reads {} (its card records the vocabulary, channels and safety envelope the policy needs): train the model again with this version", path.display(), checkpoint::CHECKPOINT_FORMAT)]
    OldCheckpoint { path: std::path::PathBuf, format: String },
}

pub type Result<T> = std::result::Result<T, Error>;

/// The elements of a CPU storage that a contiguous `layout` covers: how the custom ops
/// read their tensors (their callers make them contiguous).
pub(crate) fn contiguous<'a, T: candle_core::WithDType>(
    v: &'a [T],
    layout: &candle_core::Layout,
) -> candle_core::Result<&'a [T]> {
    let (start, end) = layout
        .contiguous_offsets()
        .ok_or_else(|| candle_core::Error::Msg("tvsyn's custom ops take contiguous tensors".into()))?;
    Ok(&v[start..end])
}

/// [`contiguous`] for the tensor an in-place op writes.
pub(crate) fn contiguous_mut<'a, T: candle_core::WithDType>(
    v: &'a mut [T],
    layout: &candle_core::Layout,
) -> candle_core::Result<&'a mut [T]> {
    let (start, end) = layout
        .contiguous_offsets()
        .ok_or_else(|| candle_core::Error::Msg("tvsyn's custom ops take contiguous tensors".into()))?;
    Ok(&mut v[start..end])
}

/// Keeps freed memory in the process instead of returning it to the system (glibc's
/// mmap and trim thresholds raised to 256 MiB and 1 GiB). candle allocates every
/// tensor afresh; with glibc's defaults each training step maps and unmaps megabytes,
/// and the page faults and TLB flushes took a large share of a step's time. The cost:
/// the process keeps its
/// peak memory. Call once, before training; programs, not libraries, should decide this.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes allocator parameters; it is called before the threads
    // that allocate start, and with documented options and values.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 256 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
    }
}

#[cfg(test)]
mod tests;
