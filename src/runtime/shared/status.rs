//! Status out and in: [`StatusPublisher`] sends a process's [`Status`] at the rig's
//! `status_hz`; [`StatusBoard`] keeps the newest status per source (the aggregation behind
//! `modalrt status`, `params publish` and the supervisor); [`StatusReader`] feeds a board from
//! `…/status`.

use crate::ipc::{Endpoints, IpcError, Status};
use crate::rt::now_ns;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ipc;
use std::time::Duration;

/// A process's status sender, paced at `hz`.
pub struct StatusPublisher {
    _ep: Endpoints,
    publisher: Publisher<ipc::Service, Status, ()>,
    seq: u64,
    period_ns: u64,
    next_ns: u64,
}

impl StatusPublisher {
    /// A publisher on `modalrt/<rig>/status` from its own node `node_name`.
    pub fn new(rig: &str, node_name: &str, hz: f64) -> Result<Self, IpcError> {
        let ep = Endpoints::new(rig, node_name)?;
        let publisher = Endpoints::publisher(&ep.status()?)?;
        Ok(StatusPublisher {
            _ep: ep,
            publisher,
            seq: 0,
            period_ns: (1e9 / hz.max(1e-3)) as u64,
            next_ns: 0,
        })
    }

    /// Whether the next status is due.
    pub fn due(&self) -> bool {
        now_ns() >= self.next_ns
    }

    /// Makes the next status due now (an event worth telling at once).
    pub fn hurry(&mut self) {
        self.next_ns = 0;
    }

    /// Time until the next status is due.
    pub fn until_due(&self) -> Duration {
        Duration::from_nanos(self.next_ns.saturating_sub(now_ns()))
    }

    /// Stamps (`seq`, `t_ns`) and sends `st`; the next one is due a period later.
    pub fn publish(&mut self, mut st: Status) {
        st.seq = self.seq;
        st.t_ns = now_ns();
        let _ = self.publisher.send_copy(st);
        self.seq += 1;
        self.next_ns = st.t_ns + self.period_ns;
    }
}

/// The newest status of every source.
#[derive(Debug, Clone, Default)]
pub struct StatusBoard {
    latest: Vec<Status>,
}

impl StatusBoard {
    /// Takes `s` if it is newer (CLOCK_MONOTONIC) than what the board holds for its source —
    /// so a restarted process, whose `seq` starts again at 0, replaces its predecessor. Returns
    /// whether it was taken.
    pub fn offer(&mut self, s: Status) -> bool {
        match self.latest.iter_mut().find(|x| x.source == s.source) {
            Some(x) if s.t_ns >= x.t_ns => {
                *x = s;
                true
            }
            Some(_) => false,
            None => {
                self.latest.push(s);
                self.latest.sort_by_key(|x| x.source);
                true
            }
        }
    }

    /// The newest status of `source`.
    pub fn get(&self, source: u32) -> Option<&Status> {
        self.latest.iter().find(|x| x.source == source)
    }

    /// Every source's newest status, by source id.
    pub fn all(&self) -> &[Status] {
        &self.latest
    }
}

/// A subscriber on `…/status` feeding a [`StatusBoard`].
pub struct StatusReader {
    _ep: Endpoints,
    sub: Subscriber<ipc::Service, Status, ()>,
    /// What has been read.
    pub board: StatusBoard,
}

impl StatusReader {
    /// Subscribes to `modalrt/<rig>/status` from a node called `node_name`.
    pub fn new(rig: &str, node_name: &str) -> Result<Self, IpcError> {
        let ep = Endpoints::new(rig, node_name)?;
        let sub = Endpoints::subscriber(&ep.status()?, 64)?;
        Ok(StatusReader {
            _ep: ep,
            sub,
            board: StatusBoard::default(),
        })
    }

    /// Reads everything queued; calls `each` on every status received (taken or not).
    pub fn poll(&mut self, mut each: impl FnMut(&Status)) -> Result<(), IpcError> {
        loop {
            match self.sub.receive() {
                Ok(Some(s)) => {
                    each(&s);
                    self.board.offer(*s);
                }
                Ok(None) => return Ok(()),
                Err(e) => {
                    return Err(IpcError::Iceoryx {
                        what: "receive",
                        name: "status".into(),
                        message: format!("{e:?}"),
                    });
                }
            }
        }
    }

