//! Design, switch on, verify, roll back: the apply half of the designer.
//!
//! 1. Design from the FRD under a new version; the set is written to the state directory and
//!    recorded as published *before* it is sent, so the version counter has moved past it
//!    whatever happens next.
//! 2. Record the rig as it runs now (the *before*), save its peaks.
//! 3. Publish; the loop validates every set (nothing torn can be accepted) and swaps at a
//!    cycle boundary.
//! 4. Record the *after*, judge ([`judge`](super::verify::judge)), keep or roll back.
//!
//! A restarted designer finds the job in its state: if the loop already runs the newest set
//! and its before-peaks are saved, it records the after again; otherwise the newest set (never
//! sent, or rejected) is marked bad and the apply starts again under a new version.

use super::error::{ApplyError, RollbackError};
use super::protocol::ApplyArgs;
use super::reply;
use super::state::{JobKind, Published, write_atomic};
use super::verify::{Expected, Recording, Verdict, estimator, judge};
use super::{Designer, JobPhase, Work};
use crate::control::params::{PARAMS_FORMAT, ParamSet};
use crate::design::predict::{self, ModalLoop};
use crate::design::{DesignOptions, DesignOutput, default_channels, design, parse_ppf};
use crate::frf::Frd;
use crate::frf::estimate::WelchOptions;
use crate::ipc::DesignerReply;
use std::time::{Duration, Instant};

/// Time the loop gets to accept or reject a set.
pub const VERDICT_TIMEOUT: Duration = Duration::from_secs(5);

/// Which record is being taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// The rig as it runs before the switch.
    Before,
    /// The new set.
    After,
}

/// A set on its way in.
#[derive(Debug)]
pub struct Verifying {
    /// Which record.
    pub phase: Phase,
    /// The record.
    pub job: Recording,
    /// The new version.
    pub version: u64,
    set: ParamSet,
    design: DesignOutput,
    targets: Vec<usize>,
    before_db: Vec<f64>,
    /// io's (samples, misses) when the record began.
    io_from: Option<(u64, u64)>,
}

/// An FRD of this rig: inputs `act1…`, `stack`, outputs `sensor1…`, `acc` — by name and count,
/// so that an FRD of another rig is refused before anything is designed.
fn rig_channels(frd: &Frd, na: usize, ns: usize) -> Result<(), String> {
    let names = |c: &[crate::frf::Channel]| c.iter().map(|c| c.name.clone()).collect::<Vec<_>>();
    let mut want_in: Vec<String> = (1..=na).map(|i| format!("act{i}")).collect();
    want_in.push("stack".into());
    let mut want_out: Vec<String> = (1..=ns).map(|i| format!("sensor{i}")).collect();
    want_out.push("acc".into());
    for (what, got, want) in [
        ("inputs", names(frd.inputs()), want_in),
        ("outputs", names(frd.outputs()), want_out),
    ] {
        if got != want {
            return Err(format!(
                "the FRD's {what} are {} but this rig's are {}: an FRD of another rig?",
                got.join(", "),
                want.join(", ")
            ));
        }
    }
    Ok(())
}

/// The listed modes where the actuator → sensor coherence, weighted by |G|², is below `min`,
/// described.
fn low_coherence(frd: &Frd, opts: &DesignOptions, modes_hz: &[f64], min: f64) -> Vec<String> {
    modes_hz
        .iter()
        .enumerate()
        .filter_map(|(k, &f)| {
            let c = frd.weighted_coherence_at(f, &opts.sensors, &opts.actuators)?;
            (c < min).then(|| format!("mode {} ({f:.2} Hz) {c:.3}", k + 1))
        })
        .collect()
}

impl Designer {
    fn load_frd(&self, a: &ApplyArgs) -> Result<Frd, ApplyError> {
        let path = match (&a.frd, &self.state.last_frd) {
            (Some(p), _) => p.clone(),
            (None, Some(name)) => self.dir.join(name),
            (None, None) => return Err(ApplyError::NoFrd),
        };
        Ok(crate::frf::read(&path)?)
    }

    fn design_set(
        &self,
        frd: &Frd,
        a: &ApplyArgs,
        version: u64,
    ) -> Result<DesignOutput, ApplyError> {
        rig_channels(frd, self.rig.na, self.rig.ns).map_err(ApplyError::Frd)?;
        let ch = default_channels(frd, "stack", "acc");
        if ch.perf.is_none() {
            return Err(ApplyError::Frd(
                "the FRD has no stack → acc channel: it cannot be verified".into(),
            ));
        }
        let opts = DesignOptions {
            actuators: ch.actuators,
            sensors: ch.sensors,
            targets: a.targets.iter().map(|t| t - 1).collect(),
            ppf: parse_ppf(&a.ppf).map_err(ApplyError::Ppf)?,
            fs: self.rig.fs,
            perf: ch.perf,
            actuator_limit_v: self.rig.limit_v,
            version,
            ..Default::default()
        };
        let d = design(frd, &opts)?;
        let low = low_coherence(frd, &opts, &d.modes_hz, a.min_coherence);
        if !low.is_empty() && !a.allow_low_coherence {
            return Err(ApplyError::Frd(format!(
                "the FRD's coherence is below {} at {} (actuator → sensor entries weighted by |G|²): identify again, or allow it (--ignore-coherence)",
                a.min_coherence,
                low.join(", ")
            )));
        }
        Ok(d)
    }

