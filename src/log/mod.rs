//! The lossless log: a chunked binary format with CRCs and a run id in every file
//! ([`format`]), a rotating writer ([`writer`]), a constant-memory reader that survives damage
//! ([`scan`], [`reader`]), the accounting of `log verify` ([`verify`]), exports that MATLAB and
//! Python open directly ([`export`], [`h5`]), H1 from its columns ([`identify`]), and the
//! record of how a run ended ([`end_of_run`]).

pub mod end_of_run;
#[cfg(feature = "runtime")]
pub mod export;
pub mod format;
#[cfg(feature = "runtime")]
pub mod h5;
#[cfg(feature = "runtime")]
pub mod identify;
pub mod param_events;
#[cfg(feature = "runtime")]
pub mod plot;
pub mod reader;
pub mod replay;
#[cfg(feature = "runtime")]
pub mod replay_out;
pub mod scan;
pub mod verify;
pub mod writer;

pub use format::{Layout, Row, RunId};
pub use reader::{LogFiles, LogReader};
pub use verify::Verify;
pub use writer::{LogWriter, Rotation};
