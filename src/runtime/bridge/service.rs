//! `modalrt-bridge` as a library type: a subscriber of the rig, like the logger — io and the
//! loop never wait for it — that puts every sample and command (in blocks that keep their
//! seqs), status, published parameter sets and designer replies on Zenoh under
//! `modalrt/<rig>/…`, and answers signed writes (parameter sets, designer requests) and the
//! stream description. A slow network or peer loses blocks at Zenoh (congestion control
//! *drop*), a slow bridge loses samples at its own iceoryx2 buffer: both are gaps a reader
//! counts exactly from the seqs; nothing pushes back into the rig.

use super::auth::{Credentials, Verifier};
use super::wire::{self, BlockBuilder, Record, Stream};
use super::{Role, ZenohError};
use crate::ipc::services::STREAM_BUFFER;
use crate::ipc::{
    Command, DesignerReply, DesignerRequest, Endpoints, IpcError, ParamsMsg, Sample, Status,
};
use crate::rig::BridgeConfig;
use crate::rt::now_ns;
use crate::runtime::process::{self, Flow, Plan, Task};
use crate::runtime::shared::args::RigArgs;
use crate::runtime::shared::service::Service;
use crate::runtime::shared::status::StatusPublisher;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::ipc;
use zenoh::Wait;
use zenoh::handlers::{RingChannel, RingChannelHandler};
use zenoh::qos::CongestionControl;
use zenoh::query::{Query, Queryable};

/// The bridge's command line.
#[derive(Debug, Clone, PartialEq, Default, clap::Args, serde::Serialize)]
pub struct BridgeArgs {
    /// The rig file and name.
    #[command(flatten)]
    #[serde(flatten)]
    pub common: RigArgs,
    /// Listen here instead of the rig file's `bridge.listen` (`tcp/<address>:<port>`).
    #[arg(long, value_parser = endpoint)]
    pub listen: Option<String>,
    /// The designer's state directory, whose files (FRDs, sets) a remote client may fetch
    /// (`modalrt up` passes it); absent: none.
    #[arg(long)]
    pub designer_state: Option<std::path::PathBuf>,
}

fn endpoint(s: &str) -> Result<String, String> {
    crate::rig::check_endpoint(s).map(|_| s.to_string())
}

/// Why the bridge stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    /// The rig file has no `[bridge]` and no `--listen` was given.
    #[error("the rig file has no [bridge] table (and no --listen was given)")]
    NotConfigured,
    /// The credentials file was refused.
    #[error(transparent)]
    Credentials(#[from] super::auth::CredentialsError),
    /// An iceoryx2 endpoint could not be set up.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// Zenoh refused.
    #[error(transparent)]
    Zenoh(#[from] ZenohError),
}

/// What a run forwarded.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BridgeReport {
    /// Samples put on Zenoh.
    pub samples: u64,
    /// Commands put on Zenoh.
    pub commands: u64,
    /// Samples the bridge missed from the rig (its iceoryx2 buffer overflowed).
    pub missed_samples: u64,
    /// Commands missed likewise.
    pub missed_commands: u64,
    /// Blocks put.
    pub blocks: u64,
    /// Writes taken into the rig.
    pub writes: u64,
    /// Writes refused.
    pub refused: u64,
}

impl std::fmt::Display for BridgeReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} samples and {} commands in {} blocks, {} + {} missed; {} writes taken, {} refused",
            self.samples,
            self.commands,
            self.blocks,
            self.missed_samples,
            self.missed_commands,
            self.writes,
            self.refused
        )
    }
}

/// The bridge's main: the rig file, then [`run`].
pub fn main(a: &BridgeArgs) -> Result<BridgeReport, Box<dyn std::error::Error>> {
    let svc = a.common.service("modalrt-bridge")?;
    let mut cfg = match (&svc.cfg.bridge, &a.listen) {
        (Some(c), _) => c.clone(),
        (None, Some(_)) => BridgeConfig::default(),
        (None, None) => return Err(BridgeError::NotConfigured.into()),
    };
    if let Some(l) = &a.listen {
        cfg.listen = vec![l.clone()];
    }
    Ok(run(&svc, &cfg, a.designer_state.as_deref())?)
}

