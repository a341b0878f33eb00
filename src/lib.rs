//! # modalrt
//!
//! Data-based modal space control of flexible structures: a Rust runtime and toolkit that
//! measures the MIMO frequency response of a structure with collocated piezo patches, designs
//! blend vectors and a positive-position-feedback filter from that data alone, and runs the
//! resulting modal controller at 10 kHz.
//!
//! Module layering, lowest first (a module only imports those above it in this list):
//!
//! - [`linalg`]: decompositions with bounded iterations (every solver uses them).
//! - [`figure`]: figures as data, drawn into SVG or PNG (every plot uses it).
//! - [`model`]: Euler–Bernoulli FEM of the clamped beam, piezo actuators and sensors, the
//!   modal state-space model, its exact transfer matrix and a discrete-time simulator.
//! - [`frf`]: the FRD type, CSV and UFF-58 formats, excitation signals, H1 estimation and
//!   resonance detection.
//! - [`control`]: the parameter-set contract and the real-time building blocks (biquad).
//! - [`rt`]: pinning, priority, memory locking, the sample clock, latency histograms.
//! - [`ipc`]: iceoryx2 payload types and service names.
//! - [`crio`]: the cRIO link's wire protocol (codec, sessions, box watchdog, calibration).
//! - [`log`]: the lossless log format, its writer, reader and exports.
//! - [`rig`]: the runtime configuration of a rig (`configs/sim.toml`).
//! - [`design`] (above them): blend vectors, PPF, closed-loop prediction, plots.
//! - [`runtime`] (top), in four folders: `process` (io, loop, logger, designer, the box
//!   emulator's command line, and the one runner of every process's life), `supervisor`
//!   (`modalrt up` and the run's verdict), `shared` (service skeleton, hardware backends,
//!   watchdog, joiner, status, parameter client, the processes' `clap::Args` command lines) and
//!   `tools` (doctor, demo, latency report).
//!
//! [`files`] writes a file whole or not at all. Without the default `runtime` feature the
//! library is the numerics and the parsers (no iceoryx2, figures or HDF5): what `fuzz/` builds.
//!
//! [`checks`] holds the properties the fuzz targets check on every parser.
//!
//! Numerics never import IPC; the real-time kernel never imports design code.

#![warn(missing_docs)]

/// `eprintln!` that never panics: a message to stderr, dropped when stderr cannot take it (a
/// full disk, a closed pipe) — the run's outcome is its exit code, never a panic over a message.
#[macro_export]
macro_rules! say {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr(), $($t)*);
    }};
}

pub mod checks;
pub mod control;
pub mod crio;
pub mod design;
#[cfg(feature = "runtime")]
pub mod figure;
pub mod files;
pub mod frf;
#[cfg(feature = "runtime")]
pub mod ipc;
pub mod linalg;
pub mod log;
pub mod model;
pub mod num;
pub mod rig;
pub mod rt;
#[cfg(feature = "runtime")]
pub mod runtime;