    /// Designs from the FRD under a new version and starts recording the before.
    pub(super) fn apply(&mut self, request: u64, a: &ApplyArgs) -> Result<(), ApplyError> {
        self.phase = JobPhase::Designing;
        let frd = self.load_frd(a)?;
        let floor = self.loop_version();
        let version = self.state.next_version(floor);
        let d = self.design_set(&frd, a, version)?;
        let file = format!("set-v{version}.toml");
        write_atomic(&self.dir, &file, &d.params.to_toml()?)?;
        self.state.record(Published {
            version,
            file,
            predicted_db: target_changes(&d, &a.targets),
            measured_db: Vec::new(),
            bad: false,
            before_db: Vec::new(),
        });
        self.save();
        if !a.verify {
            self.publish(version, &d.params)?;
            let body = reply::Applied {
                version,
                predicted: d.peak_changes,
            };
            self.end_job(request, Ok(reply::Done::Applied(body)));
            return Ok(());
        }
        self.begin(request, Phase::Before, d, a, version, Vec::new());
        Ok(())
    }

    fn publish(&mut self, version: u64, set: &ParamSet) -> Result<(), ApplyError> {
        self.phase = JobPhase::Publishing(version);
        if let Err(e) = self.ports.params.publish(set, 0, VERDICT_TIMEOUT) {
            self.mark_bad(version);
            return Err(e.into());
        }
        tracing::info!("version {version} accepted by the loop");
        Ok(())
    }

    fn begin(
        &mut self,
        request: u64,
        phase: Phase,
        design: DesignOutput,
        a: &ApplyArgs,
        version: u64,
        before_db: Vec<f64>,
    ) {
        if let Some(j) = self.state.job.as_mut() {
            j.kind = match phase {
                Phase::Before => JobKind::Apply,
                Phase::After => JobKind::Verify,
            };
        }
        self.save();
        self.ports.stream.discard();
        let which = (phase == Phase::After).then_some(version);
        let job = Recording::new(which, self.verify_samples(), self.waits(phase), &self.rig);
        self.phase = match phase {
            Phase::Before => JobPhase::RecordingBefore,
            Phase::After => JobPhase::Verifying(version),
        };
        let v = Verifying {
            phase,
            job,
            version,
            set: design.params.clone(),
            design,
            targets: a.targets.clone(),
            before_db,
            io_from: self.ports.io_counts(),
        };
        self.work = Some((request, Work::Verify(Box::new(v))));
    }

    /// A record is complete: after the before, switch; after the after, judge.
    pub(super) fn next_phase(
        &mut self,
        request: u64,
        v: &mut Verifying,
    ) -> Option<Result<reply::Verified, ApplyError>> {
        let modes = v.design.modes_hz.clone();
        let (peaks, saturated) = match v.job.measure(&modes, &self.verify_welch()) {
            Ok(m) => m,
            Err(e) => return Some(Err(ApplyError::Verify(e))),
        };
        if v.phase == Phase::After {
            return Some(self.conclude(v, &peaks, saturated));
        }
        let version = v.version;
        if let Some(p) = self.state.published_mut(version) {
            p.before_db = peaks.clone();
        }
        v.before_db = peaks;
        v.set.version = version;
        let old = v.job.version.unwrap_or(0);
        v.design.peak_changes = self.changes_from(old, &v.design);
        if let Err(e) = self.publish(version, &v.set) {
            return Some(Err(e));
        }
        if let Some(j) = self.state.job.as_mut() {
            j.kind = JobKind::Verify;
        }
        self.save();
        self.ports.stream.discard();
        v.phase = Phase::After;
        v.io_from = self.ports.io_counts();
        v.job = Recording::new(
            Some(version),
            self.verify_samples(),
            self.waits(Phase::After),
            &self.rig,
        );
        self.phase = JobPhase::Verifying(version);
        let body = reply::Progress {
            phase: self.phase,
            detail: None,
        };
        self.reply(request, DesignerReply::PROGRESS, (0, 1), &body);
        None
    }

