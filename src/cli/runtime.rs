//! `modalrt up | status | params publish | latency report`: the runtime from the command line.
//! Each subcommand is one function over [`modalrt::runtime`].

use clap::{Args, Subcommand};
use modalrt::control::params::ParamSet;
use modalrt::ipc::Status;
use modalrt::log::writer::UsedDir;
use modalrt::rig::RigConfig;
use modalrt::rt::signals;
use modalrt::runtime::ParamsClient;
use modalrt::runtime::shared::status::{StatusBoard, StatusReader, render, status_json};
use modalrt::runtime::supervisor::rig::RigRun;
use modalrt::runtime::tools::latency_report::{
    budget, plot_budget, plot_percentiles, render_budget, summaries, write_floor,
};
use modalrt::runtime::tools::pingpong;
use std::path::PathBuf;
use std::time::Duration;

/// Start a rig's processes under the supervisor.
#[derive(Debug, Args)]
pub struct UpArgs {
    /// Rig runtime configuration, e.g. configs/sim.toml.
    config: PathBuf,
    /// Override the rig name (service prefix modalrt/<rig>/…).
    #[arg(long)]
    rig: Option<String>,
    /// Run this long (lockstep: simulated seconds = N × rate samples); default: until Ctrl-C.
    #[arg(long, value_parser = modalrt::runtime::shared::args::positive)]
    seconds: Option<f64>,
    /// Lockstep: no wall clock, bit-reproducible.
    #[arg(long)]
    lockstep: bool,
    /// Parameter set the loop starts with (default: open loop).
    #[arg(long)]
    params: Option<PathBuf>,
    /// Stack disturbance: none, random, multisine, sweep, impulse (default: the config's).
    #[arg(long)]
    disturbance: Option<String>,
    /// io writes every sample to this CSV on exit.
    #[arg(long)]
    record: Option<PathBuf>,
    /// Latency histograms, summaries and the loop's active set go here (default:
    /// modalrt-run/<rig>).
    #[arg(long)]
    latency_dir: Option<PathBuf>,
    /// Start the logger too, recording every sample into this directory.
    #[arg(long)]
    log_dir: Option<PathBuf>,
    /// When --log-dir holds another run's log: refuse, or log into <dir>.2, <dir>.3, …
    #[arg(long, value_enum, default_value_t = UsedDir::Refuse)]
    on_used_log_dir: UsedDir,
    /// The logger starts a new file after this many MiB (default 256).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=1 << 20))]
    log_rotate_mb: Option<u64>,
    /// The cRIO box's control address instead of the rig file's io.backend.address; with an
    /// emulated box, port 0 takes a free port (two crio rigs side by side).
    #[arg(long, value_name = "IP:PORT")]
    crio_address: Option<String>,
    /// Exit 1 unless the run's verdict is clean (the last line: misses and late ticks against
    /// the machine's floor, watchdog trips, log gaps, restarts; thresholds in the rig file's
    /// [verdict]).
    #[arg(long)]
    strict: bool,
    /// Measure the machine's floor this long after a real-time run, for the verdict (default:
    /// the one `modalrt doctor` measured within the hour, if any).
    #[arg(long, default_value_t = 0.0, value_parser = modalrt::runtime::shared::args::non_negative)]
    floor_seconds: f64,
}

/// Parameter sets.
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
        #[arg(long, default_value_t = 5.0, value_parser = modalrt::runtime::shared::args::positive)]
        timeout: f64,
        /// Accept an `--activate-at` sample the loop has already passed (the set is then used
        /// at once).
        #[arg(long)]
        past_ok: bool,
        /// Publish under this version instead of the file's: a number, or `next` (one above
        /// the highest version the running loop has seen).
        #[arg(long, value_name = "N|next")]
        version: Option<String>,
        #[command(flatten)]
        remote: super::remote::RemoteArgs,
    },
}

