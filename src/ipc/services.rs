//! Service names and the port settings every modalrt process agrees on.
//!
//! Every service lives under a rig name, `modalrt/<rig>/samples|commands|params|status` (and
//! the event `…/sample_event` that wakes the loop, and `…/logged`, the logger's progress), so
//! parallel tests and several rigs on one host never collide. Parameter sets use
//! publish-subscribe with history 1 (not the Blackboard, whose writer cannot be re-created after
//! a SIGKILL: upstream issue #2008); a publisher calls `update_connections()` so that a late
//! subscriber still gets the last set.

use super::designer_msg::{DesignerReply, DesignerRequest};
use super::payload::{Command, Excite, Logged, ParamsMsg, Sample, Status};
use iceoryx2::node::NodeListFailure;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::PortFactory as _;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;

/// The services of a rig.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ServiceKind {
    /// io → loop, logger: every sample.
    Samples,
    /// loop → io, logger: every command.
    Commands,
    /// designer/CLI → loop: parameter sets (history 1).
    Params,
    /// every process → tools: health at ~10 Hz.
    Status,
    /// io → loop: an iceoryx2 event after each sample is published (the loop's wake-up).
    SampleEvent,
    /// designer → loop: excitation requests with a lease (history 1).
    Excite,
    /// CLI → designer: requests with ids (history 1).
    DesignerRequests,
    /// designer → CLI: progress and results by request id.
    DesignerReplies,
    /// logger → io: the newest sample the logger has taken (lockstep backpressure).
    Logged,
}

/// The shape of a publish-subscribe service: what it holds in shared memory.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PubSubSpec {
    /// History samples.
    pub history: usize,
    /// Each subscriber's buffer.
    pub buffer: usize,
    /// Most publishers.
    pub publishers: usize,
    /// Most subscribers.
    pub subscribers: usize,
    /// The payload's size [bytes].
    pub payload: usize,
}

/// The publish-subscribe services of a rig, with their shapes (one table: [`Endpoints`] opens
/// them by it and [`shm_needed`] sizes them by it).
pub fn spec(kind: ServiceKind) -> PubSubSpec {
    use std::mem::size_of;
    let (history, buffer, publishers, subscribers, payload) = match kind {
        ServiceKind::Samples => (1, STREAM_BUFFER, 2, 8, size_of::<Sample>()),
        ServiceKind::Commands => (1, STREAM_BUFFER, 2, 8, size_of::<Command>()),
        ServiceKind::Params => (1, 4, 4, 8, size_of::<ParamsMsg>()),
        ServiceKind::Excite => (1, 16, 4, 4, size_of::<Excite>()),
        ServiceKind::DesignerRequests => (1, 16, 8, 4, size_of::<DesignerRequest>()),
        ServiceKind::DesignerReplies => (4, 64, 4, 8, size_of::<DesignerReply>()),
        ServiceKind::Status => (4, 64, 8, 16, size_of::<Status>()),
        ServiceKind::Logged => (0, 16, 4, 4, size_of::<Logged>()),
        ServiceKind::SampleEvent => (0, 0, 0, 0, 0),
    };
    PubSubSpec {
        history,
        buffer,
        publishers,
        subscribers,
        payload,
    }
}

/// Shared memory a rig's services take, with `publishers` publishers on each kind: each
/// publisher's data segment holds a slot per subscriber buffer entry, the history and its
/// loans; the management segments are small (a quarter on top covers them, measured on this
/// rig: 45 MB for io, loop, logger and designer).
pub fn shm_needed(publishers: &[(ServiceKind, usize)]) -> u64 {
    let data: u64 = publishers
        .iter()
        .map(|&(k, n)| {
            let s = spec(k);
            (s.payload * (s.subscribers * s.buffer + s.history + 2) * n) as u64
        })
        .sum();
    data + data / 4
}

