//! The profiles: how long each model trains, at which rate and with how many seeds, and
//! the paper's Table 2 they start from.

use serde::{Deserialize, Serialize};

use crate::config::{ModelConfig, ModelKind, Padding, TrainConfig};
use crate::paper::{PaperSchedule, PaperTables};

/// A model's row of the paper's Table 2 (the one place the schedule is written: the
/// bundled tables).
pub fn paper_schedule(kind: ModelKind) -> PaperSchedule {
    let key = match kind {
        ModelKind::Proposed => "proposed",
        ModelKind::BaselineA => "baseline_a",
        ModelKind::BaselineB => "baseline_b",
    };
    PaperTables::get().schedule(key).clone()
}

/// A schedule of the experiment: how long each model trains, with how many seeds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Profile {
    /// A few epochs per model: checks that the whole pipeline runs, a minute.
    Smoke,
    /// CI's regression check: the quick profile's rates for a third of its epochs, one
    /// seed; its models write at three times chance and more, and its smaller workspace
    /// stops trials on the arm, so a broken rule, monitor or generation shows in its
    /// numbers (7 minutes on 2 cores).
    Regression,
    /// The cheapest schedule found that shows the paper's qualitative result (docs/notes/2026-12-22-reproduction-studies.md, "The schedule search").
    Quick,
    /// The quick profile for twice its epochs (1200): about 95 minutes on 2 cores; every
    /// proposed model writes at least 90 % of the learned words in the mean of 3 seeds
    /// (docs/results-long).
    Long,
    /// Table 2 exactly: 100 000 epochs of batch 4 (days on a CPU).
    Paper,
}

impl Profile {
    pub const ALL: [Profile; 5] = [Profile::Smoke, Profile::Regression, Profile::Quick, Profile::Long, Profile::Paper];

    pub fn name(self) -> &'static str {
        match self {
            Profile::Smoke => "smoke",
            Profile::Regression => "regression",
            Profile::Quick => "quick",
            Profile::Long => "long",
            Profile::Paper => "paper",
        }
    }

    /// What the proposed models learn to write unless the experiment says: the paper
    /// profile trains as the paper does, the others on what the synergies can write
    /// (docs/notes/2026-12-22-synergy-studies.md: N3 K80 writes 17-24 points more of the learned words).
    pub fn proposed_targets(self) -> ProposedTargets {
        match self {
            Profile::Paper => ProposedTargets::Demonstrations,
            _ => ProposedTargets::Reachable,
        }
    }

    /// The training schedule of one model under this profile.
    pub fn schedule(self, kind: ModelKind) -> TrainConfig {
        let paper = paper_schedule(kind);
        let (epochs, lr, validation_every, keep_lowest_every) = match self {
            Profile::Smoke => (3, paper.lr, 1, 1),
            Profile::Regression => (REGRESSION_EPOCHS, 1e-3, 50, KEEP_LOWEST_EVERY),
            Profile::Quick => (QUICK_EPOCHS, 1e-3, 50, KEEP_LOWEST_EVERY),
            Profile::Long => (2 * QUICK_EPOCHS, 1e-3, 50, KEEP_LOWEST_EVERY),
            Profile::Paper => (paper.epochs, paper.lr, 100, 100),
        };
        let keep_lowest_every = Some(keep_lowest_every);
        TrainConfig {
            epochs,
            batch: paper.batch,
            lr,
            seed: 0,
            mask_padding: false,
            padding: Padding::Longest,
            checkpoint_every: 100,
            validation_every,
            lr_final: None,
            keep_lowest_every,
        }
    }

    /// The model: the paper's sizes and loss; the quick profile weights the activity
    /// penalty 0.01 instead of 0.1 (docs/method.md section 8: its weight depends on the position
    /// unit, which the paper leaves unstated).
    pub fn model_config(self, kind: ModelKind, n: usize, k: usize) -> ModelConfig {
        let mut config = ModelConfig::paper(kind, n, k);
        if matches!(self, Profile::Quick | Profile::Long | Profile::Regression) && kind == ModelKind::Proposed {
            config.alpha = QUICK_ALPHA;
        }
        config
    }

    /// The radius (m) of the simulated arm's workspace when the profile narrows it from
    /// the arm's default: the regression profile's, inside the words' own reach (the
    /// demonstrations end 6 to 8.4 cm from the paper's origin), so that the safety
    /// monitor stops the trials that overshoot: a monitor that never fired would pass unseen.
    pub fn robot_workspace(self) -> Option<f64> {
        (self == Profile::Regression).then_some(REGRESSION_WORKSPACE)
    }

    /// The margin (rad) inside each joint's limit at which the simulated arm stops a trial,
    /// where the profile sets one: the regression profile's, which the trials writing
    /// with the elbow near straight reach, so that the joint-limit stop is exercised.
    pub fn robot_joint_margin(self) -> Option<f64> {
        (self == Profile::Regression).then_some(REGRESSION_JOINT_MARGIN)
    }

    /// Seeds per model: a claim about learning rests on three at least (one seed of the
    /// quick profile moves by 20-40 points with the seed, or with the rounding of a sum).
    pub fn default_seeds(self) -> usize {
        match self {
            Profile::Smoke => 2,
            Profile::Regression => 1,
            Profile::Quick | Profile::Long => 3,
            Profile::Paper => 1,
        }
    }
}

