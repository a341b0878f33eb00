//! Verification of an applied set from live data. The designer records `verify_seconds` of
//! the rig *before* the switch (the set the loop runs, no excitation) and again *after* it
//! (`settle_s` after the loop first answers with the new version), estimates stack → acc
//! from each (H1 from the stack drive, an external input uncorrelated with the loop's noise)
//! and compares each mode's measured peak change, after − before, with the predicted one
//! (new set − the set before, both predicted on the identified FRD). Both estimates use the
//! same record length and window, so their leakage at the lightly damped peaks cancels in the
//! difference. [`judge`] rolls back when a target mode is worse than predicted by more than the
//! margin, or when the loop saturates an actuator on more than the allowed fraction of samples.

use super::identify::RigView;
use super::record::{Columns, Joined};
use crate::design::predict::{peak_db, window};
use crate::frf::Channel;
use crate::frf::estimate::{self, Signal, WelchOptions, Window};
use crate::rig::{DesignerConfig, Disturbance};
use serde::{Deserialize, Serialize};

/// The measured result of one mode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ModeResult {
    /// 1-based mode index.
    pub mode: usize,
    /// Its frequency [Hz].
    pub freq_hz: f64,
    /// Open-loop peak (identified plant) [dB].
    pub open_db: f64,
    /// Measured peak before the switch [dB].
    pub before_db: f64,
    /// Measured peak after the switch [dB].
    pub after_db: f64,
    /// Predicted change, new set − set before [dB].
    pub predicted_db: f64,
    /// Measured change, after − before [dB].
    pub measured_db: f64,
    /// A target of the set.
    pub target: bool,
}

/// The verdict.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Verdict {
    /// Per listed mode.
    pub modes: Vec<ModeResult>,
    /// Fraction of samples with an actuator at its limit.
    pub saturated: f64,
    /// Why the set is rolled back (none: kept).
    pub rollback: Option<String>,
}

/// Samples per record and the stack → acc estimator of a verification: with a periodic
/// (multisine) disturbance, whole periods and one period per segment without a window —
/// leakage-free, so the lightly damped peaks before and after compare exactly; otherwise
/// `verify_seconds` in Hann segments of `verify_nperseg`.
pub fn estimator(
    cfg: &DesignerConfig,
    disturbance: &Disturbance,
    fs: f64,
) -> (usize, WelchOptions) {
    stack_estimator(cfg.verify_seconds, cfg.verify_nperseg, disturbance, fs)
}

/// Samples and estimator of a record driven by the stack alone, about `seconds` long: with a
/// multisine of P samples, whole periods (at least one) in unwindowed segments of P;
/// otherwise Hann segments of `nperseg`.
pub fn stack_estimator(
    seconds: f64,
    nperseg: usize,
    disturbance: &Disturbance,
    fs: f64,
) -> (usize, WelchOptions) {
    let n = (seconds * fs).round() as usize;
    match *disturbance {
        Disturbance::Multisine { period_s, .. } => {
            let p = ((period_s * fs).round() as usize).max(2);
            let opts = WelchOptions {
                nperseg: p,
                overlap: 0.0,
                window: Window::Rectangular,
                detrend: false,
            };
            ((n / p).max(1) * p, opts)
        }
        _ => (
            n,
            WelchOptions {
                nperseg,
                ..Default::default()
            },
        ),
    }
}

/// What was predicted for one mode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Expected {
    /// 1-based mode index.
    pub mode: usize,
    /// Its frequency [Hz].
    pub freq_hz: f64,
    /// Open-loop peak (identified plant) [dB].
    pub open_db: f64,
    /// Predicted change, new set − set before [dB].
    pub change_db: f64,
}

/// Measured peak changes (after − before, per listed mode) against the prediction, and the
/// decision.
pub fn judge(
    expected: &[Expected],
    targets: &[usize],
    before_db: &[f64],
    after_db: &[f64],
    saturated: f64,
    limits: (f64, f64),
) -> Verdict {
    let (margin_db, max_saturated) = limits;
    let modes: Vec<ModeResult> = expected
        .iter()
        .zip(before_db.iter().zip(after_db))
        .map(|(p, (b, a))| ModeResult {
            mode: p.mode,
            freq_hz: p.freq_hz,
            open_db: p.open_db,
            before_db: *b,
            after_db: *a,
            predicted_db: p.change_db,
            measured_db: a - b,
            target: targets.contains(&p.mode),
        })
        .collect();
    let worse = modes
        .iter()
        .find(|m| m.target && !(m.measured_db <= m.predicted_db + margin_db));
    let rollback = match worse {
        Some(m) => Some(format!(
            "mode {} measured {:+.1} dB, predicted {:+.1} dB: worse by more than {margin_db} dB",
            m.mode, m.measured_db, m.predicted_db
        )),
        None if saturated > max_saturated => Some(format!(
            "the loop saturated an actuator on {:.2} % of samples (at most {:.2} %)",
            100.0 * saturated,
            100.0 * max_saturated
        )),
        None => None,
    };
    Verdict {
        modes,
        saturated,
        rollback,
    }
}

