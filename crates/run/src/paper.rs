//! The paper's published figures (Tables 2-4), carried as data: `data/paper-tables.json`
//! is the paper's tables transcribed, compiled into the crate so reports need no file.

use std::collections::BTreeMap;

use serde::Deserialize;

/// A mean and standard deviation as the paper prints them.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
pub struct PaperMeanSd(pub f64, pub f64);

#[derive(Clone, Debug, Deserialize)]
pub struct PaperR2 {
    pub learned: PaperMeanSd,
    pub unlearned: PaperMeanSd,
}

/// Success in percent, as in Table 4.
#[derive(Clone, Copy, Debug, Deserialize)]
pub struct PaperSuccess {
    pub learned: f64,
    pub unlearned: f64,
    pub total: f64,
}

/// A model's row of Table 2.
#[derive(Clone, Debug, Deserialize)]
pub struct PaperSchedule {
    pub epochs: usize,
    pub batch: usize,
    pub lr: f64,
    /// The activity penalty (the proposed model only).
    #[serde(default)]
    pub alpha: Option<f64>,
    pub lstm_layers: usize,
    pub lstm_units: usize,
}

/// The (N, K) of the paper's three synergy sets (Table 3, Fig. 8), in its order; their
/// keys in the tables are "N4_K25", ...
pub const SYNERGY_SETS: [(usize, usize); 3] = [(4, 25), (6, 10), (3, 80)];

#[derive(Clone, Debug, Deserialize)]
pub struct PaperTable4 {
    pub autoregressive: BTreeMap<String, PaperSuccess>,
    pub robot: BTreeMap<String, PaperSuccess>,
}

/// The parts of the paper's tables the reports compare against. Keys follow
/// `report.json`: "N4_K25", "proposed_N4_K25", "baseline_a", ...
#[derive(Clone, Debug, Deserialize)]
pub struct PaperTables {
    pub training_hyperparameters: BTreeMap<String, PaperSchedule>,
    pub table3_r2: BTreeMap<String, PaperR2>,
    pub table4_success_percent: PaperTable4,
}

impl PaperTables {
    pub fn get() -> PaperTables {
        serde_json::from_str(include_str!("../data/paper-tables.json")).expect("the bundled paper tables parse")
    }

    /// Table 2's row of a model ("proposed", "baseline_a", "baseline_b").
    pub fn schedule(&self, model: &str) -> &PaperSchedule {
        &self.training_hyperparameters[model]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bundled_tables_hold_the_papers_headline_figures() {
        let t = PaperTables::get();
        assert_eq!(t.table3_r2["N4_K25"].learned, PaperMeanSd(0.865, 0.0225));
        let a = &t.table4_success_percent.autoregressive;
        assert_eq!((a["proposed_N6_K10"].total, a["baseline_a"].learned), (87.7, 41.7));
        assert_eq!(t.table4_success_percent.robot["baseline_b"].total, 11.1);
        let p = t.schedule("proposed");
        assert_eq!((p.epochs, p.batch, p.lr, p.alpha), (100_000, 4, 5e-5, Some(0.1)));
        assert_eq!((t.schedule("baseline_b").lstm_layers, t.schedule("baseline_a").alpha), (3, None));
        // The synergy sets are Table 3's rows.
        let keys: Vec<String> = SYNERGY_SETS.iter().map(|(n, k)| format!("N{n}_K{k}")).collect();
        let mut sorted = keys.clone();
        sorted.sort();
        assert_eq!(sorted, t.table3_r2.keys().cloned().collect::<Vec<_>>());
        // Table 4's totals are the count-weighted means of learned (48) and unlearned (33).
        for s in a.values() {
            assert!((s.total - (48.0 * s.learned + 33.0 * s.unlearned) / 81.0).abs() < 0.1);
        }
    }
}
