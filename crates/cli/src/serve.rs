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

use std::io::{BufRead, BufReader, Write};
use std::net::{TcpListener, TcpStream};
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result};
use candle_core::{DType, Device};
use clap::Args;
use serde::{Deserialize, Serialize};
use tvsyn_demos::Pattern;
use tvsyn_policy::{load_checkpoint, Model, Stepper};

#[derive(Args, Debug)]
pub struct ServeArgs {
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Address to listen on.
    #[arg(long, default_value = "127.0.0.1:7878")]
    pub listen: String,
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
    Start { start: [f64; 2], pattern: String },
    Measured { measured: [f64; 2] },
    Stop { stop: bool },
}

#[derive(Debug, Serialize)]
#[serde(untagged)]
enum Reply {
    Ready { ready: bool, policy_hz: f64, steps: usize },
    Command { command: [f64; 2], output: Vec<f64> },
    Stop { stop: String, command: [f64; 2] },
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

/// Serves one word on `stream`: handshake, then request/reply until the word is done,
/// the client stops, or it stays silent for `timeout`.
pub fn session(
    model: &Model,
    stream: TcpStream,
    steps: usize,
    policy_hz: f64,
    timeout: Duration,
) -> Result<SessionEnd> {
    stream.set_read_timeout(Some(timeout))?;
    stream.set_nodelay(true)?;
    let mut writer = stream.try_clone()?;
    let mut reader = BufReader::new(stream);
    let mut line = String::new();
    let mut read = |line: &mut String| -> std::io::Result<usize> {
        line.clear();
        reader.read_line(line)
    };
    let timed_out =
        |e: &std::io::Error| matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut);
    // Handshake.
    let (start, pattern) = match read(&mut line) {
        Ok(0) => return Ok(SessionEnd::ClientStopped { steps: 0 }),
        Ok(_) => match serde_json::from_str::<Request>(&line) {
            Ok(Request::Start { start, pattern }) => (start, pattern),
            _ => {
                let message =
                    format!("error: expected {{\"start\": [x, y], \"pattern\": \"jqk\"}}, got {}", line.trim());
                send(&mut writer, &Reply::Stop { stop: message.clone(), command: [0.0, 0.0] })?;
                return Ok(SessionEnd::Error(message));
            }
        },
        Err(e) if timed_out(&e) => return Ok(SessionEnd::Timeout { steps: 0 }),
        Err(e) => return Err(e.into()),
    };
    let pattern: Pattern = match pattern.parse() {
        Ok(p) => p,
        Err(e) => {
            let message = format!("error: pattern {pattern}: {e}");
            send(&mut writer, &Reply::Stop { stop: message.clone(), command: start })?;
            return Ok(SessionEnd::Error(message));
        }
    };
    let mut stepper = Stepper::new(model, start, pattern.task_signal())?;
    send(&mut writer, &Reply::Ready { ready: true, policy_hz, steps })?;
    let mut last = start;
    for step in 0..steps {
        match read(&mut line) {
            Ok(0) => return Ok(SessionEnd::ClientStopped { steps: step }),
            Ok(_) => match serde_json::from_str::<Request>(&line) {
                Ok(Request::Measured { measured }) => {
                    last = stepper.step(measured)?;
                    send(&mut writer, &Reply::Command { command: last, output: stepper.output().to_vec() })?;
                }
                Ok(Request::Stop { stop: true }) => {
                    send(&mut writer, &Reply::Stop { stop: "client".to_string(), command: last })?;
                    return Ok(SessionEnd::ClientStopped { steps: step });
                }
                _ => {
                    let message = format!("error: expected {{\"measured\": [x, y]}}, got {}", line.trim());
                    send(&mut writer, &Reply::Stop { stop: message.clone(), command: last })?;
                    return Ok(SessionEnd::Error(message));
                }
            },
            Err(e) if timed_out(&e) => {
                send(&mut writer, &Reply::Stop { stop: "timeout".to_string(), command: last })?;
                return Ok(SessionEnd::Timeout { steps: step });
            }
            Err(e) => return Err(e.into()),
        }
    }
    send(&mut writer, &Reply::Stop { stop: "done".to_string(), command: last })?;
    Ok(SessionEnd::Done { steps })
}

pub fn run(args: ServeArgs) -> Result<()> {
    let loaded = load_checkpoint(&args.checkpoint, DType::F32, &Device::Cpu)?;
    let listener = TcpListener::bind(&args.listen).with_context(|| format!("listening on {}", args.listen))?;
    println!(
        "serving {} on {} ({} steps a word, timeout {} s)",
        args.checkpoint.display(),
        args.listen,
        args.steps,
        args.timeout
    );
    for stream in listener.incoming() {
        let stream = stream?;
        let peer = stream.peer_addr().map_or("?".to_string(), |a| a.to_string());
        let end = session(&loaded.model, stream, args.steps, args.policy_hz, Duration::from_secs_f64(args.timeout))?;
        println!("{peer}: {end:?}");
        if args.once {
            break;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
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
            session(&model, stream, steps, 20.0, Duration::from_secs_f64(timeout)).unwrap()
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
        let (address, server) = serve_once(5, 2.0);
        let mut writer = TcpStream::connect(&address).unwrap();
        let mut reader = BufReader::new(writer.try_clone().unwrap());
        let ready = exchange(&mut reader, &mut writer, r#"{"start": [0.01, -0.02], "pattern": "jqk"}"#);
        assert_eq!((ready["ready"].as_bool(), ready["steps"].as_u64()), (Some(true), Some(5)));
        // The robot reports the commanded position as measured: the rollout's feedback.
        let local = model();
        let mut reference =
            Stepper::new(&local, [0.01, -0.02], "jqk".parse::<Pattern>().unwrap().task_signal()).unwrap();
        let mut measured = [0.01, -0.02];
        for _ in 0..5 {
            let reply =
                exchange(&mut reader, &mut writer, &format!(r#"{{"measured": [{}, {}]}}"#, measured[0], measured[1]));
            let command = [reply["command"][0].as_f64().unwrap(), reply["command"][1].as_f64().unwrap()];
            let expected = reference.step(measured).unwrap();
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

    #[test]
    fn a_silent_client_times_out_and_a_bad_request_is_answered_with_the_reason() {
        let (address, server) = serve_once(100, 0.2);
        let mut writer = TcpStream::connect(&address).unwrap();
        let mut reader = BufReader::new(writer.try_clone().unwrap());
        exchange(&mut reader, &mut writer, r#"{"start": [0.0, 0.0], "pattern": "kkk"}"#);
        exchange(&mut reader, &mut writer, r#"{"measured": [0.0, 0.0]}"#);
        let mut line = String::new();
        reader.read_line(&mut line).unwrap(); // the server's stop after 0.2 s of silence
        let stop: serde_json::Value = serde_json::from_str(&line).unwrap();
        assert_eq!(stop["stop"], "timeout");
        assert_eq!(server.join().unwrap(), SessionEnd::Timeout { steps: 1 });

        let (address, server) = serve_once(100, 2.0);
        let mut writer = TcpStream::connect(&address).unwrap();
        let mut reader = BufReader::new(writer.try_clone().unwrap());
        let reply = exchange(&mut reader, &mut writer, r#"{"start": [0.0, 0.0], "pattern": "jxq"}"#);
        assert!(reply["stop"].as_str().unwrap().starts_with("error: pattern jxq"), "{reply}");
        assert!(matches!(server.join().unwrap(), SessionEnd::Error(_)));
    }
}
