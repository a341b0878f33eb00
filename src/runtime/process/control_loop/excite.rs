//! Identification through the running loop (issue 11): the excitation a designer asks for on
//! `…/excite` ([`Excite`]), checked and prepared by the manager thread (the signal tables are
//! built there), handed to the cycle through a wait-free ring, and run by the cycle only while
//! its **lease** lasts: every request (or renewal, the same id again) lets the loop excite for
//! `lease_samples` more samples from the newest sample it has answered. A designer killed
//! mid-identification stops renewing, and the excitation ends by itself within one lease.
//! A finished excitation goes back to the manager to be freed (the cycle never deallocates).

use crate::frf::excite::{SignalStream, StreamSpec};
use crate::ipc::{Excite, MAX_CHANNELS};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ipc;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

/// A prepared excitation: one generator per excited actuator.
#[derive(Debug)]
pub struct Excitation {
    /// The request id.
    pub id: u64,
    streams: Vec<(usize, SignalStream)>,
}

/// Why a request was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ExciteError {
    /// A field out of range.
    #[error("excitation request {id}: {what}")]
    Invalid {
        /// The request.
        id: u64,
        /// What is wrong.
        what: String,
    },
}

/// The lease, shared by the manager (writes) and the cycle (reads).
#[derive(Debug, Default)]
pub struct Lease {
    /// The request the cycle may run (0: none).
    pub id: AtomicU64,
    /// The last sample seq it may excite.
    pub until_seq: AtomicU64,
}

impl Lease {
    /// Whether excitation `id` may run at sample `seq`.
    #[inline]
    pub fn allows(&self, id: u64, seq: u64) -> bool {
        self.id.load(Ordering::Acquire) == id && seq <= self.until_seq.load(Ordering::Acquire)
    }

    /// Lets `id` run until `until_seq`.
    pub fn grant(&self, id: u64, until_seq: u64) {
        self.until_seq.store(until_seq, Ordering::Release);
        self.id.store(id, Ordering::Release);
    }

    /// Ends whatever runs.
    pub fn revoke(&self) {
        self.id.store(0, Ordering::Release);
    }
}

impl Excitation {
    /// Checks `m` against the rig (`n_actuators`, rate `fs`, actuator limit `limit_v`) and
    /// builds its generators.
    pub fn prepare(
        m: &Excite,
        n_actuators: usize,
        fs: f64,
        limit_v: f64,
    ) -> Result<Self, ExciteError> {
        check(m, n_actuators, fs, limit_v)
            .map_err(|what| ExciteError::Invalid { id: m.id, what })?;
        Ok(Self::build(m, n_actuators, fs))
    }

    /// The generators of a request already checked.
    fn build(m: &Excite, n_actuators: usize, fs: f64) -> Self {
        let streams = m.amplitude_v[..n_actuators]
            .iter()
            .enumerate()
            .filter(|(_, a)| **a > 0.0)
            .map(|(i, a)| (i, SignalStream::new(spec(m, i, *a), fs)))
            .collect();
        Excitation { id: m.id, streams }
    }

    /// Adds this sample's excitation to `out` (no allocation).
    #[inline]
    pub fn sample(&mut self, out: &mut [f64; MAX_CHANNELS]) {
        for (a, s) in self.streams.iter_mut() {
            out[*a] += s.sample();
        }
    }
}

/// The cycle's side: the excitation running, the fixed one of the rig config, the lease.
pub struct Runner {
    rx: rtrb::Consumer<Box<Excitation>>,
    done: rtrb::Producer<Box<Excitation>>,
    running: Option<Box<Excitation>>,
    lease: Arc<Lease>,
    /// `[loop] excitation` of the rig config: always on.
    pub fixed: Option<(usize, SignalStream)>,
}

