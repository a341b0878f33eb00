//! `modalrt-logger`: records every sample of `…/samples`, joined with the command that
//! answered it from `…/commands`, plus parameter-set and status events, into a chunked,
//! CRC-checked log. Sequence numbers are checked on arrival: a gap (logger down or
//! overwhelmed) is written as an explicit gap record and counted on status — never silent.
//! Runs off every RT path: it polls every few milliseconds and writes in batches.

use clap::Parser;
use modalrt::ipc::{
    Command, Endpoints, Sample, Status, cleanup_dead_nodes, services::STREAM_BUFFER,
};
use modalrt::log::{LogWriter, Rotation, Row};
use modalrt::rig::RigConfig;
use modalrt::rt::{now_ns, signals};
use std::collections::{HashMap, VecDeque};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::Ordering;

/// The logger process of a modalrt rig.
#[derive(Debug, Parser)]
#[command(name = "modalrt-logger", version, about)]
struct Args {
    /// Rig runtime configuration (e.g. configs/sim.toml).
    config: PathBuf,
    /// Override the rig name.
    #[arg(long)]
    rig: Option<String>,
    /// Log directory (files log-00000.mrtlog, …; a restart appends a new file).
    #[arg(long)]
    log_dir: PathBuf,
    /// Rotate after this many MiB.
    #[arg(long, default_value_t = 256)]
    rotate_mb: u64,
    /// Rotate after this many seconds.
    #[arg(long, default_value_t = 3600.0)]
    rotate_s: f64,
    /// Rows per chunk.
    #[arg(long, default_value_t = 2048)]
    chunk_rows: usize,
    /// Poll period [ms].
    #[arg(long, default_value_t = 2)]
    poll_ms: u64,
}

/// A sample waiting for its command.
struct Pending {
    s: Sample,
    c: Option<Command>,
}

fn row(p: &Pending) -> Row {
    let (na, ns) = (p.s.n_actuators as usize, p.s.n_sensors as usize);
    let nm = p.c.map_or(0, |c| c.n_modal as usize);
    Row {
        seq: p.s.seq,
        t_sample_ns: p.s.t_sample_ns,
        flags: p.s.flags,
        has_command: p.c.is_some(),
        param_version: p.c.map_or(0, |c| c.param_version),
        t_cmd_rx_ns: p.c.map_or(0, |c| c.t_rx_ns),
        t_cmd_tx_ns: p.c.map_or(0, |c| c.t_tx_ns),
        act: p.s.actuators[..na].to_vec(),
        stack: p.s.stack,
        sensors: p.s.sensors[..ns].to_vec(),
        acc: p.s.acc,
        modal_y: p.c.map_or(Vec::new(), |c| c.modal_y[..nm].to_vec()),
        modal_u: p.c.map_or(Vec::new(), |c| c.modal_u[..nm].to_vec()),
    }
}

/// Rows waiting this many samples for their command are written without it.
const JOIN_WINDOW: u64 = 2000;

