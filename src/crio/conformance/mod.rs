//! `modalrt crio conformance`: a box implementer's test of their box against
//! `docs/crio-protocol.md`, from the client side — the handshake and the `ACCEPT`'s fields,
//! the first frame, a closed loop (seq, `applied_ack`, rate), the newest-command rule,
//! malformed and foreign commands ignored, a second client turned away busy, the watchdog's
//! trip, latch and `START`, `STOP`, and the refusals of a wrong layout, rate and version, of
//! garbage and of a silent connection. Every command it sends drives the outputs at count 0.
//!
//! Each check says pass, fail (with what it saw) or skip (why); a check that needs a session
//! is skipped when the session could not be had.

mod probe;

pub use probe::Expected;
use probe::{Probe, ask};

use crate::crio::control::Control;
use crate::crio::frame::{SampleFrame, status};
use std::net::SocketAddr;
use std::time::{Duration, Instant};

/// A check's verdict.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// As the document says.
    Pass,
    /// Not as the document says.
    Fail,
    /// Not run (why in the detail).
    Skip,
}

/// One check and what it found.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Check {
    /// Short name (`handshake`, `watchdog`, …).
    pub name: &'static str,
    /// Verdict.
    pub outcome: Outcome,
    /// What was seen.
    pub detail: String,
}

/// Collects checks and reports each as it is made.
struct Report<'a> {
    checks: Vec<Check>,
    progress: &'a mut dyn FnMut(&Check),
}

impl Report<'_> {
    fn add(&mut self, name: &'static str, r: Result<String, String>) -> bool {
        let (outcome, detail) = match r {
            Ok(d) => (Outcome::Pass, d),
            Err(d) => (Outcome::Fail, d),
        };
        self.push(name, outcome, detail);
        outcome == Outcome::Pass
    }

    fn skip(&mut self, name: &'static str, why: &str) {
        self.push(name, Outcome::Skip, why.into());
    }

    fn push(&mut self, name: &'static str, outcome: Outcome, detail: String) {
        let c = Check {
            name,
            outcome,
            detail,
        };
        (self.progress)(&c);
        self.checks.push(c);
    }
}

/// The checks that need a live session, in order.
const SESSION_CHECKS: [&str; 7] = [
    "first-frame",
    "closed-loop",
    "newest-command",
    "bad-commands-ignored",
    "busy",
    "watchdog",
    "stop",
];

/// Runs every check against the box at `addr`; `progress` sees each as it is made.
pub fn run(addr: SocketAddr, exp: &Expected, progress: &mut dyn FnMut(&Check)) -> Vec<Check> {
    let mut r = Report {
        checks: Vec::new(),
        progress,
    };
    match handshake(addr, exp) {
        Ok((mut p, detail)) => {
            r.add("handshake", Ok(detail));
            session_checks(&mut p, addr, exp, &mut r);
        }
        Err(e) => {
            r.add("handshake", Err(e));
            for n in SESSION_CHECKS {
                r.skip(n, "no session");
            }
        }
    }
    r.add("silent-client", silent_client(addr, exp));
    r.add("garbage", garbage(addr));
    let mut wrong = exp.hello(9);
    wrong.layout_hash ^= 1;
    r.add("reject-layout", refused(addr, &wrong, 3));
    let mut wrong = exp.hello(9);
    wrong.rate_hz += 1;
    r.add("reject-rate", refused(addr, &wrong, 2));
    let mut wrong = exp.hello(9);
    wrong.protocol = 0;
    r.add("reject-version", refused(addr, &wrong, 1));
    r.checks
}

