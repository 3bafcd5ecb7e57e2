//! `tvsyn train` and `tvsyn generate`.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;

use anyhow::{bail, Context, Result};
use candle_core::{DType, Device};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use tvsyn_demos::files::{csv, mcap_corpus};
use tvsyn_demos::similarity::TopTwoRule;
use tvsyn_demos::{Demonstration, Split};
use tvsyn_experiment::card::{PolicyCard, SynergyCard};
use tvsyn_experiment::load_policy;
use tvsyn_policy::{
    train, EpochRecord, Model, ModelConfig, ModelKind, Padding, Resume, TrainConfig, TrainState, TrainingSet,
    CHECKPOINT_FILE,
};

use tvsyn_experiment::generation::{generate_from_every_start, sequences};
use tvsyn_run::{paper_schedule, RunDir};

use crate::demos::DemosArg;
use crate::named;
use tvsyn_figures::{self as figures, CorpusFigure, LossFigure};

/// How many threads the fused LSTM uses.
#[derive(Args, Debug)]
pub struct ThreadsArg {
    /// Threads of the fused LSTM [default: TVSYN_THREADS, else every core]. The numbers do
    /// not depend on it; more threads than free cores slow it down (the threads spin).
    #[arg(long)]
    pub threads: Option<std::num::NonZeroUsize>,
}

impl ThreadsArg {
    /// Runs `f` with the chosen threads for the fused LSTM (the default where none).
    pub fn enter<R>(&self, f: impl FnOnce() -> R) -> R {
        match self.threads {
            Some(n) => tvsyn_policy::ThreadBudget::new(n.get()).enter(f),
            None => f(),
        }
    }
}

#[derive(Args, Debug)]
pub struct TrainArgs {
    /// `proposed`: an LSTM emitting synergy activities, decoded by fixed synergies (needs
    /// --synergies); `baseline-a`: a 1 x 256 LSTM emitting displacements; `baseline-b`: 3 x 256.
    #[arg(long, value_parser = named::<ModelKind>(ModelKind::ALL.map(ModelKind::name)))]
    pub model: ModelKind,
    #[command(flatten)]
    pub demos: DemosArg,
    /// Synergy file from `tvsyn synergy extract` (the proposed model).
    #[arg(long)]
    pub synergies: Option<PathBuf>,
    /// Override the profile's epochs.
    #[arg(long)]
    pub epochs: Option<usize>,
    /// Override the profile's learning rate.
    #[arg(long)]
    pub lr: Option<f64>,
    #[arg(long)]
    pub batch: Option<usize>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Override the LSTM layers and units (the paper: 1 x 256, baseline-B 3 x 256).
    #[arg(long)]
    pub layers: Option<usize>,
    #[arg(long)]
    pub hidden: Option<usize>,
    /// softplus offset and activity penalty of the proposed model.
    #[arg(long, default_value_t = -6.0, allow_hyphen_values = true)]
    pub offset: f64,
    #[arg(long, default_value_t = 0.1)]
    pub alpha: f64,
    /// Leave the padding of short sequences out of the loss.
    #[arg(long)]
    pub mask_padding: bool,
    /// How far each batch is padded: `longest` (the paper: to the longest training
    /// sequence) or `batch` (to the batch's own longest, batches drawn from length buckets:
    /// a step costs about the mean length).
    #[arg(long, value_parser = named::<Padding>(Padding::ALL.map(Padding::name)), default_value = "longest")]
    pub padding: Padding,
    #[arg(long, default_value_t = 100)]
    pub checkpoint_every: usize,
    /// Let the learning rate fall to this along a half cosine over the run (constant when absent).
    #[arg(long)]
    pub lr_final: Option<f64>,
    /// Measure the weights' loss on the whole training set every this many epochs and end
    /// the run with the lowest-loss ones (a run whose last epochs fall in one of Adam's
    /// loss spikes keeps what it had before); 0 keeps the last epoch's weights, as the
    /// authors' implementation does.
    #[arg(long, default_value_t = 10, value_name = "EPOCHS")]
    pub keep_lowest_every: usize,
    /// Compute the validation loss (on the unlearned demonstrations) every this many epochs.
    #[arg(long, default_value_t = 1)]
    pub validation_every: usize,
    /// Output folder: checkpoint.safetensors, log.csv, loss.png.
    #[arg(long)]
    pub out: PathBuf,
    /// Continue the run in --out (exactly: same losses as if never stopped).
    #[arg(long)]
    pub resume: bool,
    /// The unit of the demonstrations' positions, recorded in the policy's card (what
    /// `tvsyn serve` tells a client and its safety limits are in).
    #[arg(long, default_value = tvsyn_experiment::card::DEFAULT_UNITS)]
    pub units: String,
    #[command(flatten)]
    pub threads: ThreadsArg,
}

