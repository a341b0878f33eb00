//! A what-if set's closed loop, beside the loop the log measured: re-simulated on the rig's
//! beam model driven by the logged stack disturbance (the loop's one-sample delay, the kernel
//! itself, the logged excitation), or predicted from an FRD ([`super::predict`]). Each mode's
//! stack → acc peak: measured in the log, predicted for the log's own set, for the what-if set,
//! and with no controller.

use super::predict::{self, LoopPlant, ModalLoop};
use crate::control::kernel::{MAX_CHANNELS, MAX_MODAL};
use crate::control::{Kernel, ParamSet, Prepared};
use crate::frf::estimate::{self, Signal, WelchOptions, Window};
use crate::frf::{Channel, Frd};
use crate::log::LogFiles;
use crate::log::reader::Item;
use num_complex::Complex64;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;

/// Most samples a re-simulation or a measured H1 takes (300 s at 10 kHz; the rest is left out
/// and said so).
pub const MAX_SAMPLES: usize = 3_000_000;

/// One mode's stack → acc peaks [dB].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ModePeaks {
    /// 1-based mode.
    pub mode: usize,
    /// Its frequency [Hz].
    pub freq_hz: f64,
    /// Measured in the log (its set).
    pub measured_db: f64,
    /// Predicted with no controller.
    pub open_db: f64,
    /// Predicted with the log's set.
    pub logged_set_db: f64,
    /// Predicted with the what-if set.
    pub what_if_db: f64,
    /// What-if minus the log's set, predicted.
    pub change_db: f64,
}

/// The closed-loop comparison.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ClosedLoop {
    /// `model <rig file>` or `frd <file>`.
    pub source: String,
    /// The log's set version the prediction compares with (the first in the range).
    pub logged_version: u64,
    /// Samples used.
    pub samples: usize,
    /// Whether the range was longer than [`MAX_SAMPLES`] (the rest left out).
    pub cut: bool,
    /// Per mode.
    pub modes: Vec<ModePeaks>,
}

impl std::fmt::Display for ClosedLoop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "closed loop ({}, {} samples{}): stack → acc peaks [dB]",
            self.source,
            self.samples,
            if self.cut {
                ", the range cut to its first 300 s"
            } else {
                ""
            }
        )?;
        writeln!(
            f,
            "  mode    f [Hz]  measured (v{v})  predicted: none   v{v}   what-if   change",
            v = self.logged_version
        )?;
        for m in &self.modes {
            writeln!(
                f,
                "  {:>4} {:>9.2} {:>15.2} {:>16.2} {:>6.2} {:>9.2} {:>+8.2}",
                m.mode,
                m.freq_hz,
                m.measured_db,
                m.open_db,
                m.logged_set_db,
                m.what_if_db,
                m.change_db
            )?;
        }
        Ok(())
    }
}

/// Why there is no comparison.
#[derive(Debug, thiserror::Error)]
pub enum WhatIfError {
    /// The log could not be read, or holds nothing usable in the range.
    #[error("{0}")]
    Log(String),
    /// The model, FRD or a set is unusable.
    #[error("{0}")]
    Input(String),
}

/// What the log holds in the range, for the comparison.
struct Logged {
    fs: f64,
    stack: Vec<f64>,
    acc: Vec<f64>,
    exc: Vec<[f64; MAX_CHANNELS]>,
    version: u64,
    set: Option<ParamSet>,
    cut: bool,
}

