use std::path::PathBuf;

/// Why the experiment (or one of its stages) could not run: the pipeline's own failures
/// as variants a caller can match, the library crates' errors beside them.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The run folder holds another run's results, or files that are not a run.
    #[error("{} holds {holds}: force the experiment to delete them and start afresh, or choose another folder", folder.display())]
    ForeignFolder { folder: PathBuf, holds: String },
    /// A training job's folder was not prepared by the same experiment.
    #[error("{} was not prepared for this run (its run.json differs or is missing)", folder.display())]
    NotPrepared { folder: PathBuf },
    /// A training job's synergies are missing: the submitting command computes them.
    #[error("{}: the synergies {key} are missing; the submitting command computes them", folder.display())]
    MissingSynergies { folder: PathBuf, key: String },
    /// The corpus lacks patterns the paper's evaluation needs.
    #[error(
        "{} lacks demonstrations of {} of the 27 patterns ({}): the paper's evaluation needs all of them",
        demos.display(), missing.len(), missing.join(", ")
    )]
    MissingPatterns { demos: PathBuf, missing: Vec<String> },
    /// The paper's experiment runs on the paper's words.
    #[error("{} is written in the symbols {symbols}: the paper's experiment needs its letters j, q, k", demos.display())]
    NotPaperVocabulary { demos: PathBuf, symbols: String },
    /// A demonstration too short for synergies of K samples.
    #[error("{demos}: {demo} gives {samples} samples of displacement, too few for a synergy of K = {k} samples (choose a smaller K, or name the models to train without it)")]
    DemoTooShort { demos: String, demo: String, samples: usize, k: usize },
    /// Nothing to fit synergies on.
    #[error("{demos} has no learned demonstrations to fit synergies on")]
    NoLearnedDemos { demos: String },
    /// A training with nothing to learn from.
    #[error("{demos} has no learned demonstrations: the training split is empty")]
    EmptyTrainingSplit { demos: String },
    /// A folder that holds a training, asked to start a new one.
    #[error("{} already holds a run: resume it or choose another folder", folder.display())]
    HoldsARun { folder: PathBuf },
    /// The proposed model decodes with fixed synergies.
    #[error("the proposed model needs a synergy file (from `tvsyn synergy extract`)")]
    NoSynergies,
    /// A checkpoint of another model than the one asked to resume.
    #[error("{} holds a {holds} model, not {asked}", checkpoint.display())]
    OtherModel { checkpoint: PathBuf, holds: String, asked: String },
    /// The simulated arm writes pen paths (x, y) on paper; other positions cannot go on it.
    #[error("the simulated arm writes pen paths (channels x,y), and these positions have channels {channels}")]
    NotPenPaths { channels: String },
    /// A count that must be positive (seeds, trainings side by side, restarts, models).
    #[error("{what} must be at least 1")]
    Zero { what: &'static str },
    /// A model's configuration or schedule cannot work (checked before any work starts).
    #[error("{model} {what}: {source}")]
    Config { model: String, what: &'static str, source: tvsyn_run::ConfigError },
    /// A model name that is neither one of Table 4's nor `proposed_N<n>_K<k>`.
    #[error(transparent)]
    UnknownModel(#[from] tvsyn_run::UnknownModel),
    /// No training of this model and seed in the experiment.
    #[error("no run {model} seed {seed} in this profile with {seeds} seed(s)")]
    UnknownTraining { model: String, seed: u64, seeds: usize },
    /// A stage's result that a later stage reads is missing.
    #[error("{}: the evaluation of {model} is missing", folder.display())]
    MissingEvaluation { folder: PathBuf, model: String },
    /// Trainings that failed (the others ran to the end or were stopped).
    #[error("{} training(s) failed:\n  {}", .0.len(), .0.iter().map(|(run, e)| format!("{run}: {e}")).collect::<Vec<_>>().join("\n  "))]
    TrainingsFailed(Vec<(String, Error)>),
    /// Cancelled through the [`crate::Cancel`] token; checkpoints are saved.
    #[error("stopped; checkpoints are saved: run the same command again to resume")]
    Stopped,
    /// A checkpoint whose policy card is missing, of another format, or not its model's.
    #[error("{}: {message}", path.display())]
    PolicyCard { path: PathBuf, message: String },
    /// Something given with a policy (a corpus, a limit file, a setting) that contradicts its card.
    #[error("{given} has {what} {other}, the policy's card says {card}")]
    CardMismatch { what: &'static str, card: String, given: String, other: String },
    /// A pattern with more symbols than the policy's task signal has slots for.
    #[error("pattern {pattern} has {symbols} symbols, the policy takes at most {positions}")]
    PatternTooLong { pattern: String, symbols: usize, positions: usize },
    /// Another process writes in the folder (its lock names it).
    #[error(transparent)]
    InUse(#[from] tvsyn_files::lock::LockError),
    /// An arm configuration file that is not one.
    #[error("{}: not a robot configuration (fields: plant, loop): {source}", path.display())]
    RobotConfig {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    /// A synergy file that is not one, or not of this format.
    #[error("{}: {message}", path.display())]
    SynergyFile { path: PathBuf, message: String },
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: {source}", path.display())]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error(transparent)]
    Demos(#[from] tvsyn_demos::Error),
    #[error(transparent)]
    Synergy(#[from] tvsyn_synergy::Error),
    #[error(transparent)]
    Policy(#[from] tvsyn_policy::Error),
    #[error(transparent)]
    Eval(#[from] tvsyn_eval::Error),
    #[error("the arm: {0}")]
    Robot(#[from] tvsyn_robot::Error),
    #[error("a figure: {0}")]
    Figure(#[from] tvsyn_figures::Error),
    #[error(transparent)]
    File(#[from] tvsyn_files::Error),
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
}

impl Error {
    pub(crate) fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> Error {
        let path = path.into();
        move |source| Error::Io { path, source }
    }

    pub(crate) fn synergy_file(path: &std::path::Path, message: impl std::fmt::Display) -> Error {
        Error::SynergyFile { path: path.to_path_buf(), message: message.to_string() }
    }
}

pub type Result<T> = std::result::Result<T, Error>;