fn run(args: &Args) -> Result<(), String> {
    let stop = signals::termination_flag();
    let cfg = RigConfig::load_as(&args.config, args.rig.as_deref()).map_err(|e| e.to_string())?;
    let _ = cleanup_dead_nodes();
    let ep = Endpoints::new(&cfg.rig, "modalrt-logger").map_err(|e| e.to_string())?;
    let samples = Endpoints::subscriber(&ep.samples().map_err(|e| e.to_string())?, STREAM_BUFFER)
        .map_err(|e| e.to_string())?;
    let commands = Endpoints::subscriber(&ep.commands().map_err(|e| e.to_string())?, STREAM_BUFFER)
        .map_err(|e| e.to_string())?;
    let params = Endpoints::subscriber(&ep.params().map_err(|e| e.to_string())?, 4)
        .map_err(|e| e.to_string())?;
    let status_f = ep.status().map_err(|e| e.to_string())?;
    let status_sub = Endpoints::subscriber(&status_f, 64).map_err(|e| e.to_string())?;
    let status_pub = Endpoints::publisher(&status_f).map_err(|e| e.to_string())?;
    let rotation = Rotation {
        max_bytes: args.rotate_mb.max(1) << 20,
        max_secs: args.rotate_s,
    };
    let (mut w, last_on_disk) = LogWriter::open(&args.log_dir, &cfg.rig, rotation)
        .map_err(|e| format!("cannot open the log in {}: {e}", args.log_dir.display()))?;
    let io = |e: std::io::Error| format!("writing the log: {e}");
    let mut expected = last_on_disk.map(|s| s + 1);
    let mut pending: VecDeque<Pending> = VecDeque::new();
    let mut orphans: HashMap<u64, Command> = HashMap::new();
    let mut out: Vec<Row> = Vec::with_capacity(args.chunk_rows);
    let (mut rows, mut gaps, mut gap_samples) = (0u64, 0u64, 0u64);
    let mut last_flush = now_ns();
    let mut next_status = now_ns();
    let mut newest = 0u64;
    let mut seen_versions = (0u64, 0u64, 0u32);
    let mut status_seq = 0u64;
    if let Some(s) = last_on_disk {
        eprintln!(
            "modalrt-logger: appending to {} after sample {s}",
            args.log_dir.display()
        );
    }
    let flush = |w: &mut LogWriter, out: &mut Vec<Row>| -> Result<(), String> {
        w.write_rows(out).map_err(io)?;
        out.clear();
        Ok(())
    };
    loop {
        let stopping = stop.load(Ordering::Relaxed);
        while let Ok(Some(s)) = samples.receive() {
            let s = *s;
            if let Some(e) = expected {
                if s.seq < e {
                    continue; // history replay or duplicate
                }
                if s.seq > e {
                    // everything before the gap first, then the gap record
                    out.extend(pending.drain(..).map(|p| row(&p)));
                    flush(&mut w, &mut out)?;
                    w.write_gap(e, s.seq - e).map_err(io)?;
                    gaps += 1;
                    gap_samples += s.seq - e;
                    eprintln!(
                        "modalrt-logger: gap: samples {e}…{} ({}) were not received",
                        s.seq - 1,
                        s.seq - e
                    );
                }
            }
            expected = Some(s.seq + 1);
            newest = s.seq;
            let c = orphans.remove(&s.seq);
            pending.push_back(Pending { s, c });
        }
        while let Ok(Some(c)) = commands.receive() {
            let c = *c;
            let front = pending.front().map_or(u64::MAX, |p| p.s.seq);
            match c
                .seq
                .checked_sub(front)
                .and_then(|i| pending.get_mut(i as usize))
            {
                Some(p) if p.s.seq == c.seq => p.c = Some(c),
                _ => {
                    if c.seq + JOIN_WINDOW > newest {
                        orphans.insert(c.seq, c);
                    }
                }
            }
        }
        if orphans.len() > 4 * JOIN_WINDOW as usize {
            orphans.retain(|k, _| k + JOIN_WINDOW > newest);
        }
        while let Some(p) = pending.front() {
            if p.c.is_some() || p.s.seq + JOIN_WINDOW <= newest || stopping {
                let p = pending.pop_front().unwrap_or(Pending {
                    s: Sample::zeroed(),
                    c: None,
                });
                out.push(row(&p));
                rows += 1;
            } else {
                break;
            }
        }
        while let Ok(Some(m)) = params.receive() {
            let text = format!(
                "parameter set version {} published (activate at {})",
                m.version, m.activate_at_seq
            );
            w.write_event(newest, &text).map_err(io)?;
        }
        while let Ok(Some(st)) = status_sub.receive() {
            if st.source == Status::LOOP
                && (st.active_version, st.rejected_version) != (seen_versions.0, seen_versions.1)
            {
                seen_versions.0 = st.active_version;
                seen_versions.1 = st.rejected_version;
                w.write_event(
                    st.last_seq,
                    &format!(
                        "loop: active parameter version {} ({})",
                        st.active_version,
                        st.message()
                    ),
                )
                .map_err(io)?;
            }
            if st.source == Status::IO && st.flags & Status::WATCHDOG != seen_versions.2 {
                seen_versions.2 = st.flags & Status::WATCHDOG;
                let what = if seen_versions.2 != 0 {
                    "watchdog on"
                } else {
                    "watchdog off"
                };
                w.write_event(st.last_seq, &format!("io: {what}"))
                    .map_err(io)?;
            }
        }
        if out.len() >= args.chunk_rows
            || (now_ns() - last_flush > 100_000_000 && !out.is_empty())
            || stopping
        {
            flush(&mut w, &mut out)?;
            last_flush = now_ns();
        }
        if now_ns() >= next_status || stopping {
            next_status = now_ns() + 100_000_000;
            let mut st = Status::new(Status::LOGGER);
            st.seq = status_seq;
            st.t_ns = now_ns();
            st.cycles = rows;
            st.last_seq = newest;
            st.gaps = gap_samples;
            st.misses = gaps;
            st.set_message(&format!(
                "logging to {} ({} MB)",
                w.current_path().display(),
                w.total_bytes >> 20
            ));
            let _ = status_pub.send_copy(st);
            status_seq += 1;
        }
        if stopping {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(args.poll_ms));
    }
    w.close().map_err(io)?;
    eprintln!(
        "modalrt-logger: {rows} samples, {gaps} gaps ({gap_samples} samples missed), {} MB",
        w.total_bytes >> 20
    );
    Ok(())
}

fn main() -> ExitCode {
    let args = Args::parse();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("modalrt-logger: error: {e}");
            ExitCode::FAILURE
        }
    }
}
