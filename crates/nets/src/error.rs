//! The crate's error type.

use std::path::PathBuf;

/// Everything that can go wrong in this crate without being a programming error.
///
/// File errors always name the file. Shape mismatches between arguments of the batched
/// numerical methods (a programming error in the caller) panic instead; those methods say so
/// under "Panics".
#[derive(Debug, thiserror::Error)]
pub enum NetsError {
    /// Reading, writing or renaming a file failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file concerned.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// Writing a file failed (names the file and the OS error, e.g. a full disk).
    #[error(transparent)]
    Write(#[from] crate::atomic::WriteError),
    /// The file is not valid JSON or does not have the structure of a model file (this is
    /// what a truncated file or a syntax error gives; the message has line and column).
    #[error("{}: not a valid model file: {source}", path.display())]
    Parse {
        /// The file concerned.
        path: PathBuf,
        /// The JSON error, with line and column.
        source: serde_json::Error,
    },
    /// The file's `format_version` is missing or not the one this build reads.
    #[error(
        "{}: unsupported model file format_version {found} (this build reads version {expected})",
        path.display()
    )]
    Version {
        /// The file concerned.
        path: PathBuf,
        /// The version found (`"missing"` if absent).
        found: String,
        /// The version this build reads, [`crate::FORMAT_VERSION`].
        expected: u32,
    },
    /// The file parsed but its content is inconsistent: wrong shapes, non-finite or
    /// out-of-range numbers, mismatched dimensions.
    #[error("{}: invalid model file: {reason}", path.display())]
    Invalid {
        /// The file concerned.
        path: PathBuf,
        /// What is wrong, naming the offending field.
        reason: String,
    },
    /// An in-memory model record (or network parts passed to a constructor) is inconsistent.
    #[error("invalid model: {0}")]
    Model(String),
    /// A network specification is unusable (fewer than two sizes, a zero width, …).
    #[error("invalid network specification: {0}")]
    Spec(String),
    /// A saved optimiser or normaliser state does not fit (length mismatch, non-finite values).
    #[error("invalid saved state: {0}")]
    State(String),
}
