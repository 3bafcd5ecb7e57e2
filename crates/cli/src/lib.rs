//! The `tvsyn` command line: every user-facing job of the project, one subcommand
//! each (their figures are drawn by `tvsyn-figures`). `xtask` and the end-to-end tests drive it
//! through [`run`], in process.
//!
//! Boundary: this crate only wires the library crates to files, flags and figures;
//! methods live below it, and nothing below it depends on it.

pub mod demos;
pub mod policy;
pub mod progress;
pub mod reproduce;
pub mod robot;
pub mod serve;
pub mod slurm;
pub mod synergy;

use std::ffi::OsString;
use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};

use anyhow::Result;
use clap::{builder::TypedValueParser, Parser, Subcommand};

/// Imitation learning with time-varying synergies (Kutsuzawa et al.): demonstrations,
/// synergy extraction, policies, evaluation and a simulated arm.
#[derive(Parser, Debug)]
#[command(name = "tvsyn", version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Demonstrations: generate the synthetic corpus, import and export files, statistics, figures.
    #[command(subcommand)]
    Demos(demos::DemosCommand),
    /// Time-varying synergies: extract, encode, sweep (N, K), compare algorithms, plot.
    #[command(subcommand)]
    Synergy(synergy::SynergyCommand),
    /// Train the proposed policy or a baseline on the learned demonstrations (checkpoints,
    /// log, --resume, Ctrl-C saves).
    Train(policy::TrainArgs),
    /// Roll a trained policy out from every demonstration's start point, score it by the
    /// success rule and draw it over the demonstrations.
    Generate(policy::GenerateArgs),
    /// A trained policy's card (what it was trained on and how to feed it) and its
    /// safety limits.
    #[command(subcommand)]
    Policy(policy::PolicyCommand),
    /// The paper's experiment end to end: synergies, the five models, autoregressive
    /// evaluation, report.md / report.json and figures; cached and resumable.
    ReproducePaper(reproduce::ReproduceArgs),
    /// The same pipeline on a corpus of one's own (positions of any channels, any
    /// vocabulary, the patterns and split it has): synergies, the models --models names,
    /// autoregressive evaluation, the robot's where the positions are pen paths, a report
    /// without the paper's columns; results/experiment-<profile>.
    Experiment(reproduce::ReproduceArgs),
    /// The simulated 5-DoF arm writing with a trained policy: one trial, or the paper's
    /// experiment (one trial per pattern), logged to MCAP and scored.
    #[command(subcommand)]
    Robot(robot::RobotCommand),
    /// The policy loop for a real arm: answer an external controller's measured positions
    /// with position commands over TCP, through a safety guard (docs/robot.md).
    Serve(serve::ServeArgs),
}

/// Set by the program's signal handlers ([`stop_on_signals`]): long commands (training,
/// the pipeline) end their current epochs, save, and return.
static STOP: AtomicBool = AtomicBool::new(false);

/// The signal that set [`STOP`] when it was SIGTERM or SIGUSR1 (0: none, or Ctrl-C).
static STOP_SIGNAL: AtomicI32 = AtomicI32::new(0);

/// Whether a command polls [`STOP`] (it called [`stop_flag`]): until one does, SIGTERM
/// and SIGUSR1 end the process as their default actions do.
static STOP_POLLED: AtomicBool = AtomicBool::new(false);

/// Whether a stop was asked for; the caller promises to poll it.
pub fn stop_flag() -> &'static AtomicBool {
    STOP_POLLED.store(true, Ordering::SeqCst);
    &STOP
}

/// The signal that asked for the stop, when it was SIGTERM (`scancel`, a shutdown) or
/// SIGUSR1 (a Slurm job's time-limit warning).
pub fn stop_signal() -> Option<i32> {
    Some(STOP_SIGNAL.load(Ordering::SeqCst)).filter(|&s| s != 0)
}

#[cfg(unix)]
extern "C" fn stop_on(signal: libc::c_int) {
    // Only atomics and _exit: async-signal-safe. SIGUSR1 (a Slurm job's time-limit
    // warning) is kept for the command to see once it polls, so that a job warned while
    // it starts still requeues; SIGTERM ends a command that does not poll.
    if !STOP_POLLED.load(Ordering::SeqCst) && signal != libc::SIGUSR1 {
        // SAFETY: _exit is async-signal-safe; nothing of a command that does not poll is lost.
        unsafe { libc::_exit(128 + signal) };
    }
    STOP_SIGNAL.store(signal, Ordering::SeqCst);
    STOP.store(true, Ordering::SeqCst);
}

