//! `modalrt up | status | params publish | latency report`: the runtime from the command line.

use clap::{Args, Subcommand};
use modalrt::control::params::ParamSet;
use modalrt::ipc::payload::ParamsMsg;
use modalrt::ipc::{Endpoints, Status, cleanup_dead_nodes};
use modalrt::rig::{RigConfig, service_binary};
use modalrt::rt::{now_ns, signals};
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::sync::atomic::Ordering;
use std::time::Duration;

/// Start io and loop (separate processes) on a rig.
#[derive(Debug, Args)]
pub struct UpArgs {
    /// Rig runtime configuration, e.g. configs/sim.toml.
    config: PathBuf,
    /// Override the rig name (service prefix modalrt/<rig>/…).
    #[arg(long)]
    rig: Option<String>,
    /// Run this long (lockstep: simulated seconds = N × rate samples); default: until Ctrl-C.
    #[arg(long)]
    seconds: Option<f64>,
    /// Lockstep: no wall clock, bit-reproducible.
    #[arg(long)]
    lockstep: bool,
    /// Parameter set the loop starts with (default: open loop).
    #[arg(long)]
    params: Option<PathBuf>,
    /// Stack disturbance: none, random, sweep, impulse (default: the config's).
    #[arg(long)]
    disturbance: Option<String>,
    /// io writes every sample to this CSV on exit.
    #[arg(long)]
    record: Option<PathBuf>,
    /// Latency histograms and summaries go here (default: modalrt-run/<rig>).
    #[arg(long)]
    latency_dir: Option<PathBuf>,
    /// Start the logger too, recording every sample into this directory.
    #[arg(long)]
    log_dir: Option<PathBuf>,
}

/// Runtime helpers.
#[derive(Debug, Subcommand)]
pub enum ParamsCmd {
    /// Publish a parameter-set file to a running loop and report whether it was accepted.
    Publish {
        /// Parameter-set file (TOML, as written by `modalrt design`).
        file: PathBuf,
        /// Rig name.
        #[arg(long, default_value = "sim")]
        rig: String,
        /// Activate on the cycle answering this sample (default: as soon as validated).
        #[arg(long, default_value_t = 0)]
        activate_at: u64,
        /// How long to wait for the loop's verdict [s].
        #[arg(long, default_value_t = 5.0)]
        timeout: f64,
    },
}