/// The quick profile's epochs and activity penalty (the schedule search in docs/notes/2026-12-22-reproduction-studies.md).
const QUICK_EPOCHS: usize = 600;
const REGRESSION_EPOCHS: usize = 200;
const REGRESSION_WORKSPACE: f64 = 0.07;
const REGRESSION_JOINT_MARGIN: f64 = 0.3;
const QUICK_ALPHA: f64 = 0.01;
/// How often the quick and regression profiles measure the weights for keeping the
/// lowest-loss ones: a 48-sequence forward pass every 10 epochs of 12 steps, about 4 %
/// more work; the loss spikes it steps around last tens of epochs.
const KEEP_LOWEST_EVERY: usize = 10;

/// What the proposed models are trained to write (reports written before the choice
/// existed were trained on the demonstrations).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ProposedTargets {
    /// The learned demonstrations, as the paper trains.
    #[default]
    Demonstrations,
    /// The learned demonstrations projected onto what the model's synergies can write.
    Reachable,
}

impl ProposedTargets {
    pub const ALL: [ProposedTargets; 2] = [ProposedTargets::Demonstrations, ProposedTargets::Reachable];

    pub fn name(self) -> &'static str {
        match self {
            ProposedTargets::Demonstrations => "demonstrations",
            ProposedTargets::Reachable => "reachable",
        }
    }
}

/// A name that is none of a set's (a profile's, a choice of targets').
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("unknown {what} {name:?} (one of {})", known.join(", "))]
pub struct UnknownName {
    pub what: &'static str,
    pub name: String,
    pub known: Vec<&'static str>,
}

/// The one of `all` named `name` (`name_of` names each).
pub fn by_name<T: Copy>(
    what: &'static str,
    name: &str,
    all: &[T],
    name_of: fn(T) -> &'static str,
) -> Result<T, UnknownName> {
    all.iter().copied().find(|&t| name_of(t) == name).ok_or_else(|| UnknownName {
        what,
        name: name.to_string(),
        known: all.iter().map(|&t| name_of(t)).collect(),
    })
}

impl std::str::FromStr for Profile {
    type Err = UnknownName;
    fn from_str(name: &str) -> Result<Self, UnknownName> {
        by_name("profile", name, &Profile::ALL, Profile::name)
    }
}

impl std::str::FromStr for ProposedTargets {
    type Err = UnknownName;
    fn from_str(name: &str) -> Result<Self, UnknownName> {
        by_name("targets", name, &ProposedTargets::ALL, ProposedTargets::name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn profiles_and_targets_read_back_their_names_and_refuse_others() {
        for profile in Profile::ALL {
            assert_eq!(profile.name().parse::<Profile>(), Ok(profile));
            let json = serde_json::to_string(&profile).unwrap();
            assert_eq!(json, format!("\"{}\"", profile.name()));
        }
        for targets in ProposedTargets::ALL {
            assert_eq!(targets.name().parse::<ProposedTargets>(), Ok(targets));
        }
        for kind in ModelKind::ALL {
            assert_eq!(kind.name().parse::<ModelKind>(), Ok(kind));
            assert_eq!(serde_json::to_string(&kind).unwrap(), format!("\"{}\"", kind.name()));
        }
        for padding in Padding::ALL {
            assert_eq!(padding.name().parse::<Padding>(), Ok(padding));
            assert_eq!(serde_json::to_string(&padding).unwrap(), format!("\"{}\"", padding.name()));
        }
        let e = "fast".parse::<Profile>().unwrap_err().to_string();
        assert!(e.contains("\"fast\"") && e.contains("smoke, regression, quick, long, paper"), "{e}");
    }
}
