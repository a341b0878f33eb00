//! The demo's own measurement, from the log alone (independent of the designer's): the stack →
//! acc response in the last quiet open-loop stretch before the switch and in the last stretch of
//! the applied version, each estimated period by period (rectangular window, one disturbance
//! period per segment) when the disturbance is periodic, with Hann segments otherwise.

use crate::design::predict::{peak_db, window};
use crate::frf::estimate::{self, Signal, WelchOptions};
use crate::frf::{Channel, Frd};
use crate::log::{LogReader, Row};

/// One mode before and after, from the log.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct LogMode {
    /// 1-based mode.
    pub mode: usize,
    /// Listed frequency [Hz].
    pub freq_hz: f64,
    /// Peak before [dB].
    pub before_db: f64,
    /// Peak after [dB].
    pub after_db: f64,
}

/// Stack → acc before and after.
#[derive(Debug, Clone)]
pub struct BeforeAfter {
    /// Before (open loop).
    pub before: Frd,
    /// After (the applied version).
    pub after: Frd,
    /// Per listed mode.
    pub modes: Vec<LogMode>,
}

/// The last `n` rows of `version` in which no actuator moved (open loop: no excitation), or
/// just the last `n` rows of `version` when `quiet` is false.
fn stretch<'a>(rows: &[&'a Row], version: u64, n: usize, quiet: bool) -> Option<Vec<&'a Row>> {
    let end = rows
        .iter()
        .rposition(|r| r.has_command && r.param_version == version)?
        + 1;
    let start = end.checked_sub(n)?;
    let s = &rows[start..end];
    // a row without its command (a miss) carries no version; io held the last command
    let ok = s.iter().all(|r| {
        (!r.has_command || r.param_version == version)
            && (!quiet || r.act.iter().all(|a| *a == 0.0))
    });
    ok.then(|| s.to_vec())
}

fn h1(rows: &[&Row], fs: f64, opts: &WelchOptions, band: (f64, f64)) -> Result<Frd, String> {
    let stack: Vec<f64> = rows.iter().map(|r| r.stack).collect();
    let acc: Vec<f64> = rows.iter().map(|r| r.acc).collect();
    let (cs, ca) = (Channel::new("stack", "V"), Channel::new("acc", ""));
    estimate::h1(
        fs,
        &[Signal {
            channel: &cs,
            data: &stack,
        }],
        &[Signal {
            channel: &ca,
            data: &acc,
        }],
        opts,
        band,
    )
    .map_err(|e| e.to_string())
}

/// Before (version 0, quiet) and after (`version`), `n` samples each.
pub fn before_after(
    log: &LogReader,
    version: u64,
    n: usize,
    fs: f64,
    opts: &WelchOptions,
    modes_hz: &[f64],
) -> Result<BeforeAfter, String> {
    let rows: Vec<&Row> = log.rows().collect();
    let before = stretch(&rows, 0, n, true).ok_or(format!(
        "the log has no quiet open-loop stretch of {n} samples"
    ))?;
    let after = stretch(&rows, version, n, false).ok_or(format!(
        "the log has no stretch of {n} samples of version {version}"
    ))?;
    let band = (
        0.5 * modes_hz[0],
        (1.5 * modes_hz[modes_hz.len() - 1]).min(fs / 2.0),
    );
    let (b, a) = (h1(&before, fs, opts, band)?, h1(&after, fs, opts, band)?);
    let peak = |h: &Frd, k: usize| {
        let v: Vec<_> = (0..h.len()).map(|i| h.get(i, 0, 0)).collect();
        let (lo, hi) = window(modes_hz, k);
        peak_db(h.freqs_hz(), &v, lo, hi)
    };
    let modes = (0..modes_hz.len())
        .map(|k| LogMode {
            mode: k + 1,
            freq_hz: modes_hz[k],
            before_db: peak(&b, k),
            after_db: peak(&a, k),
        })
        .collect();
    Ok(BeforeAfter {
        before: b,
        after: a,
        modes,
    })
}