/// The rig side: iceoryx2 ports.
struct RigPorts {
    samples: Subscriber<ipc::Service, Sample, ()>,
    commands: Subscriber<ipc::Service, Command, ()>,
    status: Subscriber<ipc::Service, Status, ()>,
    params: Subscriber<ipc::Service, ParamsMsg, ()>,
    replies: Subscriber<ipc::Service, DesignerReply, ()>,
    params_out: Publisher<ipc::Service, ParamsMsg, ()>,
    requests_out: Publisher<ipc::Service, DesignerRequest, ()>,
}

impl RigPorts {
    fn open(ep: &Endpoints) -> Result<RigPorts, IpcError> {
        Ok(RigPorts {
            samples: Endpoints::subscriber(&ep.samples()?, STREAM_BUFFER)?,
            commands: Endpoints::subscriber(&ep.commands()?, STREAM_BUFFER)?,
            status: Endpoints::subscriber(&ep.status()?, 64)?,
            params: Endpoints::subscriber(&ep.params()?, 4)?,
            replies: Endpoints::subscriber(&ep.designer_replies()?, 64)?,
            params_out: Endpoints::publisher(&ep.params()?)?,
            requests_out: Endpoints::publisher(&ep.designer_requests()?)?,
        })
    }
}

type Zpub = zenoh::pubsub::Publisher<'static>;
type Zqueryable = Queryable<RingChannelHandler<Query>>;

/// The network side: a publisher per stream, a queryable per write and the description.
struct NetPorts {
    _session: zenoh::Session,
    samples: Zpub,
    commands: Zpub,
    status: Zpub,
    params: Zpub,
    replies: Zpub,
    write_params: Zqueryable,
    write_requests: Zqueryable,
    info: Zqueryable,
    files: Zqueryable,
}

/// Largest Zenoh message the bridge takes from a peer [bytes] (a signed parameter set is
/// ≈ 18 KB): a peer cannot make it reassemble more.
pub const MAX_MESSAGE_BYTES: usize = 1 << 20;

impl NetPorts {
    fn open(
        rig: &str,
        cfg: &BridgeConfig,
        dictionary: Option<&std::path::Path>,
    ) -> Result<NetPorts, ZenohError> {
        let role = Role::Bridge {
            rig,
            listen: &cfg.listen,
            dictionary,
        };
        let session = super::open(&role)?;
        let d = |e: zenoh::Error| ZenohError::Declare(e.to_string());
        let publisher = |s: Stream| {
            session
                .declare_publisher(wire::key(rig, s))
                .congestion_control(CongestionControl::Drop)
                .wait()
                .map_err(d)
        };
        let queryable = |k: String| {
            session
                .declare_queryable(k)
                .with(RingChannel::new(16))
                .wait()
                .map_err(d)
        };
        Ok(NetPorts {
            samples: publisher(Stream::Samples)?,
            commands: publisher(Stream::Commands)?,
            status: publisher(Stream::Status)?,
            params: publisher(Stream::Params)?,
            replies: publisher(Stream::DesignerReplies)?,
            write_params: queryable(wire::write_key(rig, Stream::Params))?,
            write_requests: queryable(wire::write_key(rig, Stream::DesignerRequests))?,
            info: queryable(wire::info_key(rig))?,
            files: queryable(wire::file_key(rig))?,
            _session: session,
        })
    }
}

