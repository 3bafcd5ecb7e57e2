//! The server: one client at a time (another is refused with who is served and since
//! when), one word per connection, every measured position and every command through the
//! safety guard unless it was turned off.

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use tvsyn_experiment::LoadedPolicy;
use tvsyn_policy::Stepper;
use tvsyn_robot::guard::{Guard, SafetyLimits, Stopped};

use crate::protocol::{parse_request, Reply, Request, StopKind, MAX_LINE};
use crate::{Error, Result};

/// How a server serves its policy.
#[derive(Clone, Debug, PartialEq)]
pub struct Settings {
    /// Policy steps of a word.
    pub steps: usize,
    /// The longest wait for a whole request line.
    pub timeout: Duration,
    /// The guard's limits; `None` serves without the guard (only positions of the
    /// policy's channels that are finite numbers are still required).
    pub limits: Option<SafetyLimits>,
}

impl Settings {
    /// The card's word length, a one-second timeout and the guard's default limits.
    pub fn defaults(policy: &LoadedPolicy) -> Self {
        Settings {
            steps: policy.card.steps,
            timeout: Duration::from_secs(1),
            limits: Some(policy.card.safety_limits()),
        }
    }
}

/// How one connection's word ended, and after how many answered steps.
#[derive(Clone, Debug, PartialEq)]
pub struct SessionEnd {
    pub kind: StopKind,
    pub steps: usize,
    /// The guard's check that fired (a safety stop).
    pub check: Option<String>,
    pub reason: Option<String>,
}

impl std::fmt::Display for SessionEnd {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:?} after {} steps", self.kind, self.steps)?;
        if let Some(reason) = &self.reason {
            write!(f, ": {reason}")?;
        }
        Ok(())
    }
}

/// A policy served over TCP.
pub struct Server<'a> {
    policy: &'a LoadedPolicy,
    settings: Settings,
}

/// What reading one request line gave.
enum Line {
    Text(String),
    /// The client closed the connection.
    Closed,
    /// No whole line within the deadline.
    TimedOut,
    /// The server is shutting down.
    Shutdown,
    /// Longer than [`MAX_LINE`] or not UTF-8.
    Invalid(String),
}

/// Reads request lines with a deadline per line, not per read: a client that trickles a
/// byte at a time still has `timeout` for the whole request. Looks at the shutdown flag
/// at least every 100 ms while it waits.
struct LineReader<'a> {
    stream: TcpStream,
    pending: Vec<u8>,
    timeout: Duration,
    shutdown: &'a AtomicBool,
}

impl LineReader<'_> {
    fn next_line(&mut self) -> std::io::Result<Line> {
        let deadline = Instant::now() + self.timeout;
        loop {
            if let Some(end) = self.pending.iter().position(|&b| b == b'\n') {
                if end > MAX_LINE {
                    return Ok(Line::Invalid(format!("a request line longer than {MAX_LINE} bytes")));
                }
                let line: Vec<u8> = self.pending.drain(..=end).collect();
                return Ok(match String::from_utf8(line) {
                    Ok(text) => Line::Text(text),
                    Err(_) => Line::Invalid("a request that is not UTF-8".to_string()),
                });
            }
            if self.pending.len() > MAX_LINE {
                return Ok(Line::Invalid(format!("a request line longer than {MAX_LINE} bytes")));
            }
            if self.shutdown.load(Ordering::SeqCst) {
                return Ok(Line::Shutdown);
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(Line::TimedOut);
            }
            self.stream.set_read_timeout(Some(left.min(Duration::from_millis(100))))?;
            let mut buffer = [0u8; 4096];
            match self.stream.read(&mut buffer) {
                Ok(0) => return Ok(Line::Closed),
                Ok(n) => self.pending.extend_from_slice(&buffer[..n]),
                Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {}
                Err(e) if matches!(e.kind(), std::io::ErrorKind::ConnectionReset | std::io::ErrorKind::BrokenPipe) => {
                    return Ok(Line::Closed)
                }
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e),
            }
        }
    }
}

/// One word's connection: its writer and the command the arm holds on a stop.
/// A word the handshake opened: its start, its guard (unless the server runs without one)
/// and the policy's stepper.
struct Opened<'a> {
    start: Vec<f64>,
    guard: Option<Guard>,
    stepper: Stepper<&'a tvsyn_policy::Model>,
}

struct Word {
    writer: TcpStream,
    /// The last command that passed (the start once the word began).
    held: Option<Vec<f64>>,
    steps: usize,
}

impl Word {
    /// Sends `reply`; false when the client is gone.
    fn send(&mut self, reply: &Reply) -> bool {
        self.writer.write_all(reply.line().as_bytes()).is_ok()
    }

    /// Ends the word: the stop, with the command to hold.
    fn end(&mut self, kind: StopKind, check: Option<String>, reason: Option<String>) -> SessionEnd {
        // A client that is gone cannot be told; the session's end says why it ended.
        self.send(&Reply::Stop {
            stop: kind,
            check: check.clone(),
            reason: reason.clone(),
            command: self.held.clone(),
        });
        SessionEnd { kind, steps: self.steps, check, reason }
    }

