use std::path::PathBuf;

/// Everything that can go wrong reading, checking or writing demonstrations. Each
/// variant names where: the file, and the line for text formats.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}:{line}: {message}")]
    Parse { path: PathBuf, line: usize, message: String },
    #[error("{path}: {message}")]
    File { path: PathBuf, message: String },
    /// A demonstration that breaks an invariant every consumer relies on.
    #[error("{demo}: {problem}")]
    Demonstration { demo: String, problem: String },
    /// A folder that holds a corpus, asked to take a new one.
    #[error("{} already holds a corpus", dir.display())]
    CorpusExists { dir: PathBuf },
    #[error("the corpus has no demonstrations")]
    EmptyCorpus,
    #[error("duplicate demonstration {demo} (pattern and trial must be unique)")]
    Duplicate { demo: String },
    #[error("{demo} has sample period {dt} s but {first} has {first_dt} s")]
    MixedSamplePeriods { demo: String, dt: f64, first: String, first_dt: f64 },
    #[error("a pattern needs at least one letter")]
    EmptyPattern,
    /// A symbol name that is not lower-case letters, digits and underscores.
    #[error("symbol {symbol:?} in pattern {pattern:?} is not a lower-case name of letters, digits and underscores")]
    BadSymbol { symbol: String, pattern: String },
    /// A pattern written in symbols its corpus's vocabulary does not have.
    #[error("unknown symbol {symbol:?} in pattern {pattern:?} (the vocabulary is {vocabulary})")]
    UnknownSymbol { symbol: String, pattern: String, vocabulary: String },
    /// A vocabulary that cannot work (or a task code its patterns do not fit).
    #[error("vocabulary: {problem}")]
    Vocabulary { problem: String },
    /// Position channels that cannot be a path (no names, a repeated one).
    #[error("{problem}")]
    Channels { problem: String },
    /// Demonstrations of one corpus with different position channels.
    #[error("{demo} has channels {channels} but {first} has {first_channels}: a corpus has one set")]
    MixedChannels { demo: String, channels: String, first: String, first_channels: String },
    #[error(transparent)]
    UnknownSplit(#[from] tvsyn_run::UnknownSplit),
    /// Samples that cannot be resampled or a raw capture that cannot be read as positions.
    #[error("{0}")]
    Samples(String),
    /// One of the errors above, in a file.
    #[error("{}: {source}", path.display())]
    InFile { path: PathBuf, source: Box<Error> },
}

impl From<tvsyn_files::Error> for Error {
    fn from(e: tvsyn_files::Error) -> Self {
        match e {
            tvsyn_files::Error::Io { path, source } => Error::Io { path, source },
            tvsyn_files::Error::Format { path, message } => Error::File { path, message },
            tvsyn_files::Error::Json { path, source } => Error::File { path, message: source.to_string() },
        }
    }
}

impl Error {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io { path: path.into(), source }
    }

    pub(crate) fn file(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Error::File { path: path.into(), message: message.into() }
    }

    /// Attach a file to an error that did not know where it came from.
    pub(crate) fn in_file(self, path: &std::path::Path) -> Self {
        match self {
            Error::Io { .. } | Error::Parse { .. } | Error::File { .. } | Error::InFile { .. } => self,
            data => Error::InFile { path: path.to_path_buf(), source: Box::new(data) },
        }
    }
}