/// `N` or `next` for rig `rig`.
pub fn version_arg(v: &str, rig: &str) -> Result<u64, String> {
    match v {
        "next" => modalrt::runtime::shared::params_client::next_version(rig),
        n => n
            .parse::<u64>()
            .ok()
            .filter(|n| (1..=modalrt::control::params::MAX_VERSION).contains(n))
            .ok_or_else(|| format!("version '{n}': a number 1 … 2^53, or next")),
    }
}

/// Latency tools.
#[derive(Debug, Subcommand)]
pub enum LatencyCmd {
    /// Print (and plot) the percentiles io and the loop wrote on exit, and the round trip's
    /// latency budget (every stage from io's tick to the command back in io).
    Report {
        /// Directory with *_summary.json and *.hgrm files (what `modalrt up` wrote: its
        /// --latency-dir, else modalrt-run/<rig>).
        dir: PathBuf,
        /// Percentile plot of every stage (.svg or .png).
        #[arg(long)]
        plot: Option<PathBuf>,
        /// The budget as stacked bars (p50, p90, p99, mean per stage; .svg or .png).
        #[arg(long)]
        budget_plot: Option<PathBuf>,
        /// JSON instead of tables.
        #[arg(long)]
        json: bool,
        /// Measure the bare iceoryx2 round trip now (see `latency floor`), write it into DIR
        /// as floor_summary.json and show the budget against it.
        #[arg(long)]
        with_floor: bool,
        /// Round trips of --with-floor.
        #[arg(long, requires = "with_floor", default_value_t = 200_000, value_parser = clap::value_parser!(u64).range(1..=100_000_000))]
        round_trips: u64,
    },
    /// Measure the transport floor: the bare iceoryx2 round trip (a Sample out, its Command
    /// back) between this process and a peer it starts, both busy-polling, no work.
    Floor {
        /// Round trips to measure (after 1000 to warm up).
        #[arg(long, default_value_t = 200_000, value_parser = clap::value_parser!(u64).range(1..=100_000_000))]
        round_trips: u64,
        /// Also write floor_summary.json and floor_bare_round_trip.hgrm into this directory.
        #[arg(long)]
        write: Option<PathBuf>,
        /// JSON instead of a line.
        #[arg(long)]
        json: bool,
    },
    /// The floor's peer (started by `latency floor`).
    #[command(hide = true)]
    Pong {
        /// The rig name the measuring side chose.
        #[arg(long)]
        rig: String,
        /// Give up after this long [s].
        #[arg(long, default_value_t = 600.0, value_parser = modalrt::runtime::shared::args::positive)]
        seconds: f64,
    },
}

pub fn run_up(a: UpArgs) -> Result<(), Box<dyn std::error::Error>> {
    modalrt::runtime::shared::service::init_tracing();
    let cfg = RigConfig::load_as(&a.config, a.rig.as_deref())?;
    let run_dir = a
        .latency_dir
        .unwrap_or_else(|| modalrt::runtime::supervisor::rig::default_run_dir(&cfg.rig));
    let run = RigRun {
        config: a.config,
        cfg,
        seconds: a.seconds,
        lockstep: a.lockstep,
        params: a.params,
        disturbance: a.disturbance,
        record: a.record,
        run_dir,
        log_dir: a.log_dir,
        log_dir_used: a.on_used_log_dir,
        log_rotate_mb: a.log_rotate_mb,
        crio_address: a.crio_address,
        floor_seconds: a.floor_seconds.min(60.0),
    };
    if a.lockstep && a.seconds.is_none() {
        modalrt::say!(
            "warning: lockstep without --seconds runs as fast as this machine can until Ctrl-C (with --log-dir, some 10 MB of log a second)"
        );
    }
    let done = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let end = a.seconds.map(|s| (s, (s * run.cfg.rate_hz) as u64));
    let line = status_line(&run.cfg.rig, end, std::sync::Arc::clone(&done));
    let r = run.run(signals::termination_flag());
    done.store(true, std::sync::atomic::Ordering::Relaxed);
    if let Some(t) = line {
        let _ = t.join();
    }
    let r = r?;
    r.end?;
    if a.strict && r.verdict.grade != modalrt::runtime::supervisor::verdict::Grade::Clean {
        return Err(format!(
            "--strict: the run was not clean ({})",
            r.verdict.reasons.join("; ")
        )
        .into());
    }
    Ok(())
}

