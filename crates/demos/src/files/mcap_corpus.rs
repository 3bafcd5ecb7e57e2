//! A corpus in MCAP: one channel per demonstration, `/demos/<pattern>/<trial>/pen`,
//! carrying `{"t", "x", "y"}` messages (seconds, metres) stamped with their time, or
//! `{"t", <channel>, ...}` for positions of other channels (named, in order, by the
//! `channels` metadata, `x,y` when absent); the channel metadata holds the pattern,
//! trial, split, sample period, sample count and provenance (as JSON). Positions are
//! stored exactly (shortest round-trip decimals).
//! A corpus in another vocabulary than the paper's has a `/vocabulary` channel first,
//! with one message: the vocabulary.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::{Corpus, Demonstration, Error, Positions, Provenance, Vocabulary, PLANAR};
use tvsyn_files::mcap_json::{read_json_messages, JsonMcapWriter};

/// The file name a corpus gets inside a folder written by `tvsyn demos generate`.
pub const CORPUS_FILE: &str = "corpus.mcap";
const SCHEMA_NAME: &str = "tvsyn.PenSample";
const GENERAL_SCHEMA_NAME: &str = "tvsyn.Sample";
const FORMAT: &str = "tvsyn-corpus/1";
const VOCABULARY_TOPIC: &str = "/vocabulary";

/// One sample's message: `t` and one number per channel.
#[derive(Serialize, Deserialize)]
struct Sample {
    t: f64,
    #[serde(flatten)]
    channels: BTreeMap<String, f64>,
}

fn general_schema(channels: &[String]) -> serde_json::Value {
    let mut properties = serde_json::Map::new();
    properties.insert(
        "t".into(),
        serde_json::json!({"type": "number", "description": "seconds since the demonstration's first sample"}),
    );
    for c in channels {
        properties.insert(c.clone(), serde_json::json!({"type": "number"}));
    }
    let required: Vec<&str> = std::iter::once("t").chain(channels.iter().map(String::as_str)).collect();
    serde_json::json!({
        "title": GENERAL_SCHEMA_NAME,
        "description": "Position of a demonstration at time t",
        "type": "object",
        "properties": properties,
        "required": required
    })
}

fn pen_schema() -> serde_json::Value {
    serde_json::json!({
        "title": SCHEMA_NAME,
        "description": "Pen-tip position on the paper at time t of a demonstration",
        "type": "object",
        "properties": {
            "t": {"type": "number", "description": "seconds since the demonstration's first sample"},
            "x": {"type": "number", "description": "metres"},
            "y": {"type": "number", "description": "metres"}
        },
        "required": ["t", "x", "y"]
    })
}

pub fn write_corpus(corpus: &Corpus, path: &Path) -> Result<(), Error> {
    let mut writer = JsonMcapWriter::create(path)?;
    if !corpus.vocabulary().is_paper() {
        let schema = serde_json::json!({"title": "tvsyn.Vocabulary", "type": "object"});
        let metadata = BTreeMap::from([("format".to_string(), FORMAT.to_string())]);
        let channel = writer.add_channel(VOCABULARY_TOPIC, "tvsyn.Vocabulary", &schema, &metadata)?;
        writer.write(channel, 0.0, corpus.vocabulary())?;
    }
    for d in corpus.demos() {
        let mut metadata = BTreeMap::new();
        metadata.insert("format".into(), FORMAT.into());
        metadata.insert("pattern".into(), d.pattern.to_string());
        metadata.insert("trial".into(), d.trial.to_string());
        metadata.insert("split".into(), d.split.to_string());
        metadata.insert("dt".into(), d.dt.to_string());
        metadata.insert("samples".into(), d.len().to_string());
        if let Some(p) = &d.provenance {
            metadata.insert("provenance".into(), serde_json::to_string(p).expect("provenance serialises"));
        }
        let topic = format!("/demos/{}/{}/pen", d.pattern, d.trial);
        let names = d.positions.channels();
        let channel = if d.positions.is_planar() {
            writer.add_channel(&topic, SCHEMA_NAME, &pen_schema(), &metadata)?
        } else {
            metadata.insert("channels".into(), names.join(","));
            writer.add_channel(&topic, GENERAL_SCHEMA_NAME, &general_schema(names), &metadata)?
        };
        for (k, p) in d.positions.iter().enumerate() {
            let t = k as f64 * d.dt;
            writer.write(
                channel,
                t,
                &Sample { t, channels: names.iter().cloned().zip(p.iter().copied()).collect() },
            )?;
        }
    }
    Ok(writer.finish()?)
}

