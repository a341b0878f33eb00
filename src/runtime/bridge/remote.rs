//! The far side of the bridge: a Zenoh client session to a rig's `modalrt-bridge`, with what
//! the CLI's `--remote` commands need — the status board, block subscriptions that count lost
//! blocks and samples, signed writes (parameter sets, designer requests) and their replies.

use super::auth::{self, Credentials};
use super::service::wall_ns;
use super::wire::{self, BlockGaps, Header, Record};
use super::{Role, ZenohError};
use crate::ipc::Status;
use crate::runtime::shared::status::StatusBoard;
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::sample::Sample as ZSample;

/// Blocks a subscription holds (5 s of samples at 10 kHz in blocks of 100); a reader slower
/// than that loses the newest, counted from the seqs. A message longer than a block of its
/// stream can be is dropped on arrival, so a hostile bridge can make a subscription hold at
/// most this many blocks of at most [`wire::MAX_RECORDS`] records.
pub const SUBSCRIPTION_BLOCKS: usize = 500;
/// Largest designer file a client fetches [bytes].
pub const MAX_FILE_BYTES: usize = 64 << 20;
/// How long a write waits for the bridge's answer.
pub const WRITE_TIMEOUT: Duration = Duration::from_secs(5);

/// Why a remote operation failed.
#[derive(Debug, thiserror::Error)]
pub enum RemoteError {
    /// The session.
    #[error(transparent)]
    Zenoh(#[from] ZenohError),
    /// The bridge did not answer.
    #[error(
        "no answer from the bridge of rig '{rig}' at {endpoint} within {secs} s (is it running, is the rig name right?)"
    )]
    NoAnswer {
        /// Rig.
        rig: String,
        /// Where.
        endpoint: String,
        /// Waited [s].
        secs: f64,
    },
    /// The bridge refused a write.
    #[error("the bridge at {endpoint} refused: {reason}")]
    Refused {
        /// Where.
        endpoint: String,
        /// Its reason.
        reason: String,
    },
    /// The bridge's answer made no sense.
    #[error("bridge at {endpoint}: {message}")]
    Protocol {
        /// Where.
        endpoint: String,
        /// What was wrong.
        message: String,
    },
}

/// A client session to one rig's bridge.
pub struct RemoteRig {
    session: zenoh::Session,
    rig: String,
    endpoint: String,
}

/// A subscription to a streamed record type, decoding blocks and counting what was lost.
pub struct Blocks<R: Record> {
    _sub: zenoh::pubsub::Subscriber<()>,
    rx: std::sync::mpsc::Receiver<ZSample>,
    /// Messages dropped on arrival: too long for a block, or the queue full.
    dropped: std::sync::Arc<std::sync::atomic::AtomicU64>,
    /// Lost blocks (and bridge restarts) seen.
    pub gaps: BlockGaps,
    /// Messages that were not blocks of `R` (dropped, counted).
    pub malformed: u64,
    /// The newest header.
    pub last: Option<Header>,
    /// The session stays open while a subscription is held.
    _session: zenoh::Session,
    _r: std::marker::PhantomData<R>,
}

impl<R: Record> Blocks<R> {
    /// Messages dropped on arrival (longer than a block of `R`, or the queue full).
    pub fn dropped(&self) -> u64 {
        self.dropped.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// The next block within `timeout` (`None`: none came); malformed messages are skipped.
    pub fn next(&mut self, timeout: Duration) -> Option<Vec<R>> {
        let end = Instant::now() + timeout;
        loop {
            let left = end.saturating_duration_since(Instant::now());
            let s = match left.is_zero() {
                true => self.rx.try_recv().ok()?,
                false => self.rx.recv_timeout(left).ok()?,
            };
            match wire::decode::<R>(&s.payload().to_bytes()) {
                Ok((h, records)) => {
                    self.gaps.offer(&h);
                    self.last = Some(h);
                    return Some(records);
                }
                Err(e) => {
                    self.malformed += 1;
                    if self.malformed.is_power_of_two() {
                        let n = self.malformed;
                        tracing::warn!(
                            "{n} messages on {} that are not blocks, the last: {e}",
                            s.key_expr()
                        );
                    }
                }
            }
        }
    }
}

/// A remote write's acceptance by the bridge.
#[derive(Debug, Clone)]
pub struct Taken {
    /// The bridge's CLOCK_MONOTONIC when it published the record into the rig (the rig's
    /// status after this is the rig's answer).
    pub t_ns: u64,
    /// What the bridge took.
    pub message: String,
}

impl RemoteRig {
    /// Connects to the bridge at `endpoint` for rig `rig`; `login`: user and password for a
    /// bridge whose reads are authenticated.
    pub fn connect(
        endpoint: &str,
        rig: &str,
        login: Option<(&str, &str)>,
    ) -> Result<RemoteRig, RemoteError> {
        crate::rig::check_endpoint(endpoint).map_err(ZenohError::Config)?;
        let session = super::open(&Role::Client { endpoint, login })?;
        Ok(RemoteRig {
            session,
            rig: rig.to_string(),
            endpoint: endpoint.to_string(),
        })
    }

