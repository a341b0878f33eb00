//! The tools a user runs beside a rig: the machine's check, the demo, the latency report.

pub mod demo;
pub mod doctor;
pub mod latency_report;
pub mod pingpong;
