//! The engine's error type. Every variant names what was wrong so a user can fix it.

use std::path::PathBuf;

/// A result with the engine's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What went wrong in the engine, its sources, sinks or rig adapters.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A tensor a rig file needs is absent from it.
    #[error("tensor `{name}` is missing from the checkpoint")]
    MissingTensor {
        /// The tensor's name (and where it was looked for).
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
    /// A configuration value facecast cannot run.
    #[error("unsupported configuration: {0}")]
    Config(String),
    /// Input data (audio, frame counts, parameters) that cannot be processed.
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
    /// A model behind the [`crate::WindowModel`] trait failed (its own message).
    #[error("{0}")]
    Model(String),
}