    fn safety(&mut self, stopped: Stopped) -> SessionEnd {
        self.end(StopKind::Safety, Some(stopped.stop.check().to_string()), Some(stopped.to_string()))
    }

    fn error(&mut self, reason: String) -> SessionEnd {
        self.end(StopKind::Error, None, Some(reason))
    }
}

/// Values of a request's position; a missing one (`null`, `NaN`, an infinity) is NaN.
fn values(position: &[Option<f64>]) -> Vec<f64> {
    position.iter().map(|v| v.unwrap_or(f64::NAN)).collect()
}

impl<'a> Server<'a> {
    /// A server of `policy`; refuses limits for other channels, or that cannot work.
    pub fn new(policy: &'a LoadedPolicy, settings: Settings) -> Result<Self> {
        if let Some(limits) = &settings.limits {
            limits.validate(&policy.card.channels).map_err(Error::Limits)?;
        }
        if settings.steps == 0 {
            return Err(Error::Limits("a word needs at least one step".to_string()));
        }
        Ok(Server { policy, settings })
    }

    /// Without the guard: a position of the policy's channels, every value finite.
    fn plain_check(&self, what: &str, p: &[f64]) -> std::result::Result<(), String> {
        let channels = &self.policy.card.channels;
        if p.len() != channels.len() {
            return Err(format!("the {what} has {} values, the policy's positions have {}", p.len(), channels.len()));
        }
        match p.iter().position(|v| !v.is_finite()) {
            Some(c) => Err(format!("the {what}'s {} is not a finite number", channels[c])),
            None => Ok(()),
        }
    }

    /// Serves one word on `stream`: handshake, then request and reply until the word is
    /// done, the client stops, a request does not arrive whole within the timeout, the
    /// guard stops it, or `shutdown` is set.
    pub fn session(&self, stream: TcpStream, shutdown: &AtomicBool) -> std::io::Result<SessionEnd> {
        stream.set_nodelay(true)?;
        let mut word = Word { writer: stream.try_clone()?, held: None, steps: 0 };
        let mut reader = LineReader { stream, pending: Vec::new(), timeout: self.settings.timeout, shutdown };
        let Opened { start, mut guard, mut stepper } = match self.handshake(&mut reader, &mut word)? {
            Ok(opened) => opened,
            Err(end) => return Ok(end),
        };
        let card = &self.policy.card;
        word.held = Some(start);
        let ready = Reply::Ready {
            ready: true,
            policy_hz: card.policy_hz(),
            steps: self.settings.steps,
            channels: card.channels.clone(),
            units: card.units.clone(),
            guard: guard.is_some(),
        };
        if !word.send(&ready) {
            return Ok(SessionEnd { kind: StopKind::Client, steps: 0, check: None, reason: None });
        }
        self.follow(&mut reader, &mut word, guard.as_mut(), &mut stepper)
    }

