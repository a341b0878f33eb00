//! `modalrt demo`: the whole cycle on the built-in simulated rig, in real time — io, loop,
//! logger and designer under the supervisor; the designer identifies the beam through the
//! running loop, designs the target modes, switches on and verifies; the demo then measures
//! before and after from the log itself ([`from_log`]) and plots the performance channel.

pub mod from_log;

use crate::frf::Frd;
use crate::frf::plot::{Curve, bode_panels};
use crate::log::LogReader;
use crate::rig::RigConfig;
use crate::runtime::process::designer::client::{DesignerClient, Progress};
use crate::runtime::process::designer::verify::{Verdict, estimator};
use crate::runtime::supervisor::rig::RigRun;
use from_log::BeforeAfter;
use num_complex::Complex64;
use serde_json::json;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// The shipped simulated rig (written into the demo directory).
pub const SIM_TOML: &str = include_str!("../../../../configs/sim.toml");

/// What to run.
#[derive(Debug, Clone)]
pub struct DemoOptions {
    /// Directory for the rig files, the log, the designer's state and the plot.
    pub dir: PathBuf,
    /// Target modes (1-based).
    pub targets: Vec<usize>,
    /// Identification time [s] (none: the rig file's).
    pub identify_seconds: Option<f64>,
    /// Lockstep instead of real time (tests).
    pub lockstep: bool,
}

/// What came out.
#[derive(Debug, Clone)]
pub struct DemoReport {
    /// The identified FRD (in the designer's state directory).
    pub frd: PathBuf,
    /// The version switched on.
    pub version: u64,
    /// The designer's verdict (prediction, its own before/after).
    pub verdict: Verdict,
    /// The demo's before/after from the log.
    pub log: BeforeAfter,
    /// The Bode plot.
    pub plot: PathBuf,
    /// Wall time [s].
    pub seconds: f64,
    /// The run's verdict (misses against the machine's floor, trips, gaps, restarts).
    pub run: crate::runtime::supervisor::verdict::Verdict,
    /// The log's audit: every command the loop sent recomputed by its kernel.
    pub audit: crate::log::replay::Report,
}

/// Why the demo failed.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    /// Files or configuration.
    #[error("{0}")]
    Setup(String),
    /// The rig stopped with an error.
    #[error("the rig: {0}")]
    Rig(String),
    /// The designer refused or failed (or rolled back).
    #[error("the designer: {0}")]
    Designer(String),
    /// The log could not be analysed.
    #[error("the log: {0}")]
    Log(String),
}

/// Writes the built-in rig files into `dir`; returns the rig file.
fn write_rig(dir: &Path, rig: &str) -> Result<PathBuf, DemoError> {
    let setup = |e: std::io::Error| DemoError::Setup(format!("{}: {e}", dir.display()));
    std::fs::create_dir_all(dir).map_err(setup)?;
    std::fs::write(
        dir.join("beam.toml"),
        crate::model::config::DEFAULT_BEAM_TOML,
    )
    .map_err(setup)?;
    let text = SIM_TOML.replacen("rig = \"sim\"", &format!("rig = \"{rig}\""), 1);
    let path = dir.join("sim.toml");
    std::fs::write(&path, text).map_err(setup)?;
    Ok(path)
}

/// Runs the demo; `progress(step, p)` follows each step.
pub fn run(
    opts: &DemoOptions,
    stop: Arc<AtomicBool>,
    progress: &mut dyn FnMut(&str, &Progress),
) -> Result<DemoReport, DemoError> {
    let t0 = Instant::now();
    let rig = format!("demo-{}", std::process::id());
    let config = write_rig(&opts.dir, &rig)?;
    let cfg = RigConfig::load(&config).map_err(|e| DemoError::Setup(e.to_string()))?;
    let _ = std::fs::remove_dir_all(opts.dir.join("log"));
    let _ = std::fs::remove_dir_all(opts.dir.join("run"));
    let run = RigRun {
        config,
        cfg: cfg.clone(),
        seconds: None,
        lockstep: opts.lockstep,
        params: None,
        disturbance: None,
        record: None,
        run_dir: opts.dir.join("run"),
        log_dir: Some(opts.dir.join("log")),
        log_dir_used: crate::log::writer::UsedDir::Refuse,
        log_rotate_mb: None,
        crio_address: None,
        floor_seconds: if opts.lockstep { 0.0 } else { 2.0 },
    };
    let rig_stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&rig_stop);
    let up = std::thread::spawn(move || {
        let r = run.run(flag).map_err(|e| e.to_string())?;
        r.end.map_err(|e| e.to_string())?;
        Ok::<_, String>(r.verdict)
    });
    let cycle = designer_cycle(&rig, opts, &stop, progress);
    let note = |what: &str| Progress {
        done: 0,
        total: 0,
        body: json!({ "phase": what }),
    };
    progress("stop", &note("stopping the rig"));
    rig_stop.store(true, Ordering::Relaxed);
    let ended = up
        .join()
        .map_err(|_| DemoError::Rig("the supervisor panicked".into()))?;
    let (frd, version, verdict) = cycle?;
    let run_verdict = ended.map_err(DemoError::Rig)?;
    progress("measure", &note("measuring before and after from the log"));
    let log = LogReader::open(&opts.dir.join("log")).map_err(|e| DemoError::Log(e.to_string()))?;
    let modes: Vec<f64> = verdict.modes.iter().map(|m| m.freq_hz).collect();
    let d = cfg.designer.clone().unwrap_or_default();
    let (n, welch) = estimator(&d, &cfg.io.disturbance, cfg.rate_hz);
    let ba = from_log::before_after(&log, version, n, cfg.rate_hz, &welch, &modes)
        .map_err(DemoError::Log)?;
    let plot = opts.dir.join("demo_bode.svg");
    let set = opts
        .dir
        .join("run/designer")
        .join(format!("set-v{version}.toml"));
    let pred = predicted(&frd, &set);
    plot_before_after(&plot, &ba, pred.as_ref(), &modes).map_err(DemoError::Log)?;
    plot_before_after(&plot.with_extension("png"), &ba, pred.as_ref(), &modes)
        .map_err(DemoError::Log)?;
    progress(
        "replay",
        &note("replaying the log through the loop's kernel"),
    );
    let mode = crate::log::replay::Mode::Audit;
    let audit = crate::log::replay::replay(&log.log, mode, (0, u64::MAX), &mut |_| {})
        .map_err(|e| DemoError::Log(e.to_string()))?;
    Ok(DemoReport {
        audit,
        frd,
        version,
        verdict,
        log: ba,
        plot,
        seconds: t0.elapsed().as_secs_f64(),
        run: run_verdict,
    })
}

