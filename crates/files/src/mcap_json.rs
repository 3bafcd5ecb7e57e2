//! A small layer over the `mcap` crate for JSON-encoded channels with JSON schemas,
//! the form Foxglove plots directly: corpora, synergy activities, trajectories and
//! robot logs. Files are written atomically and must be [`JsonMcapWriter::finish`]ed:
//! a writer dropped without it leaves nothing behind.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::{AtomicFile, Error};

/// The MCAP magic, which a finished file also ends with.
const MAGIC: &[u8] = b"\x89MCAP0\r\n";

pub struct JsonMcapWriter {
    /// The temporary being written, for error messages.
    tmp: PathBuf,
    writer: Option<mcap::Writer<AtomicFile>>,
    schemas: BTreeMap<String, u16>,
    sequence: u32,
}

fn mcap_error(path: &Path, e: mcap::McapError) -> Error {
    Error::format(path, format!("MCAP: {e}"))
}

impl JsonMcapWriter {
    pub fn create(path: &Path) -> Result<Self, Error> {
        let file = AtomicFile::create(path)?;
        let tmp = file.temporary_path().to_path_buf();
        let options = mcap::WriteOptions::new().compression(None).profile("").library("tvsyn");
        let writer = options.create(file).map_err(|e| mcap_error(&tmp, e))?;
        Ok(JsonMcapWriter { tmp, writer: Some(writer), schemas: BTreeMap::new(), sequence: 0 })
    }

    fn inner(&mut self) -> &mut mcap::Writer<AtomicFile> {
        self.writer.as_mut().expect("writer used after finish")
    }

    /// Adds a channel whose messages follow the JSON schema `schema` (registered once by name).
    pub fn add_channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema: &serde_json::Value,
        metadata: &BTreeMap<String, String>,
    ) -> Result<u16, Error> {
        let tmp = self.tmp.clone();
        let schema_id = match self.schemas.get(schema_name) {
            Some(&id) => id,
            None => {
                let data = serde_json::to_vec(schema).expect("a JSON value serialises");
                let id = self.inner().add_schema(schema_name, "jsonschema", &data).map_err(|e| mcap_error(&tmp, e))?;
                self.schemas.insert(schema_name.to_string(), id);
                id
            }
        };
        self.inner().add_channel(schema_id, topic, "json", metadata).map_err(|e| mcap_error(&tmp, e))
    }

    /// Writes one message stamped `time_s` seconds after the recording's zero.
    pub fn write<T: serde::Serialize>(&mut self, channel: u16, time_s: f64, message: &T) -> Result<(), Error> {
        let tmp = self.tmp.clone();
        let data = serde_json::to_vec(message).map_err(|e| Error::format(&tmp, e.to_string()))?;
        let log_time = (time_s.max(0.0) * 1e9).round() as u64;
        self.sequence += 1;
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: self.sequence,
            log_time,
            publish_time: log_time,
        };
        self.inner().write_to_known_channel(&header, &data).map_err(|e| mcap_error(&tmp, e))
    }

    /// Writes the summary and footer, and moves the file into place.
    pub fn finish(mut self) -> Result<(), Error> {
        let mut writer = self.writer.take().expect("finish called once");
        writer.finish().map_err(|e| mcap_error(&self.tmp, e))?;
        writer.into_inner().finish()
    }
}

/// One message read back: its channel's topic and metadata, time and JSON body.
pub struct JsonMessage {
    pub topic: String,
    pub metadata: BTreeMap<String, String>,
    pub time_s: f64,
    pub body: serde_json::Value,
}

/// Reads every message of an MCAP file whose channels are JSON-encoded. A file that
/// is not MCAP, was cut short, or is damaged is an error that says which.
pub fn read_json_messages(path: &Path) -> Result<Vec<JsonMessage>, Error> {
    let bytes = std::fs::read(path).map_err(Error::at(path))?;
    if !bytes.starts_with(MAGIC) {
        return Err(Error::format(path, "not an MCAP file (it does not start with the MCAP magic)"));
    }
    if bytes.len() < 2 * MAGIC.len() || !bytes.ends_with(MAGIC) {
        return Err(Error::format(path, "truncated or unfinished MCAP file (no footer magic at the end)"));
    }
    // Chunk CRCs are checked so that a damaged byte cannot pass as a changed number.
    let options = mcap::read::Options::ValidateChunkCrcs.into();
    let stream = mcap::MessageStream::new_with_options(&bytes, options)
        .map_err(|e| Error::format(path, format!("corrupt MCAP file: {e}")))?;
    // The CRC of a chunk is checked after its messages are yielded: read everything
    // first, then decode, so that damage is reported as damage rather than bad JSON.
    let messages =
        stream.collect::<Result<Vec<_>, _>>().map_err(|e| Error::format(path, format!("corrupt MCAP file: {e}")))?;
    let mut out = Vec::with_capacity(messages.len());
    for message in messages {
        if message.channel.message_encoding != "json" {
            return Err(Error::format(
                path,
                format!(
                    "channel {} has encoding {:?}, expected json",
                    message.channel.topic, message.channel.message_encoding
                ),
            ));
        }
        let body = serde_json::from_slice(&message.data).map_err(|e| {
            Error::format(path, format!("message {} on {}: invalid JSON: {e}", message.sequence, message.channel.topic))
        })?;
        out.push(JsonMessage {
            topic: message.channel.topic.clone(),
            metadata: message.channel.metadata.clone(),
            time_s: message.log_time as f64 * 1e-9,
            body,
        });
    }
    Ok(out)
}