impl Runner {
    /// This sample's excitation (`seq`) into `out`; the id of the request running (0: none).
    #[inline]
    pub fn sample(&mut self, seq: u64, out: &mut [f64; MAX_CHANNELS]) -> u64 {
        *out = [0.0; MAX_CHANNELS];
        if let Some((a, s)) = self.fixed.as_mut() {
            out[*a] = s.sample();
        }
        if let Ok(next) = self.rx.pop()
            && let Some(old) = self.running.replace(next)
        {
            self.retire(old);
        }
        let Some(e) = self.running.as_mut() else {
            return 0;
        };
        if self.lease.allows(e.id, seq) {
            e.sample(out);
            return e.id;
        }
        if let Some(old) = self.running.take() {
            self.retire(old);
        }
        0
    }

    /// Back to the manager, which frees it (the ring holds 4: it is drained every 10 ms).
    fn retire(&mut self, e: Box<Excitation>) {
        let _ = self.done.push(e);
    }
}

/// The manager's side: requests in, prepared excitations out, the lease kept.
pub struct Keeper {
    tx: rtrb::Producer<Box<Excitation>>,
    done: rtrb::Consumer<Box<Excitation>>,
    lease: Arc<Lease>,
    running: u64,
    /// The last request that ended (lapsed or stopped): the same id does not start again.
    ended: u64,
    rig: (usize, f64, f64),
}

/// The two sides for a rig of `n_actuators` at `fs` with actuator limit `limit_v`.
pub fn channel(n_actuators: usize, fs: f64, limit_v: f64) -> (Keeper, Runner) {
    let (tx, rx) = rtrb::RingBuffer::new(4);
    let (done_tx, done) = rtrb::RingBuffer::new(4);
    let lease = Arc::new(Lease::default());
    (
        Keeper {
            tx,
            done,
            lease: Arc::clone(&lease),
            running: 0,
            ended: 0,
            rig: (n_actuators, fs, limit_v),
        },
        Runner {
            rx,
            done: done_tx,
            running: None,
            lease,
            fixed: None,
        },
    )
}

impl Keeper {
    /// Takes every queued request; `last_seq` is the newest sample the cycle answered (read
    /// afresh for each lease: preparing the signals takes a while). Also frees what the cycle
    /// retired and notes a lease that lapsed.
    pub fn poll(&mut self, sub: &Subscriber<ipc::Service, Excite, ()>, last_seq: &AtomicU64) {
        while let Ok(Some(m)) = sub.receive() {
            self.on_request(&m, last_seq);
        }
        while let Ok(e) = self.done.pop() {
            drop(e);
        }
        let until = self.lease.until_seq.load(Ordering::Relaxed);
        if self.running != 0 && last_seq.load(Ordering::Relaxed) > until {
            tracing::info!(
                "excitation {}: lease lapsed after sample {until}; stopped",
                self.running
            );
            self.end();
        }
    }

    fn end(&mut self) {
        self.lease.revoke();
        (self.ended, self.running) = (self.running, 0);
    }

    fn on_request(&mut self, m: &Excite, last_seq: &AtomicU64) {
        let (na, fs, limit) = self.rig;
        let seq = || last_seq.load(Ordering::Relaxed);
        if m.kind == Excite::STOP {
            if m.id == self.running {
                self.end();
                tracing::info!("excitation {}: stopped at sample {}", m.id, seq());
            }
            return;
        }
        if m.id == self.ended && m.id != 0 {
            return; // its lease lapsed (or it was stopped): a new one needs a new id
        }
        if let Err(e) = check(m, na, fs, limit) {
            tracing::warn!("excitation request {}: {e}; refused", m.id);
            return;
        }
        if m.id == self.running {
            self.lease
                .grant(m.id, seq().saturating_add(m.lease_samples)); // a renewal
            return;
        }
        let e = Excitation::build(m, na, fs); // checked above
        let excited: Vec<usize> = e.streams.iter().map(|s| s.0 + 1).collect();
        let from = seq();
        self.lease.grant(m.id, from.saturating_add(m.lease_samples));
        if self.tx.push(Box::new(e)).is_err() {
            self.lease.revoke();
            return tracing::warn!(
                "excitation request {}: the cycle is not taking requests",
                m.id
            );
        }
        self.running = m.id;
        tracing::info!(
            "excitation {} on actuators {excited:?} from sample {from}, lease {} samples",
            m.id,
            m.lease_samples
        );
    }
}

