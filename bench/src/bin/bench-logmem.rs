//! Peak memory of reading and exporting a long log: writes a synthetic log of `--seconds` at
//! 10 kHz (the simulated rig's layout: 4 actuators, 4 sensors, one modal channel; 144-byte
//! rows; default rotation), then runs `modalrt log verify` and each export on it, and the
//! Python reader when `python3` with numpy is there, reporting each one's peak RSS (from
//! `wait4`) and wall time.
//!
//! `cargo build --release --workspace && cargo run --release -p modalrt-bench --bin bench-logmem -- [--seconds 3600] [--dir DIR] [--json]`

use modalrt::log::format::Row;
use modalrt::log::writer::RunInfo;
use modalrt::log::{LogWriter, Rotation};
use modalrt_bench::rig_run::arg;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

const FS: f64 = 10_000.0;
const BLOCK: u64 = 2048;

/// One row of sample `k`: decaying resonances plus deterministic noise (so that compression
/// meets data like a rig's, not constants).
fn row(k: u64, noise: &mut u64) -> Row {
    let t = k as f64 / FS;
    let mut rnd = || {
        *noise ^= *noise << 13;
        *noise ^= *noise >> 7;
        *noise ^= *noise << 17;
        (*noise >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    let ring = |f: f64, a: f64| a * (2.0 * std::f64::consts::PI * f * t).sin();
    let y: Vec<f64> = (0..4)
        .map(|i| ring(8.76, 1e-2) + ring(150.08, 3e-3 * (i + 1) as f64) + 1e-4 * rnd())
        .collect();
    Row {
        seq: k,
        t_sample_ns: k * 100_000,
        flags: 0,
        has_command: true,
        param_version: 1,
        t_cmd_rx_ns: k * 100_000 + 2_000,
        t_cmd_tx_ns: k * 100_000 + 2_500,
        act: (0..4).map(|i| 0.1 * y[i] + 1e-5 * rnd()).collect(),
        stack: ring(150.08, 0.5),
        acc: ring(150.08, 0.2) + 1e-3 * rnd(),
        modal_y: vec![y[2] - y[3]],
        modal_u: vec![0.3 * (y[2] - y[3])],
        commands: true,
        loop_cycle: k,
        cmd: (0..4).map(|i| 0.1 * y[i]).collect(),
        exc: vec![0.0; 4],
        kernel: None,
        sensors: y,
    }
}

fn write_log(dir: &Path, seconds: f64) -> std::io::Result<(u64, u64)> {
    let n = (seconds * FS) as u64;
    let run = RunInfo::new("logmem", FS);
    let (mut w, _) =
        LogWriter::open(dir, run, Rotation::default()).map_err(std::io::Error::other)?;
    let (mut noise, mut rows) = (0x9E37_79B9_7F4A_7C15u64, Vec::with_capacity(BLOCK as usize));
    for b in (0..n).step_by(BLOCK as usize) {
        rows.clear();
        rows.extend((b..(b + BLOCK).min(n)).map(|k| row(k, &mut noise)));
        w.write_rows(&rows)?;
        if b % (n / 10).max(1) < BLOCK {
            eprint!("\rwriting the log: {:3.0} %", 100.0 * b as f64 / n as f64);
        }
    }
    w.close()?;
    eprintln!("\rwriting the log: 100 %");
    Ok((n, w.total_bytes))
}

/// Runs `cmd`, returning (peak RSS [MB], wall [s]) from wait4.
fn measure(cmd: &mut Command) -> Result<(f64, f64), String> {
    let t = Instant::now();
    let child = cmd.spawn().map_err(|e| e.to_string())?;
    let (mut status, mut ru) = (0i32, unsafe { std::mem::zeroed::<libc::rusage>() });
    // SAFETY: wait4 on our own child, reaping it (std's Child is not waited on afterwards)
    let r = unsafe { libc::wait4(child.id() as i32, &mut status, 0, &mut ru) };
    let wall = t.elapsed().as_secs_f64();
    if r < 0 || !libc::WIFEXITED(status) || libc::WEXITSTATUS(status) != 0 {
        return Err(format!("{cmd:?} failed (status {status})"));
    }
    Ok((ru.ru_maxrss as f64 / 1024.0, wall))
}

fn disk_bytes(p: &Path) -> u64 {
    if p.is_dir() {
        std::fs::read_dir(p)
            .map(|d| d.flatten().map(|e| disk_bytes(&e.path())).sum())
            .unwrap_or(0)
    } else {
        std::fs::metadata(p).map(|m| m.len()).unwrap_or(0)
    }
}

fn python_reader() -> bool {
    Command::new("python3")
        .args(["-c", "import numpy"])
        .output()
        .is_ok_and(|o| o.status.success())
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let opt = |name: &str| arg(&args, name);
    let seconds: f64 = opt("--seconds").map_or(3600.0, |s| s.parse().expect("--seconds N"));
    assert!(
        seconds > 0.0 && seconds <= 36_000.0,
        "--seconds: (0, 36000]"
    );
    let root = opt("--dir").map_or_else(|| PathBuf::from("target/logmem"), PathBuf::from);
    let _ = std::fs::remove_dir_all(&root);
    let log = root.join("log");
    let (rows, bytes) = write_log(&log, seconds).expect("write the log");
    let modalrt = modalrt::rig::service_binary("modalrt").expect("modalrt binary");
    let py = format!(
        "import sys; sys.path.insert(0, {:?}); import modalrt; \
         l = modalrt.read_log(sys.argv[1], columns=['seq', 'sensor3']); print(l.n_samples)",
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../python")
    );
    let mut jobs: Vec<(&str, Command, Option<PathBuf>)> = Vec::new();
    let mut job = |name, args: &[&str], out: Option<&str>| {
        let mut c = Command::new(&modalrt);
        c.args(["log"])
            .args(args)
            .arg(&log)
            .stdout(std::process::Stdio::null());
        if let Some(o) = out {
            c.arg(format!("--{name}")).arg(root.join(o));
        }
        jobs.push((name, c, out.map(|o| root.join(o))));
    };
    job("verify", &["verify"], None);
    job("csv", &["export"], Some("out.csv"));
    job("npy", &["export"], Some("npy"));
    job("h5", &["export"], Some("out.h5"));
    if python_reader() {
        let mut c = Command::new("python3");
        c.args(["-c", &py])
            .arg(&log)
            .stdout(std::process::Stdio::null());
        jobs.push(("python read_log (2 columns)", c, None));
    }
    let mut results = Vec::new();
    for (name, mut cmd, out) in jobs {
        eprintln!("{name} …");
        let (rss, wall) = measure(&mut cmd).unwrap_or_else(|e| panic!("{e}"));
        let out_bytes = out.as_deref().map_or(0, disk_bytes);
        if let Some(o) = out {
            let _ = std::fs::remove_dir_all(&o).or_else(|_| std::fs::remove_file(&o));
        }
        results.push(serde_json::json!({"job": name, "peak_rss_mb": rss, "wall_s": wall, "output_bytes": out_bytes}));
    }
    let _ = std::fs::remove_dir_all(&root);
    let doc = serde_json::json!({"seconds": seconds, "rows": rows, "log_bytes": bytes, "results": results});
    if args.iter().any(|a| a == "--json") {
        println!("{doc}");
        return;
    }
    println!(
        "log: {seconds} s at 10 kHz, {rows} rows, {:.2} GB",
        bytes as f64 / 1e9
    );
    println!(
        "{:<28} {:>12} {:>10} {:>12}",
        "job", "peak RSS MB", "wall s", "output GB"
    );
    for r in &results {
        println!(
            "{:<28} {:>12.1} {:>10.1} {:>12.3}",
            r["job"].as_str().unwrap_or(""),
            r["peak_rss_mb"].as_f64().unwrap_or(0.0),
            r["wall_s"].as_f64().unwrap_or(0.0),
            r["output_bytes"].as_f64().unwrap_or(0.0) / 1e9
        );
    }
}