/// Runs the bridge until SIGINT/SIGTERM or an error.
pub fn run(
    svc: &Service,
    cfg: &BridgeConfig,
    designer_state: Option<&std::path::Path>,
) -> Result<BridgeReport, BridgeError> {
    let creds = match &cfg.credentials {
        Some(p) => Some(Credentials::load(p)?),
        None => None,
    };
    // Zenoh's own dictionary takes `user:password` lines only: a copy without comments, mode
    // 600, for the session's life
    let dictionary = match (&creds, cfg.read_auth) {
        (Some(c), true) => Some(dictionary_file(c)?),
        _ => None,
    };
    let rig = svc.cfg.rig.clone();
    let rig_ports = RigPorts::open(&svc.endpoints)?;
    let net = NetPorts::open(&rig, cfg, dictionary.as_ref().map(|d| d.as_ref()))?;
    let status = StatusPublisher::new(&rig, "modalrt-bridge-status", svc.cfg.status_hz)?;
    let session = session_id();
    tracing::info!(
        "bridge of rig '{rig}' on {} (session {session:016x}); writes {}",
        cfg.listen.join(", "),
        if creds.is_some() {
            "signed"
        } else {
            "refused (no credentials)"
        }
    );
    let mut task = Forwarder {
        info: info_json(svc, cfg, session, creds.is_some()),
        verifier: Verifier::new(creds),
        designer_state: designer_state.map(|p| p.to_path_buf()),
        samples: Outgoing::new(cfg.block, session),
        commands: Outgoing::new(cfg.block, session),
        singles: 0,
        session,
        flush_ns: cfg.flush_ms * 1_000_000,
        rig_ports,
        net,
        status,
        svc_cfg: svc.cfg.clone(),
        report: BridgeReport::default(),
        last_refusal: String::new(),
        last_warning_ns: 0,
        _dictionary: dictionary,
    };
    let plan = Plan {
        svc,
        rt: None,
        lockstep: false,
        side: None,
    };
    process::run(plan, &mut task)
}

/// The credentials as Zenoh's user/password dictionary, in a private temporary file.
fn dictionary_file(c: &Credentials) -> Result<tempfile::TempPath, BridgeError> {
    use std::io::Write;
    let io = |source| super::auth::CredentialsError::Io {
        path: "a temporary copy of the credentials".into(),
        source,
    };
    let mut f = tempfile::Builder::new()
        .prefix("modalrt-bridge-users")
        .tempfile()
        .map_err(io)?;
    f.write_all(c.dictionary().as_bytes()).map_err(io)?;
    f.flush().map_err(io)?;
    Ok(f.into_temp_path())
}

/// A random bridge session number (a restarted bridge has another), below 2⁵³ so that every
/// JSON reader holds it exactly.
fn session_id() -> u64 {
    let mut b = [0u8; 8];
    // SAFETY: getrandom writes at most b.len() bytes into b.
    let n = unsafe { libc::getrandom(b.as_mut_ptr().cast(), b.len(), 0) };
    let r = if n == 8 {
        u64::from_le_bytes(b)
    } else {
        now_ns() ^ ((std::process::id() as u64) << 32)
    };
    (r & ((1 << 53) - 1)) | 1
}

/// One streamed payload type: its block and its seq bookkeeping.
struct Outgoing<R: Record> {
    block: BlockBuilder<R>,
    last_seq: Option<u64>,
    missed: u64,
    since_ns: u64,
}

impl<R: Record> Outgoing<R> {
    fn new(block: usize, session: u64) -> Self {
        Outgoing {
            block: BlockBuilder::new(block, session),
            last_seq: None,
            missed: 0,
            since_ns: 0,
        }
    }

    /// Takes record `r` with sequence number `seq`; true when its block is full.
    fn push(&mut self, r: &R, seq: u64) -> bool {
        if let Some(l) = self.last_seq
            && seq > l + 1
        {
            self.missed = self.missed.saturating_add(seq - l - 1);
        }
        self.last_seq = Some(seq);
        if self.block.is_empty() {
            self.since_ns = now_ns();
        }
        self.block.push(r)
    }

    /// Puts the block when it is full, `force`d, or older than `age_ns`; records put.
    fn flush(&mut self, p: &Zpub, force: bool, age_ns: u64) -> u64 {
        let n = self.block.len() as u64;
        if n == 0 || !(force || now_ns().saturating_sub(self.since_ns) >= age_ns) {
            return 0;
        }
        let _ = self.block.flush(self.missed, |b| p.put(b.to_vec()).wait());
        n
    }
}

