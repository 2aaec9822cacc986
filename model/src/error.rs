//! The models' error type. Every variant names what was wrong so a user can fix it.

use std::path::PathBuf;

/// A result with the models' [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What went wrong loading or running a model.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A tensor a model needs is absent from the checkpoint.
    #[error("tensor `{name}` is missing from the checkpoint")]
    MissingTensor {
        /// The tensor's name.
        name: String,
    },
    /// A tensor exists but its shape does not match what the configuration implies.
    #[error("tensor `{name}` has shape {found:?}, expected {expected:?}")]
    TensorShape {
        /// The tensor's name.
        name: String,
        /// The shape the configuration implies.
        expected: Vec<usize>,
        /// The shape found.
        found: Vec<usize>,
    },
    /// A configuration value facecast cannot run, or that contradicts the weights.
    #[error("unsupported configuration: {0}")]
    Config(String),
    /// Input data (audio, masks, frame counts, parameters) that cannot be processed.
    #[error("invalid input: {0}")]
    InvalidInput(String),
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the system said.
        #[source]
        source: std::io::Error,
    },
    /// A file's contents are wrong.
    #[error("{path}: {message}")]
    File {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        message: String,
    },
    /// candle failed.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

/// The engine's errors keep their variant (and so their message) in the models.
impl From<facecast_engine::Error> for Error {
    fn from(e: facecast_engine::Error) -> Self {
        use facecast_engine::Error as E;
        match e {
            E::MissingTensor { name } => Error::MissingTensor { name },
            E::TensorShape {
                name,
                expected,
                found,
            } => Error::TensorShape {
                name,
                expected,
                found,
            },
            E::Config(m) => Error::Config(m),
            E::InvalidInput(m) => Error::InvalidInput(m),
            E::Io { path, source } => Error::Io { path, source },
            E::File { path, message } => Error::File { path, message },
            E::Model(m) => Error::Config(m),
        }
    }
}

/// A model's error handed back through the engine's [`facecast_engine::WindowModel`] trait.
impl From<Error> for facecast_engine::Error {
    fn from(e: Error) -> Self {
        use facecast_engine::Error as E;
        match e {
            Error::MissingTensor { name } => E::MissingTensor { name },
            Error::TensorShape {
                name,
                expected,
                found,
            } => E::TensorShape {
                name,
                expected,
                found,
            },
            Error::Config(m) => E::Config(m),
            Error::InvalidInput(m) => E::InvalidInput(m),
            Error::Io { path, source } => E::Io { path, source },
            Error::File { path, message } => E::File { path, message },
            Error::Candle(e) => E::Model(e.to_string()),
        }
    }
}