    /// The rig's name.
    pub fn rig(&self) -> &str {
        &self.rig
    }

    /// The bridge's endpoint.
    pub fn endpoint(&self) -> &str {
        &self.endpoint
    }

    /// Subscribes to a streamed record type.
    pub fn subscribe<R: Record>(&self) -> Result<Blocks<R>, RemoteError> {
        let (tx, rx) = std::sync::mpsc::sync_channel(SUBSCRIPTION_BLOCKS);
        let dropped = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
        let count = std::sync::Arc::clone(&dropped);
        let longest = wire::HEADER_BYTES + wire::MAX_RECORDS * std::mem::size_of::<R>();
        let sub = self
            .session
            .declare_subscriber(wire::key(&self.rig, R::STREAM))
            .callback(move |s: ZSample| {
                if s.payload().len() > longest || tx.try_send(s).is_err() {
                    count.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                }
            })
            .wait()
            .map_err(|e| ZenohError::Declare(e.to_string()))?;
        Ok(Blocks {
            _sub: sub,
            rx,
            dropped,
            gaps: BlockGaps::default(),
            malformed: 0,
            last: None,
            _session: self.session.clone(),
            _r: std::marker::PhantomData,
        })
    }

    /// The stream description (docs/bridge.md § Info).
    pub fn info(&self) -> Result<serde_json::Value, RemoteError> {
        let text = self.query(&wire::info_key(&self.rig), None, WRITE_TIMEOUT)?;
        serde_json::from_str(&text).map_err(|e| self.protocol(format!("info is not JSON: {e}")))
    }

    /// The newest status of every process, gathered for `wait` (status comes at the rig's
    /// `status_hz`, 10 Hz by default: a second holds every process's).
    pub fn status_board(&self, wait: Duration) -> Result<StatusBoard, RemoteError> {
        let mut sub = self.subscribe::<Status>()?;
        let mut board = StatusBoard::default();
        let end = Instant::now() + wait;
        while let Some(v) = sub.next(end.saturating_duration_since(Instant::now())) {
            for s in v {
                board.offer(s);
            }
        }
        Ok(board)
    }

    /// Sends `record` signed by `user` (from `creds`; the first user when `None`) to the
    /// bridge's write key of its stream; the bridge's acceptance.
    pub fn write<R: Record>(
        &self,
        record: &R,
        creds: &Credentials,
        user: Option<&str>,
    ) -> Result<Taken, RemoteError> {
        let (u, secret) = match user {
            Some(u) => creds.user(u),
            None => creds.first(),
        }
        .ok_or_else(|| {
            self.protocol(format!(
                "no user '{}' in the credentials",
                user.unwrap_or("?")
            ))
        })?;
        let bytes = auth::sign(
            u,
            secret,
            R::STREAM as u16,
            wall_ns(),
            wire::record_bytes(record),
        );
        let key = wire::write_key(&self.rig, R::STREAM);
        let text = self.query(&key, Some(bytes), WRITE_TIMEOUT)?;
        let v: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| self.protocol(format!("answer is not JSON: {e}")))?;
        if v["ok"].as_bool() == Some(true) {
            Ok(Taken {
                t_ns: v["t_ns"].as_u64().unwrap_or(0),
                message: v["message"].as_str().unwrap_or("").to_string(),
            })
        } else {
            Err(RemoteError::Refused {
                endpoint: self.endpoint.clone(),
                reason: v["error"].as_str().unwrap_or("no reason").to_string(),
            })
        }
    }