/// A record of the rig running one parameter version, without excitation.
#[derive(Debug)]
pub struct Recording {
    /// The version recorded (none: the first one seen).
    pub version: Option<u64>,
    want: usize,
    settle: usize,
    skip: usize,
    quiet_needed: usize,
    quiet: usize,
    seen: bool,
    waited: usize,
    /// Samples taken so far (a bound: an excitation that never ends must not hang the job).
    taken: usize,
    fs: f64,
    limit_v: f64,
    na: usize,
    ns: usize,
    cols: Columns,
    failure: Option<String>,
}

impl Recording {
    /// Records `want` samples of the rig running `version` (none: whatever it runs now),
    /// from `settle_s` after the loop first answers with it and `quiet_s` after the last
    /// excitation.
    pub fn new(
        version: Option<u64>,
        want: usize,
        (settle_s, quiet_s): (f64, f64),
        rig: &RigView,
    ) -> Self {
        let fs = rig.fs;
        Recording {
            version,
            want,
            settle: (settle_s * fs).round() as usize,
            skip: 0,
            quiet_needed: (quiet_s * fs).round() as usize,
            quiet: 0,
            seen: false,
            waited: 0,
            taken: 0,
            fs,
            limit_v: rig.limit_v,
            na: rig.na,
            ns: 0,
            cols: Columns::new(rig.na, 0, want),
            failure: None,
        }
    }

    /// The same, recording every sensor too (by default only the stack and acc).
    pub fn with_sensors(mut self, ns: usize) -> Self {
        self.ns = ns;
        self.cols = Columns::new(self.na, ns, self.want);
        self
    }

    /// What is recorded so far.
    pub fn columns(&self) -> &Columns {
        &self.cols
    }

    /// Takes one joined sample (or gap).
    pub fn on(&mut self, j: Joined) {
        self.taken += 1;
        if self.taken > self.patience() && self.cols.len() < self.want {
            self.failure = Some(format!(
                "no {:.1} s without excitation in {:.0} s of samples (does the loop excite by itself?)",
                (self.quiet_needed + self.settle + self.want) as f64 / self.fs,
                self.taken as f64 / self.fs
            ));
            return;
        }
        let Joined::Pair(s, c) = j else {
            self.cols = Columns::new(self.na, self.ns, self.want); // a record must be contiguous
            return;
        };
        if c.excitation.iter().any(|e| *e != 0.0) {
            self.quiet = 0; // an excitation still running: wait for its response to decay
            self.cols = Columns::new(self.na, self.ns, self.want);
            return;
        }
        if self.quiet < self.quiet_needed {
            self.quiet += 1;
            return;
        }
        let version = *self.version.get_or_insert(c.param_version);
        if !self.seen {
            if c.param_version == version {
                self.seen = true;
                self.skip = self.settle;
            } else {
                self.waited += 1;
                if self.waited > 2 * self.fs as usize {
                    self.failure = Some(format!(
                        "the loop does not run version {version} (it answers with {})",
                        c.param_version
                    ));
                }
                return;
            }
        }
        if c.param_version != version {
            self.failure = Some(format!(
                "the loop switched from version {version} to {} while it was recorded",
                c.param_version
            ));
            return;
        }
        if self.skip > 0 {
            self.skip -= 1;
        } else if self.cols.len() < self.want {
            self.cols.push(&s, &c, self.limit_v);
        }
    }

    /// Samples after which a record not yet complete fails: twice what it needs, plus 10 s.
    fn patience(&self) -> usize {
        2 * (self.quiet_needed + self.settle + self.want) + (10.0 * self.fs) as usize
    }

    /// (done, needed) samples: the quiet time and the settling count as done when waited
    /// (they are most of a short record's wall time), then the recorded ones.
    pub fn progress(&self) -> (u64, u64) {
        let settled = if self.seen {
            self.settle - self.skip
        } else {
            0
        };
        let done = self.quiet.min(self.quiet_needed) + settled + self.cols.len();
        let total = self.quiet_needed + self.settle + self.want;
        (done as u64, total as u64)
    }

    /// Whether every wanted sample is recorded.
    pub fn complete(&self) -> bool {
        self.cols.len() >= self.want
    }