/// The bridge's work between polls.
struct Forwarder {
    rig_ports: RigPorts,
    net: NetPorts,
    status: StatusPublisher,
    verifier: Verifier,
    samples: Outgoing<Sample>,
    commands: Outgoing<Command>,
    /// Block numbers of the single-record streams.
    singles: u64,
    session: u64,
    flush_ns: u64,
    info: String,
    svc_cfg: crate::rig::RigConfig,
    report: BridgeReport,
    last_refusal: String,
    last_warning_ns: u64,
    designer_state: Option<std::path::PathBuf>,
    /// Zenoh's dictionary (removed with the bridge).
    _dictionary: Option<tempfile::TempPath>,
}

impl Task for Forwarder {
    type Report = BridgeReport;
    type Error = BridgeError;

    /// One poll: at most a buffer's worth of each stream, blocks put as they fill (or age),
    /// the single-record streams, the writes and description queries waiting.
    fn step(&mut self, stopping: bool) -> Result<Flow, BridgeError> {
        self.forward_streams(stopping);
        self.forward_singles();
        self.answer_queries();
        if self.status.due() || stopping {
            self.report.missed_samples = self.samples.missed;
            self.report.missed_commands = self.commands.missed;
            let st = bridge_status(&self.report, self.samples.last_seq, &self.last_refusal);
            self.status.publish(st);
        }
        if stopping {
            return Ok(Flow::Done);
        }
        std::thread::sleep(std::time::Duration::from_millis(1));
        Ok(Flow::Continue)
    }

    fn finish(&mut self) -> Result<BridgeReport, BridgeError> {
        Ok(self.report)
    }
}

impl Forwarder {
    fn forward_streams(&mut self, force: bool) {
        let (p, n) = (&self.rig_ports, &self.net);
        for _ in 0..STREAM_BUFFER {
            let Ok(Some(s)) = p.samples.receive() else {
                break;
            };
            if self.samples.push(&s, s.seq) {
                self.report.samples += self.samples.flush(&n.samples, true, 0);
                self.report.blocks += 1;
            }
        }
        for _ in 0..STREAM_BUFFER {
            let Ok(Some(c)) = p.commands.receive() else {
                break;
            };
            if self.commands.push(&c, c.seq) {
                self.report.commands += self.commands.flush(&n.commands, true, 0);
                self.report.blocks += 1;
            }
        }
        let (s, c) = (
            self.samples.flush(&n.samples, force, self.flush_ns),
            self.commands.flush(&n.commands, force, self.flush_ns),
        );
        self.report.blocks += (s > 0) as u64 + (c > 0) as u64;
        self.report.samples += s;
        self.report.commands += c;
    }

    fn forward_singles(&mut self) {
        let (p, n) = (&self.rig_ports, &self.net);
        let put = |publisher: &Zpub, bytes: Vec<u8>| {
            let _ = publisher.put(bytes).wait();
        };
        for _ in 0..64 {
            let Ok(Some(s)) = p.status.receive() else {
                break;
            };
            self.singles += 1;
            put(&n.status, wire::single(&*s, self.singles, self.session));
        }
        for _ in 0..4 {
            let Ok(Some(m)) = p.params.receive() else {
                break;
            };
            self.singles += 1;
            put(&n.params, wire::single(&*m, self.singles, self.session));
        }
        for _ in 0..64 {
            let Ok(Some(r)) = p.replies.receive() else {
                break;
            };
            self.singles += 1;
            put(&n.replies, wire::single(&*r, self.singles, self.session));
        }
    }

    fn answer_queries(&mut self) {
        for _ in 0..16 {
            let Ok(Some(q)) = self.net.info.try_recv() else {
                break;
            };
            let _ = q.reply(q.key_expr().clone(), self.info.clone()).wait();
        }
        for _ in 0..4 {
            let Ok(Some(q)) = self.net.files.try_recv() else {
                break;
            };
            let _ = match designer_file(self.designer_state.as_deref(), &q) {
                Ok(bytes) => q.reply(q.key_expr().clone(), bytes).wait(),
                Err(e) => q.reply_err(e).wait(),
            };
        }
        for _ in 0..16 {
            let Ok(Some(q)) = self.net.write_params.try_recv() else {
                break;
            };
            let r = self.take_write::<ParamsMsg>(&q);
            self.answer(&q, r);
        }
        for _ in 0..16 {
            let Ok(Some(q)) = self.net.write_requests.try_recv() else {
                break;
            };
            let r = self.take_write::<DesignerRequest>(&q);
            self.answer(&q, r);
        }
    }