    /// A file of the rig's designer state directory, by its name (what a designer reply
    /// names: `frd-….csv`, `set-v….toml`).
    pub fn fetch_file(&self, name: &str) -> Result<Vec<u8>, RemoteError> {
        let b = self.query_bytes(
            &wire::file_key(&self.rig),
            Some(name.as_bytes().to_vec()),
            WRITE_TIMEOUT,
            MAX_FILE_BYTES,
        )?;
        Ok(b)
    }

    /// One query and its first reply's text.
    fn query(
        &self,
        key: &str,
        payload: Option<Vec<u8>>,
        timeout: Duration,
    ) -> Result<String, RemoteError> {
        let b = self.query_bytes(key, payload, timeout, 64 * 1024)?;
        String::from_utf8(b).map_err(|_| self.protocol("answer is not UTF-8".into()))
    }

    /// One query and its first reply's bytes (at most `max`).
    fn query_bytes(
        &self,
        key: &str,
        payload: Option<Vec<u8>>,
        timeout: Duration,
        max: usize,
    ) -> Result<Vec<u8>, RemoteError> {
        let d = |e: zenoh::Error| ZenohError::Declare(e.to_string());
        let get = self.session.get(key).timeout(timeout);
        let replies = match payload {
            Some(p) => get.payload(p).wait().map_err(d)?,
            None => get.wait().map_err(d)?,
        };
        let no_answer = || RemoteError::NoAnswer {
            rig: self.rig.clone(),
            endpoint: self.endpoint.clone(),
            secs: timeout.as_secs_f64(),
        };
        let reply = replies
            .recv_timeout(timeout + Duration::from_millis(500))
            .ok()
            .flatten()
            .ok_or_else(no_answer)?;
        let sample = reply.result().map_err(|e| {
            let why = e
                .payload()
                .try_to_string()
                .map(|s| s.into_owned())
                .unwrap_or_default();
            RemoteError::Refused {
                endpoint: self.endpoint.clone(),
                reason: why.chars().take(300).collect(),
            }
        })?;
        let b = sample.payload().to_bytes();
        if b.len() > max {
            return Err(self.protocol(format!("an answer of {} bytes (at most {max})", b.len())));
        }
        Ok(b.into_owned())
    }

    fn protocol(&self, message: String) -> RemoteError {
        RemoteError::Protocol {
            endpoint: self.endpoint.clone(),
            message,
        }
    }
}

/// The designer of a rig behind its bridge: requests signed, replies from the bridge's
/// `designer_replies` stream.
pub struct RemoteDesigner {
    rig: RemoteRig,
    replies: Blocks<crate::ipc::DesignerReply>,
    creds: Credentials,
    user: Option<String>,
}

impl RemoteDesigner {
    /// A designer link over `rig`, signing with `creds` (`user`, or its first).
    pub fn new(
        rig: RemoteRig,
        creds: Credentials,
        user: Option<String>,
    ) -> Result<Self, RemoteError> {
        let replies = rig.subscribe()?;
        Ok(RemoteDesigner {
            rig,
            replies,
            creds,
            user,
        })
    }
}

impl crate::runtime::process::designer::client::DesignerLink for RemoteDesigner {
    fn send(&mut self, r: &crate::ipc::DesignerRequest) -> Result<(), ClientError> {
        self.rig
            .write(r, &self.creds, self.user.as_deref())
            .map(|_| ())
            .map_err(|e| ClientError::Request(e.to_string()))
    }

    fn poll(&mut self, each: &mut dyn FnMut(&crate::ipc::DesignerReply)) {
        while let Some(v) = self.replies.next(Duration::ZERO) {
            v.iter().for_each(&mut *each);
        }
    }

    fn given_up(&mut self) -> Option<String> {
        let board = self.rig.status_board(Duration::from_millis(300)).ok()?;
        let st = board.get(Status::SUPERVISOR)?;
        let gone = st.flags & Status::GAVE_UP != 0 && st.message().contains("modalrt-designer");
        gone.then(|| st.message())
    }
}

use crate::runtime::process::designer::client::ClientError;