/// The publishers a rig runs (io, loop, logger, designer and the tools beside them).
pub fn rig_publishers(logger: bool, designer: bool) -> Vec<(ServiceKind, usize)> {
    let mut v = vec![
        (ServiceKind::Samples, 1),
        (ServiceKind::Commands, 1),
        (ServiceKind::Params, 2),
        (ServiceKind::Status, 3 + logger as usize + designer as usize),
    ];
    if logger {
        v.push((ServiceKind::Logged, 1));
    }
    if designer {
        v.extend([
            (ServiceKind::Excite, 1),
            (ServiceKind::DesignerReplies, 1),
            (ServiceKind::DesignerRequests, 1),
        ]);
    }
    v
}

/// Free space on the shared-memory filesystem iceoryx2 uses (`/dev/shm`) [bytes].
pub fn shm_free() -> std::io::Result<u64> {
    let path = std::ffi::CString::new("/dev/shm").map_err(std::io::Error::other)?;
    // SAFETY: statvfs on a NUL-terminated path into a zeroed struct.
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    if unsafe { libc::statvfs(path.as_ptr(), &mut st) } != 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok(st.f_bavail as u64 * st.f_frsize as u64)
}

impl ServiceKind {
    fn suffix(self) -> &'static str {
        match self {
            ServiceKind::Samples => "samples",
            ServiceKind::Commands => "commands",
            ServiceKind::Params => "params",
            ServiceKind::Status => "status",
            ServiceKind::SampleEvent => "sample_event",
            ServiceKind::Excite => "excite",
            ServiceKind::DesignerRequests => "designer_requests",
            ServiceKind::DesignerReplies => "designer_replies",
            ServiceKind::Logged => "logged",
        }
    }
}

/// `modalrt/<rig>/<kind>`.
pub fn service_name(rig: &str, kind: ServiceKind) -> String {
    format!("modalrt/{rig}/{}", kind.suffix())
}

/// Subscriber buffer of the sample and command services: ≥ 1 s of lag at 10 kHz.
pub const STREAM_BUFFER: usize = 16_384;

/// In lockstep io publishes sample k only while the logger has taken sample k − this or later
/// (half the logger's buffer: the rest is slack for the messages' delay).
pub const LOCKSTEP_LAG: u64 = STREAM_BUFFER as u64 / 2;

/// Why an IPC endpoint could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    /// A name is not valid for iceoryx2.
    #[error("invalid name '{0}' for iceoryx2")]
    Name(String),
    /// iceoryx2 refused.
    #[error("iceoryx2: {what} failed for '{name}': {message}")]
    Iceoryx {
        /// What was being done.
        what: &'static str,
        /// Service or node name.
        name: String,
        /// iceoryx2's error.
        message: String,
    },
}

fn ice<E: std::fmt::Debug>(what: &'static str, name: &str) -> impl FnOnce(E) -> IpcError {
    let name = name.to_string();
    move |e| IpcError::Iceoryx {
        what,
        name,
        message: {
            let m = format!("{e:?}");
            match crate::rt::resources::descriptors() {
                // iceoryx2 says "internal failure" when it runs out of descriptors
                Some((_, limit)) if m.contains("InternalFailure") && limit < 1024 => format!(
                    "{m} — ulimit -n is {limit}: iceoryx2 needs a file descriptor per port and shared-memory segment; raise the limit"
                ),
                _ => m,
            }
        },
    }
}

/// Retries `f` while iceoryx2 says a signal interrupted it (a SIGTERM arriving while a service
/// is being created): the process then goes on to see its stop flag and ends cleanly, rather
/// than failing with "Interrupt". At most 100 tries.
fn retry_interrupted<T, E>(
    mut f: impl FnMut() -> Result<T, E>,
    interrupted: impl Fn(&E) -> bool,
) -> Result<T, E> {
    let mut r = f();
    for _ in 1..100 {
        match &r {
            Err(e) if interrupted(e) => r = f(),
            _ => break,
        }
    }
    r
}