fn session_checks(p: &mut Probe, addr: SocketAddr, exp: &Expected, r: &mut Report<'_>) {
    let first = first_frame(p, exp);
    r.add(
        "first-frame",
        first.as_ref().map(|f| f.1.clone()).map_err(Clone::clone),
    );
    let Ok((f0, _)) = first else {
        for n in &SESSION_CHECKS[1..] {
            r.skip(n, "no first frame");
        }
        return;
    };
    let mut last = f0;
    for (name, check) in [
        ("closed-loop", closed_loop as Step),
        ("newest-command", newest_command),
        ("bad-commands-ignored", bad_commands),
    ] {
        match check(p, exp, last) {
            Ok((f, d)) => {
                r.add(name, Ok(d));
                last = f;
            }
            Err(e) => {
                r.add(name, Err(e));
                for n in SESSION_CHECKS.iter().skip_while(|n| **n != name).skip(1) {
                    r.skip(n, "the session is no longer in step");
                }
                return;
            }
        }
    }
    match busy(p, addr, exp, last) {
        Ok((f, d)) => {
            r.add("busy", Ok(d));
            last = f;
        }
        Err(e) => {
            r.add("busy", Err(e));
        }
    }
    let lockstep_wait = p.accept.late_after_ns as u64 * (p.accept.watchdog_consecutive as u64 + 2);
    if exp.lockstep && lockstep_wait > 10_000_000_000 {
        r.skip(
            "watchdog",
            &format!(
                "lockstep: K + 2 waits of late_after_ns take {:.0} s",
                lockstep_wait as f64 * 1e-9
            ),
        );
    } else if let Some(w) = watchdog(p, exp, last) {
        let good = w.is_ok();
        let f = w.as_ref().map(|(f, _)| *f).unwrap_or(last);
        r.add("watchdog", w.map(|x| x.1));
        if good {
            last = f;
        }
    }
    r.add("stop", stop(p, exp, last));
}

/// A check within the session: the last frame answered in, the last frame answered out.
type Step = fn(&mut Probe, &Expected, SampleFrame) -> Result<(SampleFrame, String), String>;

fn handshake(addr: SocketAddr, exp: &Expected) -> Result<(Probe, String), String> {
    let p = Probe::open(addr, exp)?;
    let a = &p.accept;
    let detail = format!(
        "session {:016x}, {} Hz, {} channels as the rig's map, watchdog K {} P {} ‰ W {} ramp {}, late after {} ns",
        a.session,
        a.rate_hz,
        a.channels.len(),
        a.watchdog_consecutive,
        a.watchdog_late_permille,
        a.watchdog_window,
        a.watchdog_ramp,
        a.late_after_ns
    );
    Ok((p, detail))
}

fn first_frame(p: &mut Probe, exp: &Expected) -> Result<(SampleFrame, String), String> {
    let Some(f) = p.frame(p.patience(exp.lockstep)) else {
        return Err(format!(
            "no valid sample frame within {:?} of START ({} malformed, {} of another session, {} from another address)",
            p.patience(exp.lockstep),
            p.rx.stats.malformed(),
            p.rx.stats.wrong_session,
            p.foreign
        ));
    };
    let lock = f.status & status::LOCKSTEP != 0;
    let problems: Vec<String> = [
        (f.seq != 0).then(|| format!("seq {} (a session starts at 0)", f.seq)),
        (f.applied_ack != u64::MAX)
            .then(|| format!("applied_ack {} (u64::MAX: none yet)", f.applied_ack)),
        (f.reply_ns != u32::MAX).then(|| format!("reply_ns {} (u32::MAX at seq 0)", f.reply_ns)),
        (f.status & !0x1F != 0).then(|| format!("undefined status bits {:#x}", f.status)),
        (lock != exp.lockstep).then(|| format!("lockstep bit {lock}, asked {}", exp.lockstep)),
        (p.rx.stats.malformed() > 0)
            .then(|| format!("{} malformed frames first", p.rx.stats.malformed())),
    ]
    .into_iter()
    .flatten()
    .collect();
    if !problems.is_empty() {
        return Err(problems.join("; "));
    }
    p.answer(&f);
    Ok((
        f,
        "seq 0, exact size and CRC, no command applied yet".into(),
    ))
}

/// Answers `n` frames after `last`; the frames seen.
fn serve(p: &mut Probe, exp: &Expected, n: u64) -> Result<Vec<SampleFrame>, String> {
    let mut seen = Vec::with_capacity(n.min(1 << 20) as usize);
    for _ in 0..n {
        let f = p
            .frame(p.patience(exp.lockstep))
            .ok_or_else(|| format!("the box fell silent after {} frames", seen.len()))?;
        p.answer(&f);
        seen.push(f);
    }
    Ok(seen)
}

