//! The transport floor: the bare iceoryx2 round trip with modalrt's payloads and service
//! settings — a [`Sample`] out, the [`Command`] answering it back — between two processes that
//! busy-poll, with no work on either side. `modalrt latency floor` prints it,
//! `modalrt latency report --with-floor` puts it beside a run's budget, `bench-pingpong` and
//! `bench-budget` use it. The peer ([`pong`]) is this program started again.

use crate::ipc::{Command, Endpoints, IpcError, Sample};
use crate::rt::latency::{RunSummary, Stage};
use crate::rt::now_ns;
use iceoryx2::port::update_connections::UpdateConnections;
use std::process::Child;
use std::time::Duration;

/// The process name of the floor's summary (`floor_summary.json`).
pub const PROCESS: &str = "floor";
/// Its one stage.
pub const STAGE: &str = "bare_round_trip";
/// Round trips before the measured ones (caches, page faults, the peer's first wake-ups).
const WARM_UP: u64 = 1_000;
/// A round trip not back after this is lost.
const LOST_AFTER_NS: u64 = 10_000_000;
/// The peer must answer its first sample within this.
const CONNECT_NS: u64 = 10_000_000_000;
/// The seq that tells the peer to exit.
const QUIT: u64 = u64::MAX;
/// More lost round trips than this: the peer is gone or not answering (a measurement, not a
/// wait of 10 ms per round trip left).
const MAX_LOST: u64 = 100;
/// The peer exits when nothing arrived for this long (the measuring side was killed).
const PEER_IDLE_NS: u64 = 2_000_000_000;

/// Why the floor could not be measured.
#[derive(Debug, thiserror::Error)]
pub enum PingError {
    /// An endpoint could not be set up.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// The peer process could not be started.
    #[error("cannot start the round-trip peer: {0}")]
    Spawn(std::io::Error),
    /// The peer never answered.
    #[error("the round-trip peer did not answer within {} s", CONNECT_NS / 1_000_000_000)]
    NoAnswer,
    /// Publishing failed.
    #[error("sending: {0}")]
    Send(String),
    /// The peer stopped answering.
    #[error("the round-trip peer stopped answering ({0} round trips lost)")]
    Lost(u64),
}

/// What a measurement gave.
#[derive(Debug, Clone)]
pub struct Floor {
    /// Round trips measured (lost ones included).
    pub round_trips: u64,
    /// Round trips not back within 10 ms.
    pub lost: u64,
    /// Their histogram.
    pub rtt: Stage,
}

impl Floor {
    /// As a latency summary (`floor_summary.json`): the round trips as cycles, the lost ones
    /// as misses.
    pub fn summary(&self) -> RunSummary {
        RunSummary {
            process: PROCESS.into(),
            cycles: self.round_trips,
            misses: self.lost,
            watchdog_trips: 0,
            stages: vec![(STAGE.into(), self.rtt.summary())],
        }
    }
}

/// Measures `round_trips` round trips on a rig name of its own against the peer `spawn`
/// starts (given that rig name; it must run [`pong`]). The peer is told to quit, and killed if
/// it has not after 2 s.
pub fn ping(
    round_trips: u64,
    spawn: impl FnOnce(&str) -> std::io::Result<Child>,
) -> Result<Floor, PingError> {
    let rig = format!("floor{}", std::process::id());
    let ep = Endpoints::new(&rig, "modalrt-ping")?;
    let publ = Endpoints::publisher(&ep.samples()?)?;
    let sub = Endpoints::subscriber(&ep.commands()?, 64)?;
    let mut child = spawn(&rig).map_err(PingError::Spawn)?;
    let result = connect(&publ, &sub, &mut child).and_then(|()| {
        let mut rtt = Stage::new(STAGE);
        let mut lost = 0;
        for k in 0..WARM_UP + round_trips {
            match round_trip(&publ, &sub, k)? {
                Some(ns) if k >= WARM_UP => rtt.record(ns),
                None if k >= WARM_UP => lost += 1,
                _ => {}
            }
            if lost > MAX_LOST {
                return Err(PingError::Lost(lost));
            }
        }
        Ok(Floor {
            round_trips,
            lost,
            rtt,
        })
    });
    let _ = send(&publ, QUIT);
    reap(&mut child);
    result
}

