//! `tvsyn train` and `tvsyn generate`.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use tvsyn_experiment::generation::generate_into;
use tvsyn_experiment::policy_training::{train_policy, TrainRequest, DEFAULT_ALPHA, DEFAULT_CHECKPOINT_EVERY};
use tvsyn_experiment::policy_training::{DEFAULT_KEEP_LOWEST_EVERY, DEFAULT_OFFSET, DEFAULT_VALIDATION_EVERY};
use tvsyn_experiment::summary::{policy_text, success_text};
use tvsyn_experiment::{load_policy, Cancel};
use tvsyn_policy::{ModelKind, Padding};

use crate::demos::DemosArg;
use crate::named;
use crate::progress::Bars;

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
    #[arg(long, value_parser = named(&ModelKind::ALL, ModelKind::name))]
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
    #[arg(long, default_value_t = DEFAULT_OFFSET, allow_hyphen_values = true)]
    pub offset: f64,
    #[arg(long, default_value_t = DEFAULT_ALPHA)]
    pub alpha: f64,
    /// Leave the padding of short sequences out of the loss.
    #[arg(long)]
    pub mask_padding: bool,
    /// How far each batch is padded: `longest` (the paper: to the longest training
    /// sequence) or `batch` (to the batch's own longest, batches drawn from length buckets:
    /// a step costs about the mean length).
    #[arg(long, value_parser = named(&Padding::ALL, Padding::name), default_value = "longest")]
    pub padding: Padding,
    #[arg(long, default_value_t = DEFAULT_CHECKPOINT_EVERY)]
    pub checkpoint_every: usize,
    /// Let the learning rate fall to this along a half cosine over the run (constant when absent).
    #[arg(long)]
    pub lr_final: Option<f64>,
    /// Measure the weights' loss on the whole training set every this many epochs and end
    /// the run with the lowest-loss ones (a run whose last epochs fall in one of Adam's
    /// loss spikes keeps what it had before); 0 keeps the last epoch's weights, as the
    /// authors' implementation does.
    #[arg(long, default_value_t = DEFAULT_KEEP_LOWEST_EVERY, value_name = "EPOCHS")]
    pub keep_lowest_every: usize,
    /// Compute the validation loss (on the unlearned demonstrations) every this many epochs.
    #[arg(long, default_value_t = DEFAULT_VALIDATION_EVERY)]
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

impl TrainArgs {
    fn request(&self) -> TrainRequest {
        TrainRequest {
            model: self.model,
            synergies: self.synergies.clone(),
            seed: self.seed,
            layers: self.layers,
            hidden: self.hidden,
            offset: self.offset,
            alpha: self.alpha,
            epochs: self.epochs,
            lr: self.lr,
            batch: self.batch,
            mask_padding: self.mask_padding,
            padding: self.padding,
            checkpoint_every: self.checkpoint_every,
            lr_final: self.lr_final,
            keep_lowest_every: self.keep_lowest_every,
            validation_every: self.validation_every,
            units: self.units.clone(),
            out: self.out.clone(),
            resume: self.resume,
        }
    }
}

pub fn run_train(args: TrainArgs) -> Result<()> {
    let (corpus, source) = (args.demos.load()?, args.demos.path.display().to_string());
    let (request, cancel) = (args.request(), Cancel::new(crate::stop_flag()));
    let trained = args.threads.enter(|| train_policy(&request, &corpus, &source, &Bars::new(), cancel));
    let doing = if args.resume { "resuming from" } else { "training into" };
    let outcome = trained.with_context(|| format!("{doing} {}", args.out.display()))?;
    let state = &outcome.state;
    if outcome.stopped {
        println!("stopped at epoch {}; checkpoint saved; continue with --resume", state.epochs_done);
    }
    if let Some(last) = state.history.last() {
        println!(
            "epoch {}: loss {:.4e}, validation {}; {:.1} ms per step; wrote {}",
            last.epoch,
            last.loss,
            last.validation_loss.map_or("-".into(), |v| format!("{v:.4e}")),
            outcome.ms_per_step,
            outcome.checkpoint.display()
        );
    }
    if let (Some(kept), false) = (state.kept, outcome.stopped) {
        println!(
            "the checkpoint holds the weights of epoch {} (the lowest loss on the whole training set, {:.4e})",
            kept.epoch, kept.loss
        );
    }
    println!("wrote {} and {}", outcome.log.display(), outcome.loss_figure.display());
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
    let (corpus, source) = (args.demos.load()?, args.demos.path.display().to_string());
    let title = format!("generated from {} (colour) over the demonstrations (grey)", args.checkpoint.display());
    let g = generate_into(&policy, &corpus, &source, title, &args.out)?;
    println!("{} trajectories of {} steps in {:.2} s", g.words.len(), g.steps, g.seconds);
    print!("{}", success_text(&g.outcomes));
    let [_, _, png, svg] = &g.files;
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
            match json {
                true => println!("{}", serde_json::to_string_pretty(&policy.card)?),
                false => print!("{}\n{}", checkpoint.display(), policy_text(&policy)),
            }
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