pub fn read_corpus(path: &Path) -> Result<Corpus, Error> {
    let messages = read_json_messages(path)?;
    // Channels in order of first message; each becomes one demonstration.
    let mut order: Vec<String> = Vec::new();
    // Per topic: its metadata, its position channels (read once) and their values.
    type ChannelSamples = (BTreeMap<String, String>, Vec<String>, Vec<f64>);
    let mut by_topic: BTreeMap<String, ChannelSamples> = BTreeMap::new();
    let mut vocabulary = Vocabulary::paper();
    for m in messages {
        if m.topic == VOCABULARY_TOPIC {
            vocabulary = serde_json::from_value(m.body)
                .map_err(|e| Error::file(path, format!("{VOCABULARY_TOPIC}: not a vocabulary: {e}")))?;
            vocabulary.validate().map_err(|e| e.in_file(path))?;
            continue;
        }
        if !by_topic.contains_key(&m.topic) {
            order.push(m.topic.clone());
        }
        let (_, names, values) = by_topic
            .entry(m.topic.clone())
            .or_insert_with(|| (m.metadata.clone(), channels_of(&m.metadata), Vec::new()));
        let message = values.len() / names.len().max(1);
        let at = |problem: String| Error::file(path, format!("{}: message {message}: {problem}", m.topic));
        let sample: Sample = serde_json::from_value(m.body).map_err(|e| at(e.to_string()))?;
        for c in names.iter() {
            values.push(*sample.channels.get(c).ok_or_else(|| at(format!("no {c:?} field")))?);
        }
    }
    let mut demos = Vec::new();
    for topic in order {
        let (metadata, names, values) = by_topic.remove(&topic).expect("topic recorded");
        let field = |key: &str| {
            metadata.get(key).ok_or_else(|| {
                Error::file(path, format!("channel {topic} has no {key:?} metadata: not a tvsyn corpus"))
            })
        };
        let bad = |key: &str, e: String| Error::file(path, format!("channel {topic}: bad {key:?} metadata: {e}"));
        let positions = Positions::new(names, values).map_err(|e| bad("channels", e.to_string()))?;
        let samples: usize =
            field("samples")?.parse().map_err(|e: std::num::ParseIntError| bad("samples", e.to_string()))?;
        if samples != positions.len() {
            return Err(Error::file(
                path,
                format!("channel {topic}: {} samples stored, {samples} expected (damaged file)", positions.len()),
            ));
        }
        let provenance = match metadata.get("provenance") {
            Some(json) => Some(serde_json::from_str::<Provenance>(json).map_err(|e| bad("provenance", e.to_string()))?),
            None => None,
        };
        demos.push(Demonstration {
            pattern: vocabulary.parse(field("pattern")?).map_err(|e| bad("pattern", e.to_string()))?,
            trial: field("trial")?.parse().map_err(|e: std::num::ParseIntError| bad("trial", e.to_string()))?,
            split: field("split")?.parse().map_err(|e: tvsyn_run::UnknownSplit| bad("split", e.to_string()))?,
            dt: field("dt")?.parse().map_err(|e: std::num::ParseFloatError| bad("dt", e.to_string()))?,
            positions,
            provenance,
        });
    }
    Corpus::with_vocabulary(demos, vocabulary).map_err(|e| e.in_file(path))
}

/// A channel's position channels: its `channels` metadata, or a pen's x, y.
fn channels_of(metadata: &BTreeMap<String, String>) -> Vec<String> {
    match metadata.get("channels") {
        Some(list) => list.split(',').map(str::to_string).collect(),
        None => PLANAR.iter().map(|c| c.to_string()).collect(),
    }
}
