//! The server over real loopback sockets: the protocol, every bad input, and each of the
//! guard's checks reached through it.

use std::io::{BufRead, BufReader, Write};
use std::net::{TcpListener, TcpStream};
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use candle_core::{DType, Device};
use tvsyn_demos::synth::{generate_corpus, SynthConfig};
use tvsyn_demos::{Corpus, Split};
use tvsyn_experiment::card::{PolicyCard, DEFAULT_UNITS};
use tvsyn_experiment::generation::sequences;
use tvsyn_experiment::{load_policy, LoadedPolicy};
use tvsyn_files::TempDir;
use tvsyn_policy::{train, Model, ModelConfig, ModelKind, Padding, Stepper, TrainConfig, TrainState, TrainingSet};

use crate::{Client, Server, SessionEnd, Settings, StopKind};

/// A small baseline-A policy trained for one epoch on the synthetic words, with its card.
fn policy() -> (TempDir, LoadedPolicy, Corpus) {
    let dir = TempDir::new("serve").unwrap();
    let corpus = generate_corpus(&SynthConfig::default()).unwrap();
    let config = ModelConfig { hidden: 8, task: corpus.task_width(), ..ModelConfig::paper(ModelKind::BaselineA, 0, 0) };
    let model = Model::new(config.clone(), None, 3, DType::F32, &Device::Cpu).unwrap();
    let learned: Vec<_> = corpus.with_split(Split::Learned).collect();
    let set = TrainingSet::new(&sequences(&corpus, &learned), config.position_scale, None).unwrap();
    let schedule = TrainConfig {
        epochs: 1,
        batch: 48,
        lr: 1e-3,
        seed: 0,
        mask_padding: false,
        padding: Padding::Longest,
        checkpoint_every: 1,
        validation_every: 1,
        lr_final: None,
        keep_lowest_every: None,
    };
    let card = PolicyCard::new(&corpus, "synthetic", &config, None, DEFAULT_UNITS).unwrap();
    let never = AtomicBool::new(false);
    train(&model, None, &set, None, &schedule, TrainState::default(), dir.path(), &card.to_json(), &never, |_| {})
        .unwrap();
    let loaded = load_policy(dir.path()).unwrap();
    (dir, loaded, corpus)
}

/// Serves one connection with `settings` while `client` runs against the address;
/// returns how the session ended.
fn serve_one(policy: &LoadedPolicy, settings: Settings, client: impl FnOnce(&str)) -> SessionEnd {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let address = listener.local_addr().unwrap().to_string();
    let server = Server::new(policy, settings).unwrap();
    let never = AtomicBool::new(false);
    std::thread::scope(|scope| {
        let session = scope.spawn(|| {
            let (stream, _) = listener.accept().unwrap();
            server.session(stream, &never).unwrap()
        });
        client(&address);
        session.join().unwrap()
    })
}

/// A raw connection: send lines, read replies as JSON.
struct Raw {
    reader: BufReader<TcpStream>,
    writer: TcpStream,
}

impl Raw {
    fn new(address: &str) -> Self {
        let writer = TcpStream::connect(address).unwrap();
        writer.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
        Raw { reader: BufReader::new(writer.try_clone().unwrap()), writer }
    }

    fn send(&mut self, bytes: &[u8]) {
        self.writer.write_all(bytes).unwrap();
    }

    fn reply(&mut self) -> serde_json::Value {
        let mut line = String::new();
        self.reader.read_line(&mut line).unwrap();
        serde_json::from_str(&line).unwrap_or_else(|e| panic!("{line:?}: {e}"))
    }

    fn exchange(&mut self, line: &str) -> serde_json::Value {
        self.send(format!("{line}\n").as_bytes());
        self.reply()
    }
}

