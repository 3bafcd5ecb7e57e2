//! One policy trained into a folder of its own, outside an experiment: what `tvsyn train`
//! runs. The folder holds the checkpoint (with the policy's card), `log.csv` (one line per
//! epoch, rewritten from the checkpoint's history on a resume) and `loss.png`.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{DType, Device};
use tvsyn_demos::{Corpus, Demonstration, Split};
use tvsyn_figures::LossFigure;
use tvsyn_policy::{train, EpochRecord, Model, ModelConfig, ModelKind, Padding, Resume, TrainConfig, TrainState};
use tvsyn_policy::{TrainingSet, CHECKPOINT_FILE};
use tvsyn_run::{paper_schedule, RunDir};
use tvsyn_synergy::Synergies;

use crate::card::{load_policy, PolicyCard, SynergyCard};
use crate::generation::sequences;
use crate::synergy_file::read_synergies;
use crate::{Cancel, Error, Progress, Result};

/// The log of a folder's training, one line per epoch.
pub const LOG_FILE: &str = "log.csv";
/// The figure of its losses.
pub const LOSS_FIGURE: &str = "loss.png";

/// What to train: the model and its shape (the paper's where a value is left out), the
/// schedule (the paper's Table 2 where left out), and the folder.
#[derive(Clone, Debug)]
pub struct TrainRequest {
    pub model: ModelKind,
    /// The proposed model's synergy file.
    pub synergies: Option<PathBuf>,
    pub seed: u64,
    pub layers: Option<usize>,
    pub hidden: Option<usize>,
    /// The proposed model's softplus offset and activity penalty.
    pub offset: f64,
    pub alpha: f64,
    pub epochs: Option<usize>,
    pub lr: Option<f64>,
    pub batch: Option<usize>,
    pub mask_padding: bool,
    pub padding: Padding,
    pub checkpoint_every: usize,
    pub lr_final: Option<f64>,
    /// Epochs between measurements of the whole training set's loss (the lowest-loss
    /// weights are kept); 0 keeps the last epoch's.
    pub keep_lowest_every: usize,
    pub validation_every: usize,
    /// The unit of the positions, recorded in the card.
    pub units: String,
    pub out: PathBuf,
    /// Continue the run in `out` (only `epochs` may change).
    pub resume: bool,
}

/// How a training ended.
#[derive(Clone, Debug)]
pub struct TrainOutcome {
    pub state: TrainState,
    /// The schedule's epochs (the state's are fewer when it was stopped).
    pub epochs: usize,
    /// Cancelled: the checkpoint is saved and the same request with `resume` goes on.
    pub stopped: bool,
    pub ms_per_step: f64,
    pub checkpoint: PathBuf,
    pub log: PathBuf,
    pub loss_figure: PathBuf,
}

/// `tvsyn train`'s defaults that are not the paper's schedule.
pub const DEFAULT_OFFSET: f64 = -6.0;
pub const DEFAULT_ALPHA: f64 = 0.1;
pub const DEFAULT_CHECKPOINT_EVERY: usize = 100;
pub const DEFAULT_KEEP_LOWEST_EVERY: usize = 10;
pub const DEFAULT_VALIDATION_EVERY: usize = 1;

impl TrainRequest {
    /// A fresh training of `model` into `out` with `tvsyn train`'s defaults: the paper's
    /// shape and schedule, seed 0, the proposed model's offset and penalty above.
    pub fn new(model: ModelKind, out: PathBuf) -> Self {
        TrainRequest {
            model,
            synergies: None,
            seed: 0,
            layers: None,
            hidden: None,
            offset: DEFAULT_OFFSET,
            alpha: DEFAULT_ALPHA,
            epochs: None,
            lr: None,
            batch: None,
            mask_padding: false,
            padding: Padding::default(),
            checkpoint_every: DEFAULT_CHECKPOINT_EVERY,
            lr_final: None,
            keep_lowest_every: DEFAULT_KEEP_LOWEST_EVERY,
            validation_every: DEFAULT_VALIDATION_EVERY,
            units: crate::card::DEFAULT_UNITS.to_string(),
            out,
            resume: false,
        }
    }

    /// The schedule: the paper's Table 2 where the request leaves a value out.
    pub fn schedule(&self) -> TrainConfig {
        let paper = paper_schedule(self.model);
        TrainConfig {
            epochs: self.epochs.unwrap_or(paper.epochs),
            batch: self.batch.unwrap_or(paper.batch),
            lr: self.lr.unwrap_or(paper.lr),
            seed: self.seed,
            mask_padding: self.mask_padding,
            padding: self.padding,
            checkpoint_every: self.checkpoint_every,
            validation_every: self.validation_every,
            lr_final: self.lr_final,
            keep_lowest_every: (self.keep_lowest_every > 0).then_some(self.keep_lowest_every),
        }
    }

