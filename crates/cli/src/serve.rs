//! `tvsyn serve`: the policy loop for a real arm. An external controller connects over
//! TCP and, every policy tick, sends the measured pen position; the server answers with
//! the next position command (request/reply, as the authors' implementation did at 20 Hz).
//!
//! Wire protocol (docs/robot.md): one JSON object per line, UTF-8, over one connection.
//! - client: `{"start": [x, y], "pattern": "jqk"}` (metres, the demonstrations' frame)
//!   server: `{"ready": true, "policy_hz": 20.0, "steps": 262}`
//! - client: `{"measured": [x, y]}`  server: `{"command": [x, y], "output": [...]}`
//! - server, once the word is done, on a timeout or on a bad request:
//!   `{"stop": "done" | "timeout" | "error: ...", "command": [x, y]}` with the last
//!   command, which the controller should hold; then it closes the connection.
//!   A client ends early by sending `{"stop": true}` or closing the connection.

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use candle_core::{DType, Device};
use clap::Args;
use serde::{Deserialize, Serialize};
use tvsyn_demos::{Pattern, Vocabulary};
use tvsyn_policy::{load_checkpoint, Model, Stepper};

#[derive(Args, Debug)]
pub struct ServeArgs {
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Address to listen on.
    #[arg(long, default_value = "127.0.0.1:7878")]
    pub listen: String,
    /// The patterns' vocabulary (a corpus's `vocabulary.json`) when it is not the paper's j, q, k.
    #[arg(long, value_name = "FILE")]
    pub vocabulary: Option<PathBuf>,
    /// Policy steps per word (the longest demonstration of the corpus: 262 samples).
    #[arg(long, default_value_t = 262)]
    pub steps: usize,
    /// The rate the controller promises to call at, Hz (reported in the handshake).
    #[arg(long, default_value_t = 20.0)]
    pub policy_hz: f64,
    /// Seconds without a request after which the server stops the word.
    #[arg(long, default_value_t = 1.0)]
    pub timeout: f64,
    /// Serve one connection and exit (otherwise serve one word after another).
    #[arg(long)]
    pub once: bool,
}

#[derive(Debug, Deserialize)]
#[serde(untagged)]
enum Request {
    Start { start: Vec<f64>, pattern: String },
    Measured { measured: Vec<f64> },
    Stop { stop: bool },
}

#[derive(Debug, Serialize)]
#[serde(untagged)]
enum Reply {
    Ready { ready: bool, policy_hz: f64, steps: usize },
    Command { command: Vec<f64>, output: Vec<f64> },
    Stop { stop: String, command: Vec<f64> },
}

/// How a session ended.
#[derive(Clone, Debug, PartialEq)]
pub enum SessionEnd {
    Done { steps: usize },
    Timeout { steps: usize },
    ClientStopped { steps: usize },
    Error(String),
}

fn send(stream: &mut TcpStream, reply: &Reply) -> Result<()> {
    let mut line = serde_json::to_string(reply)?;
    line.push('\n');
    stream.write_all(line.as_bytes())?;
    Ok(())
}

/// The longest request line accepted (a request is a few dozen bytes).
const MAX_LINE: usize = 64 << 10;

/// What reading one request line gave.
enum Line {
    Text(String),
    /// The client closed the connection.
    Closed,
    /// No whole line within the deadline.
    TimedOut,
    /// Longer than [`MAX_LINE`] or not UTF-8.
    Invalid(String),
}

/// Reads request lines with a deadline per line, not per read: a client that trickles
/// a byte at a time still has `timeout` for the whole request.
struct LineReader {
    stream: TcpStream,
    pending: Vec<u8>,
    timeout: Duration,
}

impl LineReader {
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
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(Line::TimedOut);
            }
            self.stream.set_read_timeout(Some(left))?;
            let mut buffer = [0u8; 4096];
            match self.stream.read(&mut buffer) {
                Ok(0) => return Ok(Line::Closed),
                Ok(n) => self.pending.extend_from_slice(&buffer[..n]),
                Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {
                    return Ok(Line::TimedOut)
                }
                Err(e) if matches!(e.kind(), std::io::ErrorKind::ConnectionReset | std::io::ErrorKind::BrokenPipe) => {
                    return Ok(Line::Closed)
                }
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e),
            }
        }
    }
}