    /// A write checked (signature, nonce, then the record exactly as a local client's) and
    /// published into the rig; the bridge's monotonic time when it was.
    fn take_write<R: Record + WriteCheck>(&mut self, q: &Query) -> Result<(u64, String), String> {
        let bytes = q
            .payload()
            .map(|p| p.to_bytes().into_owned())
            .unwrap_or_default();
        let v = self
            .verifier
            .verify(&bytes, std::mem::size_of::<R>(), wall_ns())
            .map_err(|e| e.to_string())?;
        if v.stream != R::STREAM as u16 {
            return Err(format!(
                "a write of stream {} sent to {}",
                v.stream,
                q.key_expr()
            ));
        }
        // SAFETY: R is plain old data and the record is exactly its size (checked by verify).
        let r: R = unsafe { std::ptr::read_unaligned(v.record.as_ptr().cast::<R>()) };
        let what = r.check(&self.svc_cfg)?;
        self.rig_ports.publish(r)?;
        tracing::info!("write from '{}' taken: {what}", v.user);
        Ok((now_ns(), format!("{what} (signed by '{}')", v.user)))
    }

    fn answer(&mut self, q: &Query, r: Result<(u64, String), String>) {
        let body = match r {
            Ok((t, message)) => {
                self.report.writes += 1;
                serde_json::json!({"ok": true, "t_ns": t, "message": message})
            }
            Err(e) => {
                // counted on status at its rate (the log's event with it), said on stderr at
                // most once a second: a flood of junk grows neither without bound
                self.report.refused += 1;
                let now = now_ns();
                if now.saturating_sub(self.last_warning_ns) >= 1_000_000_000 {
                    tracing::warn!("write refused ({} so far): {e}", self.report.refused);
                    self.last_warning_ns = now;
                }
                self.last_refusal = e.clone();
                serde_json::json!({"ok": false, "error": e})
            }
        };
        let _ = q.reply(q.key_expr().clone(), body.to_string()).wait();
    }
}

/// What a write's record must pass before it reaches the rig, and how it gets there.
pub trait WriteCheck: Sized {
    /// The check a local client makes; a one-line description of what it is.
    fn check(&self, cfg: &crate::rig::RigConfig) -> Result<String, String>;
    /// Publishes it on the rig's service.
    fn publish(self, ports: &RigPortsView<'_>) -> Result<(), String>;
}

/// A view of the publishers a write may use.
pub struct RigPortsView<'a> {
    params: &'a Publisher<ipc::Service, ParamsMsg, ()>,
    requests: &'a Publisher<ipc::Service, DesignerRequest, ()>,
}

impl RigPorts {
    fn publish<R: WriteCheck>(&self, r: R) -> Result<(), String> {
        r.publish(&RigPortsView {
            params: &self.params_out,
            requests: &self.requests_out,
        })
    }
}

impl WriteCheck for ParamsMsg {
    fn check(&self, cfg: &crate::rig::RigConfig) -> Result<String, String> {
        if self.text_len != 0 && self.text().is_none() {
            return Err("parameter set: its text is not UTF-8 of its length".into());
        }
        let set = self.to_params();
        let ch = cfg.channels();
        set.validate(
            ch.actuators,
            ch.sensors,
            cfg.rate_hz,
            &cfg.control.limits,
            None,
        )
        .map_err(|e| format!("parameter set version {}: {e}", self.version))?;
        Ok(format!(
            "parameter set version {} (activate at {})",
            self.version, self.activate_at_seq
        ))
    }

    fn publish(mut self, ports: &RigPortsView<'_>) -> Result<(), String> {
        self.t_pub_ns = now_ns();
        let _ = ports.params.update_connections();
        ports
            .params
            .send_copy(self)
            .map(|_| ())
            .map_err(|e| format!("publishing into the rig: {e:?}"))
    }
}

