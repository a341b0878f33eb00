//! The runtime layer: what the processes of a rig are made of, as library types — in the
//! manner of ros2_control (hardware interface, controller and manager kept apart) and iceoryx2
//! (a service is a library type, its binary a thin main).
//!
//! - [`service`]: the skeleton every process shares (config, signals, node, RT setup, logging,
//!   latency dump, exit code).
//! - [`backend`]: the hardware interface with its lifecycle; ticked by io or owning the tick.
//! - [`io`], [`control_loop`], [`logger`]: the three processes.
//! - [`watchdog`], [`joiner`], [`status`]: pure state machines and the status plumbing.
//! - [`params_client`]: publish a parameter set and wait for the loop's verdict.
//! - [`supervisor`]: spawn, watch, restart and stop the processes (`modalrt up`).
//! - [`crio_backend`]: the cRIO link as a backend; [`designer`]: the designer process's parts.
//!
//! Above `design`, `log`, `ipc`, `control` and `rt`; the RT cycles use only `control`, `rt`
//! and `ipc`.

pub mod args;
pub mod backend;
pub mod control_loop;
pub mod crio_backend;
pub mod demo;
pub mod designer;
pub mod doctor;
pub mod io;
pub mod joiner;
pub mod latency_report;
pub mod logger;
pub mod params_client;
pub mod procs;
pub mod service;
pub mod status;
pub mod supervisor;
pub mod verdict;
pub mod watchdog;

pub use backend::{Backend, BackendError, Clocking};
pub use params_client::{ParamsClient, PublishError};
pub use service::{Service, ServiceError, exit_code};
pub use supervisor::{RunEnd, Supervisor, SupervisorError};