/// Serves one word on `stream`: handshake, then request/reply until the word is done,
/// the client stops, or a request does not arrive whole within `timeout`.
pub fn session(
    model: &Model,
    vocabulary: &Vocabulary,
    stream: TcpStream,
    steps: usize,
    policy_hz: f64,
    timeout: Duration,
) -> Result<SessionEnd> {
    stream.set_nodelay(true)?;
    let mut writer = stream.try_clone()?;
    let mut reader = LineReader { stream, pending: Vec::new(), timeout };
    // A reply to a client that is gone cannot be delivered; the session's end says so.
    let stop = |writer: &mut TcpStream, stop: String, command: &[f64]| {
        let _ = send(writer, &Reply::Stop { stop, command: command.to_vec() });
    };
    // Positions have the model's M channels (x, y for a pen).
    let m = model.config.m;
    let origin = vec![0.0; m];
    let fits = |p: &[f64]| p.len() == m && p.iter().all(|v| v.is_finite());
    // Handshake.
    let (start, pattern) = match reader.next_line()? {
        Line::Closed => return Ok(SessionEnd::ClientStopped { steps: 0 }),
        Line::TimedOut => {
            stop(&mut writer, "timeout".to_string(), &origin);
            return Ok(SessionEnd::Timeout { steps: 0 });
        }
        Line::Invalid(what) => {
            let message = format!("error: {what}");
            stop(&mut writer, message.clone(), &origin);
            return Ok(SessionEnd::Error(message));
        }
        Line::Text(line) => match serde_json::from_str::<Request>(&line) {
            Ok(Request::Start { start, pattern }) if fits(&start) => (start, pattern),
            _ => {
                let message = format!(
                    "error: expected {{\"start\": [x, y], \"pattern\": \"jqk\"}} (a start of {m} finite values), got {}",
                    line.trim()
                );
                stop(&mut writer, message.clone(), &origin);
                return Ok(SessionEnd::Error(message));
            }
        },
    };
    let positions = vocabulary.positions(model.config.task);
    let parsed = pattern.parse::<Pattern>().and_then(|p| vocabulary.check(&p).map(|()| p));
    let pattern = match parsed {
        Ok(p) if p.len() <= positions => p,
        Ok(p) => {
            let message = format!("error: pattern {p} has {} symbols, the policy takes at most {positions}", p.len());
            stop(&mut writer, message.clone(), &start);
            return Ok(SessionEnd::Error(message));
        }
        Err(e) => {
            let message = format!("error: pattern {pattern}: {e}");
            stop(&mut writer, message.clone(), &start);
            return Ok(SessionEnd::Error(message));
        }
    };
    let mut stepper = Stepper::new(model, &start, vocabulary.task_signal(&pattern, positions))?;
    if send(&mut writer, &Reply::Ready { ready: true, policy_hz, steps }).is_err() {
        return Ok(SessionEnd::ClientStopped { steps: 0 });
    }
    let mut last = start;
    for step in 0..steps {
        match reader.next_line()? {
            Line::Closed => return Ok(SessionEnd::ClientStopped { steps: step }),
            Line::TimedOut => {
                stop(&mut writer, "timeout".to_string(), &last);
                return Ok(SessionEnd::Timeout { steps: step });
            }
            Line::Invalid(what) => {
                let message = format!("error: {what}");
                stop(&mut writer, message.clone(), &last);
                return Ok(SessionEnd::Error(message));
            }
            Line::Text(line) => match serde_json::from_str::<Request>(&line) {
                Ok(Request::Measured { measured }) if fits(&measured) => {
                    last = stepper.step(&measured)?;
                    let reply = Reply::Command { command: last.clone(), output: stepper.output().to_vec() };
                    if send(&mut writer, &reply).is_err() {
                        return Ok(SessionEnd::ClientStopped { steps: step });
                    }
                }
                Ok(Request::Stop { stop: true }) => {
                    stop(&mut writer, "client".to_string(), &last);
                    return Ok(SessionEnd::ClientStopped { steps: step });
                }
                _ => {
                    let message =
                        format!("error: expected {{\"measured\": [x, y]}} ({m} finite values), got {}", line.trim());
                    stop(&mut writer, message.clone(), &last);
                    return Ok(SessionEnd::Error(message));
                }
            },
        }
    }
    stop(&mut writer, "done".to_string(), &last);
    Ok(SessionEnd::Done { steps })
}

