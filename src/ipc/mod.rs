//! Inter-process communication over iceoryx2: payload types ([`payload`]), service names and
//! the port settings every process agrees on ([`services`]). Only the runtime layers import this;
//! the numerics never do.

pub mod designer_msg;
pub mod layout;
pub mod payload;
pub mod services;

pub use designer_msg::{DesignerReply, DesignerRequest};
pub use payload::{
    Command, Excite, LinkCounters, Logged, MAX_CHANNELS, MAX_MODAL, ParamsMsg, Sample, Status,
};
pub use services::{Endpoints, IpcError, ServiceKind, cleanup_dead_nodes, service_name};