/// Reads the range's stack, acc and excitation and the set of its first command.
fn logged(log: &LogFiles, (from, to): (u64, u64)) -> Result<Logged, WhatIfError> {
    let err = |e: crate::log::reader::LogReadError| WhatIfError::Log(e.to_string());
    let mut texts: BTreeMap<u64, String> = BTreeMap::new();
    let mut l = Logged {
        fs: log.header().map_or(10_000.0, |h| h.fs_hz),
        stack: Vec::new(),
        acc: Vec::new(),
        exc: Vec::new(),
        version: u64::MAX,
        set: None,
        cut: false,
    };
    let mut s = log.stream();
    while let Some(item) = s.next_item().map_err(err)? {
        match item {
            Item::Event { text, .. } if texts.len() < 10_000 => {
                if let Some((v, t)) = crate::log::replay::set_in(&text) {
                    texts.entry(v).or_insert_with(|| t.to_string());
                }
            }
            Item::Rows(rows) => {
                for r in rows.iter().filter(|r| (from..=to).contains(&r.seq)) {
                    if l.stack.len() == MAX_SAMPLES {
                        l.cut = true;
                        break;
                    }
                    if l.version == u64::MAX && r.has_command {
                        l.version = r.param_version;
                    }
                    let mut e = [0.0; MAX_CHANNELS];
                    let n = r.exc.len().min(MAX_CHANNELS);
                    e[..n].copy_from_slice(&r.exc[..n]);
                    l.stack.push(r.stack);
                    l.acc.push(r.acc);
                    l.exc.push(e);
                }
                if l.cut || rows.last().is_some_and(|r| r.seq >= to) {
                    break;
                }
            }
            _ => {}
        }
    }
    if l.stack.len() < 4096 {
        return Err(WhatIfError::Log(format!(
            "{} samples in the range: too few for an FRF (≥ 4096)",
            l.stack.len()
        )));
    }
    if l.version != u64::MAX && l.version > 0 {
        let t = texts.get(&l.version).ok_or_else(|| {
            WhatIfError::Log(format!("version {}'s set is not in the log", l.version))
        })?;
        l.set = Some(
            ParamSet::from_toml_str(t, "the log's set")
                .map_err(|e| WhatIfError::Log(e.to_string()))?,
        );
    }
    if l.version == u64::MAX {
        l.version = 0; // no command in the range: the open loop
    }
    Ok(l)
}

/// Welch segments of H1: the longest power of two with ≥ 8 of them in the record, 1 024 …
/// 65 536 (0.15 Hz at 10 kHz; a lightly damped peak narrower than that reads low — in the
/// measured column and the re-simulated ones alike, as the same estimator makes them).
fn nperseg(n: usize) -> usize {
    ((n / 8).max(2).next_power_of_two() / 2).clamp(1024, 65_536)
}

/// `band` narrowed to where the stack drives the structure (its PSD within 60 dB of its peak).
fn excited(fs: f64, stack: &[f64], band: (f64, f64)) -> (f64, f64) {
    let Some(p) = crate::frf::psd::welch_psd(&[stack], fs, nperseg(stack.len())) else {
        return band;
    };
    let peak = p.density.iter().skip(1).copied().fold(0.0, f64::max);
    let above: Vec<f64> = (1..p.density.len())
        .filter(|&k| p.density[k] > peak * 1e-6)
        .map(|k| p.freqs[k])
        .collect();
    match (above.first(), above.last()) {
        (Some(lo), Some(hi)) => (band.0.max(*lo), band.1.min(*hi)),
        _ => band,
    }
}

/// stack → acc H1 of two equally long records, on the bins of `band`.
fn h1(fs: f64, stack: &[f64], acc: &[f64], band: (f64, f64)) -> Result<Frd, WhatIfError> {
    let opts = WelchOptions {
        nperseg: nperseg(stack.len()),
        overlap: 0.5,
        window: Window::Hann,
        detrend: true,
    };
    let (ci, co) = (Channel::new("stack", "V"), Channel::new("acc", "m/s²"));
    let ins = [Signal {
        channel: &ci,
        data: stack,
    }];
    let outs = [Signal {
        channel: &co,
        data: acc,
    }];
    estimate::h1(fs, &ins, &outs, &opts, band).map_err(|e| WhatIfError::Log(e.to_string()))
}

/// Each mode's peak of `h` (one column of values on `freqs`); NaN (`null` in JSON) where no
/// frequency of the grid lies in the mode's window.
fn peaks(freqs: &[f64], h: &[Complex64], modes: &[f64]) -> Vec<f64> {
    (0..modes.len())
        .map(|k| {
            let (lo, hi) = predict::window(modes, k);
            match freqs.iter().any(|f| (lo..=hi).contains(f)) {
                true => predict::peak_db(freqs, h, lo, hi),
                false => f64::NAN,
            }
        })
        .collect()
}

fn column(f: &Frd) -> Vec<Complex64> {
    (0..f.len()).map(|k| f.get(k, 0, 0)).collect()
}

fn prepared(p: &ParamSet) -> Result<Prepared, WhatIfError> {
    crate::log::replay::prepare(p).map_err(WhatIfError::Input)
}

