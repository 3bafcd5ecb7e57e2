//! A client of the protocol: what a real arm's controller does, so that the simulated arm
//! can drive a policy through the server (`tvsyn robot client`, the dry run before a
//! real arm) and benchmarks can time the round trip.

use std::io::{BufRead, BufReader, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

use crate::protocol::{Reply, Request, StopKind};
use crate::{Error, Result};

/// What the server said of the word when it accepted it.
#[derive(Clone, Debug, PartialEq)]
pub struct Ready {
    pub policy_hz: f64,
    pub steps: usize,
    pub channels: Vec<String>,
    pub units: String,
    pub guard: bool,
}

/// How the server ended the word.
#[derive(Clone, Debug, PartialEq)]
pub struct Ending {
    pub kind: StopKind,
    pub check: Option<String>,
    pub reason: Option<String>,
}

impl std::fmt::Display for Ending {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:?}", self.kind)?;
        if let Some(reason) = &self.reason {
            write!(f, ": {reason}")?;
        }
        Ok(())
    }
}

/// One word served to this client: connect, then a step per policy tick.
pub struct Client {
    reader: BufReader<TcpStream>,
    writer: TcpStream,
    pub ready: Ready,
    answered: usize,
    /// The last command (the start before any): what the arm holds once the word ended.
    held: Vec<f64>,
    output: Vec<f64>,
    ending: Option<Ending>,
    /// The time from sending the last measured position to reading its command.
    pub last_round_trip: Duration,
}

fn io(what: &str) -> impl FnOnce(std::io::Error) -> Error + '_ {
    move |source| Error::Io { what: what.to_string(), source }
}

impl Client {
    /// Connects to `address` and asks for `pattern` from `start`; the server's refusal
    /// (busy, a pattern it cannot write, a start outside its workspace) is an error.
    pub fn connect(address: &str, start: &[f64], pattern: &str, timeout: Duration) -> Result<Self> {
        let writer = TcpStream::connect(address).map_err(io(address))?;
        writer.set_nodelay(true).map_err(io(address))?;
        writer.set_read_timeout(Some(timeout)).map_err(io(address))?;
        let reader = BufReader::new(writer.try_clone().map_err(io(address))?);
        let mut client = Client {
            reader,
            writer,
            ready: Ready { policy_hz: 0.0, steps: 0, channels: Vec::new(), units: String::new(), guard: false },
            answered: 0,
            held: start.to_vec(),
            output: Vec::new(),
            ending: None,
            last_round_trip: Duration::ZERO,
        };
        let start = start.iter().map(|&v| Some(v)).collect();
        match client.exchange(&Request::Start { start, pattern: pattern.to_string() })? {
            Reply::Ready { policy_hz, steps, channels, units, guard, .. } => {
                client.ready = Ready { policy_hz, steps, channels, units, guard };
                Ok(client)
            }
            Reply::Stop { stop, reason, .. } => Err(Error::Refused { kind: stop, reason: reason.unwrap_or_default() }),
            other => Err(Error::Protocol(format!("expected the ready reply, got {other:?}"))),
        }
    }

    fn read(&mut self) -> Result<Reply> {
        let mut line = String::new();
        let n = self.reader.read_line(&mut line).map_err(io("reading a reply"))?;
        if n == 0 {
            return Err(Error::Protocol("the server closed the connection".to_string()));
        }
        serde_json::from_str(&line).map_err(|e| Error::Protocol(format!("{e}: {}", line.trim())))
    }

    fn exchange(&mut self, request: &Request) -> Result<Reply> {
        let line = serde_json::to_string(request).expect("a request serialises") + "\n";
        let sent = Instant::now();
        self.writer.write_all(line.as_bytes()).map_err(io("sending a request"))?;
        let reply = self.read()?;
        self.last_round_trip = sent.elapsed();
        Ok(reply)
    }

    fn ended(&mut self, stop: StopKind, check: Option<String>, reason: Option<String>, command: Option<Vec<f64>>) {
        if let Some(command) = command {
            self.held = command;
        }
        self.ending = Some(Ending { kind: stop, check, reason });
    }

