//! Logger benchmarks: CPU at sustained 10 kHz with 16 channels, a 100 kHz stress run (still
//! lossless?), and raw write throughput.
//!
//! `cargo build --release --workspace && cargo run --release -p modalrt-bench --bin bench-logger -- [--seconds 20] [--json]`

use modalrt::log::writer::RunInfo;
use modalrt::log::{LogReader, LogWriter, Rotation, Row};
use modalrt::model::config::DEFAULT_BEAM_TOML;
use modalrt::rig::service_binary;
use modalrt_bench::machine;
use serde_json::{Value, json};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn cpu_seconds(pid: u32) -> f64 {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    // fields after the ")" of the command name: state is field 3; utime 14, stime 15
    let rest = s.rsplit_once(')').map(|x| x.1).unwrap_or("");
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11).and_then(|v| v.parse().ok()).unwrap_or(0.0)
        + f.get(12).and_then(|v| v.parse().ok()).unwrap_or(0.0);
    // SAFETY: sysconf has no preconditions
    ticks / unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64
}

fn eight_patch_beam() -> String {
    let mut s = String::new();
    let mut skip = false;
    for line in DEFAULT_BEAM_TOML.lines() {
        if line.starts_with("[[patch]]") {
            skip = true;
            continue;
        }
        if skip
            && (line.starts_with("start") || line.starts_with("length") || line.trim().is_empty())
        {
            continue;
        }
        skip = false;
        s.push_str(line);
        s.push('\n');
    }
    for i in 0..8 {
        s.push_str(&format!(
            "\n[[patch]]\nstart = {}\nlength = 0.040\n",
            0.010 + 0.052 * i as f64
        ));
    }
    s
}

fn spawn(bin: &str, args: &[&str]) -> Child {
    Command::new(service_binary(bin).expect("service binary"))
        .args(args)
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn")
}

fn term(c: &mut Child) {
    // SAFETY: kill(2) on our own child
    unsafe { libc::kill(c.id() as i32, libc::SIGTERM) };
    let _ = c.wait();
}

fn run(dir: &Path, tag: &str, beam: &str, rate: f64, seconds: f64) -> Value {
    let d = dir.join(tag);
    std::fs::create_dir_all(&d).expect("dir");
    std::fs::write(d.join("beam.toml"), beam).expect("beam");
    let rig = format!("lb{}{tag}", std::process::id());
    let cfg = d.join("rig.toml");
    std::fs::write(&cfg, format!("rig = \"{rig}\"\nbeam = \"beam.toml\"\nrate_hz = {rate:.1}\n[io]\ndisturbance = {{ kind = \"random\", rms = 0.2, f_min = 1.0, f_max = 1000.0, seed = 7 }}\n")).expect("cfg");
    let c = cfg.to_str().unwrap_or("");
    let logdir = d.join("log");
    let mut logger = spawn(
        "modalrt-logger",
        &[c, "--log-dir", logdir.to_str().unwrap_or("")],
    );
    std::thread::sleep(Duration::from_millis(500));
    let mut lp = spawn("modalrt-loop", &[c]);
    std::thread::sleep(Duration::from_millis(300));
    let cpu0 = cpu_seconds(logger.id());
    let t0 = Instant::now();
    let io = Command::new(service_binary("modalrt-io").expect("service binary"))
        .args([c, "--seconds", &seconds.to_string()])
        .stderr(Stdio::null())
        .status();
    let wall = t0.elapsed().as_secs_f64();
    let cpu = cpu_seconds(logger.id()) - cpu0;
    std::thread::sleep(Duration::from_millis(300));
    term(&mut logger);
    term(&mut lp);
    let ok = io.map(|s| s.success()).unwrap_or(false);
    let log = LogReader::open(&logdir);
    let (v, bytes) = match &log {
        Ok(l) => (
            l.verify(),
            l.files
                .iter()
                .map(|f| std::fs::metadata(f).map(|m| m.len()).unwrap_or(0))
                .sum::<u64>(),
        ),
        Err(_) => return json!({"error": "no log"}),
    };
    json!({
        "rate_hz": rate, "seconds": seconds, "io_ok": ok,
        "samples": v.samples, "expected": (rate * seconds) as u64,
        "gaps": v.gaps, "crc_errors": v.crc_errors,
        "logger_cpu_percent_of_one_core": 100.0 * cpu / wall,
        "log_mb": bytes as f64 / 1e6, "mb_per_s": bytes as f64 / 1e6 / wall,
    })
}

fn raw_throughput(dir: &Path) -> Value {
    let (mut w, _) = LogWriter::open(
        &dir.join("raw"),
        RunInfo::new("raw", 10_000.0),
        Rotation::default(),
    )
    .expect("open");
    let n = 1_000_000u64;
    let rows: Vec<Row> = (0..2048)
        .map(|k| Row {
            seq: k,
            t_sample_ns: k,
            flags: 0,
            has_command: true,
            param_version: 1,
            t_cmd_rx_ns: k,
            t_cmd_tx_ns: k,
            act: vec![0.1; 8],
            stack: 0.2,
            sensors: vec![0.3; 8],
            acc: 0.4,
            modal_y: vec![0.5; 2],
            modal_u: vec![0.6; 2],
            commands: true,
            loop_cycle: k,
            cmd: vec![0.1; 8],
            exc: vec![0.0; 8],
            kernel: None,
        })
        .collect();
    let t0 = Instant::now();
    let mut done = 0;
    while done < n {
        w.write_rows(&rows).expect("write");
        done += rows.len() as u64;
    }
    w.close().expect("close");
    let s = t0.elapsed().as_secs_f64();
    json!({"rows": done, "seconds": s, "rows_per_s": done as f64 / s, "mb_per_s": w.total_bytes as f64 / 1e6 / s, "row_bytes": rows[0].layout().row_len()})
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let seconds = modalrt_bench::rig_run::arg(&args, "--seconds")
        .and_then(|s| s.parse().ok())
        .unwrap_or(20.0);
    let dir = std::env::temp_dir().join(format!("modalrt-logbench-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    let r = json!({
        "machine": machine::describe(),
        "sustained_10khz_16_channels": run(&dir, "a", &eight_patch_beam(), 10_000.0, seconds),
        "stress_100khz": run(&dir, "b", DEFAULT_BEAM_TOML, 100_000.0, seconds / 2.0),
        "raw_writer_16_channels": raw_throughput(&dir),
    });
    let _ = std::fs::remove_dir_all(&dir);
    println!("{}", serde_json::to_string_pretty(&r).unwrap_or_default());
}