fn closed_loop(
    p: &mut Probe,
    exp: &Expected,
    _: SampleFrame,
) -> Result<(SampleFrame, String), String> {
    let lost0 = p.rx.stats.lost;
    let frames = serve(p, exp, exp.samples)?;
    let n = frames.len() as u64;
    let lost = p.rx.stats.lost - lost0;
    let answered = frames
        .iter()
        .filter(|f| f.applied_ack.checked_add(1) == Some(f.seq))
        .count() as u64;
    let late = frames
        .iter()
        .filter(|f| f.reply_ns != u32::MAX && f.reply_ns > p.accept.late_after_ns)
        .count();
    let (a, b) = (frames[0], frames[frames.len() - 1]);
    let period =
        (b.box_time_ns.saturating_sub(a.box_time_ns)) as f64 / (b.seq - a.seq).max(1) as f64;
    let want = 1e9 / exp.rate_hz as f64;
    let detail = format!(
        "{n} frames, {lost} lost, {answered} applied the command answering the previous sample, {late} late by reply_ns, period {:.2} µs (rate {} Hz: {:.2} µs)",
        period * 1e-3,
        exp.rate_hz,
        want * 1e-3
    );
    let good = if exp.lockstep {
        lost == 0 && answered == n
    } else {
        lost * 100 <= n && answered * 100 >= n * 95 && (period / want - 1.0).abs() < 0.01
    };
    if good { Ok((b, detail)) } else { Err(detail) }
}

/// At sample k (fresh): A (ack k), then B (ack k − 1, a newer command seq); k + 1
/// unanswered. The box must apply A at k + 1 and hold it at k + 2. In real time a command
/// can miss the box's next tick on a loaded client, so up to five tries.
fn newest_command(
    p: &mut Probe,
    exp: &Expected,
    _: SampleFrame,
) -> Result<(SampleFrame, String), String> {
    let wait = p.patience(exp.lockstep);
    let mut tries = Vec::new();
    for _ in 0..if exp.lockstep { 1 } else { 5 } {
        let k = p.fresh(wait).ok_or("no frame")?;
        p.command(k.seq, |b| b.len());
        p.command(k.seq - 1, |b| b.len());
        let f1 = p.frame(wait).ok_or("no frame after the two commands")?;
        let f2 = p.frame(wait).ok_or("no frame after the unanswered one")?;
        p.answer(&f2);
        let d = format!(
            "applied_ack {} at sample {} and {} at {} (want {} both)",
            f1.applied_ack, f1.seq, f2.applied_ack, f2.seq, k.seq
        );
        if f1.applied_ack == k.seq && f2.applied_ack == k.seq {
            return Ok((f2, d));
        }
        tries.push(d);
    }
    Err(tries.join("; "))
}

/// At sample k (fresh): a command with a bad CRC, one of another session, one cut short,
/// one with a bad magic — and no valid one. The box must hold the command answering k − 1
/// (real time: up to five tries, as for the newest-command rule).
fn bad_commands(
    p: &mut Probe,
    exp: &Expected,
    _: SampleFrame,
) -> Result<(SampleFrame, String), String> {
    let wait = p.patience(exp.lockstep);
    let mut tries = Vec::new();
    for _ in 0..if exp.lockstep { 1 } else { 5 } {
        let k = p.fresh(wait).ok_or("no frame")?;
        let held = p.cmd.ack_seq; // the last command sent answered the queued frame before k
        send_bad_commands(p, k.seq);
        let f1 = p.frame(wait).ok_or("no frame after the bad commands")?;
        p.answer(&f1);
        let f2 = p.frame(wait).ok_or("no frame after a good command")?;
        p.answer(&f2);
        let d = format!(
            "applied_ack {} at sample {} (want {held}, held), then {} at {} (want {})",
            f1.applied_ack, f1.seq, f2.applied_ack, f2.seq, f1.seq
        );
        if f1.applied_ack == held && f2.applied_ack == f1.seq {
            return Ok((f2, d));
        }
        tries.push(d);
    }
    Err(tries.join("; "))
}

/// Four malformed or foreign commands answering `ack`.
fn send_bad_commands(p: &mut Probe, ack: u64) {
    p.command(ack, |b| {
        b[b.len() - 1] ^= 0xFF;
        b.len()
    });
    let session = p.cmd.session;
    p.cmd.session ^= 0x5A5A;
    p.command(ack, |b| b.len());
    p.cmd.session = session;
    p.command(ack, |b| b.len() - 4);
    p.command(ack, |b| {
        b[0] = b'X';
        b.len()
    });
}

