//! The cRIO link against the in-process simulator, side by side in one run: the thesis rig
//! in real time at 10 kHz, once with the `sim` backend and once through the link to
//! `modalrt-crio-emu` on loopback, alternating, `--rounds` times each. Reports misses, e2e
//! (io → loop → io, the same stage in both), the link's legs (box → io, io → box, the box's
//! reply time), frames per second and the CPU of io, the loop and the emulator (from
//! /proc/<pid>/stat over the middle of each run; io's includes its SCHED_IDLE keeper), the
//! machine's floor (a bare SCHED_FIFO 10 kHz timer) after each run, and the ratios link / sim.
//!
//! `cargo run --release -p modalrt-bench --bin bench-link -- [--seconds 10] [--rounds 2] [--json]`

use modalrt::rig::service_binary;
use modalrt_bench::machine;
use modalrt_bench::rig_run::{
    cpu_over, cycles_and_misses, floor_for, io_summary, median, num_arg, stage, us,
};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The rig file of one run: the thesis rig, random disturbance, `backend` as given.
fn rig_file(dir: &Path, rig: &str, backend: &str) -> PathBuf {
    let beam = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/beam.toml");
    let text = format!(
        "rig = \"{rig}\"\nbeam = \"{}\"\nrate_hz = 10000.0\n[io]\nbackend = {backend}\n\
         disturbance = {{ kind = \"random\", rms = 0.2, f_min = 1.0, f_max = 1000.0, seed = 7 }}\n",
        beam.display()
    );
    let p = dir.join(format!("{rig}.toml"));
    std::fs::write(&p, text).expect("write the rig file");
    p
}

/// One real-time run of `seconds` with this backend.
fn run_one(modalrt: &Path, dir: &Path, kind: &str, seconds: f64, i: usize) -> Value {
    let rig = format!("link{}-{i}", std::process::id());
    let backend = match kind {
        "sim" => "{ kind = \"sim\" }".to_string(),
        _ => {
            let port = std::net::TcpListener::bind("127.0.0.1:0")
                .and_then(|l| l.local_addr())
                .map(|a| a.port())
                .expect("a free port");
            format!("{{ kind = \"crio\", address = \"127.0.0.1:{port}\", emulator = true }}")
        }
    };
    let cfg = rig_file(dir, &rig, &backend);
    let lat = dir.join(format!("lat{i}"));
    let t0 = Instant::now();
    let mut child = Command::new(modalrt)
        .arg("up")
        .arg(&cfg)
        .args(["--seconds", &seconds.to_string()])
        .arg("--latency-dir")
        .arg(&lat)
        .stderr(Stdio::null())
        .spawn()
        .expect("run modalrt up");
    // CPU over the middle of the run (start-up and the latency dump excluded)
    std::thread::sleep(Duration::from_secs_f64(1.0_f64.min(seconds / 4.0)));
    let cpu = cpu_over(&rig, Duration::from_secs_f64(seconds / 2.0));
    let ok = child.wait().is_ok_and(|s| s.success());
    let wall = t0.elapsed().as_secs_f64();
    // the machine's own floor right after, under the same conditions
    let fl = floor_for(seconds / 2.0);
    let summary = io_summary(&lat);
    let (cycles, misses) = cycles_and_misses(&summary);
    let mut r = json!({
        "backend": kind, "ok": ok, "cycles": cycles, "misses": misses,
        "miss_rate": misses as f64 / cycles.max(1) as f64,
        "watchdog_trips": summary["watchdog_trips"],
        "frames_per_s": cycles as f64 / seconds, "wall_s": wall,
        "e2e": stage(&summary, "e2e"), "cpu": cpu,
        "floor_miss_rate": fl.miss_fraction(),
    });
    if kind == "crio" {
        for s in ["box_to_io", "io_to_box", "box_reply"] {
            r[s] = stage(&summary, s);
        }
    }
    r
}

fn print_row(r: &Value) {
    let cpu = |n: &str| {
        r["cpu"][n]
            .as_f64()
            .map_or("-".into(), |c| format!("{:.0} %", c * 100.0))
    };
    eprintln!(
        "{:<5} misses {:>6} / {:>7} ({:.2e}, floor {:.1e})  e2e p50 {:>6.1} p99 {:>7.1} µs  frames/s {:>7.0}  cpu io {} loop {} emu {}",
        r["backend"].as_str().unwrap_or(""),
        r["misses"],
        r["cycles"],
        r["miss_rate"].as_f64().unwrap_or(0.0),
        r["floor_miss_rate"].as_f64().unwrap_or(0.0),
        us(&r["e2e"]["p50_ns"]),
        us(&r["e2e"]["p99_ns"]),
        r["frames_per_s"].as_f64().unwrap_or(0.0),
        cpu("modalrt-io"),
        cpu("modalrt-loop"),
        cpu("modalrt-crio-emu"),
    );
    if r["backend"] == "crio" {
        for s in ["box_to_io", "io_to_box", "box_reply"] {
            eprintln!(
                "      {s:<10} p50 {:>6.1} p99 {:>7.1} p99.9 {:>8.1} µs",
                us(&r[s]["p50_ns"]),
                us(&r[s]["p99_ns"]),
                us(&r[s]["p999_ns"])
            );
        }
    }
}

/// Median over the runs of `backend` of the number at `path`.
fn median_of(rows: &[Value], backend: &str, path: &[&str]) -> f64 {
    median(
        rows.iter()
            .filter(|r| r["backend"] == backend)
            .filter_map(|r| path.iter().fold(r, |x, k| &x[*k]).as_f64()),
    )
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let seconds = num_arg(&args, "--seconds", 10.0, (2.0, 3600.0));
    let rounds = num_arg(&args, "--rounds", 2usize, (1, 100));
    let modalrt = service_binary("modalrt")
        .expect("build the workspace first: cargo build --release --workspace");
    let dir = std::env::temp_dir().join(format!("modalrt-link-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let mut rows = Vec::new();
    for _ in 0..rounds {
        for kind in ["sim", "crio"] {
            let r = run_one(&modalrt, &dir, kind, seconds, rows.len());
            print_row(&r);
            rows.push(r);
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    let ratio = |p: &[&str]| median_of(&rows, "crio", p) / median_of(&rows, "sim", p);
    let ratios = json!({
        "e2e_p50_link_over_sim": ratio(&["e2e", "p50_ns"]),
        "e2e_p99_link_over_sim": ratio(&["e2e", "p99_ns"]),
        "misses_link_over_sim": ratio(&["miss_rate"]),
        "io_cpu_link_over_sim": ratio(&["cpu", "modalrt-io"]),
        "box_reply_p50_over_sim_e2e_p50":
            median_of(&rows, "crio", &["box_reply", "p50_ns"]) / median_of(&rows, "sim", &["e2e", "p50_ns"]),
    });
    eprintln!("ratios (medians of {rounds} rounds): {ratios}");
    let out = json!({"machine": machine::describe(), "seconds": seconds, "rate_hz": 10000,
                     "runs": rows, "ratios": ratios});
    if args.iter().any(|a| a == "--json") {
        println!("{}", serde_json::to_string_pretty(&out).unwrap_or_default());
    }
}
