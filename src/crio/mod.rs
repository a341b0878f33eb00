//! The cRIO link: the wire protocol between modalrt-io and an I/O box that owns the sample
//! clock (`docs/crio-protocol.md`) — codec, session and watchdog state machines, calibration
//! — and an emulator of the box. The io backend that speaks it builds on this module.
//!
//! - [`applied`] — the client's mirror of what the box applied.
//! - [`crc`] — CRC32C.
//! - [`frame`] — the UDP sample and command frames (no allocation per frame).
//! - [`control`] — the TCP control messages and the channel-layout hash.
//! - [`session`] — frame ordering and counters, the box's command choice, the client states.
//! - [`watchdog`] — the box's command watchdog.
//! - [`timing`] — the link's latency legs and the clock-offset filter.
//! - [`calibration`] — counts ↔ volts.
//! - [`emulator`] — the box, emulated (`modalrt-crio-emu`).
//! - [`checks`] — the properties the fuzz targets check (replayed by the tests).
//! - [`conformance`] — a box implementer's test of their box (`modalrt crio conformance`).

pub mod applied;
pub mod calibration;
pub mod checks;
pub mod conformance;
pub mod control;
pub mod crc;
pub mod emulator;
pub mod frame;
pub mod session;
pub mod timing;
pub mod watchdog;