    /// Reads for `wait` and returns the board.
    pub fn collect(rig: &str, node_name: &str, wait: Duration) -> Result<StatusBoard, IpcError> {
        let mut r = Self::new(rig, node_name)?;
        let end = now_ns() + wait.as_nanos() as u64;
        while now_ns() < end {
            r.poll(|_| {})?;
            std::thread::sleep(Duration::from_millis(10));
        }
        Ok(r.board)
    }
}

/// The name of a status source id.
pub fn source_name(s: u32) -> &'static str {
    match s {
        Status::IO => "io",
        Status::LOOP => "loop",
        Status::LOGGER => "logger",
        Status::DESIGNER => "designer",
        Status::SUPERVISOR => "up",
        Status::BRIDGE => "bridge",
        _ => "?",
    }
}

/// The first line of a process's status, with the columns that mean something for it.
fn headline(s: &Status) -> String {
    let pct = |a: u64, b: u64| 100.0 * a as f64 / b.max(1) as f64;
    let on = |bit: u32, t: &str| {
        if s.flags & bit != 0 {
            t.to_string()
        } else {
            String::new()
        }
    };
    match s.source {
        Status::IO => format!(
            "io       samples {:>10}  deadline misses {:>8} ({:.2} %)  watchdog trips {:>4}{}  last seq {:>10}  applied version {}{}",
            s.cycles,
            s.misses,
            pct(s.misses, s.cycles),
            s.restarts,
            on(Status::WATCHDOG, " (ON)"),
            s.last_seq,
            s.active_version,
            on(Status::LOCKSTEP, "  lockstep")
        ),
        Status::LOOP => {
            let mut t = format!(
                "loop     commands {:>9}  sample gaps {:>6}  active version {}",
                s.cycles, s.gaps, s.active_version
            );
            if s.last_seen_version > s.active_version {
                t += &format!("  (seen {})", s.last_seen_version);
            }
            if s.rejected_version > 0 {
                t += &format!("  last rejected {}", s.rejected_version);
            }
            t
        }
        Status::LOGGER => format!(
            "logger   rows {:>13}  gap records {:>4} ({} samples)  last seq {:>10}",
            s.cycles, s.misses, s.gaps, s.last_seq
        ),
        Status::DESIGNER => format!("designer last version {}", s.active_version),
        Status::BRIDGE => format!(
            "bridge   samples {:>10}  missed {:>6}  last seq {:>10}  writes refused {}",
            s.cycles, s.gaps, s.last_seq, s.misses
        ),
        Status::SUPERVISOR => format!(
            "up       processes running {}  restarts {}{}",
            s.cycles,
            s.restarts,
            on(Status::GAVE_UP, "  (gave up on one: below)")
        ),
        _ => format!("source {}", s.source),
    }
}

/// The whole rig in one line (what `modalrt up` shows once a second on a terminal).
pub fn one_line(board: &StatusBoard) -> String {
    let mut parts = Vec::new();
    if let Some(s) = board.get(Status::IO) {
        parts.push(format!(
            "io {} samples, {} misses ({:.2} %), {} trips",
            s.cycles,
            s.misses,
            100.0 * s.misses as f64 / s.cycles.max(1) as f64,
            s.restarts
        ));
    }
    if let Some(s) = board.get(Status::LOOP) {
        parts.push(format!("loop version {}", s.active_version));
    }
    if let Some(s) = board.get(Status::LOGGER) {
        parts.push(format!("logger {} rows, {} in gaps", s.cycles, s.gaps));
    }
    if let Some(s) = board.get(Status::DESIGNER) {
        parts.push(format!("designer: {}", s.message()));
    }
    if let Some(s) = board.get(Status::SUPERVISOR) {
        parts.push(format!("{} restarts", s.restarts));
    }
    if parts.is_empty() {
        "starting".into()
    } else {
        parts.join(" · ")
    }
}

/// A status as text: the headline, the latency stages, the link's counters, the message.
pub fn render(s: &Status) -> String {
    let mut out = headline(s);
    for (n, x) in s
        .stage_names()
        .iter()
        .zip(&s.stages)
        .filter(|(_, x)| x.count > 0)
    {
        let us = |v: u64| v as f64 / 1e3;
        out += &format!(
            "\n         {n:<16} n {:>9}  p50 {:>8.2} µs  p99 {:>8.2} µs  p99.9 {:>8.2} µs  max {:>9.2} µs",
            x.count,
            us(x.p50_ns),
            us(x.p99_ns),
            us(x.p999_ns),
            us(x.max_ns)
        );
    }
    let l = &s.link;
    if l.sessions > 0 || l.failed_attempts > 0 {
        out += &format!(
            "\n         link: {} sessions, {} frames, {} lost, {} skipped for outages, {} stale, {} duplicate, {} malformed ({} CRC), {} of another session, {} from another address, {} seq jumps; {} late at the box, {} box faults, {} failed attempts in a row",
            l.sessions,
            l.accepted,
            l.lost,
            l.outage,
            l.stale,
            l.duplicate,
            l.malformed,
            l.bad_crc,
            l.wrong_session,
            l.foreign,
            l.jumped,
            l.late_at_box,
            l.faults,
            l.failed_attempts
        );
    }
    let m = s.message();
    if !m.is_empty() {
        out += &format!("\n         {m}");
    }
    out
}