/// Identify, then apply: (FRD, version, verdict).
fn designer_cycle(
    rig: &str,
    opts: &DemoOptions,
    stop: &AtomicBool,
    progress: &mut dyn FnMut(&str, &Progress),
) -> Result<(PathBuf, u64, Verdict), DemoError> {
    let d = |e: String| DemoError::Designer(e);
    let mut c = DesignerClient::new(rig).map_err(|e| d(e.to_string()))?;
    c.answer = Duration::from_secs(20); // the rig is starting
    let id = c
        .call(
            &json!({"op": "identify", "seconds": opts.identify_seconds}),
            |p| progress("identify", p),
        )
        .map_err(|e| d(e.to_string()))?;
    if stop.load(Ordering::Relaxed) {
        return Err(d("interrupted".into()));
    }
    let frd = PathBuf::from(id["frd"].as_str().unwrap_or_default());
    let r = c
        .call(&json!({"op": "apply", "targets": opts.targets}), |p| {
            progress("apply", p)
        })
        .map_err(|e| d(e.to_string()))?;
    let version = r["version"]
        .as_u64()
        .ok_or_else(|| d("no version in the reply".into()))?;
    let verdict: Verdict =
        serde_json::from_value(r["verdict"].clone()).map_err(|e| d(e.to_string()))?;
    Ok((frd, version, verdict))
}

/// The closed loop the design predicted on the identified FRD: (frequencies, stack → acc).
fn predicted(frd: &Path, set: &Path) -> Option<(Vec<f64>, Vec<Complex64>)> {
    let frd = crate::frf::read(frd).ok()?;
    let set = crate::control::params::ParamSet::load(set).ok()?;
    crate::design::plot::predicted_perf(&frd, &set).map(|(f, _, closed)| (f, closed))
}

/// Before and after from the log, the design's prediction dashed, the modes marked.
fn plot_before_after(
    path: &Path,
    ba: &BeforeAfter,
    prediction: Option<&(Vec<f64>, Vec<Complex64>)>,
    modes: &[f64],
) -> Result<(), String> {
    let values = |h: &Frd| {
        (0..h.len())
            .map(|k| h.get(k, 0, 0))
            .collect::<Vec<Complex64>>()
    };
    let (b, a) = (values(&ba.before), values(&ba.after));
    let mut curves = vec![
        Curve {
            label: "before (open loop, from the log)".into(),
            freqs: ba.before.freqs_hz(),
            values: &b,
            color: plotters::style::RGBColor(120, 120, 120),
            dashed: false,
        },
        Curve {
            label: "after (modal control, from the log)".into(),
            freqs: ba.after.freqs_hz(),
            values: &a,
            color: plotters::style::RGBColor(200, 30, 30),
            dashed: false,
        },
    ];
    if let Some((f, v)) = prediction {
        curves.push(Curve {
            label: "after, predicted from the identified FRD".into(),
            freqs: f,
            values: v,
            color: plotters::style::RGBColor(30, 30, 200),
            dashed: true,
        });
    }
    let marks = crate::design::plot::mode_markers(modes);
    let fig = crate::figure::Figure {
        width: 1000,
        panels: bode_panels("stack → acc, measured before and after", &curves, &marks),
    };
    crate::figure::write(&fig, path)
}
