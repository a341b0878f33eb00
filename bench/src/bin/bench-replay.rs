//! Replay speed and memory against log length (issue 25): writes a synthetic log of each
//! `--seconds` length at 10 kHz through the logger's `LogWriter`, as the loop and logger make
//! one — the rig's layout (4 actuators, 4 sensors) with a **4-channel** parameter set run by the
//! loop's own `Kernel` (enable ramp, saturation, a kernel-state record before every chunk's
//! first command) — then times `modalrt log replay` (the audit: every command recomputed and
//! compared bit for bit) beside `modalrt log verify` (reading and CRC-checking the same bytes)
//! in the same run, with each one's peak RSS (`wait4`).
//!
//! `cargo build --release --workspace && cargo run --release -p modalrt-bench --bin bench-replay -- [--seconds 60,600,3600] [--dir DIR] [--json]`

use modalrt::control::kernel::{MAX_CHANNELS, MAX_MODAL};
use modalrt::control::{Kernel, ModalChannel, ParamLimits, ParamSet, Prepared};
use modalrt::log::format::{KernelRecord, Row};
use modalrt::log::writer::RunInfo;
use modalrt::log::{LogWriter, Rotation};
use modalrt_bench::rig_run::arg;
use std::path::Path;
use std::process::Command;
use std::time::Instant;

const FS: f64 = 10_000.0;
const BLOCK: u64 = 2048;

/// Four PPF-like channels, one per mode of the simulated beam's first four.
fn set() -> ParamSet {
    let ch = |i: usize, f: f64| {
        let w = 2.0 * std::f64::consts::PI * f / FS;
        let (r, g) = (0.995f64, 1e-3);
        ModalChannel {
            name: format!("mode{i}"),
            target_hz: f,
            tu: (0..4).map(|a| if a == i { 1.0 } else { 0.0 }).collect(),
            ty: (0..4)
                .map(|s| if s == (i + 1) % 4 { 1.0 } else { 0.0 })
                .collect(),
            b: [g, 2.0 * g, g],
            a: [1.0, -2.0 * r * w.cos(), r * r],
        }
    };
    ParamSet {
        format: 1,
        version: 1,
        rate_hz: FS,
        n_actuators: 4,
        n_sensors: 4,
        actuators: vec![],
        sensors: vec![],
        actuator_limit_v: 10.0,
        channels: [8.76, 54.2, 150.1, 291.4]
            .iter()
            .enumerate()
            .map(|(i, f)| ch(i, *f))
            .collect(),
        report: None,
    }
}