    /// Sends the measured position and returns the next command; once the server ended
    /// the word, the command it said to hold, without asking again.
    pub fn step(&mut self, measured: &[f64]) -> Result<&[f64]> {
        if self.ending.is_some() {
            return Ok(&self.held);
        }
        let measured = measured.iter().map(|&v| Some(v)).collect();
        match self.exchange(&Request::Measured { measured })? {
            Reply::Command { command, output } => {
                (self.held, self.output) = (command, output);
                self.answered += 1;
                if self.answered == self.ready.steps {
                    // The last command comes with the word's end.
                    match self.read()? {
                        Reply::Stop { stop, check, reason, command } => self.ended(stop, check, reason, command),
                        other => return Err(Error::Protocol(format!("expected the word's end, got {other:?}"))),
                    }
                }
            }
            Reply::Stop { stop, check, reason, command } => self.ended(stop, check, reason, command),
            other => return Err(Error::Protocol(format!("expected a command, got {other:?}"))),
        }
        Ok(&self.held)
    }

    /// How the server ended the word, once it did.
    pub fn ending(&self) -> Option<&Ending> {
        self.ending.as_ref()
    }

    /// The commands the server answered.
    pub fn answered(&self) -> usize {
        self.answered
    }

    /// Ends the word: asks the server to stop if it has not ended it, and returns how it ended.
    pub fn finish(mut self) -> Result<Ending> {
        if self.ending.is_none() {
            match self.exchange(&Request::Stop { stop: true })? {
                Reply::Stop { stop, check, reason, command } => self.ended(stop, check, reason, command),
                other => return Err(Error::Protocol(format!("expected the word's end, got {other:?}"))),
            }
        }
        Ok(self.ending.expect("ended"))
    }
}

/// The simulated arm's policy loop drives the served policy through this.
impl tvsyn_robot::control::Policy for Client {
    fn step(&mut self, measured: [f64; 2]) -> tvsyn_robot::Result<[f64; 2]> {
        let command = Client::step(self, &measured).map_err(|e| tvsyn_robot::Error::Policy(Box::new(e)))?;
        match command {
            [x, y] => Ok([*x, *y]),
            other => Err(tvsyn_robot::Error::Policy(Box::new(Error::Protocol(format!(
                "a command of {} values for a pen's x, y",
                other.len()
            ))))),
        }
    }

    fn output(&self) -> Vec<f64> {
        self.output.clone()
    }
}

/// One word of the simulated arm driven by a policy server (the dry run of a real arm).
pub struct DryRun {
    pub trial: tvsyn_robot::control::Trial,
    pub ready: Ready,
    /// Steps the server answered.
    pub answered: usize,
    pub ending: Ending,
    pub wall_seconds: f64,
}

/// The simulated arm of `config` writes `pattern` from `start`, its controller asking the
/// server at `address` for each command (at the rate the server says), logged to `log`.
pub fn dry_run(
    address: &str,
    start: [f64; 2],
    pattern: &tvsyn_demos::Pattern,
    timeout: Duration,
    mut config: tvsyn_experiment::arm::RobotConfig,
    (seed, log): (u64, Option<&std::path::Path>),
) -> Result<DryRun> {
    let mut client = Client::connect(address, &start, &pattern.to_string(), timeout)?;
    if client.ready.channels != ["x", "y"] {
        let channels = client.ready.channels.join(",");
        return Err(Error::Protocol(format!(
            "{address} serves a policy of channels {channels}: the simulated arm writes pen paths (x, y)"
        )));
    }
    config.control.policy_hz = client.ready.policy_hz;
    let (started, ready, steps) = (Instant::now(), client.ready.clone(), client.ready.steps);
    let trial = tvsyn_experiment::arm::drive(&mut client, &config, start, pattern, steps, seed, log)?;
    let wall_seconds = started.elapsed().as_secs_f64();
    let answered = client.answered();
    Ok(DryRun { trial, ready, answered, ending: client.finish()?, wall_seconds })
}