    /// The word's first line: its start and pattern, checked, and the policy ready to
    /// write it from there (or how the word ended instead).
    fn handshake(
        &self,
        reader: &mut LineReader,
        word: &mut Word,
    ) -> std::io::Result<std::result::Result<Opened<'_>, SessionEnd>> {
        let card = &self.policy.card;
        let line = match reader.next_line()? {
            Line::Text(line) => line,
            other => return Ok(Err(self.unread(word, other))),
        };
        let (start, pattern) = match parse_request(&line) {
            Ok(Request::Start { start, pattern }) => (values(&start), pattern),
            _ => {
                let example = format!("[{}]", card.channels.join(", "));
                let expected = format!("expected {{\"start\": {example}, \"pattern\": \"...\"}} first");
                return Ok(Err(word.error(format!("{expected}, got {}", line.trim()))));
            }
        };
        let guard = match &self.settings.limits {
            Some(limits) => match Guard::new(limits.clone(), card.dt, &start) {
                Ok(guard) => Some(guard),
                Err(stopped) => return Ok(Err(word.safety(stopped))),
            },
            None => {
                if let Err(reason) = self.plain_check("start", &start) {
                    return Ok(Err(word.error(reason)));
                }
                None
            }
        };
        let pattern = match card.pattern(&pattern) {
            Ok(p) => p,
            Err(e) => return Ok(Err(word.error(format!("pattern {pattern:?}: {e}")))),
        };
        match Stepper::new(&self.policy.model, &start, card.task_signal(&pattern)) {
            Ok(stepper) => Ok(Ok(Opened { start, guard, stepper })),
            Err(e) => Ok(Err(word.error(e.to_string()))),
        }
    }

    /// The word's steps: each measured position through the guard, the policy's step, the
    /// command through the guard, until the word's steps are done or it stops.
    fn follow(
        &self,
        reader: &mut LineReader,
        word: &mut Word,
        mut guard: Option<&mut Guard>,
        stepper: &mut Stepper<&tvsyn_policy::Model>,
    ) -> std::io::Result<SessionEnd> {
        let example = format!("[{}]", self.policy.card.channels.join(", "));
        while word.steps < self.settings.steps {
            let line = match reader.next_line()? {
                Line::Text(line) => line,
                other => return Ok(self.unread(word, other)),
            };
            let measured = match parse_request(&line) {
                Ok(Request::Measured { measured }) => values(&measured),
                Ok(Request::Stop { stop: true }) => return Ok(word.end(StopKind::Client, None, None)),
                _ => return Ok(word.error(format!("expected {{\"measured\": {example}}}, got {}", line.trim()))),
            };
            if let Some(g) = guard.as_deref_mut() {
                if let Err(stopped) = g.check_measured(&measured) {
                    return Ok(word.safety(stopped));
                }
            } else if let Err(reason) = self.plain_check("measured position", &measured) {
                return Ok(word.error(reason));
            }
            let command = match stepper.step(&measured) {
                Ok(c) => c,
                Err(e) => return Ok(word.error(format!("the policy: {e}"))),
            };
            if let Some(g) = guard.as_deref_mut() {
                if let Err(stopped) = g.check_command(&command) {
                    return Ok(word.safety(stopped));
                }
            }
            let reply = Reply::Command { command: command.clone(), output: stepper.output().to_vec() };
            word.held = Some(command);
            if !word.send(&reply) {
                return Ok(SessionEnd { kind: StopKind::Client, steps: word.steps, check: None, reason: None });
            }
            word.steps += 1;
        }
        Ok(word.end(StopKind::Done, None, None))
    }

    /// Ends a word on a line that did not come: closed, late, cut off or refused.
    fn unread(&self, word: &mut Word, line: Line) -> SessionEnd {
        match line {
            Line::Closed => SessionEnd { kind: StopKind::Client, steps: word.steps, check: None, reason: None },
            Line::TimedOut => word.end(
                StopKind::Timeout,
                None,
                Some(format!("no whole request within {} s", self.settings.timeout.as_secs_f64())),
            ),
            Line::Shutdown => word.end(StopKind::Shutdown, None, Some("the server is shutting down".to_string())),
            Line::Invalid(what) => word.error(what),
            Line::Text(_) => unreachable!("a line that came is not unread"),
        }
    }

    /// Serves one client at a time on `listener` until `shutdown` is set (or, with
    /// `once`, after the first word); tells each other client that tries meanwhile who is
    /// being served and for how long, and closes its connection (one that arrives within
    /// 50 ms of the served word's end waits for it instead). `report` hears how each
    /// word ended.
    pub fn serve(
        &self,
        listener: &TcpListener,
        once: bool,
        shutdown: &AtomicBool,
        report: &(dyn Fn(String) + Sync),
    ) -> std::io::Result<()> {
        listener.set_nonblocking(true)?;
        let serving: Mutex<Option<(String, Instant)>> = Mutex::new(None);
        let served_once = AtomicBool::new(false);
        std::thread::scope(|scope| -> std::io::Result<()> {
            while !shutdown.load(Ordering::SeqCst) && !served_once.load(Ordering::SeqCst) {
                let (stream, peer) = match listener.accept() {
                    Ok(accepted) => accepted,
                    Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                        std::thread::sleep(Duration::from_millis(5));
                        continue;
                    }
                    // One client's failed connection ends its attempt, not the server.
                    Err(e) => {
                        report(format!("accepting a client: {e}"));
                        continue;
                    }
                };
                stream.set_nonblocking(false)?;
                let peer = peer.to_string();
                // A client that reconnects the moment its word ended may arrive before the
                // ended session has let go: give it a moment.
                let patience = Instant::now() + Duration::from_millis(50);
                let mut current = serving.lock().expect("not poisoned");
                while current.is_some() && Instant::now() < patience {
                    drop(current);
                    std::thread::sleep(Duration::from_millis(1));
                    current = serving.lock().expect("not poisoned");
                }
                if let Some((who, since)) = current.as_ref() {
                    let reason = format!(
                        "busy: serving {who} for {:.1} s; one client at a time, try again when its word ends",
                        since.elapsed().as_secs_f64()
                    );
                    let mut refused = stream;
                    let _ = refused.write_all(
                        Reply::Stop { stop: StopKind::Busy, check: None, reason: Some(reason), command: None }
                            .line()
                            .as_bytes(),
                    );
                    report(format!("{peer}: refused, busy"));
                    continue;
                }
                *current = Some((peer.clone(), Instant::now()));
                drop(current);
                let (serving, served_once) = (&serving, &served_once);
                scope.spawn(move || {
                    match self.session(stream, shutdown) {
                        Ok(end) => report(format!("{peer}: {end}")),
                        Err(e) => report(format!("{peer}: session failed: {e}")),
                    }
                    *serving.lock().expect("not poisoned") = None;
                    if once {
                        served_once.store(true, Ordering::SeqCst);
                    }
                });
            }
            Ok(())
        })
    }
}
