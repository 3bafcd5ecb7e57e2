//! What an extraction is asked to do: the onsets it may use, the synergy update, the
//! refit, the stopping rule and the project's scale-free constants.

use crate::{Error, Signals};

/// Which onsets matching pursuit may use in a signal of T samples; named `implementation`
/// and `full` in files and on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OnsetRange {
    /// [0, T - K): the authors' implementation, which skips the last onset that fits
    /// (an off-by-one). The default, to match their numbers.
    Implementation,
    /// [0, T - K]: every onset at which the synergy fits.
    Full,
}

impl std::str::FromStr for OnsetRange {
    type Err = String;
    fn from_str(name: &str) -> std::result::Result<Self, String> {
        match name {
            "implementation" => Ok(OnsetRange::Implementation),
            "full" => Ok(OnsetRange::Full),
            other => Err(format!("unknown onset range {other:?} (implementation or full)")),
        }
    }
}

impl OnsetRange {
    pub fn count(self, samples: usize, k: usize) -> usize {
        match self {
            OnsetRange::Implementation => samples.saturating_sub(k),
            OnsetRange::Full => (samples + 1).saturating_sub(k),
        }
    }
}

/// The two R2 (variance accounted for) definitions. Both are always computed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum R2Definition {
    /// Paper eq. 17: SST about each signal's own mean vector (per channel).
    Paper,
    /// The implementation's: SST about one scalar mean of every value of every signal.
    GrandMean,
}

/// How the synergies are updated after each matching pursuit; named `gradient`,
/// `scaled-gradient`, `multiplicative` and `least-squares` in files and on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SynergyUpdate {
    /// The paper's projected gradient step W <- max(0, W - eta dL/dW), then unit norm, with
    /// a relative step ([`ExtractionConfig::gradient_step`]): eta = step / rms^2 of the
    /// signals, which makes the step scale-free (dL/dW grows with the square of the data).
    Gradient,
    /// The same projected gradient with a step per synergy: a fraction
    /// ([`ExtractionConfig::step_fraction`]) of the Newton step along each synergy's own
    /// picks (eta_k = fraction / (2 sum of its squared amplitudes)), then unit norm. Every
    /// synergy then moves at the same pace however rarely or weakly it is picked; with one
    /// step for all, a weakly picked synergy stays at its random start. Unit-free.
    ScaledGradient,
    /// Multiplicative (non-negative, step-free): W <- W * (sum c X) / (sum c X^), then unit norm.
    Multiplicative,
    /// The exact least-squares synergies for the current picks (one Cholesky solve of
    /// the N K x N K normal equations, with faer), projected onto W >= 0, then unit norm.
    LeastSquares,
}

impl SynergyUpdate {
    pub const ALL: [SynergyUpdate; 4] = [
        SynergyUpdate::Gradient,
        SynergyUpdate::ScaledGradient,
        SynergyUpdate::Multiplicative,
        SynergyUpdate::LeastSquares,
    ];

    /// Its name in files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            SynergyUpdate::Gradient => "gradient",
            SynergyUpdate::ScaledGradient => "scaled-gradient",
            SynergyUpdate::Multiplicative => "multiplicative",
            SynergyUpdate::LeastSquares => "least-squares",
        }
    }
}

impl std::str::FromStr for SynergyUpdate {
    type Err = String;
    fn from_str(name: &str) -> std::result::Result<Self, String> {
        SynergyUpdate::ALL.into_iter().find(|u| u.name() == name).ok_or_else(|| {
            let known: Vec<&str> = SynergyUpdate::ALL.iter().map(|u| u.name()).collect();
            format!("unknown synergy update {name:?} (one of {})", known.join(", "))
        })
    }
}

/// The update and whether amplitudes are refitted after each pursuit: what an extraction
/// ran, named `least-squares+refit` (the update's name, `+refit` when refitted) in files.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(into = "String", try_from = "String")]
pub struct Algorithm {
    pub update: SynergyUpdate,
    pub refit_amplitudes: bool,
}

const REFIT: &str = "+refit";

impl std::fmt::Display for Algorithm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let refit = if self.refit_amplitudes { REFIT } else { "" };
        write!(f, "{}{refit}", self.update.name())
    }
}

impl std::str::FromStr for Algorithm {
    type Err = String;
    fn from_str(name: &str) -> std::result::Result<Self, String> {
        let (update, refit_amplitudes) = match name.strip_suffix(REFIT) {
            Some(update) => (update, true),
            None => (name, false),
        };
        Ok(Algorithm { update: update.parse()?, refit_amplitudes })
    }
}

impl From<Algorithm> for String {
    fn from(algorithm: Algorithm) -> String {
        algorithm.to_string()
    }
}

