//! Why a request of the designer failed: one error type per operation, each a line of the
//! failed reply's `error` (the client shows it as it is).

use super::state::SaveError;
use crate::control::params::ParamError;
use crate::runtime::PublishError;

/// Why an identification failed.
#[derive(Debug, thiserror::Error)]
pub enum IdentifyError {
    /// The rig or the records refused it (the excitation, the loop, the stream).
    #[error("identification failed: {0}")]
    Failed(String),
    /// The records gave no FRD.
    #[error("{0}")]
    Estimate(String),
    /// The FRD could not be kept.
    #[error(transparent)]
    Save(#[from] SaveError),
}

/// Why an apply (design, switch on, verify) failed.
#[derive(Debug, thiserror::Error)]
pub enum ApplyError {
    /// No FRD given and none identified.
    #[error("no FRD: identify first or give one")]
    NoFrd,
    /// The FRD file is unreadable.
    #[error(transparent)]
    Read(#[from] crate::frf::ReadError),
    /// The FRD is not of this rig, or not good enough to design from.
    #[error("{0}")]
    Frd(String),
    /// The PPF option is malformed.
    #[error("{0}")]
    Ppf(String),
    /// The design failed.
    #[error(transparent)]
    Design(#[from] crate::design::DesignError),
    /// The designed set has no TOML form.
    #[error("the designed set cannot be written as TOML: {0}")]
    Toml(#[from] toml::ser::Error),
    /// The set could not be kept.
    #[error(transparent)]
    Save(#[from] SaveError),
    /// The loop refused the set or did not answer.
    #[error(transparent)]
    Publish(#[from] PublishError),
    /// A record of the rig failed.
    #[error("verification failed: {0}")]
    Verify(String),
    /// The new set did not do what was predicted: it was rolled back (the account).
    #[error("{0}")]
    RolledBack(String),
}

/// Why a rollback failed.
#[derive(Debug, thiserror::Error)]
pub enum RollbackError {
    /// There is nothing to go back to.
    #[error("nothing to roll back: this designer has published no set")]
    NothingPublished,
    /// The set to restore is unreadable.
    #[error(transparent)]
    Load(#[from] ParamError),
    /// The restored set has no TOML form.
    #[error("the restored set cannot be written as TOML: {0}")]
    Toml(#[from] toml::ser::Error),
    /// The restored set could not be kept.
    #[error(transparent)]
    Save(#[from] SaveError),
    /// The loop refused the set or did not answer.
    #[error(transparent)]
    Publish(#[from] PublishError),
}

/// Why a job ended without its result.
#[derive(Debug, thiserror::Error)]
pub enum JobError {
    /// An identification.
    #[error(transparent)]
    Identify(#[from] IdentifyError),
    /// An apply.
    #[error(transparent)]
    Apply(#[from] ApplyError),
    /// A rollback.
    #[error(transparent)]
    Rollback(#[from] RollbackError),
    /// A restarted designer could not take its job up again.
    #[error("cannot resume: {0}")]
    Resume(String),
}