/// Latency tools.
#[derive(Debug, Subcommand)]
pub enum LatencyCmd {
    /// Print (and plot) the percentiles written by io and loop on exit.
    Report {
        /// Directory with *_summary.json and *.hgrm files.
        dir: PathBuf,
        /// Percentile plot (SVG).
        #[arg(long)]
        plot: Option<PathBuf>,
        /// JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
}

fn terminate(child: &mut Child) {
    // SAFETY: plain kill(2) on our own child's pid
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
}

/// A child that is stopped (SIGTERM, then waited for) if `up` leaves early on an error.
struct Guard(Option<Child>);

impl Guard {
    /// Stops the child now and returns whether it exited successfully.
    fn stop(&mut self) -> std::io::Result<bool> {
        match self.0.take() {
            Some(mut c) => {
                terminate(&mut c);
                Ok(c.wait()?.success())
            }
            None => Ok(true),
        }
    }
}

impl Drop for Guard {
    fn drop(&mut self) {
        let _ = self.stop();
    }
}

pub fn run_up(a: UpArgs) -> Result<(), Box<dyn std::error::Error>> {
    let cfg = RigConfig::load_as(&a.config, a.rig.as_deref())?;
    if let Some(p) = &a.params {
        // fail early with the reason, before any process starts
        let beam = cfg.beam_config()?;
        let set = ParamSet::load(p)?;
        set.validate(
            beam.patches.len(),
            beam.patches.len(),
            cfg.rate_hz,
            &cfg.control.limits,
            None,
        )
        .map_err(|e| format!("{}: {e}", p.display()))?;
    }
    let (ok, failed) = cleanup_dead_nodes().unwrap_or((0, 0));
    if ok + failed > 0 {
        eprintln!(
            "modalrt up: removed stale resources of {ok} dead iceoryx2 nodes ({failed} failed)"
        );
    }
    let stop = signals::termination_flag();
    let dir = a
        .latency_dir
        .clone()
        .unwrap_or_else(|| PathBuf::from("modalrt-run").join(&cfg.rig));
    let common = |cmd: &mut Command| {
        cmd.arg(&a.config)
            .arg("--rig")
            .arg(&cfg.rig)
            .arg("--latency-dir")
            .arg(&dir);
        if a.lockstep {
            cmd.arg("--lockstep");
        }
    };
    let mut logger = match &a.log_dir {
        Some(d) => {
            let mut c = Command::new(service_binary("modalrt-logger")?);
            c.arg(&a.config)
                .arg("--rig")
                .arg(&cfg.rig)
                .arg("--log-dir")
                .arg(d);
            let child = Guard(Some(
                c.spawn()
                    .map_err(|e| format!("cannot start modalrt-logger: {e}"))?,
            ));
            // the logger subscribes before io publishes sample 0: wait for its first status
            let seen = collect_status(&cfg.rig, Duration::from_millis(1500)).unwrap_or_default();
            if !seen.iter().any(|s| s.source == Status::LOGGER) {
                eprintln!("modalrt up: warning: no status from the logger yet; starting anyway");
            }
            Some(child)
        }
        None => None,
    };
    let mut lp = Command::new(service_binary("modalrt-loop")?);
    common(&mut lp);
    if let Some(p) = &a.params {
        lp.arg("--params").arg(p);
    }
    let mut loop_child = lp
        .spawn()
        .map_err(|e| format!("cannot start modalrt-loop: {e}"))?;
    let mut io = Command::new(service_binary("modalrt-io")?);
    common(&mut io);
    if let Some(s) = a.seconds {
        io.arg("--seconds").arg(s.to_string());
    }
    if let Some(d) = &a.disturbance {
        io.arg("--disturbance").arg(d);
    }
    if let Some(r) = &a.record {
        io.arg("--record").arg(r);
    }
    let mut io_child = match io.spawn() {
        Ok(c) => c,
        Err(e) => {
            terminate(&mut loop_child);
            let _ = loop_child.wait();
            return Err(format!("cannot start modalrt-io: {e}").into());
        }
    };
    eprintln!(
        "modalrt up: rig '{}' — io pid {}, loop pid {}{}",
        cfg.rig,
        io_child.id(),
        loop_child.id(),
        if a.lockstep { " (lockstep)" } else { "" }
    );
    let mut io_status = None;
    let mut loop_status = None;
    loop {
        if io_status.is_none() {
            io_status = io_child.try_wait()?;
        }
        if loop_status.is_none() {
            loop_status = loop_child.try_wait()?;
        }
        if stop.load(Ordering::Relaxed) || io_status.is_some() {
            break;
        }
        if loop_status.is_some() {
            eprintln!(
                "modalrt up: the loop exited ({}); io runs on with its watchdog — stopping",
                loop_status.unwrap_or_default()
            );
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    if io_status.is_none() {
        terminate(&mut io_child);
        io_status = Some(io_child.wait()?);
    }
    if loop_status.is_none() {
        terminate(&mut loop_child);
        loop_status = Some(loop_child.wait()?);
    }
    let logger_ok = match logger.as_mut() {
        Some(l) => l.stop()?,
        None => true,
    };
    eprintln!("modalrt up: latency files in {}", dir.display());
    let (io_s, loop_s) = (
        io_status.unwrap_or_default(),
        loop_status.unwrap_or_default(),
    );
    if !io_s.success() || !loop_s.success() || !logger_ok {
        return Err(format!(
            "io exited with {io_s}, loop with {loop_s}{}",
            if logger_ok { "" } else { ", the logger failed" }
        )
        .into());
    }
    Ok(())
}

fn collect_status(rig: &str, wait: Duration) -> Result<Vec<Status>, Box<dyn std::error::Error>> {
    let ep = Endpoints::new(rig, "modalrt-status-cli")?;
    let f = ep.status()?;
    let sub = Endpoints::subscriber(&f, 64)?;
    let mut latest: Vec<Status> = Vec::new();
    let end = now_ns() + wait.as_nanos() as u64;
    while now_ns() < end {
        while let Some(s) = sub.receive().map_err(|e| format!("{e:?}"))? {
            let s = *s;
            match latest.iter_mut().find(|x| x.source == s.source) {
                Some(x) if s.seq >= x.seq || s.t_ns > x.t_ns => *x = s,
                Some(_) => {}
                None => latest.push(s),
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    latest.sort_by_key(|s| s.source);
    Ok(latest)
}

fn source_name(s: u32) -> &'static str {
    match s {
        Status::IO => "io",
        Status::LOOP => "loop",
        Status::LOGGER => "logger",
        Status::DESIGNER => "designer",
        _ => "?",
    }
}

pub fn run_status(rig: &str, json: bool) -> Result<(), Box<dyn std::error::Error>> {
    let st = collect_status(rig, Duration::from_millis(400))?;
    if st.is_empty() {
        return Err(format!("no status on modalrt/{rig}/status: is the rig running?").into());
    }
    if json {
        let v: Vec<_> = st
            .iter()
            .map(|s| {
                let names = s.stage_names();
                let stages: serde_json::Map<String, serde_json::Value> = names
                    .iter()
                    .zip(&s.stages)
                    .map(|(n, x)| (n.clone(), serde_json::json!({"count": x.count, "p50_ns": x.p50_ns, "p99_ns": x.p99_ns, "p999_ns": x.p999_ns, "max_ns": x.max_ns})))
                    .collect();
                serde_json::json!({
                    "source": source_name(s.source), "cycles": s.cycles, "misses": s.misses, "last_seq": s.last_seq,
                    "active_version": s.active_version, "last_seen_version": s.last_seen_version,
                    "rejected_version": s.rejected_version, "gaps": s.gaps,
                    "watchdog": s.flags & Status::WATCHDOG != 0, "lockstep": s.flags & Status::LOCKSTEP != 0,
                    "message": s.message(), "stages": stages,
                })
            })
            .collect();
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    for s in &st {
        println!(
            "{:<6} cycles {:>10}  misses {:>6}  last seq {:>10}  params v{}{}  gaps {}{}{}",
            source_name(s.source),
            s.cycles,
            s.misses,
            s.last_seq,
            s.active_version,
            if s.source == Status::LOOP {
                format!(
                    " (seen v{}, rejected v{})",
                    s.last_seen_version, s.rejected_version
                )
            } else {
                String::new()
            },
            s.gaps,
            if s.flags & Status::WATCHDOG != 0 {
                "  WATCHDOG"
            } else {
                ""
            },
            if s.flags & Status::LOCKSTEP != 0 {
                "  lockstep"
            } else {
                ""
            },
        );
        for (n, x) in s.stage_names().iter().zip(&s.stages) {
            println!(
                "       {:<18} n {:>9}  p50 {:>8.2} µs  p99 {:>8.2} µs  p99.9 {:>8.2} µs  max {:>9.2} µs",
                n,
                x.count,
                x.p50_ns as f64 / 1e3,
                x.p99_ns as f64 / 1e3,
                x.p999_ns as f64 / 1e3,
                x.max_ns as f64 / 1e3
            );
        }
        let m = s.message();
        if !m.is_empty() {
            println!("       {m}");
        }
    }
    Ok(())
}

pub fn run_params(cmd: ParamsCmd) -> Result<(), Box<dyn std::error::Error>> {
    let ParamsCmd::Publish {
        file,
        rig,
        activate_at,
        timeout,
    } = cmd;
    let set = ParamSet::load(&file)?;
    let mut msg = ParamsMsg::from_params(&set, activate_at)?;
    let ep = Endpoints::new(&rig, "modalrt-params-cli")?;
    let pf = ep.params()?;
    let publisher = Endpoints::publisher(&pf)?;
    let sf = ep.status()?;
    let status = Endpoints::subscriber(&sf, 64)?;
    msg.t_pub_ns = now_ns();
    publisher
        .send_copy(msg)
        .map_err(|e| format!("publishing: {e:?}"))?;
    let end = now_ns() + (timeout * 1e9) as u64;
    use iceoryx2::port::update_connections::UpdateConnections;
    while now_ns() < end {
        let _ = publisher.update_connections();
        while let Some(s) = status.receive().map_err(|e| format!("{e:?}"))? {
            if s.source != Status::LOOP || s.t_ns < msg.t_pub_ns {
                continue;
            }
            // the loop clears `rejected_version` when it accepts a set
            let rejected = s.rejected_version == set.version;
            let seen = s.last_seen_version >= set.version && !rejected;
            if seen && (s.active_version == set.version || activate_at > 0) {
                println!("loop accepted version {} ({})", set.version, s.message());
                return Ok(());
            }
            if rejected {
                return Err(
                    format!("loop rejected version {}: {}", set.version, s.message()).into(),
                );
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    Err(
        format!("no verdict from a loop on modalrt/{rig} within {timeout} s (is it running?)")
            .into(),
    )
}

pub fn run_latency(cmd: LatencyCmd) -> Result<(), Box<dyn std::error::Error>> {
    let LatencyCmd::Report { dir, plot, json } = cmd;
    let mut summaries = Vec::new();
    for e in std::fs::read_dir(&dir).map_err(|e| format!("cannot read {}: {e}", dir.display()))? {
        let p = e?.path();
        if p.file_name()
            .and_then(|n| n.to_str())
            .is_some_and(|n| n.ends_with("_summary.json"))
        {
            let text = std::fs::read_to_string(&p)?;
            let s: modalrt::rt::latency::RunSummary =
                serde_json::from_str(&text).map_err(|e| format!("{}: {e}", p.display()))?;
            summaries.push(s);
        }
    }
    if summaries.is_empty() {
        return Err(format!("no *_summary.json in {}", dir.display()).into());
    }
    summaries.sort_by(|a, b| a.process.cmp(&b.process));
    if json {
        println!("{}", serde_json::to_string_pretty(&summaries)?);
    } else {
        println!(
            "{:<6} {:<18} {:>10} {:>9} {:>9} {:>9} {:>9} {:>10} {:>10}",
            "proc",
            "stage",
            "count",
            "p50 µs",
            "p99 µs",
            "p99.9 µs",
            "p99.99 µs",
            "max µs",
            "> deadline"
        );
        for s in &summaries {
            for (name, x) in &s.stages {
                let over = if x.over_deadline > 0 {
                    x.over_deadline.to_string()
                } else {
                    "-".into()
                };
                println!(
                    "{:<6} {:<18} {:>10} {:>9.2} {:>9.2} {:>9.2} {:>9.2} {:>10.2} {:>10}",
                    s.process,
                    name,
                    x.count,
                    x.p50_ns as f64 / 1e3,
                    x.p99_ns as f64 / 1e3,
                    x.p999_ns as f64 / 1e3,
                    x.p9999_ns as f64 / 1e3,
                    x.max_ns as f64 / 1e3,
                    over
                );
            }
            println!("{:<6} cycles {} misses {}", s.process, s.cycles, s.misses);
        }
    }
    if let Some(p) = plot {
        plot_percentiles(&dir, &p)?;
        eprintln!("wrote {}", p.display());
    }
    Ok(())
}

/// Percentile curves (value vs 1/(1 − p), log x) of every .hgrm file in `dir`.
fn plot_percentiles(dir: &Path, out: &Path) -> Result<(), Box<dyn std::error::Error>> {
    use plotters::prelude::*;
    let mut curves: Vec<(String, Vec<(f64, f64)>)> = Vec::new();
    for e in std::fs::read_dir(dir)? {
        let p = e?.path();
        if p.extension().and_then(|x| x.to_str()) != Some("hgrm") {
            continue;
        }
        let name = p
            .file_stem()
            .and_then(|n| n.to_str())
            .unwrap_or("?")
            .to_string();
        let pts: Vec<(f64, f64)> = std::fs::read_to_string(&p)?
            .lines()
            .filter_map(|l| {
                let t: Vec<&str> = l.split_whitespace().collect();
                if t.len() == 4 {
                    Some((t[3].parse::<f64>().ok()?, t[0].parse::<f64>().ok()?))
                } else {
                    None
                }
            })
            .collect();
        if !pts.is_empty() {
            curves.push((name, pts));
        }
    }
    curves.sort_by(|a, b| a.0.cmp(&b.0));
    let xmax = curves
        .iter()
        .flat_map(|c| c.1.iter().map(|p| p.0))
        .fold(10.0, f64::max);
    let ymax = curves
        .iter()
        .flat_map(|c| c.1.iter().map(|p| p.1))
        .fold(1.0, f64::max);
    let root = SVGBackend::new(out, (1000, 600)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption("Latency percentiles", ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d((1.0..xmax).log_scale(), (0.01..ymax * 1.5).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("1/(1 − percentile)  (10 = p90, 100 = p99, 1000 = p99.9)")
        .y_desc("latency [µs]")
        .draw()?;
    for (i, (name, pts)) in curves.iter().enumerate() {
        let c = Palette99::pick(i).to_rgba();
        chart
            .draw_series(LineSeries::new(
                pts.iter().map(|p| (p.0.max(1.0), p.1.max(0.01))),
                c.stroke_width(2),
            ))?
            .label(name.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}