/// One line of log.csv (without the newline).
fn log_row(r: &EpochRecord) -> String {
    let optional = |v: Option<f64>| v.map_or(String::new(), |v| v.to_string());
    format!(
        "{},{},{},{},{},{}",
        r.epoch,
        r.step,
        r.loss,
        optional(r.validation_loss),
        optional(r.training_set_loss),
        r.seconds
    )
}

/// Rewrites log.csv from the history (a resumed run's log matches its checkpoint).
fn write_log(path: &Path, history: &[EpochRecord]) -> Result<()> {
    let mut text = String::from("epoch,step,loss,validation_loss,training_set_loss,seconds\n");
    for r in history {
        text += &log_row(r);
        text.push('\n');
    }
    tvsyn_files::write_bytes(path, text.as_bytes())?;
    Ok(())
}

pub fn run_train(args: TrainArgs) -> Result<()> {
    args.threads.enter(|| train_command(&args))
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

fn train_command(args: &TrainArgs) -> Result<()> {
    let corpus = args.demos.load()?;
    let learned: Vec<&Demonstration> = corpus.with_split(Split::Learned).collect();
    let unlearned: Vec<&Demonstration> = corpus.with_split(Split::Unlearned).collect();
    if learned.is_empty() {
        bail!("{} has no learned demonstrations: the training split is empty", args.demos.path.display());
    }
    // One writer: another training into the same folder is refused (its holder named).
    let lock = tvsyn_files::lock::Lock::acquire(&RunDir::at(&args.out).lock(), "tvsyn train", false)?;
    if let Some(holder) = &lock.took_over {
        println!("took over the lock of {holder}: it is no longer running");
    }
    tvsyn_files::remove_temporaries(&args.out)?;
    let start = if args.resume { resumed(args, &corpus)? } else { fresh(args, &corpus)? };
    let scale = start.model.config.position_scale;
    let train_set = TrainingSet::new(&sequences(&corpus, &learned), scale, None)?;
    let validation = match unlearned.is_empty() {
        true => None,
        false => Some(TrainingSet::new(&sequences(&corpus, &unlearned), scale, None)?),
    };
    let (model, schedule) = (&start.model, &start.schedule);
    println!(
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
    );
    run_training(args, start, &train_set, validation.as_ref())
}

/// The run in `--out`, to go on with (the same model kind, a corpus its card accepts).
fn resumed(args: &TrainArgs, corpus: &tvsyn_demos::Corpus) -> Result<Start> {
    let loaded = load_policy(&args.out).with_context(|| format!("resuming from {}", args.out.display()))?;
    if loaded.model.config.kind != args.model {
        let checkpoint = args.out.join(CHECKPOINT_FILE);
        bail!("{} holds a {:?} model, not {:?}", checkpoint.display(), loaded.model.config.kind, args.model);
    }
    loaded.card.check_corpus(corpus, &args.demos.path.display().to_string())?;
    let mut schedule = loaded.train;
    if let Some(e) = args.epochs {
        schedule.epochs = e;
    }
    Ok(Start { model: loaded.model, adam: Some(loaded.resume), state: loaded.state, schedule, card: loaded.card })
}

/// A new model of the flags' configuration on the corpus's task signal and channels.
fn fresh(args: &TrainArgs, corpus: &tvsyn_demos::Corpus) -> Result<Start> {
    if args.out.join(CHECKPOINT_FILE).exists() {
        bail!("{} already holds a run; pass --resume to continue it or choose another --out", args.out.display());
    }
    let kind = args.model;
    let (synergies, synergy_card) = match (kind, &args.synergies) {
        (ModelKind::Proposed, None) => {
            bail!("the proposed model needs --synergies FILE (from `tvsyn synergy extract`)")
        }
        (ModelKind::Proposed, Some(path)) => {
            let synergies = tvsyn_experiment::synergy_file::read_synergies(path)?.0;
            let card = SynergyCard::of_file(path, synergies.n(), synergies.k())?;
            (Some(synergies), Some(card))
        }
        (_, _) => (None, None),
    };
    let (n, k) = synergies.as_ref().map_or((0, 0), |s| (s.n(), s.k()));
    let paper = ModelConfig::paper(kind, n, k);
    let proposed = kind == ModelKind::Proposed;
    let config = ModelConfig {
        // The task signal's width is the corpus's (3 for the paper's words).
        task: corpus.task_width(),
        m: corpus.dims(),
        layers: args.layers.unwrap_or(paper.layers),
        hidden: args.hidden.unwrap_or(paper.hidden),
        offset: if proposed { args.offset } else { paper.offset },
        alpha: if proposed { args.alpha } else { paper.alpha },
        ..paper
    };
    let source = args.demos.path.display().to_string();
    let card = PolicyCard::new(corpus, &source, &config, synergy_card, &args.units)?;
    let model = Model::new(config, synergies, args.seed, DType::F32, &Device::Cpu)?;
    Ok(Start { model, adam: None, state: TrainState::default(), schedule: schedule(args, kind), card })
}

/// The flags' schedule: the paper's Table 2 where they leave a value out.
fn schedule(args: &TrainArgs, kind: ModelKind) -> TrainConfig {
    let paper = paper_schedule(kind);
    TrainConfig {
        epochs: args.epochs.unwrap_or(paper.epochs),
        batch: args.batch.unwrap_or(paper.batch),
        lr: args.lr.unwrap_or(paper.lr),
        seed: args.seed,
        mask_padding: args.mask_padding,
        padding: args.padding,
        checkpoint_every: args.checkpoint_every,
        validation_every: args.validation_every,
        lr_final: args.lr_final,
        keep_lowest_every: (args.keep_lowest_every > 0).then_some(args.keep_lowest_every),
    }
}

/// Trains from `start` with a progress bar and log.csv, then says where it ended and draws the losses.
fn run_training(
    args: &TrainArgs,
    start: Start,
    train_set: &TrainingSet,
    validation: Option<&TrainingSet>,
) -> Result<()> {
    let Start { model, adam, state, schedule, card } = start;
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let log = args.out.join("log.csv");
    write_log(&log, &state.history)?;
    let stop = crate::stop_flag();
    let bar = ProgressBar::new(schedule.epochs as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:30} epoch {pos}/{len} {msg} [{elapsed}<{eta}]").expect("valid template"),
    );
    bar.set_position(state.epochs_done as u64);
    let steps_per_epoch = train_set.len().div_ceil(schedule.batch);
    let started = std::time::Instant::now();
    let first_epoch = state.epochs_done;
    let mut log_file =
        std::fs::OpenOptions::new().append(true).open(&log).with_context(|| format!("opening {}", log.display()))?;
    let card = card.to_json();
    let result = train(&model, adam, train_set, validation, &schedule, state, &args.out, &card, stop, |r| {
        let done = (r.epoch - first_epoch) as f64;
        let rate = done * steps_per_epoch as f64 / started.elapsed().as_secs_f64();
        let val = r.validation_loss.map_or("-".into(), |v| format!("{v:.4e}"));
        bar.set_message(format!("loss {:.4e} validation {val} {rate:.1} steps/s", r.loss));
        bar.set_position(r.epoch as u64);
        let _ = writeln!(log_file, "{}", log_row(r));
    });
    bar.finish_and_clear();
    let state = result.with_context(|| format!("training into {}", args.out.display()))?;
    let seconds = started.elapsed().as_secs_f64();
    let steps = (state.epochs_done - first_epoch) * steps_per_epoch;
    if stop.load(Ordering::SeqCst) {
        println!("stopped at epoch {}; checkpoint saved; continue with --resume", state.epochs_done);
    }
    if let Some(last) = state.history.last() {
        println!(
            "epoch {}: loss {:.4e}, validation {}; {:.1} ms per step; wrote {}",
            last.epoch,
            last.loss,
            last.validation_loss.map_or("-".into(), |v| format!("{v:.4e}")),
            if steps > 0 { 1000.0 * seconds / steps as f64 } else { 0.0 },
            args.out.join(CHECKPOINT_FILE).display()
        );
    }
    if let (Some(kept), true) = (state.kept, state.epochs_done == schedule.epochs) {
        println!(
            "the checkpoint holds the weights of epoch {} (the lowest loss on the whole training set, {:.4e})",
            kept.epoch, kept.loss
        );
    }
    let kept = state.kept.map(|k| (k.epoch, k.loss));
    let (png, _) = figures::save(&LossFigure { history: &state.history, kept }, &args.out.join("loss.png"))?;
    println!("wrote {} and {}", log.display(), png.display());
    Ok(())
}