/// The closed loop of `set` re-simulated on the beam model of rig file `rig`, driven by the
/// logged stack (and excitation), beside the log's set and no controller, started from rest.
pub fn resimulate(
    log: &LogFiles,
    set: &ParamSet,
    rig: &Path,
    range: (u64, u64),
) -> Result<ClosedLoop, WhatIfError> {
    let cfg = crate::rig::RigConfig::load(rig).map_err(|e| WhatIfError::Input(e.to_string()))?;
    let beam = cfg
        .beam_config()
        .map_err(|e| WhatIfError::Input(e.to_string()))?;
    let modes: Vec<f64> = crate::model::modal::ModalModel::from_config(&beam)
        .map_err(|e| WhatIfError::Input(e.to_string()))?
        .frequencies_hz();
    let l = logged(log, range)?;
    let (na, ns) = (set.n_actuators, set.n_sensors);
    if beam.patches.len() != na || na != ns || (beam.sim.rate_hz - l.fs).abs() > 1e-9 * l.fs {
        return Err(WhatIfError::Input(format!(
            "{}: {} patches at {} Hz, the set has {na} actuators and the log {} Hz",
            rig.display(),
            beam.patches.len(),
            beam.sim.rate_hz,
            l.fs
        )));
    }
    let modes: Vec<f64> = modes.into_iter().filter(|f| *f < 0.45 * l.fs).collect();
    let open = Prepared::open_loop(na, ns, set.actuator_limit_v);
    let logged_set = l.set.as_ref().map_or(Ok(open), prepared)?;
    let mut accs = Vec::new();
    for p in [open, logged_set, prepared(set)?] {
        accs.push(simulate(&beam, p, &l)?);
    }
    let wide = (
        0.5 * modes.first().copied().unwrap_or(1.0),
        (1.2 * modes.last().copied().unwrap_or(100.0)).min(0.45 * l.fs),
    );
    let band = excited(l.fs, &l.stack, wide);
    let modes: Vec<f64> = modes
        .into_iter()
        .filter(|f| (band.0..=band.1).contains(f))
        .collect();
    let measured = h1(l.fs, &l.stack, &l.acc, band)?;
    let freqs = measured.freqs_hz().to_vec();
    let mut sims = Vec::new();
    for a in &accs {
        sims.push(peaks(
            &freqs,
            &column(&h1(l.fs, &l.stack, a, band)?),
            &modes,
        ));
    }
    let meas = peaks(&freqs, &column(&measured), &modes);
    Ok(table(
        format!("model {}", rig.display()),
        &l,
        &modes,
        &meas,
        &sims,
    ))
}

fn table(source: String, l: &Logged, modes: &[f64], meas: &[f64], p: &[Vec<f64>]) -> ClosedLoop {
    ClosedLoop {
        source,
        logged_version: l.version,
        samples: l.stack.len(),
        cut: l.cut,
        modes: (0..modes.len())
            .map(|k| ModePeaks {
                mode: k + 1,
                freq_hz: modes[k],
                measured_db: meas[k],
                open_db: p[0][k],
                logged_set_db: p[1][k],
                what_if_db: p[2][k],
                change_db: p[2][k] - p[1][k],
            })
            .collect(),
    }
}

/// The beam in closed loop with kernel `p` (fully enabled), as io and the loop run it: sample
/// k applies the command that answered sample k − 1 with the logged stack; returns acc.
fn simulate(
    beam: &crate::model::config::BeamConfig,
    p: Prepared,
    l: &Logged,
) -> Result<Vec<f64>, WhatIfError> {
    let mut sim = crate::model::sim::Simulator::from_config(beam)
        .map_err(|e| WhatIfError::Input(e.to_string()))?;
    let (na, ns) = (p.n_actuators, p.n_sensors);
    let mut k = Kernel::new(p, 0);
    k.set_enabled(true);
    let (mut u_in, mut y_out) = (vec![0.0; sim.n_inputs()], vec![0.0; sim.n_outputs()]);
    let mut cmd = [0.0; MAX_CHANNELS];
    let mut acc = Vec::with_capacity(l.stack.len());
    for (stack, exc) in l.stack.iter().zip(&l.exc) {
        u_in[..na].copy_from_slice(&cmd[..na]);
        u_in[na] = *stack;
        sim.measure(&u_in, &mut y_out);
        let mut y = [0.0; MAX_CHANNELS];
        y[..ns].copy_from_slice(&y_out[..ns]);
        acc.push(y_out[ns]);
        let (mut my, mut mu) = ([0.0; MAX_MODAL], [0.0; MAX_MODAL]);
        k.step(&y, exc, &mut cmd, &mut my, &mut mu);
        sim.advance();
    }
    Ok(acc)
}

