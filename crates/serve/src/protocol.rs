//! The wire protocol: one JSON object per line, UTF-8, request and reply in turn over one
//! connection (docs/robot.md, "Connecting a real arm").
//!
//! - client `{"start": [x, y], "pattern": "jqk"}`; server `{"ready": true, "policy_hz":
//!   20.0, "steps": 262, "channels": ["x", "y"], "units": "m", "guard": true}`
//! - client `{"measured": [x, y]}`; server `{"command": [x, y], "output": [...]}`
//! - server `{"stop": KIND, "check": ..., "reason": ..., "command": [x, y]}` ends the word:
//!   the arm holds `command` (the last one that passed the guard; absent when no word
//!   started, so the arm holds where it is); then the server closes the connection.
//! - client `{"stop": true}` ends the word early.

use serde::{Deserialize, Serialize};

/// The longest request line accepted (a request is a few dozen bytes).
pub const MAX_LINE: usize = 64 << 10;

/// A client's message.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(untagged)]
pub enum Request {
    Start { start: Vec<Option<f64>>, pattern: String },
    Measured { measured: Vec<Option<f64>> },
    Stop { stop: bool },
}

/// How a word ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StopKind {
    /// Every step of the word was answered.
    Done,
    /// The client asked to stop, or closed the connection.
    Client,
    /// No whole request within the timeout.
    Timeout,
    /// A request that is not one of the protocol's, or a pattern the policy cannot write.
    Error,
    /// The safety guard stopped the word (`check` names which limit).
    Safety,
    /// Another client is being served.
    Busy,
    /// The server is shutting down.
    Shutdown,
}

/// A server's message.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Reply {
    Ready {
        ready: bool,
        policy_hz: f64,
        steps: usize,
        channels: Vec<String>,
        units: String,
        guard: bool,
    },
    Command {
        command: Vec<f64>,
        output: Vec<f64>,
    },
    Stop {
        stop: StopKind,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        check: Option<String>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        reason: Option<String>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        command: Option<Vec<f64>>,
    },
}

impl Reply {
    /// The line that carries this reply.
    pub fn line(&self) -> String {
        serde_json::to_string(self).expect("a reply serialises") + "\n"
    }
}

/// Reads one request line. JSON has no NaN or infinity, but clients send them (Python's
/// `json.dumps` writes `NaN` and `Infinity`, a number like `1e999` overflows): they are
/// read as `null`, a value that is not a finite number, so the guard can say which
/// channel held it instead of refusing the line as malformed.
pub fn parse_request(line: &str) -> Result<Request, serde_json::Error> {
    serde_json::from_str(&non_finite_as_null(line))
}

/// `text` with every bare token outside strings that is `NaN`, an infinity, or a number
/// too large for an f64, replaced by `null`.
fn non_finite_as_null(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut chars = text.char_indices().peekable();
    let mut in_string = false;
    while let Some((i, c)) = chars.next() {
        if in_string {
            out.push(c);
            match c {
                '\\' => {
                    if let Some((_, escaped)) = chars.next() {
                        out.push(escaped);
                    }
                }
                '"' => in_string = false,
                _ => {}
            }
            continue;
        }
        let is_token = |c: char| c.is_ascii_alphanumeric() || matches!(c, '.' | '+' | '-');
        if c == '"' {
            in_string = true;
            out.push(c);
        } else if is_token(c) {
            let mut end = i + c.len_utf8();
            while let Some(&(j, d)) = chars.peek() {
                if !is_token(d) {
                    break;
                }
                end = j + d.len_utf8();
                chars.next();
            }
            let token = &text[i..end];
            let unsigned = token.trim_start_matches(['-', '+']);
            let non_finite = matches!(unsigned, "NaN" | "Infinity" | "inf" | "nan")
                || token.parse::<f64>().is_ok_and(|v| v.is_infinite());
            out.push_str(if non_finite { "null" } else { token });
        } else {
            out.push(c);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_read_with_non_finite_numbers_as_missing_values() {
        assert_eq!(
            parse_request(r#"{"start": [0.01, -0.02], "pattern": "jqk"}"#).unwrap(),
            Request::Start { start: vec![Some(0.01), Some(-0.02)], pattern: "jqk".into() }
        );
        for line in [
            r#"{"measured": [NaN, 0.5]}"#,
            r#"{"measured": [Infinity, 0.5]}"#,
            r#"{"measured": [-Infinity, 0.5]}"#,
            r#"{"measured": [1e999, 0.5]}"#,
            r#"{"measured": [null, 0.5]}"#,
        ] {
            assert_eq!(parse_request(line).unwrap(), Request::Measured { measured: vec![None, Some(0.5)] }, "{line}");
        }
        // Not inside strings, and large finite numbers stay.
        assert_eq!(
            parse_request(r#"{"start": [1e9, -1e9], "pattern": "NaN-Infinity"}"#).unwrap(),
            Request::Start { start: vec![Some(1e9), Some(-1e9)], pattern: "NaN-Infinity".into() }
        );
        assert!(parse_request(r#"{"measured": [0.0, "#).is_err());
        assert_eq!(parse_request(r#"{"stop": true}"#).unwrap(), Request::Stop { stop: true });
    }

    #[test]
    fn replies_read_back_as_written() {
        let replies = [
            Reply::Ready {
                ready: true,
                policy_hz: 20.0,
                steps: 262,
                channels: vec!["x".into(), "y".into()],
                units: "m".into(),
                guard: true,
            },
            Reply::Command { command: vec![0.1, -0.2], output: vec![0.0, 1.5] },
            Reply::Stop { stop: StopKind::Done, check: None, reason: None, command: Some(vec![0.1, 0.2]) },
            Reply::Stop {
                stop: StopKind::Safety,
                check: Some("speed".into()),
                reason: Some("too fast".into()),
                command: Some(vec![0.1]),
            },
            Reply::Stop { stop: StopKind::Busy, check: None, reason: Some("serving".into()), command: None },
        ];
        for reply in replies {
            let line = reply.line();
            assert!(line.ends_with('\n') && !line[..line.len() - 1].contains('\n'));
            assert_eq!(serde_json::from_str::<Reply>(&line).unwrap(), reply, "{line}");
        }
    }
}