pub fn run(args: ServeArgs) -> Result<()> {
    let loaded = load_checkpoint(&args.checkpoint, DType::F32, &Device::Cpu)?;
    let vocabulary = match &args.vocabulary {
        Some(path) => tvsyn_demos::files::csv::read_vocabulary(path)?,
        None => Vocabulary::paper(),
    };
    let listener = TcpListener::bind(&args.listen).with_context(|| format!("listening on {}", args.listen))?;
    println!(
        "serving {} on {} ({} steps a word, timeout {} s)",
        args.checkpoint.display(),
        args.listen,
        args.steps,
        args.timeout
    );
    for stream in listener.incoming() {
        // One client's failure (a refused connection, an I/O error mid-word) ends its
        // session, not the server.
        let stream = match stream {
            Ok(stream) => stream,
            Err(e) => {
                eprintln!("accepting a client: {e}");
                continue;
            }
        };
        let peer = stream.peer_addr().map_or("?".to_string(), |a| a.to_string());
        let timeout = Duration::from_secs_f64(args.timeout);
        match session(&loaded.model, &vocabulary, stream, args.steps, args.policy_hz, timeout) {
            Ok(end) => println!("{peer}: {end:?}"),
            Err(e) => eprintln!("{peer}: session failed: {e:#}"),
        }
        if args.once {
            break;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::{BufRead, BufReader};
    use tvsyn_policy::{ModelConfig, ModelKind};

    fn model() -> Model {
        let mut config = ModelConfig::paper(ModelKind::BaselineA, 0, 0);
        config.hidden = 16;
        Model::new(config, None, 1, DType::F32, &Device::Cpu).unwrap()
    }

    /// A server on a free loopback port running one session; returns its address and
    /// the session's end.
    fn serve_once(steps: usize, timeout: f64) -> (String, std::thread::JoinHandle<SessionEnd>) {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let address = listener.local_addr().unwrap().to_string();
        let handle = std::thread::spawn(move || {
            let model = model();
            let (stream, _) = listener.accept().unwrap();
            session(&model, &Vocabulary::paper(), stream, steps, 20.0, Duration::from_secs_f64(timeout)).unwrap()
        });
        (address, handle)
    }

    fn exchange(reader: &mut BufReader<TcpStream>, writer: &mut TcpStream, request: &str) -> serde_json::Value {
        writer.write_all(format!("{request}\n").as_bytes()).unwrap();
        let mut line = String::new();
        reader.read_line(&mut line).unwrap();
        serde_json::from_str(&line).unwrap()
    }

    #[test]
    fn a_client_playing_the_robot_gets_the_policys_own_commands_then_a_stop_that_holds_the_last() {
        let (address, server) = serve_once(5, 30.0);
        let mut writer = TcpStream::connect(&address).unwrap();
        let mut reader = BufReader::new(writer.try_clone().unwrap());
        let ready = exchange(&mut reader, &mut writer, r#"{"start": [0.01, -0.02], "pattern": "jqk"}"#);
        assert_eq!((ready["ready"].as_bool(), ready["steps"].as_u64()), (Some(true), Some(5)));
        // The robot reports the commanded position as measured: the rollout's feedback.
        let local = model();
        let mut reference =
            Stepper::new(&local, &[0.01, -0.02], Vocabulary::paper().task_signal(&"jqk".parse().unwrap(), 3)).unwrap();
        let mut measured = [0.01, -0.02];
        for _ in 0..5 {
            let reply =
                exchange(&mut reader, &mut writer, &format!(r#"{{"measured": [{}, {}]}}"#, measured[0], measured[1]));
            let command = [reply["command"][0].as_f64().unwrap(), reply["command"][1].as_f64().unwrap()];
            let expected = reference.step(&measured).unwrap();
            assert!((command[0] - expected[0]).abs() < 1e-12 && (command[1] - expected[1]).abs() < 1e-12);
            measured = command;
        }
        let mut line = String::new();
        reader.read_line(&mut line).unwrap();
        let stop: serde_json::Value = serde_json::from_str(&line).unwrap();
        assert_eq!(stop["stop"], "done");
        assert_eq!(stop["command"][0].as_f64().unwrap(), measured[0], "the stop holds the last command");
        assert_eq!(server.join().unwrap(), SessionEnd::Done { steps: 5 });
    }

    /// A connected client: its writer and a line reader of the server's replies.
    fn client(address: &str) -> (BufReader<TcpStream>, TcpStream) {
        let writer = TcpStream::connect(address).unwrap();
        writer.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
        (BufReader::new(writer.try_clone().unwrap()), writer)
    }

    fn reply(reader: &mut BufReader<TcpStream>) -> serde_json::Value {
        let mut line = String::new();
        reader.read_line(&mut line).unwrap();
        serde_json::from_str(&line).unwrap_or_else(|e| panic!("{line:?}: {e}"))
    }

    const START: &str = r#"{"start": [0.0, 0.0], "pattern": "kkk"}"#;
    const MEASURED: &str = r#"{"measured": [0.0, 0.0]}"#;

    #[test]
    fn a_silent_client_times_out_in_the_handshake_and_mid_word() {
        let (address, server) = serve_once(100, 2.0);
        let (mut reader, _writer) = client(&address);
        assert_eq!(reply(&mut reader)["stop"], "timeout");
        assert_eq!(server.join().unwrap(), SessionEnd::Timeout { steps: 0 });

        let (address, server) = serve_once(100, 2.0);
        let (mut reader, mut writer) = client(&address);
        exchange(&mut reader, &mut writer, START);
        exchange(&mut reader, &mut writer, MEASURED);
        let stop = reply(&mut reader); // after 2 s of silence
        assert_eq!(stop["stop"], "timeout");
        assert!(stop["command"].is_array(), "the stop holds the last command: {stop}");
        assert_eq!(server.join().unwrap(), SessionEnd::Timeout { steps: 1 });
    }

    #[test]
    fn a_client_that_trickles_a_request_byte_by_byte_gets_the_deadline_of_one_request() {
        let (address, server) = serve_once(100, 2.0);
        let (mut reader, mut writer) = client(&address);
        exchange(&mut reader, &mut writer, START);
        // A byte every half second for 20 s, never the newline: each read succeeds, so a
        // deadline per read would never fire while the trickle lasts; the request's
        // deadline (2 s) must.
        let started = Instant::now();
        let mut trickle = writer.try_clone().unwrap();
        let trickler = std::thread::spawn(move || {
            for b in MEASURED.bytes().chain(std::iter::repeat(b' ')).take(40) {
                if trickle.write_all(&[b]).is_err() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(500));
            }
        });
        assert_eq!(reply(&mut reader)["stop"], "timeout");
        let waited = started.elapsed();
        assert!(
            waited < Duration::from_secs(12),
            "the reply came after {waited:?}: a deadline per read, not per request"
        );
        assert_eq!(server.join().unwrap(), SessionEnd::Timeout { steps: 0 });
        drop((reader, writer));
        trickler.join().unwrap();
    }

    #[test]
    fn wrong_first_messages_and_malformed_requests_are_answered_with_the_reason() {
        let (address, server) = serve_once(100, 5.0);
        let (mut reader, mut writer) = client(&address);
        let stop = exchange(&mut reader, &mut writer, r#"{"start": [0.0, 0.0], "pattern": "jxq"}"#);
        assert!(stop["stop"].as_str().unwrap().starts_with("error: pattern jxq"), "{stop}");
        assert!(matches!(server.join().unwrap(), SessionEnd::Error(_)));

        let (address, server) = serve_once(100, 5.0);
        let (mut reader, mut writer) = client(&address);
        let stop = exchange(&mut reader, &mut writer, MEASURED);
        assert!(stop["stop"].as_str().unwrap().contains("expected {\"start\""), "{stop}");
        assert!(matches!(server.join().unwrap(), SessionEnd::Error(_)));

        // Malformed JSON in the middle of a word: the reason, the last command held.
        let (address, server) = serve_once(100, 5.0);
        let (mut reader, mut writer) = client(&address);
        exchange(&mut reader, &mut writer, START);
        let command = exchange(&mut reader, &mut writer, MEASURED)["command"].clone();
        let stop = exchange(&mut reader, &mut writer, r#"{"measured": [0.0, "#);
        assert!(stop["stop"].as_str().unwrap().starts_with("error: expected {\"measured\""), "{stop}");
        assert_eq!(stop["command"], command);
        assert!(matches!(server.join().unwrap(), SessionEnd::Error(_)));
    }

    #[test]
    fn a_client_ends_a_word_by_stop_or_by_closing() {
        let (address, server) = serve_once(100, 5.0);
        let (mut reader, mut writer) = client(&address);
        exchange(&mut reader, &mut writer, START);
        exchange(&mut reader, &mut writer, MEASURED);
        assert_eq!(exchange(&mut reader, &mut writer, r#"{"stop": true}"#)["stop"], "client");
        assert_eq!(server.join().unwrap(), SessionEnd::ClientStopped { steps: 1 });

        let (address, server) = serve_once(100, 5.0);
        let (mut reader, mut writer) = client(&address);
        exchange(&mut reader, &mut writer, START);
        exchange(&mut reader, &mut writer, MEASURED);
        exchange(&mut reader, &mut writer, MEASURED);
        drop((reader, writer));
        assert_eq!(server.join().unwrap(), SessionEnd::ClientStopped { steps: 2 });
    }
}