/// On a terminal, the rig's state in one line, rewritten each second until `done`, Ctrl-C or
/// the run's `end` (seconds, samples: the processes then print their own summaries).
fn status_line(
    rig: &str,
    end: Option<(f64, u64)>,
    done: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> Option<std::thread::JoinHandle<()>> {
    use std::io::{IsTerminal, Write};
    if !std::io::stderr().is_terminal() {
        return None;
    }
    let rig = rig.to_string();
    let t = std::thread::spawn(move || {
        let Ok(mut reader) = StatusReader::new(&rig, "modalrt-up-line") else {
            return;
        };
        let t0 = std::time::Instant::now();
        let mut next = t0 + Duration::from_secs(1);
        let stop = signals::termination_flag();
        let over = |r: &StatusReader| {
            end.is_some_and(|(s, n)| {
                t0.elapsed().as_secs_f64() >= s
                    || r.board.get(Status::IO).is_some_and(|io| io.cycles >= n)
            })
        };
        while !done.load(std::sync::atomic::Ordering::Relaxed)
            && !stop.load(std::sync::atomic::Ordering::Relaxed)
            && !over(&reader)
        {
            let _ = reader.poll(|_| {});
            if std::time::Instant::now() >= next {
                next += Duration::from_secs(1);
                let line = modalrt::runtime::shared::status::one_line(&reader.board);
                let mut e = std::io::stderr().lock();
                let _ = write!(e, "\r\x1b[2K{:.0} s: {line}", t0.elapsed().as_secs_f64());
                let _ = e.flush();
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = write!(std::io::stderr(), "\r\x1b[2K");
    });
    Some(t)
}

/// Where status comes from: the rig's shared memory, or its bridge.
enum StatusFeed {
    Local(StatusReader),
    Remote(
        modalrt::runtime::bridge::remote::Blocks<Status>,
        StatusBoard,
    ),
}

impl StatusFeed {
    fn open(
        rig: &str,
        remote: &super::remote::RemoteArgs,
    ) -> Result<Self, Box<dyn std::error::Error>> {
        Ok(match remote.connect(rig)? {
            Some(r) => StatusFeed::Remote(r.subscribe()?, StatusBoard::default()),
            None => StatusFeed::Local(StatusReader::new(rig, "modalrt-status-cli")?),
        })
    }

    /// Gathers status for `wait`; the board.
    fn gather(&mut self, wait: Duration) -> Result<&StatusBoard, Box<dyn std::error::Error>> {
        let end = std::time::Instant::now() + wait;
        match self {
            StatusFeed::Local(reader) => {
                while std::time::Instant::now() < end {
                    reader.poll(|_| {})?;
                    std::thread::sleep(Duration::from_millis(20));
                }
                Ok(&reader.board)
            }
            StatusFeed::Remote(sub, board) => {
                while let Some(v) =
                    sub.next(end.saturating_duration_since(std::time::Instant::now()))
                {
                    v.into_iter().for_each(|s| {
                        board.offer(s);
                    });
                }
                Ok(board)
            }
        }
    }
}

pub fn run_status(
    rig: &str,
    json: bool,
    watch: bool,
    remote: &super::remote::RemoteArgs,
) -> Result<(), Box<dyn std::error::Error>> {
    let stop = signals::termination_flag();
    let mut feed = StatusFeed::open(rig, remote)?;
    let mut first = true;
    loop {
        let wait = Duration::from_millis(if first { 400 } else { 500 });
        let st = feed
            .gather(if first && remote.remote.is_some() {
                3 * wait
            } else {
                wait
            })?
            .all();
        if st.is_empty() && first {
            let via = remote
                .remote
                .as_ref()
                .map_or(String::new(), |e| format!(" through the bridge at {e}"));
            return Err(
                format!("no status on modalrt/{rig}/status{via}: is the rig running?").into(),
            );
        }
        if json {
            let v: Vec<_> = st.iter().map(status_json).collect();
            println!("{}", serde_json::to_string_pretty(&v)?);
        } else {
            let text: Vec<String> = st.iter().map(render).collect();
            if watch {
                print!("\x1b[H\x1b[2J"); // in place
                println!("modalrt status --rig {rig} (Ctrl-C to end)\n");
            }
            println!("{}", text.join("\n"));
        }
        first = false;
        if !watch || stop.load(std::sync::atomic::Ordering::Relaxed) {
            return Ok(());
        }
    }
}

pub fn run_params(cmd: ParamsCmd) -> Result<(), Box<dyn std::error::Error>> {
    let ParamsCmd::Publish {
        file,
        rig,
        activate_at,
        timeout,
        past_ok,
        version,
        remote,
    } = cmd;
    if !(timeout.is_finite() && timeout > 0.0 && timeout <= 3600.0) {
        return Err(format!("--timeout {timeout} must be in (0, 3600] s").into());
    }
    let mut set = ParamSet::load(&file)?;
    let far = remote.connect(&rig)?;
    // the loop's status, here or through the bridge
    let board = |wait_ms: u64| -> Result<StatusBoard, Box<dyn std::error::Error>> {
        Ok(match &far {
            Some(r) => r.status_board(Duration::from_millis(wait_ms.max(1000)))?,
            None => StatusReader::collect(
                &rig,
                "modalrt-params-cli-now",
                Duration::from_millis(wait_ms),
            )?,
        })
    };
    if let Some(v) = version {
        set.version = match (v.as_str(), &far) {
            ("next", Some(_)) => {
                let b = board(300)?;
                let l = b
                    .get(Status::LOOP)
                    .ok_or_else(|| format!("no loop of rig '{rig}' on status: is it running?"))?;
                modalrt::runtime::shared::params_client::next_above(
                    l.active_version,
                    l.last_seen_version,
                )?
            }
            _ => version_arg(&v, &rig)?,
        };
    }
    if activate_at > 0
        && !past_ok
        && let Some(now) = board(300)?.get(Status::LOOP).map(|s| s.last_seq)
        && activate_at <= now
    {
        return Err(format!(
            "{}: --activate-at {activate_at} is in the past (the loop is at sample {now}); --past-ok to use it at once",
            file.display()
        )
        .into());
    }
    let wait = Duration::from_secs_f64(timeout);
    let ok = match &far {
        Some(r) => {
            let creds = remote.signing()?;
            modalrt::runtime::bridge::remote::publish_params(
                r,
                &set,
                activate_at,
                &creds,
                remote.user.as_deref(),
                wait,
            )
        }
        None => ParamsClient::new(&rig, "modalrt-params-cli")?.publish(&set, activate_at, wait),
    }
    .map_err(|e| format!("{}: {e}", file.display()))?;
    println!("loop accepted version {} ({})", ok.version, ok.message);
    Ok(())
}

pub fn run_latency(cmd: LatencyCmd) -> Result<(), Box<dyn std::error::Error>> {
    match cmd {
        LatencyCmd::Report {
            dir,
            plot,
            budget_plot,
            json,
            with_floor,
            round_trips,
        } => {
            for p in plot.iter().chain(&budget_plot) {
                modalrt::figure::check_path(p)?;
            }
            if !dir.is_dir() {
                return Err(format!("{}: no such directory", dir.display()).into());
            }
            if with_floor {
                let floor = measure_floor(round_trips)?;
                write_floor(&dir, &floor)?;
            }
            latency_report(&dir, json, plot.as_deref(), budget_plot.as_deref())
        }
        LatencyCmd::Floor {
            round_trips,
            write,
            json,
        } => {
            let floor = measure_floor(round_trips)?;
            if let Some(d) = &write {
                write_floor(d, &floor)?;
            }
            let s = floor.summary();
            if json {
                println!("{}", serde_json::to_string_pretty(&s)?);
            } else {
                let x = &s.stages[0].1;
                println!(
                    "bare iceoryx2 round trip ({} × Sample → Command, both sides busy-polling): p50 {:.3} µs, p90 {:.3} µs, p99 {:.3} µs, p99.9 {:.3} µs, max {:.1} µs, lost {}",
                    s.cycles,
                    x.p50_ns as f64 / 1e3,
                    x.p90_ns as f64 / 1e3,
                    x.p99_ns as f64 / 1e3,
                    x.p999_ns as f64 / 1e3,
                    x.max_ns as f64 / 1e3,
                    s.misses
                );
            }
            Ok(())
        }
        LatencyCmd::Pong { rig, seconds } => {
            let stop = signals::termination_flag();
            let stopping = || stop.load(std::sync::atomic::Ordering::Relaxed);
            let limit = Duration::from_secs_f64(seconds.min(86_400.0));
            pingpong::pong(&rig, limit, &stopping)?;
            Ok(())
        }
    }
}

/// The floor against a peer that is this program's `latency pong`.
fn measure_floor(round_trips: u64) -> Result<pingpong::Floor, Box<dyn std::error::Error>> {
    let exe = std::env::current_exe()?;
    modalrt::say!("measuring the bare iceoryx2 round trip ({round_trips} round trips)…");
    Ok(pingpong::ping(round_trips, |rig| {
        std::process::Command::new(&exe)
            .args(["latency", "pong", "--rig", rig])
            .stdout(std::process::Stdio::null())
            .spawn()
    })?)
}

/// The tables (or JSON) of a run's latency directory, and its plots.
fn latency_report(
    dir: &std::path::Path,
    json: bool,
    plot: Option<&std::path::Path>,
    budget_plot: Option<&std::path::Path>,
) -> Result<(), Box<dyn std::error::Error>> {
    let summaries = summaries(dir)?;
    let b = budget(&summaries);
    if json {
        let v = serde_json::json!({ "processes": summaries, "budget": b });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        print_stages(&summaries);
        match &b {
            Some(b) => print!("\n{}", render_budget(b)),
            None => println!(
                "\nno latency budget in {} (a box that owns the tick has its link stages instead)",
                dir.display()
            ),
        }
    }
    if let Some(p) = plot {
        plot_percentiles(dir, p)?;
        modalrt::say!("wrote {}", p.display());
    }
    if let Some(p) = budget_plot {
        let b = b
            .filter(|b| !b.stages.is_empty())
            .ok_or_else(|| format!("{}: no budget stages to plot (none recorded, or the rig file says latency_budget = false)", dir.display()))?;
        plot_budget(&b, p)?;
        modalrt::say!("wrote {}", p.display());
    }
    Ok(())
}

/// Every process's stages, one line each.
fn print_stages(summaries: &[modalrt::rt::latency::RunSummary]) {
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
    // the budget has a table of its own
    for s in summaries
        .iter()
        .filter(|s| s.process != modalrt::rt::budget::PROCESS)
    {
        for (name, x) in &s.stages {
            let over = if x.over_deadline > 0 {
                x.over_deadline.to_string()
            } else {
                "-".into()
            };
            let us = |v: u64| v as f64 / 1e3;
            println!(
                "{:<6} {:<18} {:>10} {:>9.2} {:>9.2} {:>9.2} {:>9.2} {:>10.2} {:>10}",
                s.process,
                name,
                x.count,
                us(x.p50_ns),
                us(x.p99_ns),
                us(x.p999_ns),
                us(x.p9999_ns),
                us(x.max_ns),
                over
            );
        }
        println!(
            "{:<6} cycles {} misses {} watchdog trips {}",
            s.process, s.cycles, s.misses, s.watchdog_trips
        );
    }
}

pub fn run_doctor(seconds: f64, json: bool) -> Result<(), Box<dyn std::error::Error>> {
    if !(seconds.is_finite() && (0.3..=600.0).contains(&seconds)) {
        return Err(format!("--seconds {seconds} must be in [0.3, 600]").into());
    }
    let r = modalrt::runtime::tools::doctor::run(seconds);
    modalrt::runtime::tools::doctor::save_floor(&r);
    if json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        print!("{}", modalrt::runtime::tools::doctor::render(&r));
    }
    Ok(())
}