#[derive(Args, Debug)]
pub struct GenerateArgs {
    #[arg(long)]
    pub checkpoint: PathBuf,
    #[command(flatten)]
    pub demos: DemosArg,
    /// Output folder: trajectories.mcap, csv/, generated.png/svg.
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub threads: ThreadsArg,
}

pub fn run_generate(args: GenerateArgs) -> Result<()> {
    args.threads.enter(|| generate_command(&args))
}

fn generate_command(args: &GenerateArgs) -> Result<()> {
    let policy = load_policy(&args.checkpoint)?;
    let corpus = args.demos.load()?;
    policy.card.check_corpus(&corpus, &args.demos.path.display().to_string())?;
    let steps = corpus.max_len() - 1;
    let started = std::time::Instant::now();
    let generated = generate_from_every_start(&policy.model, &policy.card, &corpus)?;
    let seconds = started.elapsed().as_secs_f64();
    mcap_corpus::write_corpus(&generated, &args.out.join("trajectories.mcap"))?;
    csv::write_corpus(&generated, &args.out.join("csv"))?;
    let outcomes = tvsyn_eval::score(&generated, &corpus);
    println!("{} trajectories of {steps} steps in {seconds:.2} s", generated.len());
    for (name, rule) in
        [("at least one of the top two", TopTwoRule::AtLeastOne), ("both of the top two", TopTwoRule::Both)]
    {
        let r = tvsyn_eval::success_rates(&outcomes, rule);
        println!(
            "success ({name}): learned {:.1} % of {}, unlearned {:.1} % of {}, total {:.1} % of {}",
            r.learned,
            r.n_learned,
            r.unlearned,
            r.n_unlearned,
            r.total,
            r.n_learned + r.n_unlearned
        );
    }
    let breakdown = tvsyn_eval::by_length(&outcomes);
    if breakdown.lengths.iter().any(|r| r.symbols != breakdown.lengths[0].symbols) {
        for r in &breakdown.lengths {
            let percent = |count: usize| 100.0 * count as f64 / r.words.max(1) as f64;
            println!(
                "patterns of {} symbols, {}: {} words, success {:.1} %, best match its own pattern {:.1} % (the paper's comparison), {:.1} % (the whole word)",
                r.symbols,
                r.split,
                r.words,
                percent(r.successes),
                percent(r.best_own),
                percent(r.best_own_held)
            );
        }
        for (split, paper, whole) in [
            ("learned", &breakdown.learned, &breakdown.learned_held),
            ("unlearned", &breakdown.unlearned, &breakdown.unlearned_held),
        ] {
            println!(
                "{split} misses: {} ({} of them a prefix, {} a suffix of the commanded pattern) by the paper's comparison, {} ({}, {}) over the whole word",
                paper.misses, paper.prefix, paper.suffix, whole.misses, whole.prefix, whole.suffix
            );
        }
    }
    let title = format!("generated from {} (colour) over the demonstrations (grey)", args.checkpoint.display());
    let (png, svg) = figures::save(
        &CorpusFigure { corpus: &generated, background: Some(&corpus), title },
        &args.out.join("generated.png"),
    )?;
    println!("wrote {}/trajectories.mcap, csv/, {} and {}", args.out.display(), png.display(), svg.display());
    Ok(())
}