/// For a program's `main`, before it starts any thread: the first Ctrl-C asks the
/// running command to stop after saving, a second ends the process at once; SIGTERM
/// and SIGUSR1 ask for the same stop (what `scancel` and a Slurm time limit send) of a
/// command that polls it; SIGTERM ends any other at once, SIGUSR1 waits for it to poll.
pub fn stop_on_signals() -> Result<()> {
    ctrlc::set_handler(|| {
        if STOP.swap(true, Ordering::SeqCst) {
            std::process::exit(130);
        }
    })?;
    #[cfg(unix)]
    for signal in [libc::SIGTERM, libc::SIGUSR1] {
        // SAFETY: installs a handler that only stores to atomics, before other threads run.
        if unsafe { libc::signal(signal, stop_on as *const () as libc::sighandler_t) } == libc::SIG_ERR {
            anyhow::bail!("cannot handle signal {signal}");
        }
    }
    Ok(())
}

/// Parses `args` (the first one is the program name) and runs the command.
pub fn run<I, T>(args: I) -> Result<()>
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    let cli = Cli::try_parse_from(args)?;
    let restarts_flag = if matches!(cli.command, Command::Synergy(_)) { "--restarts" } else { "--synergy-restarts" };
    let result = match cli.command {
        Command::Demos(c) => demos::run(c),
        Command::Synergy(c) => synergy::run(c),
        Command::Train(a) => policy::run_train(a),
        Command::Generate(a) => policy::run_generate(a),
        Command::Policy(c) => policy::run_policy(c),
        Command::ReproducePaper(a) => reproduce::run(a),
        Command::Experiment(a) => reproduce::run(reproduce::ReproduceArgs { general: true, ..a }),
        Command::Robot(c) => robot::run(c),
        Command::Serve(a) => serve::run(a),
    };
    result.map_err(|e| with_flags(e, restarts_flag))
}

/// The library's errors name concepts; this says which flag sets each.
fn with_flags(e: anyhow::Error, restarts_flag: &str) -> anyhow::Error {
    use tvsyn_experiment::Error;
    if let Some(tvsyn_demos::Error::CorpusExists { .. }) = e.downcast_ref() {
        return anyhow::anyhow!("{} (pass --force to replace it)", error_line(&e));
    }
    let hint = match e.downcast_ref::<Error>() {
        Some(Error::ForeignFolder { .. }) => "pass --force to delete them, or choose another --out",
        Some(Error::DemoTooShort { .. }) => "--models names the models to train",
        Some(Error::HoldsARun { .. }) => "pass --resume to continue it, or choose another --out",
        Some(Error::NoSynergies) => "pass --synergies FILE",
        Some(Error::OtherModel { .. }) => "--model names the model to resume",
        Some(Error::Zero { what: "seeds" }) => "--seeds",
        Some(Error::Zero { what: "synergy restarts" }) => restarts_flag,
        Some(Error::Zero { what: "models" }) => "--models",
        Some(Error::Zero { what: "trainings side by side" }) => "--jobs",
        _ => return e,
    };
    anyhow::anyhow!("{} ({hint})", error_line(&e))
}

/// An error and its causes on one line, as `{:#}` writes them, less each cause the line
/// already ends with after a ": ": the libraries' errors name their cause in their own message (for
/// callers that show only that) and give it as their source too, which `{:#}` repeats.
pub fn error_line(e: &anyhow::Error) -> String {
    let mut line = String::new();
    for cause in e.chain().map(|c| c.to_string()) {
        if line.is_empty() {
            line = cause;
        } else if line != cause && !line.ends_with(&format!(": {cause}")) {
            line.push_str(": ");
            line.push_str(&cause);
        }
    }
    line
}

/// A clap parser of one of `all`, each named by `name_of`, which `--help` lists.
pub(crate) fn named<T>(all: &'static [T], name_of: fn(T) -> &'static str) -> impl TypedValueParser<Value = T>
where
    T: Copy + Send + Sync + 'static,
{
    let value = move |name: String| *all.iter().find(|&&t| name_of(t) == name).expect("one of the names");
    clap::builder::PossibleValuesParser::new(all.iter().map(|&t| name_of(t))).map(value)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_error_line_names_each_cause_once() {
        let missing = || std::io::Error::new(std::io::ErrorKind::NotFound, "No such file or directory");
        let io = tvsyn_demos::Error::Io { path: "mine/index.csv".into(), source: missing() };
        assert_eq!(error_line(&io.into()), "mine/index.csv: No such file or directory");
        // A context that does not name its cause keeps it.
        let read = anyhow::Error::new(missing()).context("reading the corpus");
        assert_eq!(error_line(&read), "reading the corpus: No such file or directory");
        // A cause that only happens to end the line is no repeat.
        let tail = anyhow::Error::new(std::io::Error::other("run.json")).context("cannot write out/run.json");
        assert_eq!(error_line(&tail), "cannot write out/run.json: run.json");
    }
}
