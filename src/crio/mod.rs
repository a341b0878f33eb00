//! The cRIO link: the wire protocol between modalrt-io and an I/O box that owns the sample
//! clock (`docs/crio-protocol.md`). This module is the protocol only — codec, session and
//! watchdog state machines, calibration — with no I/O of its own beyond `Read`/`Write` for
//! the control messages; the io backend and the box emulator build on it.
//!
//! - [`crc`] — CRC32C.
//! - [`frame`] — the UDP sample and command frames (no allocation per frame).
//! - [`control`] — the TCP control messages and the channel-layout hash.
//! - [`session`] — frame ordering and counters, the box's command choice, the client states.
//! - [`watchdog`] — the box's command watchdog.
//! - [`calibration`] — counts ↔ volts.

pub mod calibration;
pub mod control;
pub mod crc;
pub mod frame;
pub mod session;
pub mod watchdog;