#[derive(clap::Subcommand, Debug)]
pub enum PolicyCommand {
    /// Print a trained policy's card: its task signal and vocabulary, channels, units and
    /// tick, word length, synergies, corpus, training and the safety envelope of its
    /// demonstrations.
    Info {
        #[arg(long)]
        checkpoint: PathBuf,
        /// Print the card as JSON instead.
        #[arg(long)]
        json: bool,
    },
    /// Write the safety guard's default limits for a policy (from its card) to a JSON
    /// file, to edit and give to `tvsyn serve --safety FILE`.
    Limits {
        #[arg(long)]
        checkpoint: PathBuf,
        #[arg(long)]
        out: PathBuf,
    },
}

pub fn run_policy(command: PolicyCommand) -> Result<()> {
    match command {
        PolicyCommand::Info { checkpoint, json } => {
            let policy = load_policy(&checkpoint)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&policy.card)?);
                return Ok(());
            }
            let (config, train) = (&policy.model.config, &policy.train);
            println!("{}", checkpoint.display());
            println!(
                "model: {:?}, {} x {} LSTM, {} parameters{}",
                config.kind,
                config.layers,
                config.hidden,
                policy.model.parameter_count(),
                if config.kind == ModelKind::Proposed {
                    format!(", softplus offset {}, activity penalty alpha {}", config.offset, config.alpha)
                } else {
                    String::new()
                }
            );
            println!(
                "training: {} of {} epochs, batch {}, lr {}{}, seed {}{}",
                policy.state.epochs_done,
                train.epochs,
                train.batch,
                train.lr,
                train.lr_final.map_or(String::new(), |l| format!(" falling to {l}")),
                train.seed,
                policy
                    .state
                    .kept
                    .map_or(String::new(), |k| format!("; weights of epoch {} (loss {:.4e})", k.epoch, k.loss))
            );
            println!("{}", policy.card.describe());
            let limits = policy.card.safety_limits();
            println!(
                "safety defaults: workspace {}; speed {:.4} {u}/s, acceleration {:.4} {u}/s^2, following error {:.4} {u}; oscillation over {} reversals in {} s",
                limits
                    .channels
                    .iter()
                    .enumerate()
                    .map(|(i, c)| format!("{c} [{:.4}, {:.4}]", limits.workspace.lower[i], limits.workspace.upper[i]))
                    .collect::<Vec<_>>()
                    .join(", "),
                limits.max_speed,
                limits.max_acceleration,
                limits.max_following_error,
                limits.oscillation.max_reversals,
                limits.oscillation.window,
                u = limits.units
            );
            Ok(())
        }
        PolicyCommand::Limits { checkpoint, out } => {
            let policy = load_policy(&checkpoint)?;
            let text = serde_json::to_string_pretty(&policy.card.safety_limits())? + "\n";
            tvsyn_files::write_bytes(&out, text.as_bytes())?;
            println!("wrote {} (the defaults from {}'s training demonstrations)", out.display(), checkpoint.display());
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The policy crate's paper configuration (which cannot read the eval crate's tables)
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
