//! Errors of the trainer.

use crate::hyperparams::ConfigError;
use crate::lagrange::LagrangeError;
use cppo_env::EnvConfigError;
use cppo_nets::NetsError;

/// Why training could not start or continue.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// An invalid experiment setting.
    #[error(transparent)]
    Invalid(#[from] ConfigError),
    /// The configuration could not be serialised or read back.
    #[error("configuration: {0}")]
    Config(String),
    /// A bad checkpoint.
    #[error("checkpoint: {0}")]
    Checkpoint(String),
    /// A model file error (names the file).
    #[error(transparent)]
    Nets(#[from] NetsError),
    /// Training produced a non-finite number.
    #[error("training diverged in epoch {epoch}: {what}")]
    Diverged {
        /// The epoch that failed.
        epoch: usize,
        /// What was not finite.
        what: String,
    },
}

impl From<EnvConfigError> for TrainError {
    fn from(e: EnvConfigError) -> Self {
        TrainError::Invalid(ConfigError::Invalid(e))
    }
}

impl From<LagrangeError> for TrainError {
    fn from(e: LagrangeError) -> Self {
        TrainError::Invalid(ConfigError::Lagrange(e))
    }
}
