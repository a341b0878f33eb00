//! Real-time plumbing: the monotonic clock and sample clock ([`clock`]), per-process RT setup
//! — core pinning, SCHED_FIFO, memory locking ([`setup`]) — and latency histograms
//! ([`latency`]).

pub mod budget;
pub mod clock;
pub mod floor;
pub mod interval_log;
pub mod latency;
pub mod resources;
pub mod setup;
pub mod signals;

pub use clock::{WaitStrategy, now_ns};
pub use latency::{Collector, CycleTimes, Probe, Stage, StageSet};
pub use setup::{RtSettings, apply};