/// A process's node and the rig's services.
#[derive(Debug)]
pub struct Endpoints {
    /// The iceoryx2 node (signal handling disabled: modalrt handles SIGINT/SIGTERM itself).
    pub node: Node<ipc::Service>,
    rig: String,
}

type Factory<T> = PortFactory<ipc::Service, T, ()>;
/// An event service's factory.
pub type EventFactory = iceoryx2::service::port_factory::event::PortFactory<ipc::Service>;

impl Endpoints {
    /// Creates a node called `node_name` for rig `rig`.
    pub fn new(rig: &str, node_name: &str) -> Result<Self, IpcError> {
        // iceoryx2 warns on stderr that no config file exists; modalrt uses its defaults
        set_log_level_from_env_or(LogLevel::Error);
        let nn = NodeName::new(node_name).map_err(|_| IpcError::Name(node_name.to_string()))?;
        let node = NodeBuilder::new()
            .name(&nn)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(ice("node creation", node_name))?;
        Ok(Endpoints {
            node,
            rig: rig.to_string(),
        })
    }

    /// The rig name.
    pub fn rig(&self) -> &str {
        &self.rig
    }

    fn open<T: std::fmt::Debug + ZeroCopySend + 'static>(
        &self,
        kind: ServiceKind,
    ) -> Result<Factory<T>, IpcError> {
        let PubSubSpec {
            history,
            buffer,
            publishers,
            subscribers,
            ..
        } = spec(kind);
        use iceoryx2::service::builder::publish_subscribe::{
            PublishSubscribeCreateError as C, PublishSubscribeOpenError as O,
            PublishSubscribeOpenOrCreateError as E,
        };
        let (name, sn) = self.name(kind)?;
        let open = || {
            self.node
                .service_builder(&sn)
                .publish_subscribe::<T>()
                .history_size(history)
                .subscriber_max_buffer_size(buffer)
                .max_publishers(publishers)
                .max_subscribers(subscribers)
                .max_nodes(16)
                .enable_safe_overflow(true)
                .open_or_create()
        };
        let interrupted = |e: &E| {
            matches!(
                e,
                E::PublishSubscribeOpenError(O::Interrupt)
                    | E::PublishSubscribeCreateError(C::Interrupt)
            )
        };
        retry_interrupted(open, interrupted).map_err(ice("open_or_create", &name))
    }

    /// `…/samples`.
    pub fn samples(&self) -> Result<Factory<Sample>, IpcError> {
        self.open(ServiceKind::Samples)
    }

    /// `…/commands`.
    pub fn commands(&self) -> Result<Factory<Command>, IpcError> {
        self.open(ServiceKind::Commands)
    }

    /// `…/params`.
    pub fn params(&self) -> Result<Factory<ParamsMsg>, IpcError> {
        self.open(ServiceKind::Params)
    }

    /// `…/excite`.
    pub fn excite(&self) -> Result<Factory<Excite>, IpcError> {
        self.open(ServiceKind::Excite)
    }

    /// `…/designer_requests`.
    pub fn designer_requests(&self) -> Result<Factory<DesignerRequest>, IpcError> {
        self.open(ServiceKind::DesignerRequests)
    }

    /// `…/designer_replies`.
    pub fn designer_replies(&self) -> Result<Factory<DesignerReply>, IpcError> {
        self.open(ServiceKind::DesignerReplies)
    }

    /// `…/status`.
    pub fn status(&self) -> Result<Factory<Status>, IpcError> {
        self.open(ServiceKind::Status)
    }

    /// `…/logged`: the logger's progress, no history (a dead logger's last word is stale).
    pub fn logged(&self) -> Result<Factory<Logged>, IpcError> {
        self.open(ServiceKind::Logged)
    }

    /// `modalrt/<rig>/<kind>` as text and as an iceoryx2 service name.
    fn name(&self, kind: ServiceKind) -> Result<(String, ServiceName), IpcError> {
        let name = service_name(&self.rig, kind);
        let sn = name
            .as_str()
            .try_into()
            .map_err(|_| IpcError::Name(name.clone()))?;
        Ok((name, sn))
    }

    /// `…/sample_event`: io notifies, the loop listens.
    pub fn sample_event(&self) -> Result<EventFactory, IpcError> {
        use iceoryx2::service::builder::event::{
            EventCreateError as C, EventOpenError as O, EventOpenOrCreateError as E,
        };
        let (name, sn) = self.name(ServiceKind::SampleEvent)?;
        let open = || {
            self.node
                .service_builder(&sn)
                .event()
                .max_notifiers(2)
                .max_listeners(4)
                .max_nodes(16)
                .open_or_create()
        };
        let interrupted = |e: &E| {
            matches!(
                e,
                E::EventOpenError(O::Interrupt) | E::EventCreateError(C::Interrupt)
            )
        };
        retry_interrupted(open, interrupted).map_err(ice("open_or_create", &name))
    }

    /// A notifier on an event factory.
    pub fn notifier(f: &EventFactory) -> Result<Notifier<ipc::Service>, IpcError> {
        f.notifier_builder()
            .create()
            .map_err(ice("notifier creation", f.name().as_str()))
    }

    /// A listener on an event factory.
    pub fn listener(f: &EventFactory) -> Result<Listener<ipc::Service>, IpcError> {
        f.listener_builder()
            .create()
            .map_err(ice("listener creation", f.name().as_str()))
    }

    /// A publisher on a factory.
    pub fn publisher<T: std::fmt::Debug + ZeroCopySend + 'static>(
        f: &Factory<T>,
    ) -> Result<Publisher<ipc::Service, T, ()>, IpcError> {
        f.publisher_builder()
            .create()
            .map_err(ice("publisher creation", f.name().as_str()))
    }

    /// A subscriber with `buffer` slots on a factory.
    pub fn subscriber<T: std::fmt::Debug + ZeroCopySend + 'static>(
        f: &Factory<T>,
        buffer: usize,
    ) -> Result<Subscriber<ipc::Service, T, ()>, IpcError> {
        f.subscriber_builder()
            .buffer_size(buffer)
            .create()
            .map_err(ice("subscriber creation", f.name().as_str()))
    }
}

