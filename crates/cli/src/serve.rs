//! `tvsyn serve`: a trained policy behind a TCP socket for a real arm's controller
//! (`tvsyn_serve`; the protocol and the safety guard in docs/robot.md).

use std::net::TcpListener;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use clap::Args;
use tvsyn_experiment::load_policy;
use tvsyn_serve::{Server, Settings};

#[derive(Args, Debug)]
pub struct ServeArgs {
    /// Folder of a trained policy (`tvsyn train --out`): its card gives the vocabulary,
    /// channels, tick and word length.
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Address to listen on (port 0: any free port, printed).
    #[arg(long, default_value = "127.0.0.1:7878")]
    pub listen: String,
    /// The safety guard's limits (JSON; `tvsyn policy limits` writes the defaults to
    /// edit) [default: the policy card's, derived from its training demonstrations].
    #[arg(long, value_name = "FILE")]
    pub safety: Option<PathBuf>,
    /// Serve without the safety guard (positions must still be finite and of the
    /// policy's channels). The arm's own limits are then all that stands.
    #[arg(long, conflicts_with = "safety")]
    pub no_guard: bool,
    /// Policy steps per word, at most the card's [default: the card's, its corpus's
    /// longest demonstration].
    #[arg(long)]
    pub steps: Option<usize>,
    /// Seconds without a whole request after which the server stops the word.
    #[arg(long, default_value_t = 1.0)]
    pub timeout: f64,
    /// Serve one word and exit (otherwise one client after another until Ctrl-C).
    #[arg(long)]
    pub once: bool,
}

pub fn run(args: ServeArgs) -> Result<()> {
    let policy = load_policy(&args.checkpoint)?;
    let card = &policy.card;
    let mut settings = Settings::defaults(&policy);
    if let Some(steps) = args.steps {
        if steps > card.steps {
            bail!("--steps {steps}: the policy's card says a word is {} steps; serve at most that many", card.steps);
        }
        settings.steps = steps;
    }
    if !(args.timeout > 0.0 && args.timeout.is_finite()) {
        bail!("--timeout {}: a positive number of seconds is needed", args.timeout);
    }
    settings.timeout = Duration::from_secs_f64(args.timeout);
    if let Some(path) = &args.safety {
        settings.limits = Some(tvsyn_serve::read_limits(path)?);
    }
    if args.no_guard {
        settings.limits = None;
    }
    let server = Server::new(&policy, settings.clone()).with_context(|| match &args.safety {
        Some(path) => format!("{}", path.display()),
        None => "the card's default limits".to_string(),
    })?;
    let listener = TcpListener::bind(&args.listen).with_context(|| format!("listening on {}", args.listen))?;
    let address = listener.local_addr()?;
    println!(
        "serving {} on {address}: patterns of {} ({} steps a word at {} Hz, timeout {} s), safety guard {}",
        args.checkpoint.display(),
        card.vocabulary.symbols.join(", "),
        settings.steps,
        card.policy_hz(),
        args.timeout,
        match (&args.safety, args.no_guard) {
            (_, true) => "OFF".to_string(),
            (Some(path), _) => format!("on ({})", path.display()),
            (None, false) => "on (the card's default limits)".to_string(),
        }
    );
    let report = |line: String| println!("{line}");
    server.serve(&listener, args.once, crate::stop_flag(), &report)?;
    Ok(())
}