type Pub<T> = iceoryx2::port::publisher::Publisher<iceoryx2::prelude::ipc::Service, T, ()>;
type Sub<T> = iceoryx2::port::subscriber::Subscriber<iceoryx2::prelude::ipc::Service, T, ()>;

fn send(publ: &Pub<Sample>, seq: u64) -> Result<(), PingError> {
    publ.send_copy(Sample {
        seq,
        t_sample_ns: now_ns(),
        ..Sample::zeroed()
    })
    .map(|_| ())
    .map_err(|e| PingError::Send(format!("{e:?}")))
}

/// Sends seq 0 every millisecond until the peer answers (or has exited, or 10 s passed).
fn connect(publ: &Pub<Sample>, sub: &Sub<Command>, child: &mut Child) -> Result<(), PingError> {
    let end = now_ns() + CONNECT_NS;
    while now_ns() < end {
        let _ = publ.update_connections();
        send(publ, 0)?;
        std::thread::sleep(Duration::from_millis(1));
        while let Ok(Some(c)) = sub.receive() {
            if c.seq == 0 {
                while let Ok(Some(_)) = sub.receive() {}
                return Ok(());
            }
        }
        if matches!(child.try_wait(), Ok(Some(_))) {
            break;
        }
    }
    Err(PingError::NoAnswer)
}

/// One round trip of seq `k` [ns], or `None` if lost.
#[inline]
fn round_trip(publ: &Pub<Sample>, sub: &Sub<Command>, k: u64) -> Result<Option<u64>, PingError> {
    let t0 = now_ns();
    send(publ, k)?;
    loop {
        if let Ok(Some(c)) = sub.receive()
            && c.seq == k
        {
            return Ok(Some(now_ns() - t0));
        }
        if now_ns() - t0 > LOST_AFTER_NS {
            return Ok(None);
        }
        std::hint::spin_loop();
    }
}

fn reap(child: &mut Child) {
    let end = now_ns() + 2_000_000_000;
    while now_ns() < end {
        if !matches!(child.try_wait(), Ok(None)) {
            return;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let _ = child.kill();
    let _ = child.wait();
}

/// The peer: answers every sample on `rig` with a command of the same seq, busy-polling, until
/// told to quit, `stopping()`, `limit` has passed, or nothing arrived for 2 s (10 s before the
/// first sample). Returns the samples answered.
pub fn pong(rig: &str, limit: Duration, stopping: &dyn Fn() -> bool) -> Result<u64, PingError> {
    let ep = Endpoints::new(rig, "modalrt-pong")?;
    let sub = Endpoints::subscriber(&ep.samples()?, 64)?;
    let publ = Endpoints::publisher(&ep.commands()?)?;
    let start = now_ns();
    let end = start.saturating_add(limit.as_nanos().min(u64::MAX as u128) as u64);
    let mut last = start + CONNECT_NS - PEER_IDLE_NS; // the first sample may take 10 s
    let mut answered = 0u64;
    let mut idle = 0u32;
    loop {
        match sub.receive() {
            Ok(Some(s)) if s.seq == QUIT => return Ok(answered),
            Ok(Some(s)) => {
                let t = now_ns();
                let c = Command {
                    seq: s.seq,
                    t_rx_ns: t,
                    t_tx_ns: t,
                    ..Command::zeroed()
                };
                publ.send_copy(c)
                    .map_err(|e| PingError::Send(format!("{e:?}")))?;
                answered += 1;
                idle = 0;
                last = t;
            }
            _ => {
                idle = idle.wrapping_add(1);
                if idle.is_multiple_of(65_536) {
                    let now = now_ns();
                    if stopping() || now > end || now.saturating_sub(last) > PEER_IDLE_NS {
                        return Ok(answered);
                    }
                }
                std::hint::spin_loop();
            }
        }
    }
}