    /// The model's configuration on the corpus's task signal and channels.
    fn config(&self, corpus: &Corpus, synergies: Option<&Synergies>) -> ModelConfig {
        let (n, k) = synergies.map_or((0, 0), |s| (s.n(), s.k()));
        let paper = ModelConfig::paper(self.model, n, k);
        let proposed = self.model == ModelKind::Proposed;
        ModelConfig {
            // The task signal's width is the corpus's (3 for the paper's words).
            task: corpus.task_width(),
            m: corpus.dims(),
            layers: self.layers.unwrap_or(paper.layers),
            hidden: self.hidden.unwrap_or(paper.hidden),
            offset: if proposed { self.offset } else { paper.offset },
            alpha: if proposed { self.alpha } else { paper.alpha },
            ..paper
        }
    }
}

/// Where a training starts: the model, Adam's state when resumed, where the run stands,
/// its schedule and the policy's card.
struct Start {
    model: Model,
    adam: Option<Resume>,
    state: TrainState,
    schedule: TrainConfig,
    card: PolicyCard,
}

/// The synergies a proposed model decodes with, and their entry in its card.
pub(crate) fn read_decoder(file: &Path) -> Result<(Synergies, SynergyCard)> {
    let synergies = read_synergies(file)?.0;
    let card = SynergyCard::of_file(file, synergies.n(), synergies.k())?;
    Ok((synergies, card))
}

/// A new model of `config` (weights from `seed`) with its card.
pub(crate) fn new_policy(
    corpus: &Corpus,
    source: &str,
    config: &ModelConfig,
    decoder: Option<(Synergies, SynergyCard)>,
    seed: u64,
    units: &str,
) -> Result<(Model, PolicyCard)> {
    let (synergies, synergy_card) = decoder.unzip();
    let card = PolicyCard::new(corpus, source, config, synergy_card, units)?;
    Ok((Model::new(config.clone(), synergies, seed, DType::F32, &Device::Cpu)?, card))
}

/// Trains (or resumes) the request's model on the corpus's learned demonstrations,
/// validating on the unlearned ones, into `request.out`, which one writer holds at a time.
pub fn train_policy(
    request: &TrainRequest,
    corpus: &Corpus,
    source: &str,
    progress: &dyn Progress,
    cancel: Cancel,
) -> Result<TrainOutcome> {
    let learned: Vec<&Demonstration> = corpus.with_split(Split::Learned).collect();
    let unlearned: Vec<&Demonstration> = corpus.with_split(Split::Unlearned).collect();
    if learned.is_empty() {
        return Err(Error::EmptyTrainingSplit { demos: source.to_string() });
    }
    let out = &request.out;
    let lock = tvsyn_files::lock::Lock::acquire(&RunDir::at(out).lock(), "tvsyn train", false)?;
    if let Some(holder) = &lock.took_over {
        progress.message(&format!("took over the lock of {holder}: it is no longer running"));
    }
    tvsyn_files::remove_temporaries(out)?;
    let start = if request.resume { resumed(request, corpus, source)? } else { fresh(request, corpus, source)? };
    let scale = start.model.config.position_scale;
    let train_set = TrainingSet::new(&sequences(corpus, &learned), scale, None)?;
    let validation = match unlearned.is_empty() {
        true => None,
        false => Some(TrainingSet::new(&sequences(corpus, &unlearned), scale, None)?),
    };
    let (model, schedule) = (&start.model, &start.schedule);
    progress.message(&format!(
        "{:?} model, {} x {} LSTM, {} parameters; {} training sequences of {} steps, {} validation; {} epochs of batch {} at lr {}",
        model.config.kind,
        model.config.layers,
        model.config.hidden,
        model.parameter_count(),
        train_set.len(),
        train_set.steps,
        validation.as_ref().map_or(0, |v| v.len()),
        schedule.epochs,
        schedule.batch,
        schedule.lr
    ));
    run(out, start, &train_set, validation.as_ref(), progress, cancel)
}

/// The run in the folder, to go on with (the same model kind, a corpus its card accepts).
fn resumed(request: &TrainRequest, corpus: &Corpus, source: &str) -> Result<Start> {
    let loaded = load_policy(&request.out)?;
    if loaded.model.config.kind != request.model {
        let (holds, asked) = (format!("{:?}", loaded.model.config.kind), format!("{:?}", request.model));
        return Err(Error::OtherModel { checkpoint: request.out.join(CHECKPOINT_FILE), holds, asked });
    }
    loaded.card.check_corpus(corpus, source)?;
    let mut schedule = loaded.train;
    if let Some(e) = request.epochs {
        schedule.epochs = e;
    }
    Ok(Start { model: loaded.model, adam: Some(loaded.resume), state: loaded.state, schedule, card: loaded.card })
}

