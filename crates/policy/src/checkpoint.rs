//! Checkpoints: one folder with `checkpoint.safetensors` (every parameter, the Adam
//! moments, the kept lowest-loss weights when the run keeps them, and the proposed
//! model's synergies, as f64) whose JSON document holds the model and training
//! configuration, the training history and the policy's card (`tvsyn_files::tensors`'
//! container). Written atomically: an interrupted save leaves the previous checkpoint.
//!
//! The card is what a consumer of the policy needs besides its weights (its task signal's
//! vocabulary, its channels, its sample period, the safety envelope of its demonstrations):
//! the caller writes it (`tvsyn_experiment::card`), this crate stores it as given.

use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use serde::{Deserialize, Serialize};
use tvsyn_files::tensors::{write_tensors, Named, TensorFile};
use tvsyn_synergy::Synergies;

use crate::{Error, Model, ModelConfig, Result, Resume, TrainConfig, TrainState};

/// Version 2 added the card; a version-1 checkpoint is refused ([`Error::OldCheckpoint`]).
pub const CHECKPOINT_FORMAT: &str = "tvsyn-checkpoint/2";
pub use tvsyn_run::folder::{CHECKPOINT_FILE, CHECKPOINT_SUMMARY};

#[derive(Serialize, Deserialize)]
struct Metadata {
    format: String,
    card: serde_json::Value,
    model: ModelConfig,
    train: TrainConfig,
    state: TrainState,
    adam_step: u64,
}

/// What a checkpoint holds, borrowed for saving.
pub struct Checkpoint<'a> {
    pub model: &'a Model,
    pub adam_step: u64,
    pub adam_m: &'a [Tensor],
    pub adam_v: &'a [Tensor],
    /// The kept weights of [`crate::TrainState::kept`], when the run keeps its lowest-loss ones.
    pub kept: Option<&'a [Tensor]>,
    pub train: &'a TrainConfig,
    pub state: &'a TrainState,
    /// The policy's card, stored as given.
    pub card: &'a serde_json::Value,
}

/// A loaded checkpoint.
pub struct Loaded {
    pub model: Model,
    pub train: TrainConfig,
    pub state: TrainState,
    pub resume: Resume,
    pub card: serde_json::Value,
}

fn f64_values(t: &Tensor) -> Result<(Vec<usize>, Vec<f64>)> {
    Ok((t.dims().to_vec(), t.to_dtype(DType::F64)?.flatten_all()?.to_vec1()?))
}

fn file_error(path: &Path, message: impl Into<String>) -> Error {
    Error::File { path: path.to_path_buf(), message: message.into() }
}

/// Saves into `dir` (created if needed); returns the file written.
pub fn save_checkpoint(dir: &Path, c: &Checkpoint) -> Result<PathBuf> {
    let mut named: Vec<(String, Vec<usize>, Vec<f64>)> = Vec::new();
    for (i, (name, var)) in c.model.named_vars().into_iter().enumerate() {
        let (shape, values) = f64_values(var.as_tensor())?;
        named.push((format!("param.{name}"), shape, values));
        let (shape, values) = f64_values(&c.adam_m[i])?;
        named.push((format!("adam_m.{name}"), shape, values));
        let (shape, values) = f64_values(&c.adam_v[i])?;
        named.push((format!("adam_v.{name}"), shape, values));
        if let Some(kept) = c.kept {
            let (shape, values) = f64_values(&kept[i])?;
            named.push((format!("kept.{name}"), shape, values));
        }
    }
    if let Some(s) = c.model.synergies() {
        named.push(("synergies".to_string(), vec![s.n(), s.k(), s.channels()], s.as_slice().to_vec()));
    }
    let tensors: Vec<Named> =
        named.iter().map(|(name, shape, values)| Named { name: name.clone(), shape: shape.clone(), values }).collect();
    let metadata = Metadata {
        format: CHECKPOINT_FORMAT.to_string(),
        card: c.card.clone(),
        model: c.model.config.clone(),
        train: c.train.clone(),
        state: c.state.clone(),
        adam_step: c.adam_step,
    };
    let path = dir.join(CHECKPOINT_FILE);
    let json = serde_json::to_string(&metadata).expect("metadata serialises");
    write_tensors(&path, &tensors, json).map_err(|e| file_error(&path, e.to_string()))?;
    // The same configuration beside it, for people and other tools (the checkpoint's own
    // copy is the one loading reads).
    let summary = tvsyn_run::CheckpointSummary {
        format: metadata.format,
        card: metadata.card,
        model: metadata.model,
        train: metadata.train,
        epochs_done: metadata.state.epochs_done,
    };
    let config_path = dir.join(CHECKPOINT_SUMMARY);
    let text = serde_json::to_string_pretty(&summary).expect("config serialises") + "\n";
    tvsyn_files::write_bytes(&config_path, text.as_bytes()).map_err(|e| file_error(&config_path, e.to_string()))?;
    Ok(path)
}

/// Loads a checkpoint folder (or its file) onto `device` in `dtype`.
pub fn load_checkpoint(path: &Path, dtype: DType, device: &Device) -> Result<Loaded> {
    let file = if path.is_dir() { path.join(CHECKPOINT_FILE) } else { path.to_path_buf() };
    let not_ours = |why: String| file_error(&file, format!("not a tvsyn checkpoint, or damaged: {why}"));
    let container = |e: tvsyn_files::Error| match e {
        tvsyn_files::Error::Format { message, .. } => not_ours(message),
        io => file_error(&file, io.to_string()),
    };
    let tensors = TensorFile::read(&file).map_err(container)?;
    // The format first: an older document lacks fields of this one.
    #[derive(Deserialize)]
    struct Format {
        format: String,
    }
    let format = serde_json::from_str::<Format>(tensors.metadata()).map_err(|e| not_ours(e.to_string()))?.format;
    if format != CHECKPOINT_FORMAT {
        return Err(Error::OldCheckpoint { path: file, format });
    }
    let meta: Metadata = serde_json::from_str(tensors.metadata()).map_err(|e| not_ours(e.to_string()))?;
    let read = |name: &str| tensors.tensor(name).map_err(container);
    let synergies = if tensors.contains("synergies") {
        let (shape, values) = read("synergies")?;
        let [n, k, channels] = shape[..] else {
            return Err(not_ours(format!("synergies have shape {shape:?}, not N x K x C")));
        };
        Some(Synergies::new(n, k, channels, values).map_err(|e| not_ours(e.to_string()))?)
    } else {
        None
    };
    let model = Model::new(meta.model.clone(), synergies, 0, dtype, device)?;
    let (mut m, mut v, mut kept) = (Vec::new(), Vec::new(), Vec::new());
    for (name, var) in model.named_vars() {
        let expected = var.as_tensor().dims().to_vec();
        let load = |prefix: &str| -> Result<Tensor> {
            let (shape, values) = read(&format!("{prefix}.{name}"))?;
            if shape != expected {
                return Err(not_ours(format!("{prefix}.{name} has shape {shape:?}, the model needs {expected:?}")));
            }
            Ok(Tensor::from_vec(values, shape, device)?.to_dtype(dtype)?)
        };
        var.set(&load("param")?)?;
        m.push(load("adam_m")?);
        v.push(load("adam_v")?);
        if meta.state.kept.is_some() {
            kept.push(load("kept")?);
        }
    }
    let kept = meta.state.kept.is_some().then_some(kept);
    let resume = Resume { adam_step: meta.adam_step, adam_m: m, adam_v: v, kept };
    Ok(Loaded { model, train: meta.train, state: meta.state, resume, card: meta.card })
}