    /// What the record waits for now, for a person.
    pub fn stage(&self) -> &'static str {
        if self.quiet < self.quiet_needed {
            "waiting for the last excitation to decay"
        } else if !self.seen || self.skip > 0 {
            "settling"
        } else {
            "recording"
        }
    }

    /// Whether the record is complete; an error when verifying cannot go on.
    pub fn finished(&mut self) -> Result<bool, String> {
        match self.failure.take() {
            Some(f) => Err(f),
            None => Ok(self.cols.len() >= self.want),
        }
    }

    /// Measured stack → acc peak per listed mode [dB] and the saturated fraction.
    pub fn measure(
        &self,
        modes_hz: &[f64],
        opts: &WelchOptions,
    ) -> Result<(Vec<f64>, f64), String> {
        let (chs, cha) = (Channel::new("stack", "V"), Channel::new("acc", ""));
        let input = [Signal {
            channel: &chs,
            data: &self.cols.stack,
        }];
        let output = [Signal {
            channel: &cha,
            data: &self.cols.acc,
        }];
        let opts = WelchOptions {
            nperseg: opts.nperseg.min(self.cols.len().max(2)),
            ..*opts
        };
        let band = (
            0.5 * modes_hz[0],
            (1.5 * modes_hz[modes_hz.len() - 1]).min(self.fs / 2.0),
        );
        let h = estimate::h1(self.fs, &input, &output, &opts, band).map_err(|e| e.to_string())?;
        let v: Vec<_> = (0..h.len()).map(|k| h.get(k, 0, 0)).collect();
        let peaks = (0..modes_hz.len())
            .map(|k| {
                let (lo, hi) = window(modes_hz, k);
                peak_db(h.freqs_hz(), &v, lo, hi)
            })
            .collect();
        Ok((
            peaks,
            self.cols.saturated as f64 / self.cols.len().max(1) as f64,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ex(mode: usize, change: f64) -> Expected {
        Expected {
            mode,
            freq_hz: 10.0 * mode as f64,
            open_db: 0.0,
            change_db: change,
        }
    }

    #[test]
    fn rolls_back_when_a_target_is_worse_than_predicted_or_the_loop_saturates() {
        let pred = [ex(1, 0.0), ex(2, 0.0), ex(3, -26.0)];
        let before = [10.0, 5.0, 20.0];
        let lim = (3.0, 1e-3);
        let ok = judge(&pred, &[3], &before, &[10.2, 4.9, -4.0], 0.0, lim);
        assert_eq!(ok.rollback, None);
        assert_eq!(ok.modes[2].measured_db, -24.0, "after − before");
        assert!(ok.modes[2].target && !ok.modes[0].target);
        let worse = judge(&pred, &[3], &before, &[10.2, 4.9, -2.9], 0.0, lim);
        assert!(worse.rollback.unwrap().contains("mode 3 measured -22.9 dB"));
        let nan = judge(&pred, &[3], &before, &[10.2, 4.9, f64::NAN], 0.0, lim);
        assert!(
            nan.rollback.is_some(),
            "an unmeasurable target is no success"
        );
        let sat = judge(&pred, &[3], &before, &[10.2, 4.9, -6.0], 0.01, lim);
        assert!(
            sat.rollback
                .unwrap()
                .contains("saturated an actuator on 1.00 %")
        );
        // a non-target mode getting worse is reported, not judged
        let other = judge(&pred, &[3], &before, &[16.0, 4.9, -6.0], 0.0, lim);
        assert_eq!((other.rollback, other.modes[0].measured_db), (None, 6.0));
    }

    #[test]
    fn a_record_that_never_gets_quiet_fails_instead_of_waiting_for_ever() {
        use crate::ipc::{Command, Sample};
        let rig = RigView {
            na: 1,
            ns: 1,
            fs: 100.0,
            limit_v: 10.0,
        };
        // 1 s quiet + 0 settle + 1 s record: patience 2 × 200 + 1000 samples
        let mut r = Recording::new(None, 100, (0.0, 1.0), &rig);
        let mut c = Command::zeroed();
        c.excitation[0] = 0.1;
        for seq in 0..1400 {
            c.seq = seq;
            r.on(Joined::Pair(
                Sample {
                    seq,
                    ..Sample::zeroed()
                },
                c,
            ));
        }
        assert_eq!(r.finished(), Ok(false), "still within its patience");
        r.on(Joined::Pair(Sample::zeroed(), c));
        let e = r.finished().unwrap_err();
        assert!(e.contains("no 2.0 s without excitation in 14 s"), "{e}");
    }
}