/// Removes the stale resources of every dead iceoryx2 node on this host (a SIGKILLed process
/// leaves them behind). Returns (removed, failed).
pub fn cleanup_dead_nodes() -> Result<(usize, usize), NodeListFailure> {
    set_log_level_from_env_or(LogLevel::Error);
    let (mut ok, mut failed) = (0, 0);
    Node::<ipc::Service>::list(Config::global_config(), |state| {
        if let NodeState::Dead(view) = state {
            match view.try_remove_stale_resources() {
                Ok(()) => ok += 1,
                Err(_) => failed += 1,
            }
        }
        CallbackProgression::Continue
    })?;
    Ok((ok, failed))
}

#[cfg(test)]
mod tests {
    use super::retry_interrupted;

    /// The result and the number of calls when call n (from 1) returns `outcome(n)`.
    fn tries(outcome: fn(u32) -> Result<u32, &'static str>) -> (Result<u32, &'static str>, u32) {
        let mut calls = 0;
        let r = retry_interrupted(
            || {
                calls += 1;
                outcome(calls)
            },
            |e| *e == "interrupt",
        );
        (r, calls)
    }

    #[test]
    fn an_interrupted_creation_is_tried_again_a_bounded_number_of_times() {
        let fourth_time = |n| if n < 4 { Err("interrupt") } else { Ok(7) };
        assert_eq!(tries(fourth_time), (Ok(7), 4));
        assert_eq!(tries(|_| Err("interrupt")), (Err("interrupt"), 100));
        assert_eq!(tries(|_| Err("other")), (Err("other"), 1));
    }
}
