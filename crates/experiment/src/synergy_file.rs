//! Synergy files: one `synergies` tensor (f64, N x K x C) and the extraction's metadata
//! as JSON, in `tvsyn_files::tensors`' container; and activity series as JSON-MCAP
//! beside them, one channel per demonstration.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use tvsyn_demos::preprocess::DisplacementFilter;
use tvsyn_demos::Demonstration;
use tvsyn_files::mcap_json::JsonMcapWriter;
use tvsyn_files::tensors::{write_tensors, Named, TensorFile};
use tvsyn_run::report::BestActivityJson;
use tvsyn_synergy::{Algorithm, Encoding, OnsetRange, Synergies};

use crate::{Error, Result};

pub const FORMAT: &str = "tvsyn-synergies/1";

/// Everything needed to use the synergies again and to know where they came from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SynergyMetadata {
    pub format: String,
    pub n: usize,
    pub k: usize,
    pub channels: usize,
    /// Position dimensions (channels = 2 m in the non-negative form).
    pub m: usize,
    pub dt: f64,
    /// The seed of the kept extraction.
    pub seed: u64,
    /// Every restart's seed, iterations, R2 and written words' position error (m^2);
    /// the kept one has the lowest error.
    #[serde(default)]
    pub restarts: Vec<RestartJson>,
    /// The synergy update and the refit (`least-squares+refit`).
    pub algorithm: Algorithm,
    /// Which onsets matching pursuit used ("implementation" or "full"; any other value is
    /// refused when the file is read).
    pub onset_range: OnsetRange,
    pub refractory: usize,
    pub max_events: usize,
    /// The relative threshold and the absolute one it became on the fitted data.
    pub amplitude_threshold: f64,
    pub absolute_threshold: f64,
    pub filter: DisplacementFilter,
    pub demos: String,
    pub fitted_demos: usize,
    pub iterations: usize,
    pub converged: bool,
    /// Of all the restarts together.
    pub seconds: f64,
    /// R2 of the fit after each iteration, both definitions.
    pub r2_grand_mean_history: Vec<f64>,
    pub r2_paper_history: Vec<f64>,
    /// How much the fit uses each synergy, on the fitted demonstrations.
    #[serde(default)]
    pub usage: Vec<SynergyUseJson>,
    /// What the best non-negative activity writes through these synergies (absent in
    /// files written before it was recorded).
    #[serde(default)]
    pub best_activity: Option<BestActivityJson>,
}

/// One extraction among the restarts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RestartJson {
    pub seed: u64,
    pub iterations: usize,
    pub r2_grand_mean: f64,
    /// Of the words the encodings write, against the learned demonstrations (m^2).
    pub position_error: f64,
}

/// One synergy's use in the fit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SynergyUseJson {
    pub events: usize,
    /// Share of the reconstruction energy (sum of squared amplitudes).
    pub share: f64,
    /// Cosine similarity to its random initialisation: near 1, it never left it.
    pub cosine_to_start: f64,
}

/// Writes `synergies` and their `metadata` to `path` (atomically).
pub fn write_synergies(path: &Path, synergies: &Synergies, metadata: &SynergyMetadata) -> Result<()> {
    let tensor = Named {
        name: "synergies".to_string(),
        shape: vec![synergies.n(), synergies.k(), synergies.channels()],
        values: synergies.as_slice(),
    };
    let json = serde_json::to_string(metadata).expect("metadata serialises");
    Ok(write_tensors(path, &[tensor], json)?)
}

/// Reads a synergy file: refuses one of another format, or whose tensor and metadata disagree.
pub fn read_synergies(path: &Path) -> Result<(Synergies, SynergyMetadata)> {
    let not_ours = |e: &dyn std::fmt::Display| Error::synergy_file(path, format!("not a tvsyn synergy file ({e})"));
    let container = |e: tvsyn_files::Error| match e {
        tvsyn_files::Error::Format { message, .. } => not_ours(&message),
        io => Error::File(io),
    };
    let file = TensorFile::read(path).map_err(container)?;
    let metadata: SynergyMetadata = serde_json::from_str(file.metadata()).map_err(|e| not_ours(&e))?;
    if metadata.format != FORMAT {
        return Err(Error::synergy_file(path, format!("format {:?}, expected {FORMAT}", metadata.format)));
    }
    let (shape, values) = file.tensor("synergies").map_err(container)?;
    if shape != [metadata.n, metadata.k, metadata.channels] {
        return Err(Error::synergy_file(
            path,
            format!("tensor is {shape:?}, metadata says [{}, {}, {}]", metadata.n, metadata.k, metadata.channels),
        ));
    }
    let synergies = Synergies::new(metadata.n, metadata.k, metadata.channels, values).map_err(|e| not_ours(&e))?;
    Ok((synergies, metadata))
}

/// `synergies.safetensors` -> `synergies.activity.mcap`.
pub fn activity_path(synergy_file: &Path) -> PathBuf {
    synergy_file.with_extension("activity.mcap")
}

#[derive(Serialize)]
struct ActivitySample<'a> {
    t: f64,
    gamma: &'a [f64],
}

/// Writes each demonstration's activity series gamma (T x N) as MCAP: topic
/// `/activity/<pattern>/<trial>`, messages `{"t": s, "gamma": [N values]}`.
pub fn write_activity(path: &Path, demos: &[&Demonstration], encodings: &[Encoding], n: usize) -> Result<()> {
    let schema = serde_json::json!({
        "title": "tvsyn.SynergyActivity",
        "type": "object",
        "properties": {
            "t": {"type": "number", "description": "seconds since the demonstration's first sample"},
            "gamma": {"type": "array", "items": {"type": "number"}, "description": "activity of each synergy"}
        }
    });
    let mut writer = JsonMcapWriter::create(path)?;
    for (d, e) in demos.iter().zip(encodings) {
        let mut meta = BTreeMap::new();
        meta.insert("pattern".to_string(), d.pattern.to_string());
        meta.insert("trial".to_string(), d.trial.to_string());
        meta.insert("split".to_string(), d.split.to_string());
        let channel = writer.add_channel(
            &format!("/activity/{}/{}", d.pattern, d.trial),
            "tvsyn.SynergyActivity",
            &schema,
            &meta,
        )?;
        let gamma = e.activity(n);
        for (t, row) in gamma.chunks_exact(n).enumerate() {
            let time = t as f64 * d.dt;
            writer.write(channel, time, &ActivitySample { t: time, gamma: row })?;
        }
    }
    writer.finish()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_onset_range_is_named_as_files_name_it_and_an_unknown_name_is_refused() {
        for (range, name) in [(OnsetRange::Implementation, "\"implementation\""), (OnsetRange::Full, "\"full\"")] {
            let json = serde_json::to_string(&range).unwrap();
            assert_eq!(json, name);
            assert_eq!(serde_json::from_str::<OnsetRange>(&json).unwrap(), range);
        }
        assert!(serde_json::from_str::<OnsetRange>("\"everywhere\"").is_err());
    }
}