/// The closed loop of `set` and of the log's set predicted from FRD file `frd` (inputs: the
/// actuators, then the stack; outputs: the sensors, then acc; the loop's one-sample delay).
pub fn predict(
    log: &LogFiles,
    set: &ParamSet,
    frd: &Path,
    range: (u64, u64),
) -> Result<ClosedLoop, WhatIfError> {
    let g =
        crate::frf::read(frd).map_err(|e| WhatIfError::Input(format!("{}: {e}", frd.display())))?;
    let (na, ns) = (set.n_actuators, set.n_sensors);
    if g.nu() != na + 1 || g.ny() != ns + 1 {
        return Err(WhatIfError::Input(format!(
            "{}: {} × {}; want {} outputs (the sensors, then acc) × {} inputs (the actuators, then the stack)",
            frd.display(),
            g.ny(),
            g.nu(),
            ns + 1,
            na + 1
        )));
    }
    let sel = |o: Vec<usize>, i: Vec<usize>| {
        g.select(&o, &i)
            .map_err(|e| WhatIfError::Input(e.to_string()))
    };
    let plant = LoopPlant {
        g_yu: sel((0..ns).collect(), (0..na).collect())?,
        g_yw: sel((0..ns).collect(), vec![na])?,
        g_zu: sel(vec![ns], (0..na).collect())?,
        g_zw: sel(vec![ns], vec![na])?,
    };
    let l = logged(log, range)?;
    let modes = modes_of(set, l.set.as_ref());
    if modes.is_empty() {
        return Err(WhatIfError::Input(
            "no modes: the sets' reports list none and their channels target none".into(),
        ));
    }
    let closed = |p: &ParamSet| predict::closed_loop(&plant, &ModalLoop::from_params(p, 1));
    let what_if = closed(set);
    let freqs = what_if.freqs_hz.clone();
    let logged_p = l
        .set
        .as_ref()
        .map_or(what_if.open.clone(), |s| closed(s).closed);
    let sims = vec![
        peaks(&freqs, &what_if.open, &modes),
        peaks(&freqs, &logged_p, &modes),
        peaks(&freqs, &what_if.closed, &modes),
    ];
    let band = excited(
        l.fs,
        &l.stack,
        (
            freqs.first().copied().unwrap_or(1.0),
            freqs.last().copied().unwrap_or(100.0).min(0.45 * l.fs),
        ),
    );
    let measured = h1(l.fs, &l.stack, &l.acc, band)?;
    let meas = peaks(measured.freqs_hz(), &column(&measured), &modes);
    Ok(table(
        format!("frd {}", frd.display()),
        &l,
        &modes,
        &meas,
        &sims,
    ))
}

/// The modes a set's report lists, or the channels' targets.
fn modes_of(set: &ParamSet, logged: Option<&ParamSet>) -> Vec<f64> {
    let from_report = |s: &ParamSet| -> Option<Vec<f64>> {
        let m = s.report.as_ref()?.get("modes_hz")?.as_array()?;
        Some(
            m.iter()
                .filter_map(|v| v.as_float())
                .filter(|f| f.is_finite() && *f > 0.0)
                .collect(),
        )
    };
    if let Some(m) = from_report(set)
        .or_else(|| logged.and_then(from_report))
        .filter(|m| !m.is_empty())
    {
        return m;
    }
    let mut m: Vec<f64> = set
        .channels
        .iter()
        .chain(logged.into_iter().flat_map(|s| &s.channels))
        .map(|c| c.target_hz)
        .filter(|f| f.is_finite() && *f > 0.0)
        .collect();
    m.sort_by(f64::total_cmp);
    m.dedup_by(|a, b| (*a - *b).abs() < 1e-6 * *b);
    m
}