/// A status as JSON (what `modalrt status --json` prints per process).
pub fn status_json(s: &Status) -> serde_json::Value {
    let stages: serde_json::Map<String, serde_json::Value> = s
        .stage_names()
        .into_iter()
        .zip(&s.stages)
        .map(|(n, x)| {
            let v = serde_json::json!({"count": x.count, "p50_ns": x.p50_ns, "p99_ns": x.p99_ns,
                "p999_ns": x.p999_ns, "max_ns": x.max_ns});
            (n, v)
        })
        .collect();
    serde_json::json!({
        "source": source_name(s.source), "cycles": s.cycles, "misses": s.misses,
        "last_seq": s.last_seq, "active_version": s.active_version,
        "last_seen_version": s.last_seen_version, "rejected_version": s.rejected_version,
        "gaps": s.gaps, "restarts": s.restarts,
        "watchdog": s.flags & Status::WATCHDOG != 0, "lockstep": s.flags & Status::LOCKSTEP != 0,
        "message": s.message(), "stages": stages,
        "link": (s.link.sessions > 0 || s.link.failed_attempts > 0).then(|| serde_json::json!({
            "sessions": s.link.sessions, "accepted": s.link.accepted, "lost": s.link.lost,
            "outage": s.link.outage, "stale": s.link.stale, "duplicate": s.link.duplicate,
            "malformed": s.link.malformed, "bad_crc": s.link.bad_crc,
            "wrong_session": s.link.wrong_session, "foreign": s.link.foreign,
            "jumped": s.link.jumped, "faults": s.link.faults,
            "last_fault_code": s.link.last_fault_code, "last_fault_seq": s.link.last_fault_seq,
            "late_at_box": s.link.late_at_box, "failed_attempts": s.link.failed_attempts,
        })),
    })
}

#[cfg(test)]
mod render_tests {
    use super::*;

    #[test]
    fn each_process_shows_what_it_counts() {
        let mut io = Status::new(Status::IO);
        (io.cycles, io.misses, io.restarts) = (1_998_199, 843_258, 502);
        let t = render(&io);
        assert!(
            t.contains("deadline misses   843258 (42.20 %)  watchdog trips  502"),
            "{t}"
        );
        assert!(
            !t.contains("restarts"),
            "io counts trips, not restarts: {t}"
        );
        let mut lp = Status::new(Status::LOOP);
        lp.active_version = 3;
        let t = render(&lp);
        assert!(
            t.contains("active version 3") && !t.contains("rejected"),
            "{t}"
        );
        lp.rejected_version = 4;
        assert!(render(&lp).contains("last rejected 4"));
        let lg = Status::new(Status::LOGGER);
        assert!(
            !render(&lg).contains("version"),
            "the logger runs no parameters"
        );
        let d = Status::new(Status::DESIGNER);
        assert!(!render(&d).contains("cycles") && !render(&d).contains("misses"));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn st(source: u32, seq: u64, t: u64) -> Status {
        let mut s = Status::new(source);
        s.seq = seq;
        s.t_ns = t;
        s
    }

    #[test]
    fn newest_per_source_wins_and_a_restarted_process_replaces_its_predecessor() {
        let mut b = StatusBoard::default();
        assert!(b.offer(st(Status::LOOP, 5, 100)));
        assert!(b.offer(st(Status::IO, 1, 50)));
        assert!(!b.offer(st(Status::LOOP, 6, 90)), "older than held");
        assert_eq!(b.get(Status::LOOP).unwrap().seq, 5);
        // restarted loop: seq from 0, later clock
        assert!(b.offer(st(Status::LOOP, 0, 200)));
        assert_eq!(b.get(Status::LOOP).unwrap().seq, 0);
        let order: Vec<u32> = b.all().iter().map(|s| s.source).collect();
        assert_eq!(order, vec![Status::IO, Status::LOOP]);
        assert!(b.get(Status::LOGGER).is_none());
    }
}