/// The first demonstration's start and pattern, as a start request.
fn start_request(corpus: &Corpus) -> (Vec<f64>, String) {
    let d = &corpus.demos()[0];
    let start = d.positions[0].to_vec();
    let request = format!(r#"{{"start": [{}, {}], "pattern": "{}"}}"#, start[0], start[1], d.pattern);
    (start, request)
}

fn measured(p: &[f64]) -> String {
    format!(r#"{{"measured": [{}, {}]}}"#, p[0], p[1])
}

fn short(policy: &LoadedPolicy, steps: usize) -> Settings {
    Settings { steps, ..Settings::defaults(policy) }
}

#[test]
fn a_client_playing_the_robot_gets_the_policys_own_commands_then_a_stop_that_holds_the_last() {
    let (_dir, policy, corpus) = policy();
    let (start, request) = start_request(&corpus);
    let end = serve_one(&policy, short(&policy, 6), |address| {
        let mut raw = Raw::new(address);
        let ready = raw.exchange(&request);
        assert_eq!(ready["ready"], true);
        assert_eq!((ready["steps"].as_u64(), ready["guard"].as_bool()), (Some(6), Some(true)));
        assert_eq!(ready["channels"], serde_json::json!(["x", "y"]));
        // The robot reports the command as measured: the rollout's own feedback.
        let task = policy.card.task_signal(&corpus.demos()[0].pattern);
        let mut reference = Stepper::new(&policy.model, &start, task).unwrap();
        let mut position = start.clone();
        for _ in 0..6 {
            let reply = raw.exchange(&measured(&position));
            let expected = reference.step(&position).unwrap();
            let command: Vec<f64> = reply["command"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
            assert_eq!(command, expected, "the same bits as the policy in process");
            position = command;
        }
        let stop = raw.reply();
        assert_eq!(stop["stop"], "done");
        assert_eq!(stop["command"][0].as_f64(), Some(position[0]), "the stop holds the last command");
    });
    assert_eq!((end.kind, end.steps), (StopKind::Done, 6));
}

#[test]
fn the_client_type_reads_the_same_commands_and_the_words_end() {
    let (_dir, policy, corpus) = policy();
    let (start, _) = start_request(&corpus);
    let pattern = corpus.demos()[0].pattern.to_string();
    let end = serve_one(&policy, short(&policy, 4), |address| {
        let mut client = Client::connect(address, &start, &pattern, Duration::from_secs(30)).unwrap();
        assert_eq!(client.ready.steps, 4);
        let mut position = start.clone();
        for _ in 0..4 {
            position = client.step(&position).unwrap().to_vec();
        }
        assert_eq!(client.ending().map(|e| e.kind), Some(StopKind::Done));
        // After the end the client holds the last command without asking.
        assert_eq!(client.step(&[9.0, 9.0]).unwrap(), position);
        assert_eq!(client.finish().unwrap().kind, StopKind::Done);
    });
    assert_eq!(end.kind, StopKind::Done);
}

#[test]
fn a_silent_client_times_out_in_the_handshake_and_mid_word() {
    let (_dir, policy, corpus) = policy();
    let settings = Settings { timeout: Duration::from_millis(500), ..short(&policy, 100) };
    let end = serve_one(&policy, settings.clone(), |address| {
        let mut raw = Raw::new(address);
        let stop = raw.reply();
        assert_eq!(stop["stop"], "timeout");
        assert!(stop.get("command").is_none(), "no word began: nothing to hold: {stop}");
    });
    assert_eq!((end.kind, end.steps), (StopKind::Timeout, 0));
    let (start, request) = start_request(&corpus);
    let end = serve_one(&policy, settings, |address| {
        let mut raw = Raw::new(address);
        raw.exchange(&request);
        let command = raw.exchange(&measured(&start))["command"].clone();
        let stop = raw.reply();
        assert_eq!(stop["stop"], "timeout");
        assert_eq!(stop["command"], command, "the last command is held: {stop}");
    });
    assert_eq!((end.kind, end.steps), (StopKind::Timeout, 1));
}

#[test]
fn a_client_that_trickles_a_request_byte_by_byte_gets_the_deadline_of_one_request() {
    let (_dir, policy, corpus) = policy();
    let settings = Settings { timeout: Duration::from_secs(2), ..short(&policy, 100) };
    let (_, request) = start_request(&corpus);
    let end = serve_one(&policy, settings, |address| {
        let mut raw = Raw::new(address);
        raw.exchange(&request);
        let started = Instant::now();
        let mut trickle = raw.writer.try_clone().unwrap();
        // A byte every half second for 20 s, never the newline: a deadline per read would
        // never fire while the trickle lasts; the request's (2 s) must.
        let trickler = std::thread::spawn(move || {
            for b in r#"{"measured": [0.0, 0.0]}"#.bytes().chain(std::iter::repeat(b' ')).take(40) {
                if trickle.write_all(&[b]).is_err() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(500));
            }
        });
        assert_eq!(raw.reply()["stop"], "timeout");
        let waited = started.elapsed();
        assert!(waited < Duration::from_secs(12), "the reply came after {waited:?}: a deadline per read");
        drop(raw);
        trickler.join().unwrap();
    });
    assert_eq!(end.kind, StopKind::Timeout);
}

/// The stop a word in `settings` gets for the start request `request` (after `before`
/// measured positions answered), its reason and check.
fn stop_for(policy: &LoadedPolicy, settings: Settings, lines: &[String]) -> serde_json::Value {
    let mut last = serde_json::Value::Null;
    serve_one(policy, settings, |address| {
        let mut raw = Raw::new(address);
        for line in lines {
            last = raw.exchange(line);
            if last.get("stop").is_some() {
                break;
            }
        }
    });
    assert!(last.get("stop").is_some(), "the word did not stop: {last}");
    last
}

#[test]
fn bad_requests_are_answered_with_the_reason_and_nothing_is_commanded() {
    let (_dir, policy, corpus) = policy();
    let (start, request) = start_request(&corpus);
    let settings = short(&policy, 100);
    let reason = |stop: &serde_json::Value| stop["reason"].as_str().unwrap_or_default().to_string();

    // A line over the limit, and bytes that are not UTF-8.
    let end = serve_one(&policy, settings.clone(), |address| {
        let mut raw = Raw::new(address);
        raw.send(&vec![b' '; crate::protocol::MAX_LINE + 10]);
        let stop = raw.reply();
        assert_eq!(stop["stop"], "error");
        assert!(reason(&stop).contains("longer than"), "{stop}");
    });
    assert_eq!(end.kind, StopKind::Error);
    serve_one(&policy, settings.clone(), |address| {
        let mut raw = Raw::new(address);
        raw.send(b"{\"start\": [0.0, 0.0], \"pattern\": \"\xff\xfe\"}\n");
        let stop = raw.reply();
        assert!(reason(&stop).contains("not UTF-8"), "{stop}");
    });

    // A pattern outside the policy's vocabulary, and one longer than its task signal.
    let outside = format!(r#"{{"start": [{}, {}], "pattern": "sine-leaf"}}"#, start[0], start[1]);
    let stop = stop_for(&policy, settings.clone(), &[outside]);
    assert!(reason(&stop).contains("\"sine\"") && reason(&stop).contains("j, q, k"), "{stop}");
    let long = format!(r#"{{"start": [{}, {}], "pattern": "jqkjqkjqkjqk"}}"#, start[0], start[1]);
    let stop = stop_for(&policy, settings.clone(), &[long]);
    assert!(reason(&stop).contains("12 symbols") && reason(&stop).contains("at most 3"), "{stop}");
    assert!(stop.get("command").is_none(), "no word began: {stop}");

    // NaN, infinities and 1e9 in the start: stopped by the guard, naming the channel.
    for (value, check) in
        [("NaN", "not_finite"), ("Infinity", "not_finite"), ("1e999", "not_finite"), ("1e9", "workspace")]
    {
        let line = format!(r#"{{"start": [{value}, {}], "pattern": "jqk"}}"#, start[1]);
        let stop = stop_for(&policy, settings.clone(), &[line]);
        assert_eq!((stop["stop"].as_str(), stop["check"].as_str()), (Some("safety"), Some(check)), "{value}: {stop}");
        assert!(reason(&stop).contains("start's x"), "{stop}");
    }
    // ... and in a measured position: stopped, holding the last command.
    for (value, check) in [("NaN", "not_finite"), ("-Infinity", "not_finite"), ("1e9", "workspace")] {
        let lines = [request.clone(), measured(&start), format!(r#"{{"measured": [{}, {value}]}}"#, start[0])];
        let stop = stop_for(&policy, settings.clone(), &lines);
        assert_eq!((stop["stop"].as_str(), stop["check"].as_str()), (Some("safety"), Some(check)), "{value}: {stop}");
        assert!(reason(&stop).contains("measured position's y"), "{stop}");
        assert!(stop["command"].is_array(), "the last command is held: {stop}");
    }
    // The issue's example: a measured position of [1e9, -1e9] m.
    let lines = [request.clone(), r#"{"measured": [1e9, -1e9]}"#.to_string()];
    let stop = stop_for(&policy, settings.clone(), &lines);
    assert!(reason(&stop).starts_with("implausible measured position"), "{stop}");
    assert_eq!(stop["command"][0].as_f64(), Some(start[0]), "the start is held: {stop}");

    // A wrong channel count, at the start and mid-word.
    let stop = stop_for(&policy, settings.clone(), &[r#"{"start": [0.0, 0.0, 0.0], "pattern": "jqk"}"#.to_string()]);
    assert_eq!(stop["check"], "channels", "{stop}");
    let lines = [request.clone(), r#"{"measured": [0.0]}"#.to_string()];
    let stop = stop_for(&policy, settings.clone(), &lines);
    assert!(reason(&stop).contains("has 1 values, the policy's positions have 2"), "{stop}");

    // Malformed JSON mid-word, and a measured position first.
    let stop = stop_for(&policy, settings.clone(), &[request.clone(), r#"{"measured": [0.0, "#.to_string()]);
    assert!(reason(&stop).starts_with("expected {\"measured\": [x, y]}"), "{stop}");
    let stop = stop_for(&policy, settings, &[measured(&start)]);
    assert!(reason(&stop).starts_with("expected {\"start\""), "{stop}");
}

#[test]
fn without_the_guard_a_non_finite_position_is_still_refused() {
    let (_dir, policy, corpus) = policy();
    let (start, request) = start_request(&corpus);
    let settings = Settings { limits: None, ..short(&policy, 100) };
    let lines = [request.clone(), measured(&start), format!(r#"{{"measured": [NaN, {}]}}"#, start[1])];
    let stop = stop_for(&policy, settings.clone(), &lines);
    assert_eq!(stop["stop"], "error", "{stop}");
    assert!(stop["reason"].as_str().unwrap().contains("x is not a finite number"), "{stop}");
    // ... but a far one is not the server's business then.
    let lines = [request, r#"{"measured": [1e9, -1e9]}"#.to_string()];
    let reply = serve_one_reply(&policy, settings, &lines);
    assert!(reply["command"].is_array(), "{reply}");
}

fn serve_one_reply(policy: &LoadedPolicy, settings: Settings, lines: &[String]) -> serde_json::Value {
    let mut last = serde_json::Value::Null;
    serve_one(policy, settings, |address| {
        let mut raw = Raw::new(address);
        for line in lines {
            last = raw.exchange(line);
        }
    });
    last
}

/// Each of the guard's checks, reached through the server with limits that the policy's
/// first steps break, stops the word with that check's name and holds the last command.
#[test]
fn every_guard_check_stops_a_served_word() {
    let (_dir, policy, corpus) = policy();
    let (start, request) = start_request(&corpus);
    let defaults = policy.card.safety_limits();
    let with = |edit: &dyn Fn(&mut tvsyn_robot::guard::SafetyLimits)| {
        let mut limits = defaults.clone();
        edit(&mut limits);
        Settings { limits: Some(limits), ..short(&policy, 100) }
    };
    let check = |settings: Settings, lines: &[String]| {
        let stop = stop_for(&policy, settings, lines);
        (stop["check"].as_str().unwrap_or("none").to_string(), stop)
    };
    let first = [request.clone(), measured(&start)];
    // The workspace: a box that is the start alone.
    let (c, stop) = check(
        with(&|l| {
            l.workspace.lower = start.clone();
            l.workspace.upper = start.clone();
        }),
        &first,
    );
    assert_eq!(c, "workspace", "{stop}");
    assert!(stop["reason"].as_str().unwrap().contains("the command's"), "{stop}");
    assert_eq!(stop["command"][0].as_f64(), Some(start[0]), "the start is held");
    // Speed and acceleration.
    let (c, stop) = check(with(&|l| l.max_speed = 1e-9), &first);
    assert_eq!(c, "speed", "{stop}");
    let (c, stop) = check(with(&|l| l.max_acceleration = 1e-9), &first);
    assert_eq!(c, "acceleration", "{stop}");
    // The following error: measured 1 cm from the start, the limit 1 mm.
    let off = measured(&[start[0] + 0.01, start[1]]);
    let (c, stop) = check(with(&|l| l.max_following_error = 1e-3), &[request.clone(), off]);
    assert_eq!(c, "following_error", "{stop}");
    // Oscillation: the measured pen jumps 1 mm back and forth every tick.
    let mut lines = vec![request];
    lines.extend((0..40).map(|i| measured(&[start[0] + if i % 2 == 0 { 0.0 } else { 0.001 }, start[1]])));
    let (c, stop) = check(
        with(&|l| {
            l.max_speed = 1e3;
            l.max_acceleration = 1e6;
            l.oscillation.min_step = 1e-4;
            l.max_following_error = 1.0;
        }),
        &lines,
    );
    assert_eq!(c, "oscillation", "{stop}");
    assert!(stop["command"].is_array(), "{stop}");
}

#[test]
fn a_second_client_while_one_is_served_is_refused_with_who_is_served() {
    let (_dir, policy, corpus) = policy();
    let (start, request) = start_request(&corpus);
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let address = listener.local_addr().unwrap().to_string();
    let server = Server::new(&policy, short(&policy, 3)).unwrap();
    let shutdown = AtomicBool::new(false);
    let reports = std::sync::Mutex::new(Vec::new());
    /// Stops the server however the test ends, so that a failure fails instead of hanging.
    struct ShutdownOnDrop<'a>(&'a AtomicBool);
    impl Drop for ShutdownOnDrop<'_> {
        fn drop(&mut self) {
            self.0.store(true, std::sync::atomic::Ordering::SeqCst);
        }
    }
    std::thread::scope(|scope| {
        scope.spawn(|| server.serve(&listener, false, &shutdown, &|line| reports.lock().unwrap().push(line)).unwrap());
        let stop_server = ShutdownOnDrop(&shutdown);
        let mut first = Raw::new(&address);
        first.exchange(&request);
        let mut second = Raw::new(&address);
        let refusal = second.reply();
        assert_eq!(refusal["stop"], "busy", "{refusal}");
        let reason = refusal["reason"].as_str().unwrap();
        let first_address = first.writer.local_addr().unwrap().to_string();
        assert!(reason.contains(&first_address) && reason.contains("one client at a time"), "{reason}");
        // The first word goes on undisturbed, and once it ends the next client is served.
        for _ in 0..3 {
            first.exchange(&measured(&start));
        }
        assert_eq!(first.reply()["stop"], "done");
        drop(first);
        let deadline = Instant::now() + Duration::from_secs(10);
        let (mut third, ready) = loop {
            let mut third = Raw::new(&address);
            let reply = third.exchange(&request);
            if reply.get("ready").is_some() || Instant::now() > deadline {
                break (third, reply);
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        assert_eq!(ready["ready"], true, "{ready}");
        // Shutting down ends the word being served, holding its last command.
        drop(stop_server);
        let stop = third.reply();
        assert_eq!(stop["stop"], "shutdown", "{stop}");
        assert_eq!(stop["command"][0].as_f64(), Some(start[0]), "the start is held: {stop}");
    });
    let reports = reports.into_inner().unwrap();
    assert!(reports.iter().any(|r| r.contains("refused, busy")), "{reports:?}");
    assert!(reports.iter().any(|r| r.contains("Shutdown")), "{reports:?}");
}
