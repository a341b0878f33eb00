//! The designer's replies as types, serialised once where they leave it
//! ([`super::Designer::reply`]); the CLI reads them by these field names.

use super::JobPhase;
use super::state::{Job, Published};
use super::verify::Verdict;
use crate::design::predict::PeakChange;
use serde::Serialize;
use std::path::PathBuf;

/// A finished identification.
#[derive(Debug, Serialize)]
pub struct Identified {
    /// The FRD written into the state directory.
    pub frd: PathBuf,
    /// Its frequency bins.
    pub bins: usize,
    /// Its inputs.
    pub inputs: Vec<String>,
    /// Its outputs.
    pub outputs: Vec<String>,
    /// Fraction of its entries with coherence above 0.9.
    pub coherent_fraction: f64,
    /// Samples recorded.
    pub samples: u64,
}

/// A set published without verification.
#[derive(Debug, Serialize)]
pub struct Applied {
    /// Its version.
    pub version: u64,
    /// The predicted peak changes.
    pub predicted: Vec<PeakChange>,
}

/// A set published, verified and kept.
#[derive(Debug, Serialize)]
pub struct Verified {
    /// Its version.
    pub version: u64,
    /// The verdict on it.
    pub verdict: Verdict,
    /// io's deadline misses per sample during the record (none: no io status).
    pub record_miss_ratio: Option<f64>,
}

/// A rollback.
#[derive(Debug, Serialize)]
pub struct RolledBack {
    /// The version the restored set was published under.
    pub version: u64,
    /// What was restored (`version N` or `open loop`).
    pub restored: String,
    /// The version it replaced.
    pub replaced: u64,
}

/// The designer's state (the `status` request).
#[derive(Debug, Serialize)]
pub struct StatusReply<'a> {
    /// What it is doing.
    pub phase: JobPhase,
    /// The job in hand.
    pub job: &'a Option<Job>,
    /// The newest version it published.
    pub last_version: u64,
    /// Its newest FRD (in the state directory).
    pub last_frd: &'a Option<String>,
    /// Every set it published.
    pub published: &'a [Published],
    /// The loop's active version, when its status is known.
    pub loop_active_version: Option<u64>,
    /// The state directory.
    pub state_dir: &'a std::path::Path,
}

/// What a job in hand has done so far.
#[derive(Debug, Serialize)]
pub struct Progress {
    /// Its phase.
    pub phase: JobPhase,
    /// Its detail (none in a phase's first reply).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub detail: Option<ProgressDetail>,
}

/// The detail of a [`Progress`].
#[derive(Debug, Serialize)]
#[serde(untagged)]
pub enum ProgressDetail {
    /// An identification: its segment (1-based) of how many, and the stage within it.
    Identify {
        /// The segment under way.
        segment: usize,
        /// Segments in all.
        segments: usize,
        /// Its stage.
        stage: String,
    },
    /// A record of a set.
    Verify {
        /// The version recorded.
        version: u64,
        /// Its stage.
        stage: &'static str,
    },
}

/// A failed request.
#[derive(Debug, Serialize)]
pub struct Failed<'a> {
    /// Why, on one line.
    pub error: &'a str,
}

/// A job's final reply.
#[derive(Debug, Serialize)]
#[serde(untagged)]
pub enum Done {
    /// An identification.
    Identified(Identified),
    /// An apply without verification.
    Applied(Applied),
    /// An apply with verification.
    Verified(Verified),
    /// A rollback.
    RolledBack(RolledBack),
}