/// A second client during the session gets `REJECT` code 4 within 3 s (the session served
/// meanwhile).
fn busy(
    p: &mut Probe,
    addr: SocketAddr,
    exp: &Expected,
    last: SampleFrame,
) -> Result<(SampleFrame, String), String> {
    use crate::crio::control::{ControlReader, Polled};
    let mut tcp = std::net::TcpStream::connect_timeout(&addr, Duration::from_secs(2))
        .map_err(|e| format!("second connection: {e}"))?;
    Control::Hello(exp.hello(9))
        .write(&mut tcp)
        .map_err(|e| e.to_string())?;
    tcp.set_nonblocking(true).map_err(|e| e.to_string())?;
    let mut reader = ControlReader::default();
    let end = Instant::now() + Duration::from_secs(3);
    let mut f = last;
    while Instant::now() < end {
        if let Some(g) = p.frame(Duration::from_millis(20)) {
            p.answer(&g);
            f = g;
        }
        match reader.poll(&mut &tcp) {
            Ok(Polled::Message(Control::Reject(4, why))) => {
                return Ok((f, format!("REJECT code 4: {why}")));
            }
            Ok(Polled::Message(m)) => return Err(format!("the second client got {}", m.name())),
            Ok(Polled::Closed) => {
                return Err("the second connection was closed without REJECT".into());
            }
            Ok(Polled::Pending) => {}
            Err(e) => return Err(format!("second connection: {e}")),
        }
    }
    Err("no REJECT (busy) for a second client within 3 s".into())
}

/// Stop answering: status bit 2 within K + 2 ticks and a `FAULT`; commands while latched do
/// not reach the outputs; `START` clears the latch within 2048 ticks, the seq going on.
/// None: the box fell silent before it could be judged (reported by `stop`).
fn watchdog(
    p: &mut Probe,
    exp: &Expected,
    last: SampleFrame,
) -> Option<Result<(SampleFrame, String), String>> {
    let wait = p.patience(exp.lockstep);
    let k_allowed = p.accept.watchdog_consecutive as u64 + 2;
    let last = p.fresh(wait).unwrap_or(last); // in step, then silent from here
    let stopped_at = last.seq;
    let mut trip = None;
    for _ in 0..k_allowed + 1 {
        let Some(f) = p.frame(wait) else { break };
        if f.status & status::WATCHDOG != 0 {
            trip = Some(f);
            break;
        }
    }
    let Some(t) = trip else {
        return Some(Err(format!(
            "no frame with status bit 2 within {k_allowed} ticks of the last command (K = {})",
            p.accept.watchdog_consecutive
        )));
    };
    let frozen = t.applied_ack;
    let mut latched_ok = true;
    for _ in 0..50 {
        let f = p.frame(wait)?;
        p.answer(&f);
        latched_ok &= f.applied_ack == frozen && f.status & status::WATCHDOG != 0;
    }
    let end = Instant::now() + Duration::from_secs(1);
    while p.faults.is_empty() && Instant::now() < end {
        p.control();
        std::thread::sleep(Duration::from_millis(5));
    }
    let fault = p.faults.first().copied();
    if p.send(Control::Start(p.cmd.session, exp.lockstep)).is_err() {
        return Some(Err("cannot send START".into()));
    }
    let mut cleared = None;
    for _ in 0..2048 {
        let f = p.frame(wait)?;
        p.answer(&f);
        if f.status & status::WATCHDOG == 0 {
            cleared = Some(f);
            break;
        }
    }
    Some(judge_watchdog(
        stopped_at, t, fault, latched_ok, cleared, p, exp,
    ))
}