impl WriteCheck for DesignerRequest {
    fn check(&self, _cfg: &crate::rig::RigConfig) -> Result<String, String> {
        let text = self.text().map_err(|e| format!("designer request: {e}"))?;
        serde_json::from_str::<serde_json::Value>(text)
            .map_err(|e| format!("designer request {}: not JSON: {e}", self.id))?;
        Ok(format!("designer request {}", self.id))
    }

    fn publish(self, ports: &RigPortsView<'_>) -> Result<(), String> {
        let _ = ports.requests.update_connections();
        ports
            .requests
            .send_copy(self)
            .map(|_| ())
            .map_err(|e| format!("publishing into the rig: {e:?}"))
    }
}

/// A file of the designer's state directory named by the query: a plain name (no path), a
/// regular file there, at most [`super::remote::MAX_FILE_BYTES`].
fn designer_file(dir: Option<&std::path::Path>, q: &Query) -> Result<Vec<u8>, String> {
    let dir = dir.ok_or("this bridge serves no designer files (no designer on this rig)")?;
    let name = q
        .payload()
        .map(|p| p.to_bytes().into_owned())
        .unwrap_or_default();
    let name = String::from_utf8(name).map_err(|_| "a file name is UTF-8".to_string())?;
    let plain = !name.is_empty()
        && name.len() <= 128
        && !name.starts_with('.')
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"-_.".contains(&b));
    if !plain {
        return Err(format!(
            "'{}': a plain file name of the designer's state directory",
            name.chars().take(64).collect::<String>()
        ));
    }
    let path = dir.join(&name);
    let meta = std::fs::symlink_metadata(&path).map_err(|e| format!("{name}: {e}"))?;
    if !meta.is_file() || meta.len() > super::remote::MAX_FILE_BYTES as u64 {
        return Err(format!("{name}: not a regular file of at most 64 MiB"));
    }
    std::fs::read(&path).map_err(|e| format!("{name}: {e}"))
}

/// CLOCK_REALTIME [ns] (a write's nonce is the sender's wall clock).
pub fn wall_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// The stream description a remote reader asks for once (docs/bridge.md § Info).
fn info_json(svc: &Service, cfg: &BridgeConfig, session: u64, writes: bool) -> String {
    let ch = svc.cfg.channels();
    let rig = &svc.cfg.rig;
    let stream = |s: Stream, ty: &str, size: usize| serde_json::json!({"stream": s as u16, "key": wire::key(rig, s), "type": ty, "record_size": size});
    use std::mem::size_of;
    serde_json::json!({
        "wire_version": wire::WIRE_VERSION,
        "rig": rig,
        "rate_hz": svc.cfg.rate_hz,
        "session": session,
        "block": cfg.block,
        "writes": writes,
        "n_sensors": ch.sensors,
        "n_actuators": ch.actuators,
        "sensors": (1..=ch.sensors).map(|i| format!("sensor{i}")).collect::<Vec<String>>(),
        "actuators": (1..=ch.actuators).map(|i| format!("act{i}")).collect::<Vec<String>>(),
        "streams": [
            stream(Stream::Samples, Sample::TYPE_NAME, size_of::<Sample>()),
            stream(Stream::Commands, Command::TYPE_NAME, size_of::<Command>()),
            stream(Stream::Status, Status::TYPE_NAME, size_of::<Status>()),
            stream(Stream::Params, ParamsMsg::TYPE_NAME, size_of::<ParamsMsg>()),
            stream(Stream::DesignerReplies, DesignerReply::TYPE_NAME, size_of::<DesignerReply>()),
        ],
    })
    .to_string()
}

fn bridge_status(r: &BridgeReport, last_seq: Option<u64>, refusal: &str) -> Status {
    let mut st = Status::new(Status::BRIDGE);
    st.cycles = r.samples;
    st.gaps = r.missed_samples;
    st.misses = r.refused;
    st.last_seq = last_seq.unwrap_or(0);
    let mut m = format!(
        "{} blocks, {} writes taken, {} refused",
        r.blocks, r.writes, r.refused
    );
    if !refusal.is_empty() {
        m += &format!(" (last: {refusal})");
    }
    st.set_message(&m);
    st
}