    /// Predicted peak changes of the new set against the one the loop ran (`old`): the open
    /// plant when that was open loop or is unknown to this designer.
    fn changes_from(&self, old: u64, d: &DesignOutput) -> Vec<predict::PeakChange> {
        let old_set = self
            .state
            .published
            .iter()
            .find(|p| p.version == old && old != 0)
            .and_then(|p| ParamSet::load(&self.dir.join(&p.file)).ok());
        let (Some(set), Some(plant)) = (old_set, &d.plant) else {
            if old != 0 {
                tracing::warn!(
                    "version {old} was not published by this designer: predicted changes are against open loop"
                );
            }
            return d.peak_changes.clone();
        };
        let before = predict::closed_loop(plant, &modal_loop(&set));
        let was = predict::peak_changes(&before, &d.modes_hz);
        d.peak_changes
            .iter()
            .zip(&was)
            .map(|(n, w)| predict::PeakChange {
                change_db: n.closed_db - w.closed_db,
                ..*n
            })
            .collect()
    }

    /// (settle, quiet) of a record: the before waits for an identification's response to
    /// decay; the after only for the switch to settle (the loop does not excite by then).
    fn waits(&self, phase: Phase) -> (f64, f64) {
        match phase {
            Phase::Before => (self.cfg.settle_s, self.cfg.quiet_s),
            Phase::After => (self.cfg.settle_s, 0.0),
        }
    }

    fn verify_welch(&self) -> WelchOptions {
        estimator(&self.cfg, &self.disturbance, self.rig.fs).1
    }

    fn verify_samples(&self) -> usize {
        estimator(&self.cfg, &self.disturbance, self.rig.fs).0
    }

    /// After a restart: record the after if the loop runs the newest set, else apply again.
    pub(super) fn resume_apply(&mut self, request: u64, a: &ApplyArgs) -> Result<(), ApplyError> {
        let running = self.wait_for_loop_version(Duration::from_secs(2));
        match self.state.published.last().cloned() {
            Some(p) if !p.bad && running == Some(p.version) && !p.before_db.is_empty() => {
                tracing::info!(
                    "request {request}: the loop runs version {}; verifying it",
                    p.version
                );
                let frd = self.load_frd(a)?;
                let d = self.design_set(&frd, a, p.version)?;
                self.begin(request, Phase::After, d, a, p.version, p.before_db.clone());
                Ok(())
            }
            Some(p) if running != Some(p.version) => {
                self.mark_bad(p.version); // never sent, or not taken
                self.apply(request, a)
            }
            _ => self.apply(request, a),
        }
    }