fn judge_watchdog(
    stopped_at: u64,
    t: SampleFrame,
    fault: Option<(u16, u64)>,
    latched_ok: bool,
    cleared: Option<SampleFrame>,
    p: &mut Probe,
    exp: &Expected,
) -> Result<(SampleFrame, String), String> {
    let mut problems = Vec::new();
    match fault {
        Some((1 | 2, seq)) if seq == t.seq => {}
        Some((code, seq)) => problems.push(format!(
            "FAULT code {code} at seq {seq} (want 1 or 2 at {})",
            t.seq
        )),
        None => problems.push("no FAULT within 1 s".into()),
    }
    if !latched_ok {
        problems.push(
            "a command reached the outputs while latched (applied_ack moved or bit 2 cleared)"
                .into(),
        );
    }
    let Some(c) = cleared else {
        problems.push("START did not clear status bit 2 within 2048 ticks".into());
        return Err(problems.join("; "));
    };
    let after = p
        .frame(p.patience(exp.lockstep))
        .ok_or("silent after START")?;
    p.answer(&after);
    if c.seq <= t.seq {
        problems.push(format!(
            "seq went from {} back to {} after START (it continues)",
            t.seq, c.seq
        ));
    }
    let d = format!(
        "tripped at sample {} ({} after the last command), FAULT {:?}, latched with applied_ack {}, cleared by START at {}",
        t.seq,
        t.seq - stopped_at,
        fault,
        t.applied_ack,
        c.seq
    );
    if problems.is_empty() {
        Ok((after, d))
    } else {
        Err(format!("{}: {d}", problems.join("; ")))
    }
}

/// `STOP`: the frames end within the ramp plus the box's 1024-tick look (and some slack), and
/// the box closes the control connection within 2 s of the last.
fn stop(p: &mut Probe, exp: &Expected, _: SampleFrame) -> Result<String, String> {
    p.send(Control::Stop(p.cmd.session))
        .map_err(|e| format!("STOP: {e}"))?;
    let bound = p.accept.watchdog_ramp as u64 + 2048;
    let mut n = 0u64;
    while let Some(f) = p.frame(Duration::from_millis(if exp.lockstep { 1500 } else { 500 })) {
        p.answer(&f); // lockstep: the box ticks only when answered
        n += 1;
        if n > bound {
            return Err(format!("more than {bound} frames after STOP"));
        }
    }
    let end = Instant::now() + Duration::from_secs(2);
    while !p.closed && Instant::now() < end {
        p.control();
        std::thread::sleep(Duration::from_millis(10));
    }
    if !p.closed {
        return Err(format!(
            "{n} frames after STOP, but the control connection stayed open"
        ));
    }
    Ok(format!(
        "{n} frames after STOP, then the box closed the connection"
    ))
}

/// A connection that never sends anything must not keep the box from the next client.
fn silent_client(addr: SocketAddr, exp: &Expected) -> Result<String, String> {
    let idle = std::net::TcpStream::connect_timeout(&addr, Duration::from_secs(2))
        .map_err(|e| format!("cannot connect: {e}"))?;
    std::thread::sleep(Duration::from_millis(100));
    let t0 = Instant::now();
    let (_, m) = ask(addr, &exp.hello(9), Duration::from_secs(6))
        .map_err(|e| format!("with a silent connection open: {e}"))?;
    drop(idle);
    match m {
        Control::Accept(_) => Ok(format!(
            "the next client was answered after {:.1} s",
            t0.elapsed().as_secs_f64()
        )),
        other => Err(format!("the next client got {}", other.name())),
    }
}

/// Bytes that are not the protocol: the box closes the connection.
fn garbage(addr: SocketAddr) -> Result<String, String> {
    use std::io::{Read, Write};
    let mut tcp = std::net::TcpStream::connect_timeout(&addr, Duration::from_secs(2))
        .map_err(|e| format!("cannot connect: {e}"))?;
    tcp.write_all(b"GET / HTTP/1.0\r\n\r\n")
        .map_err(|e| e.to_string())?;
    tcp.set_read_timeout(Some(Duration::from_secs(3)))
        .map_err(|e| e.to_string())?;
    let mut b = [0u8; 256];
    match tcp.read(&mut b) {
        Ok(0) => Ok("closed the connection".into()),
        Err(e) if e.kind() == std::io::ErrorKind::ConnectionReset => {
            Ok("reset the connection".into())
        }
        Ok(n) => Err(format!("answered {n} bytes instead of closing")),
        Err(e) => Err(format!("still open after 3 s ({e})")),
    }
}

/// A `HELLO` the box must refuse with `code`.
fn refused(
    addr: SocketAddr,
    hello: &crate::crio::control::Hello,
    code: u16,
) -> Result<String, String> {
    match ask(addr, hello, Duration::from_secs(3))?.1 {
        Control::Reject(c, why) if c == code => Ok(format!("REJECT code {c}: {why}")),
        Control::Reject(c, why) => Err(format!("REJECT code {c} (want {code}): {why}")),
        other => Err(format!("got {} (want REJECT code {code})", other.name())),
    }
}
