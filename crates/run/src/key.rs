//! Which model of an experiment: one typed key, written one way everywhere (reports,
//! folders, flags, the cluster's jobs): `proposed_N4_K25`, `baseline_a`, `baseline_b`.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::config::ModelKind;

/// A set of synergies: N of them, K samples long. Named `N4_K25` in files and tables.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct SynergySet {
    pub n: usize,
    pub k: usize,
}

impl fmt::Display for SynergySet {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "N{}_K{}", self.n, self.k)
    }
}

/// One model of an experiment: the proposed model on a set of synergies, or a baseline.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ModelKey {
    Proposed(SynergySet),
    BaselineA,
    BaselineB,
}

/// The five models of Table 4, in its order.
pub const TABLE4: [ModelKey; 5] = [
    ModelKey::Proposed(SynergySet { n: 4, k: 25 }),
    ModelKey::Proposed(SynergySet { n: 6, k: 10 }),
    ModelKey::Proposed(SynergySet { n: 3, k: 80 }),
    ModelKey::BaselineA,
    ModelKey::BaselineB,
];

impl ModelKey {
    pub fn kind(self) -> ModelKind {
        match self {
            ModelKey::Proposed(_) => ModelKind::Proposed,
            ModelKey::BaselineA => ModelKind::BaselineA,
            ModelKey::BaselineB => ModelKind::BaselineB,
        }
    }

    /// The synergies a proposed model decodes through.
    pub fn synergies(self) -> Option<SynergySet> {
        match self {
            ModelKey::Proposed(set) => Some(set),
            _ => None,
        }
    }

    /// Where the model stands in a report (sort by it): Table 4's proposed models, the
    /// others of one's own choice by N, then K, then the baselines.
    pub fn rank(self) -> (usize, Option<SynergySet>) {
        match TABLE4.iter().position(|&m| m == self) {
            Some(i) => (2 * i, None),
            None => (2 * TABLE4.iter().filter(|m| m.kind() == ModelKind::Proposed).count() - 1, self.synergies()),
        }
    }
}

impl fmt::Display for ModelKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ModelKey::Proposed(set) => write!(f, "proposed_{set}"),
            ModelKey::BaselineA => f.write_str("baseline_a"),
            ModelKey::BaselineB => f.write_str("baseline_b"),
        }
    }
}

/// A key that names no model.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("unknown model {key:?} (the models are {}, or proposed_N<n>_K<k> for the proposed model on N synergies of K samples)", TABLE4.map(|m| m.to_string()).join(", "))]
pub struct UnknownModel {
    pub key: String,
}

impl FromStr for ModelKey {
    type Err = UnknownModel;

    /// Table 4's five keys, or `proposed_N<n>_K<k>` with N, K >= 1 in plain decimal.
    fn from_str(key: &str) -> Result<Self, UnknownModel> {
        let unknown = || UnknownModel { key: key.to_string() };
        match key {
            "baseline_a" => return Ok(ModelKey::BaselineA),
            "baseline_b" => return Ok(ModelKey::BaselineB),
            _ => {}
        }
        let (n, k) = key.strip_prefix("proposed_N").and_then(|rest| rest.split_once("_K")).ok_or_else(unknown)?;
        let number = |s: &str| {
            let plain = !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit()) && !s.starts_with('0');
            plain.then(|| s.parse::<usize>().ok()).flatten()
        };
        match (number(n), number(k)) {
            (Some(n), Some(k)) => Ok(ModelKey::Proposed(SynergySet { n, k })),
            _ => Err(unknown()),
        }
    }
}

impl Serialize for ModelKey {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&self.to_string())
    }
}

impl<'de> Deserialize<'de> for ModelKey {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        String::deserialize(d)?.parse().map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_name_table_4_models_or_synergies_of_ones_choice_and_read_back() {
        for key in TABLE4 {
            assert_eq!(key.to_string().parse::<ModelKey>(), Ok(key));
        }
        assert_eq!(TABLE4.map(|m| m.to_string())[0], "proposed_N4_K25");
        let chosen: ModelKey = "proposed_N8_K15".parse().unwrap();
        assert_eq!((chosen.kind(), chosen.synergies()), (ModelKind::Proposed, Some(SynergySet { n: 8, k: 15 })));
        assert_eq!(serde_json::to_string(&chosen).unwrap(), "\"proposed_N8_K15\"");
        for bad in [
            "proposed",
            "proposed_N4",
            "proposed_N4_K",
            "proposed_N0_K5",
            "proposed_N4_K0",
            "proposed_N04_K25",
            "proposed_N4_K25x",
            "proposed_N-4_K25",
            "proposed_N4_K+25",
            "baseline_c",
            "baseline-a",
            "Proposed_N4_K25",
        ] {
            let e = bad.parse::<ModelKey>().unwrap_err().to_string();
            assert!(e.contains(bad) && e.contains("proposed_N<n>_K<k>"), "{e}");
        }
    }

    #[test]
    fn reports_order_table_4s_proposed_models_then_ones_choice_then_the_baselines() {
        let mut keys: Vec<ModelKey> =
            ["baseline_b", "proposed_N8_K15", "proposed_N3_K80", "proposed_N2_K40", "baseline_a", "proposed_N4_K25"]
                .iter()
                .map(|k| k.parse().unwrap())
                .collect();
        keys.sort_by_key(|k| k.rank());
        let names: Vec<String> = keys.iter().map(ModelKey::to_string).collect();
        assert_eq!(
            names,
            ["proposed_N4_K25", "proposed_N3_K80", "proposed_N2_K40", "proposed_N8_K15", "baseline_a", "baseline_b"]
        );
    }
}