impl TryFrom<String> for Algorithm {
    type Error = String;
    fn try_from(name: String) -> std::result::Result<Self, String> {
        name.parse()
    }
}

/// Options of an extraction. [`ExtractionConfig::new`] gives the defaults.
#[derive(Clone, Debug, PartialEq)]
pub struct ExtractionConfig {
    pub n: usize,
    pub k: usize,
    pub seed: u64,
    /// At most this many picks per signal per matching pursuit (the implementation's `n_use`).
    pub max_events: usize,
    /// Picks stop when the amplitude falls below `amplitude_threshold * rms` of the signals.
    pub amplitude_threshold: f64,
    /// Onsets blocked on each side of a pick of the same synergy; `None` = floor(K/2).
    pub refractory: Option<usize>,
    pub onset_range: OnsetRange,
    pub update: SynergyUpdate,
    /// The gradient update's step relative to the data (eta = step / rms^2).
    pub gradient_step: f64,
    /// The scaled gradient's step as a fraction of the Newton step of each synergy.
    pub step_fraction: f64,
    /// Re-fit the amplitudes of each pursuit's picks by non-negative least squares.
    pub refit_amplitudes: bool,
    /// Stop when |R2_i - R2_{i-1}| < tolerance, R2 by `convergence`, or after `max_iterations`.
    pub tolerance: f64,
    pub convergence: R2Definition,
    pub max_iterations: usize,
    /// Worker threads over signals; results do not depend on it.
    pub threads: usize,
}

/// The relative constants that reproduce the implementation's absolute ones (threshold
/// 1e-3, step 1e-3) on displacements in centimetres of the canonical corpus, whose
/// non-negative signal has rms 0.0913 cm: 1e-3 / 0.0913 and 1e-3 * 0.0913^2.
pub const DEFAULT_AMPLITUDE_THRESHOLD: f64 = 0.011;
pub const DEFAULT_GRADIENT_STEP: f64 = 8.3e-6;

/// The scaled gradient's fraction of the Newton step. Measured on the canonical corpus
/// (3 seeds of each of the paper's three (N, K)): 0.1, 0.3 and 0.5 all left every
/// synergy used; 0.5 converged in the fewest iterations (23-93) at the same R2.
pub const DEFAULT_STEP_FRACTION: f64 = 0.5;

impl ExtractionConfig {
    pub fn new(n: usize, k: usize) -> Self {
        ExtractionConfig {
            n,
            k,
            seed: 0,
            max_events: 70,
            amplitude_threshold: DEFAULT_AMPLITUDE_THRESHOLD,
            refractory: None,
            onset_range: OnsetRange::Implementation,
            update: SynergyUpdate::ScaledGradient,
            gradient_step: DEFAULT_GRADIENT_STEP,
            step_fraction: DEFAULT_STEP_FRACTION,
            refit_amplitudes: false,
            tolerance: 1e-5,
            convergence: R2Definition::GrandMean,
            max_iterations: 2000,
            threads: std::thread::available_parallelism().map_or(1, |n| n.get()).min(2),
        }
    }

    /// The update and the refit, as files name them.
    pub fn algorithm(&self) -> Algorithm {
        Algorithm { update: self.update, refit_amplitudes: self.refit_amplitudes }
    }

    pub(crate) fn refractory_onsets(&self) -> usize {
        self.refractory.unwrap_or(self.k / 2)
    }

    pub(crate) fn validate(&self, signals: &Signals) -> Result<(), Error> {
        if self.n == 0 {
            return Err(Error::Config("N (the number of synergies) must be at least 1".into()));
        }
        if self.k == 0 {
            return Err(Error::Config("K (the synergy length) must be at least 1".into()));
        }
        for m in 0..signals.len() {
            if self.onset_range.count(signals.samples(m), self.k) == 0 {
                return Err(Error::TooShort { signal: m, samples: signals.samples(m), k: self.k });
            }
        }
        if self.threads == 0 {
            return Err(Error::Config("threads must be at least 1".into()));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_algorithm_is_named_by_its_update_and_the_refit_and_read_back() {
        for update in SynergyUpdate::ALL {
            for refit_amplitudes in [false, true] {
                let algorithm = Algorithm { update, refit_amplitudes };
                let name = algorithm.to_string();
                assert_eq!(name.ends_with("+refit"), refit_amplitudes, "{name}");
                assert_eq!(name.parse::<Algorithm>(), Ok(algorithm), "{name}");
            }
        }
        assert_eq!(ExtractionConfig::new(2, 3).algorithm().to_string(), "scaled-gradient");
        let unknown = "newton+refit".parse::<Algorithm>().unwrap_err();
        assert!(unknown.contains("\"newton\"") && unknown.contains("least-squares"), "{unknown}");
    }
}
