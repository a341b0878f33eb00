//! The runtime layer: what the processes of a rig are made of, as library types — in the
//! manner of ros2_control (hardware interface, controller and manager kept apart), iceoryx2
//! (a service is a library type, its binary a thin main) and copper-rs (a runner owns a task's
//! start, steps and stop). The folders are the architecture:
//!
//! - [`process`]: the processes of a rig — [`process::io`] (the sample clock),
//!   [`process::control_loop`] (blend + PPF), [`process::logger`], [`process::designer`] — and
//!   the one runner that owns each one's life ([`process::run`]).
//! - [`supervisor`]: spawn, watch, restart and stop the processes (`modalrt up`), and the run's
//!   verdict.
//! - [`shared`]: what the processes are built from — the [`shared::service`] skeleton, the
//!   hardware interface [`shared::backend`] (and the cRIO link as one,
//!   [`shared::crio_backend`]), the pure state machines [`shared::watchdog`] and
//!   [`shared::joiner`], the [`shared::status`] plumbing, the [`shared::params_client`], the
//!   processes' command lines [`shared::args`].
//! - [`tools`]: what a user runs beside a rig — [`tools::doctor`], [`tools::demo`],
//!   [`tools::latency_report`].
//!
//! Above `design`, `log`, `ipc`, `control` and `rt`; the RT cycles use only `control`, `rt`
//! and `ipc`.

pub mod bridge;
pub mod console;
pub mod process;
pub mod shared;
pub mod supervisor;
pub mod tools;

pub use shared::backend::{Backend, BackendError, Clocking};
pub use shared::params_client::{ParamsClient, PublishError};
pub use shared::service::{Service, ServiceError, exit_code};
pub use supervisor::{RunEnd, Supervisor, SupervisorError};
