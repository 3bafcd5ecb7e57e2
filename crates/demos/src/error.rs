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
    #[error("{0}")]
    Invalid(String),
}

impl From<tvsyn_files::Error> for Error {
    fn from(e: tvsyn_files::Error) -> Self {
        Error::Io { path: e.path, source: e.source }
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
            Error::Invalid(message) => Error::file(path, message),
            other => other,
        }
    }
}