/// Publishes `set` on a rig behind its bridge, signed with `creds`, and waits up to `timeout`
/// for the loop's verdict on the rig's status (as [`crate::runtime::ParamsClient::publish`]).
pub fn publish_params(
    rig: &RemoteRig,
    set: &crate::control::params::ParamSet,
    activate_at: u64,
    creds: &Credentials,
    user: Option<&str>,
    timeout: Duration,
) -> Result<crate::runtime::shared::params_client::Accepted, PublishError> {
    use crate::runtime::shared::params_client::answer;
    let msg = crate::ipc::ParamsMsg::from_params(set, activate_at)?;
    let mut status = rig.subscribe::<Status>().map_err(remote)?;
    let taken = rig.write(&msg, creds, user).map_err(remote)?;
    let end = Instant::now() + timeout;
    while Instant::now() < end {
        let Some(v) = status.next(end.saturating_duration_since(Instant::now())) else {
            break;
        };
        let now = |s: &Status| answer(s, taken.t_ns, set.version, activate_at > 0);
        if let Some(a) = v.iter().find_map(now) {
            return a;
        }
    }
    Err(PublishError::Timeout {
        rig: rig.rig.clone(),
        secs: timeout.as_secs_f64(),
    })
}

use crate::runtime::PublishError;

fn remote(e: RemoteError) -> PublishError {
    PublishError::Send(e.to_string())
}

/// The logger's feed from a rig behind its bridge: samples, commands, parameter sets and
/// status as they come in blocks (lost blocks become seq gaps the logger writes as records).
pub struct RemoteFeed {
    /// Set: no more samples are taken (their commands, a block behind, still are) — how a
    /// remote logger ends without rows whose command was still on its way.
    pub draining: std::sync::Arc<std::sync::atomic::AtomicBool>,
    /// The seq of the first command received: the log starts there (samples before it had
    /// their commands sent before this feed's subscription took effect); none yet: samples
    /// wait in their queue.
    start: Option<u64>,
    samples: Blocks<crate::ipc::Sample>,
    commands: Blocks<crate::ipc::Command>,
    params: Blocks<crate::ipc::ParamsMsg>,
    status: Blocks<Status>,
}

/// Blocks one feed call takes of a stream at most (20 000 samples at 100 per block).
const FEED_BLOCKS: usize = 200;

impl RemoteFeed {
    /// Subscribes to the four streams of `rig`.
    pub fn new(rig: &RemoteRig) -> Result<RemoteFeed, RemoteError> {
        Ok(RemoteFeed {
            draining: Default::default(),
            start: None,
            samples: rig.subscribe()?,
            commands: rig.subscribe()?,
            params: rig.subscribe()?,
            status: rig.subscribe()?,
        })
    }

    /// Blocks lost on the network so far (samples, commands).
    pub fn lost_blocks(&self) -> (u64, u64) {
        (
            self.samples.gaps.lost_blocks,
            self.commands.gaps.lost_blocks,
        )
    }
}

fn drain<R: Record>(b: &mut Blocks<R>, out: &mut Vec<R>, blocks: usize) {
    for _ in 0..blocks {
        match b.next(Duration::ZERO) {
            Some(v) => out.extend(v),
            None => return,
        }
    }
}

impl crate::runtime::process::logger::Feed for RemoteFeed {
    fn samples(&mut self, out: &mut Vec<crate::ipc::Sample>) {
        let Some(start) = self.start else {
            return;
        };
        if !self.draining.load(std::sync::atomic::Ordering::Relaxed) {
            let from = out.len();
            drain(&mut self.samples, out, FEED_BLOCKS);
            let mut kept = from;
            for i in from..out.len() {
                if out[i].seq >= start {
                    out[kept] = out[i];
                    kept += 1;
                }
            }
            out.truncate(kept);
        }
    }
    fn commands(&mut self, out: &mut Vec<crate::ipc::Command>) {
        let from = out.len();
        drain(&mut self.commands, out, FEED_BLOCKS);
        if self.start.is_none() {
            self.start = out.get(from).map(|c| c.seq);
        }
    }
    fn params(&mut self, out: &mut Vec<crate::ipc::ParamsMsg>) {
        drain(&mut self.params, out, 16);
    }
    fn status(&mut self, out: &mut Vec<Status>) {
        drain(&mut self.status, out, 256);
    }
}
