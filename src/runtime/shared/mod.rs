//! What the processes of a rig are built from.

pub mod args;
pub mod backend;
pub mod crio_backend;
pub mod joiner;
pub mod params_client;
pub mod procs;
pub mod service;
pub mod status;
pub mod watchdog;