/// Sensors of sample `k`: resonances plus deterministic noise.
fn sensors(k: u64, noise: &mut u64) -> [f64; MAX_CHANNELS] {
    let t = k as f64 / FS;
    let mut y = [0.0; MAX_CHANNELS];
    for (i, v) in y[..4].iter_mut().enumerate() {
        *noise ^= *noise << 13;
        *noise ^= *noise >> 7;
        *noise ^= *noise << 17;
        let n = (*noise >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
        let ring = |f: f64, a: f64| a * (2.0 * std::f64::consts::PI * f * t).sin();
        *v = ring(8.76, 1e-2) + ring(150.08, 3e-3 * (i + 1) as f64) + 1e-4 * n;
    }
    y
}

fn write_log(dir: &Path, seconds: f64) -> std::io::Result<(u64, u64)> {
    let n = (seconds * FS) as u64;
    let (mut w, _) = LogWriter::open(dir, RunInfo::new("replay", FS), Rotation::default())
        .map_err(std::io::Error::other)?;
    let p = set();
    let text = p.to_toml().map_err(std::io::Error::other)?;
    w.write_event(0, &modalrt::log::param_events::loaded_at_start(1, &text))?;
    let prep = Prepared::from_params(&p, 4, 4, FS, &ParamLimits::widest(), None, 0)
        .map_err(std::io::Error::other)?;
    let mut k = Kernel::new(prep, 100);
    k.set_enabled(true);
    let (mut noise, mut rows) = (0x9E37_79B9_7F4A_7C15u64, Vec::with_capacity(BLOCK as usize));
    for b in (0..n).step_by(BLOCK as usize) {
        rows.clear();
        for seq in b..(b + BLOCK).min(n) {
            let y = sensors(seq, &mut noise);
            let from = k.state();
            let (mut u, mut my, mut mu) = ([0.0; MAX_CHANNELS], [0.0; MAX_MODAL], [0.0; MAX_MODAL]);
            k.step(&y, &[0.0; MAX_CHANNELS], &mut u, &mut my, &mut mu);
            rows.push(Row {
                seq,
                t_sample_ns: seq * 100_000,
                flags: 0,
                has_command: true,
                param_version: 1,
                t_cmd_rx_ns: seq * 100_000 + 2_000,
                t_cmd_tx_ns: seq * 100_000 + 2_500,
                act: u[..4].to_vec(),
                stack: 0.1 * y[0],
                sensors: y[..4].to_vec(),
                acc: y[1],
                modal_y: my[..4].to_vec(),
                modal_u: mu[..4].to_vec(),
                commands: true,
                loop_cycle: seq,
                cmd: u[..4].to_vec(),
                exc: vec![0.0; 4],
                kernel: Some(KernelRecord {
                    version: 1,
                    cycle: seq,
                    n_modal: 4,
                    limit_v: 10.0,
                    state: from,
                }),
            });
        }
        w.write_rows(&rows)?;
        if b % (n / 10).max(1) < BLOCK {
            eprint!(
                "\rwriting {seconds} s of log: {:3.0} %",
                100.0 * b as f64 / n as f64
            );
        }
    }
    w.close()?;
    eprintln!("\rwriting {seconds} s of log: 100 %");
    Ok((n, w.total_bytes))
}

/// Runs `cmd` (its stdout into the file `out`), returning (peak RSS [MB], wall [s], stdout)
/// from wait4.
fn measure(cmd: &mut Command, out: &Path) -> Result<(f64, f64, String), String> {
    let file = std::fs::File::create(out).map_err(|e| e.to_string())?;
    let t = Instant::now();
    let child = cmd.stdout(file).spawn().map_err(|e| e.to_string())?;
    let (mut status, mut ru) = (0i32, unsafe { std::mem::zeroed::<libc::rusage>() });
    // SAFETY: wait4 on our own child, reaping it (std's Child is not waited on afterwards)
    let r = unsafe { libc::wait4(child.id() as i32, &mut status, 0, &mut ru) };
    let wall = t.elapsed().as_secs_f64();
    if r < 0 || !libc::WIFEXITED(status) || libc::WEXITSTATUS(status) != 0 {
        return Err(format!("{cmd:?} failed (status {status})"));
    }
    let text = std::fs::read_to_string(out).unwrap_or_default();
    Ok((ru.ru_maxrss as f64 / 1024.0, wall, text))
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let lengths: Vec<f64> = arg(&args, "--seconds").map_or(vec![60.0, 600.0], |s| {
        s.split(',')
            .map(|x| x.parse().expect("--seconds N[,N…]"))
            .collect()
    });
    assert!(
        lengths.iter().all(|s| *s > 0.0 && *s <= 7200.0),
        "--seconds: (0, 7200]"
    );
    let root =
        arg(&args, "--dir").map_or_else(|| "target/bench-replay".into(), std::path::PathBuf::from);
    let modalrt = modalrt::rig::service_binary("modalrt").expect("modalrt binary");
    let mut results = Vec::new();
    for &seconds in &lengths {
        let _ = std::fs::remove_dir_all(&root);
        let log = root.join("log");
        let (rows, bytes) = write_log(&log, seconds).expect("write the log");
        let run = |sub: &[&str]| {
            let mut c = Command::new(&modalrt);
            c.arg("log").args(sub).arg(&log);
            measure(&mut c, &root.join("stdout")).unwrap_or_else(|e| panic!("{e}"))
        };
        let (v_rss, v_wall, _) = run(&["verify"]);
        let (r_rss, r_wall, out) = run(&["replay", "--json"]);
        let j: serde_json::Value = serde_json::from_str(&out).expect("replay --json");
        assert_eq!(
            j["report"]["bit_equal"].as_u64(),
            Some(rows),
            "every command bit-equal"
        );
        results.push(serde_json::json!({
            "seconds": seconds, "rows": rows, "log_bytes": bytes,
            "verify": {"peak_rss_mb": v_rss, "wall_s": v_wall},
            "replay": {"peak_rss_mb": r_rss, "wall_s": r_wall,
                       "samples_per_s": rows as f64 / r_wall, "x_real_time": seconds / r_wall},
        }));
        let _ = std::fs::remove_dir_all(&root);
    }
    if args.iter().any(|a| a == "--json") {
        println!("{}", serde_json::Value::Array(results));
        return;
    }
    println!(
        "{:>8} {:>10} {:>9} | {:>11} {:>9} | {:>11} {:>9} {:>12} {:>9} {:>8}",
        "log s",
        "rows",
        "GB",
        "verify MB",
        "verify s",
        "replay MB",
        "replay s",
        "samples/s",
        "× real",
        "÷ verify"
    );
    for r in &results {
        let f = |a: &str, b: &str| r[a][b].as_f64().unwrap_or(0.0);
        println!(
            "{:>8} {:>10} {:>9.2} | {:>11.1} {:>9.2} | {:>11.1} {:>9.2} {:>12.3e} {:>9.0} {:>8.2}",
            r["seconds"],
            r["rows"],
            r["log_bytes"].as_f64().unwrap_or(0.0) / 1e9,
            f("verify", "peak_rss_mb"),
            f("verify", "wall_s"),
            f("replay", "peak_rss_mb"),
            f("replay", "wall_s"),
            f("replay", "samples_per_s"),
            f("replay", "x_real_time"),
            f("replay", "wall_s") / f("verify", "wall_s").max(1e-9)
        );
    }
}