fn spec(m: &Excite, actuator: usize, amplitude: f64) -> StreamSpec {
    match m.kind {
        Excite::SWEEP => StreamSpec::Sweep {
            f_start: m.f_min_hz,
            f_stop: m.f_max_hz,
            duration_s: m.duration_s,
            amplitude,
        },
        Excite::MULTISINE => StreamSpec::Multisine {
            rms: amplitude,
            f_min: m.f_min_hz,
            f_max: m.f_max_hz,
            period_s: m.duration_s,
        },
        _ => StreamSpec::Random {
            rms: amplitude,
            f_min: m.f_min_hz,
            f_max: m.f_max_hz,
            seed: m.seed.wrapping_add(actuator as u64),
        },
    }
}

/// Every field finite and in range (`Excite::STOP` needs only its id).
fn check(m: &Excite, n_actuators: usize, fs: f64, limit_v: f64) -> Result<(), String> {
    if m.id == 0 {
        return Err("id 0 is reserved".into());
    }
    if ![Excite::RANDOM, Excite::SWEEP, Excite::MULTISINE].contains(&m.kind) {
        return Err(format!(
            "kind {} is not random (1), sweep (2) or multisine (3)",
            m.kind
        ));
    }
    if m.n_actuators as usize != n_actuators {
        return Err(format!(
            "{} actuators; the rig has {n_actuators}",
            m.n_actuators
        ));
    }
    if !(1..=fs as u64).contains(&m.lease_samples) {
        return Err(format!(
            "lease of {} samples is not 1 … {fs} (one second)",
            m.lease_samples
        ));
    }
    let amps = &m.amplitude_v[..n_actuators];
    if amps
        .iter()
        .any(|a| !(a.is_finite() && (0.0..=limit_v).contains(a)))
    {
        return Err(format!("amplitudes must be finite, 0 … {limit_v} V"));
    }
    if amps.iter().all(|a| *a == 0.0) {
        return Err("no actuator is excited".into());
    }
    let band_ok = m.f_min_hz.is_finite()
        && m.f_max_hz.is_finite()
        && m.f_min_hz > 0.0
        && m.f_min_hz < m.f_max_hz
        && m.f_max_hz <= fs / 2.0;
    if !band_ok {
        return Err(format!(
            "band {} … {} Hz is not within (0, {}]",
            m.f_min_hz,
            m.f_max_hz,
            fs / 2.0
        ));
    }
    if m.kind == Excite::SWEEP
        && !(m.duration_s.is_finite() && (0.01..=3600.0).contains(&m.duration_s))
    {
        return Err(format!(
            "sweep length {} s is not 0.01 … 3600 s",
            m.duration_s
        ));
    }
    if m.kind == Excite::MULTISINE
        && !(m.duration_s.is_finite() && (0.01..=10.0).contains(&m.duration_s))
    {
        return Err(format!(
            "multisine period {} s is not 0.01 … 10 s",
            m.duration_s
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn request() -> Excite {
        let mut m = Excite::new(Excite::RANDOM, 7);
        m.n_actuators = 4;
        m.lease_samples = 1000;
        m.amplitude_v[..4].copy_from_slice(&[0.1, 0.0, 0.2, 0.1]);
        (m.f_min_hz, m.f_max_hz, m.seed) = (5.0, 500.0, 3);
        m
    }

    #[test]
    fn requests_are_checked_field_by_field() {
        let ok = Excitation::prepare(&request(), 4, 10_000.0, 1.0).unwrap();
        assert_eq!(
            ok.streams.iter().map(|s| s.0).collect::<Vec<_>>(),
            vec![0, 2, 3]
        );
        let bad = |f: &dyn Fn(&mut Excite)| {
            let mut m = request();
            f(&mut m);
            Excitation::prepare(&m, 4, 10_000.0, 1.0)
                .unwrap_err()
                .to_string()
        };
        assert!(bad(&|m| m.id = 0).contains("id 0"));
        assert!(bad(&|m| m.kind = 9).contains("kind 9"));
        assert!(bad(&|m| m.n_actuators = 5).contains("5 actuators"));
        assert!(bad(&|m| m.lease_samples = 0).contains("lease"));
        assert!(bad(&|m| m.lease_samples = 20_000).contains("lease"));
        assert!(bad(&|m| m.amplitude_v[1] = f64::NAN).contains("finite"));
        assert!(bad(&|m| m.amplitude_v[1] = 1.5).contains("0 … 1 V"));
        assert!(bad(&|m| m.amplitude_v = [0.0; MAX_CHANNELS]).contains("no actuator"));
        assert!(bad(&|m| m.f_max_hz = 6000.0).contains("band"));
        assert!(bad(&|m| m.f_min_hz = f64::INFINITY).contains("band"));
    }

    #[test]
    fn the_lease_runs_out_and_a_new_id_ends_the_old_one() {
        let l = Lease::default();
        assert!(!l.allows(7, 0), "nothing granted");
        l.grant(7, 100);
        assert!(
            l.allows(7, 100) && !l.allows(7, 101),
            "until the lease's last sample"
        );
        assert!(
            !l.allows(8, 50),
            "another request's excitation does not run"
        );
        l.grant(8, 200);
        assert!(!l.allows(7, 150), "replaced");
        l.revoke();
        assert!(!l.allows(8, 150), "stopped");
    }

    #[test]
    fn the_cycle_runs_what_the_manager_granted_until_the_lease_ends() {
        let (mut keeper, mut runner) = channel(4, 10_000.0, 1.0);
        let last = AtomicU64::new(100);
        keeper.on_request(&request(), &last);
        let mut out = [0.0; MAX_CHANNELS];
        assert_eq!(runner.sample(100, &mut out), 7);
        assert!(out[0] != 0.0 && out[1] == 0.0 && out[2] != 0.0, "{out:?}");
        assert_eq!(runner.sample(1100, &mut out), 7, "the lease's last sample");
        assert_eq!(runner.sample(1101, &mut out), 0, "then it stops by itself");
        assert_eq!(out, [0.0; MAX_CHANNELS]);
        // once lapsed (the manager notices), the same id does not start again
        last.store(1101, Ordering::Relaxed);
        keeper.end();
        keeper.on_request(&request(), &last);
        assert_eq!(
            runner.sample(1102, &mut out),
            0,
            "a lapsed excitation stays ended"
        );
        // a new id starts; a renewal extends its lease; STOP ends it
        let mut m = request();
        m.id = 8;
        keeper.on_request(&m, &last);
        assert_eq!(runner.sample(1102, &mut out), 8);
        last.store(1500, Ordering::Relaxed);
        keeper.on_request(&m, &last);
        assert_eq!(
            runner.sample(2500, &mut out),
            8,
            "renewed at 1500: until 2500"
        );
        keeper.on_request(&Excite::new(Excite::STOP, 8), &last);
        assert_eq!(runner.sample(2501, &mut out), 0);
    }

    #[test]
    fn actuators_get_uncorrelated_signals_of_the_asked_rms() {
        let mut e = Excitation::prepare(&request(), 4, 10_000.0, 1.0).unwrap();
        let n = 200_000;
        let mut x = vec![[0.0; MAX_CHANNELS]; n];
        for o in x.iter_mut() {
            e.sample(o);
        }
        let rms = |a: usize| (x.iter().map(|v| v[a] * v[a]).sum::<f64>() / n as f64).sqrt();
        assert!((rms(0) / 0.1 - 1.0).abs() < 0.02 && (rms(2) / 0.2 - 1.0).abs() < 0.02);
        assert_eq!(rms(1), 0.0, "an actuator at 0 V is left alone");
        let c: f64 = x.iter().map(|v| v[0] * v[3]).sum::<f64>() / n as f64 / (rms(0) * rms(3));
        assert!(c.abs() < 0.05, "correlation of actuators 1 and 4: {c}");
    }
}
