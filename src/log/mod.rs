//! The lossless log: a chunked binary format with a CRC per chunk ([`format`]), a rotating
//! writer ([`writer`]), a reader that verifies and survives damage ([`reader`]), and exports
//! that MATLAB and Python open directly ([`export`]), and H1 from its columns ([`identify`]).

pub mod export;
pub mod format;
pub mod identify;
pub mod reader;
pub mod writer;

pub use format::{Layout, Row};
pub use reader::{LogReader, Verify};
pub use writer::{LogWriter, Rotation};