    fn wait_for_loop_version(&mut self, within: Duration) -> Option<u64> {
        let end = Instant::now() + within;
        loop {
            if let Some(s) = self.ports.loop_status() {
                return Some(s.active_version);
            }
            if Instant::now() >= end {
                return None;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Judges the after against the before and the prediction; keeps or rolls back.
    fn conclude(
        &mut self,
        v: &Verifying,
        after_db: &[f64],
        saturated: f64,
    ) -> Result<reply::Verified, ApplyError> {
        self.phase = JobPhase::Judging;
        let expected: Vec<Expected> = v
            .design
            .peak_changes
            .iter()
            .map(|p| Expected {
                mode: p.mode,
                freq_hz: p.freq_hz,
                open_db: p.open_db,
                change_db: p.change_db,
            })
            .collect();
        let limits = (self.cfg.margin_db, self.cfg.max_saturated);
        let verdict = judge(
            &expected,
            &v.targets,
            &v.before_db,
            after_db,
            saturated,
            limits,
        );
        let version = v.version;
        if let Some(p) = self.state.published_mut(version) {
            p.measured_db = measured_targets(&verdict);
        }
        self.save();
        let missed = self.record_misses(v);
        match (&verdict.rollback, missed) {
            (None, _) => Ok(reply::Verified {
                version,
                verdict,
                record_miss_ratio: missed,
            }),
            (Some(why), Some(m)) if m > self.miss_degraded => {
                // the record says more of the host than of the design: safe, but not bad
                let restored = self.restore(false);
                Err(ApplyError::RolledBack(format!(
                    "version {version} rolled back: {why}; the loop missed {:.1} % of its deadlines during the record: not the design. {restored}; the set is not marked bad — run the same apply again when the host is quieter",
                    100.0 * m
                )))
            }
            (Some(why), _) => {
                let restored = self.restore(true);
                Err(ApplyError::RolledBack(format!(
                    "version {version} rolled back: {why}; {restored}"
                )))
            }
        }
    }

    /// io's deadline misses per sample since the record began (none: no io status).
    fn record_misses(&mut self, v: &Verifying) -> Option<f64> {
        let (c0, m0) = v.io_from?;
        let (c1, m1) = self.ports.io_counts()?;
        let n = c1.checked_sub(c0).filter(|n| *n > 0)?;
        Some(m1.saturating_sub(m0) as f64 / n as f64)
    }

    /// The rollback's account, the newest set marked bad or not.
    fn restore(&mut self, bad: bool) -> String {
        match self.rollback_marking(bad) {
            Ok(r) => format!("rolled back to {}", r.restored),
            Err(e) => format!("rollback failed: {e}"),
        }
    }

    /// Marks the newest set bad and publishes the newest good one before it (or an open-loop
    /// set when there is none) under a new version.
    pub(super) fn rollback(&mut self) -> Result<reply::RolledBack, RollbackError> {
        self.rollback_marking(true)
    }

    /// As [`Designer::rollback`], the newest set marked bad only when `bad`.
    fn rollback_marking(&mut self, bad: bool) -> Result<reply::RolledBack, RollbackError> {
        let newest = self
            .state
            .published
            .last()
            .map(|p| p.version)
            .ok_or(RollbackError::NothingPublished)?;
        if bad {
            self.mark_bad(newest);
        }
        let target = self.state.previous().cloned();
        let mut set = match &target {
            Some(p) => ParamSet::load(&self.dir.join(&p.file))?,
            None => self.open_loop_set(),
        };
        let floor = self.loop_version();
        set.version = self.state.next_version(floor);
        let file = format!("set-v{}.toml", set.version);
        write_atomic(&self.dir, &file, &set.to_toml()?)?;
        self.state.record(Published {
            version: set.version,
            file,
            predicted_db: target
                .as_ref()
                .map_or(Vec::new(), |p| p.predicted_db.clone()),
            measured_db: target
                .as_ref()
                .map_or(Vec::new(), |p| p.measured_db.clone()),
            bad: false,
            before_db: Vec::new(),
        });
        self.save();
        self.ports.params.publish(&set, 0, VERDICT_TIMEOUT)?;
        let from = target.map_or("open loop".to_string(), |p| {
            format!("version {}", p.version)
        });
        tracing::warn!(
            "rolled back from version {newest} to {from} (as version {})",
            set.version
        );
        Ok(reply::RolledBack {
            version: set.version,
            restored: from,
            replaced: newest,
        })
    }

    fn mark_bad(&mut self, version: u64) {
        if let Some(p) = self.state.published_mut(version) {
            p.bad = true;
        }
        self.save();
    }

    fn open_loop_set(&self) -> ParamSet {
        ParamSet {
            format: PARAMS_FORMAT,
            version: 0,
            rate_hz: self.rig.fs,
            n_actuators: self.rig.na,
            n_sensors: self.rig.ns,
            actuators: Vec::new(),
            sensors: Vec::new(),
            actuator_limit_v: self.rig.limit_v,
            channels: Vec::new(),
            report: None,
        }
    }
}

/// A parameter set as the prediction's modal loop (one sample of loop delay, as the runtime).
fn modal_loop(set: &ParamSet) -> ModalLoop {
    ModalLoop::from_params(set, 1)
}

/// Predicted change at each target mode [dB].
fn target_changes(d: &DesignOutput, targets: &[usize]) -> Vec<f64> {
    targets
        .iter()
        .filter_map(|t| d.peak_changes.iter().find(|p| p.mode == *t))
        .map(|p| p.change_db)
        .collect()
}

fn measured_targets(v: &Verdict) -> Vec<f64> {
    v.modes
        .iter()
        .filter(|m| m.target)
        .map(|m| m.measured_db)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{BeamConfig, ModalModel};

    fn model_frd() -> Frd {
        let beam =
            BeamConfig::from_toml_str(crate::model::config::DEFAULT_BEAM_TOML, "beam").unwrap();
        let m = ModalModel::from_config(&beam).unwrap();
        let f: Vec<f64> = (1..=600).map(|k| k as f64 * 0.5).collect();
        Frd::from_model(&m, f).unwrap()
    }

    #[test]
    fn an_frd_of_another_rig_or_without_coherence_at_the_modes_is_refused() {
        let frd = model_frd();
        rig_channels(&frd, 4, 4).unwrap();
        let e = rig_channels(&frd, 3, 3).unwrap_err();
        assert!(e.contains("inputs are act1, act2, act3, act4, stack but this rig's are act1, act2, act3, stack"), "{e}");
        let opts = DesignOptions {
            actuators: vec![0, 1, 2, 3],
            sensors: vec![0, 1, 2, 3],
            ..Default::default()
        };
        assert!(
            low_coherence(&frd, &opts, &[8.8, 54.0], 0.9).is_empty(),
            "no coherence, no claim"
        );
        let zero = vec![0.0; frd.len() * frd.ny() * frd.nu()];
        let bad = frd.clone().with_coherence(zero).unwrap();
        let low = low_coherence(&bad, &opts, &[8.8, 54.0], 0.9);
        assert_eq!(low.len(), 2, "{low:?}");
        assert!(
            low[0].starts_with("mode 1 (8.") && low[0].ends_with(" 0.000"),
            "{low:?}"
        );
    }
}