/// A new model of the request's configuration.
fn fresh(request: &TrainRequest, corpus: &Corpus, source: &str) -> Result<Start> {
    if request.out.join(CHECKPOINT_FILE).exists() {
        return Err(Error::HoldsARun { folder: request.out.clone() });
    }
    let decoder = match (request.model, &request.synergies) {
        (ModelKind::Proposed, None) => return Err(Error::NoSynergies),
        (ModelKind::Proposed, Some(path)) => Some(read_decoder(path)?),
        (_, _) => None,
    };
    let config = request.config(corpus, decoder.as_ref().map(|d| &d.0));
    let (model, card) = new_policy(corpus, source, &config, decoder, request.seed, &request.units)?;
    Ok(Start { model, adam: None, state: TrainState::default(), schedule: request.schedule(), card })
}

/// One line of log.csv (without the newline).
fn log_row(r: &EpochRecord) -> String {
    let optional = |v: Option<f64>| v.map_or(String::new(), |v| v.to_string());
    let (validation, whole) = (optional(r.validation_loss), optional(r.training_set_loss));
    format!("{},{},{},{validation},{whole},{}", r.epoch, r.step, r.loss, r.seconds)
}

/// Rewrites log.csv from the history (a resumed run's log matches its checkpoint).
fn write_log(path: &Path, history: &[EpochRecord]) -> Result<()> {
    let mut text = String::from("epoch,step,loss,validation_loss,training_set_loss,seconds\n");
    for r in history {
        text += &log_row(r);
        text.push('\n');
    }
    Ok(tvsyn_files::write_bytes(path, text.as_bytes())?)
}

/// Trains from `start`, a line of log.csv per epoch, then draws the losses.
fn run(
    out: &Path,
    start: Start,
    train_set: &TrainingSet,
    validation: Option<&TrainingSet>,
    progress: &dyn Progress,
    cancel: Cancel,
) -> Result<TrainOutcome> {
    let Start { model, adam, state, schedule, card } = start;
    std::fs::create_dir_all(out).map_err(Error::io(out))?;
    let log = out.join(LOG_FILE);
    write_log(&log, &state.history)?;
    let task = progress.task("epoch", Some(schedule.epochs as u64));
    task.set(state.epochs_done as u64, "");
    let steps_per_epoch = train_set.len().div_ceil(schedule.batch);
    let (started, first_epoch) = (Instant::now(), state.epochs_done);
    let mut log_file = std::fs::OpenOptions::new().append(true).open(&log).map_err(Error::io(&log))?;
    let mut log_error = None;
    let state =
        train(&model, adam, train_set, validation, &schedule, state, out, &card.to_json(), cancel.flag(), |r| {
            let rate = (r.epoch - first_epoch) as f64 * steps_per_epoch as f64 / started.elapsed().as_secs_f64();
            let val = r.validation_loss.map_or("-".into(), |v| format!("{v:.4e}"));
            task.set(r.epoch as u64, &format!("loss {:.4e} validation {val} {rate:.1} steps/s", r.loss));
            if let Err(e) = writeln!(log_file, "{}", log_row(r)) {
                log_error.get_or_insert(Error::Io { path: log.clone(), source: e });
            }
        })?;
    drop(task);
    if let Some(e) = log_error {
        return Err(e);
    }
    let steps = (state.epochs_done - first_epoch) * steps_per_epoch;
    let ms_per_step = if steps > 0 { 1000.0 * started.elapsed().as_secs_f64() / steps as f64 } else { 0.0 };
    let kept = state.kept.map(|k| (k.epoch, k.loss));
    let (loss_figure, _) = tvsyn_figures::save(&LossFigure { history: &state.history, kept }, &out.join(LOSS_FIGURE))?;
    let stopped = cancel.is_cancelled() || state.epochs_done < schedule.epochs;
    let checkpoint = out.join(CHECKPOINT_FILE);
    Ok(TrainOutcome { state, epochs: schedule.epochs, stopped, ms_per_step, checkpoint, log, loss_figure })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The policy crate's paper configuration (which cannot read the paper's tables)
    /// says what Table 2 says.
    #[test]
    fn the_papers_model_sizes_are_table_2s() {
        for kind in [ModelKind::Proposed, ModelKind::BaselineA, ModelKind::BaselineB] {
            let (config, table) = (ModelConfig::paper(kind, 4, 25), paper_schedule(kind));
            assert_eq!((config.layers, config.hidden), (table.lstm_layers, table.lstm_units), "{kind:?}");
            assert_eq!(config.alpha, table.alpha.unwrap_or(0.0), "{kind:?}");
        }
        assert_eq!(paper_schedule(ModelKind::BaselineA).lr, 1e-4);
    }
}
