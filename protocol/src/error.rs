//! The protocol crate's error type. Every variant names what was wrong so the sender of a bad
//! packet, the author of a bad file or the caller passing a bad parameter can fix it.

/// Result alias used throughout the crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Everything that can go wrong in layouts, frames, OSC coding and recordings.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A layout that cannot be built (duplicate group, zero or oversized count, ...).
    #[error("invalid layout: {0}")]
    Layout(String),
    /// A frame whose values do not fit its layout, or a group that the layout lacks.
    #[error("invalid frame: {0}")]
    Frame(String),
    /// An encoder or decoder option that cannot work (bad namespace, datagram size, name map).
    #[error("invalid OSC configuration: {0}")]
    Config(String),
    /// A frame that cannot be encoded with the chosen profile and options.
    #[error("cannot encode frame {frame}: {message}")]
    Encode {
        /// Index of the frame.
        frame: u64,
        /// What was wrong.
        message: String,
    },
    /// A datagram that is not a valid OSC packet of the expected profile.
    #[error("malformed OSC packet: {0}")]
    Malformed(String),
    /// A recording (JSON or CSV) that cannot be read; `location` names the line/field or JSON path.
    #[error("recording {location}: {message}")]
    Recording {
        /// Where: a line and column (and the CSV column name), a frame position such as
        /// `frames[12]`, `header`, or a file path.
        location: String,
        /// What was wrong.
        message: String,
    },
    /// An I/O failure while reading or writing a recording.
    #[error("I/O error: {0}")]
    Io(#[from] std::io::Error),
}

impl Error {
    pub(crate) fn recording(location: impl Into<String>, message: impl Into<String>) -> Self {
        Error::Recording {
            location: location.into(),
            message: message.into(),
        }
    }
}
