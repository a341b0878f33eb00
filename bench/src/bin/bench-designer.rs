//! Loop misses while the designer identifies and designs, against the same run without it, side
//! by side in one run: the thesis rig in real time at 10 kHz with the default strategy
//! (configs/sim.toml's `[io]`/`[loop]`), `--rounds` pairs alternating. In the *with* run the
//! designer identifies through the running loop (random on all four actuators), designs mode 3,
//! records before, switches on, records after; the *without* run has no `[designer]` table and
//! the same length. Reports misses, watchdog trips, e2e, CPU per process, the machine floor
//! after each run, and the ratio with / without.
//!
//! `cargo run --release -p modalrt-bench --bin bench-designer -- [--seconds 40] [--rounds 2] [--json]`

use modalrt::rig::service_binary;
use modalrt::runtime::process::designer::client::DesignerClient;
use modalrt_bench::machine;
use modalrt_bench::rig_run::{
    cpu_over, cycles_and_misses, floor_for, io_summary, median, num_arg, stage, us,
};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The designer's table of the *with* run: identify 12 s, records of 2 periods after 2 s quiet.
const DESIGNER: &str = "[designer]\nidentify_seconds = 12.0\nquiet_s = 2.0\nverify_seconds = 6.6\n";

/// configs/sim.toml under another rig name, with or without its `[designer]` table.
fn rig_file(dir: &Path, rig: &str, with: bool) -> PathBuf {
    let sim = include_str!("../../../configs/sim.toml");
    let body = sim.split("\n[designer]").next().unwrap_or(sim);
    let beam = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/beam.toml");
    let text = body
        .replacen("rig = \"sim\"", &format!("rig = \"{rig}\""), 1)
        .replacen(
            "beam = \"beam.toml\"",
            &format!("beam = \"{}\"", beam.display()),
            1,
        );
    let text = if with {
        format!("{text}\n{DESIGNER}")
    } else {
        text
    };
    let p = dir.join(format!("{rig}.toml"));
    std::fs::write(&p, text).expect("write the rig file");
    p
}

/// The designer's work during a run: identify, then apply mode 3 (with verification).
fn drive_designer(rig: &str) -> Value {
    let t0 = Instant::now();
    let Ok(mut c) = DesignerClient::new(rig) else {
        return json!({"error": "no client"});
    };
    c.answer = Duration::from_secs(10);
    let id = c.call(&json!({"op": "identify"}), |_| {});
    let t_id = t0.elapsed().as_secs_f64();
    let ap = c.call(&json!({"op": "apply", "targets": [3]}), |_| {});
    json!({
        "identify_ok": id.is_ok(), "identify_s": t_id,
        "apply_ok": ap.is_ok(), "apply_s": t0.elapsed().as_secs_f64() - t_id,
        "error": id.err().map(|e| e.to_string()).or(ap.err().map(|e| e.to_string())),
    })
}

fn run_one(modalrt: &Path, dir: &Path, with: bool, seconds: f64, i: usize) -> Value {
    let rig = format!("dsg{}-{i}", std::process::id());
    let cfg = rig_file(dir, &rig, with);
    let lat = dir.join(format!("lat{i}"));
    let mut child = Command::new(modalrt)
        .arg("up")
        .arg(&cfg)
        .args(["--seconds", &seconds.to_string()])
        .arg("--latency-dir")
        .arg(&lat)
        .stderr(Stdio::null())
        .spawn()
        .expect("run modalrt up");
    let work = with.then(|| {
        let r = rig.clone();
        std::thread::spawn(move || drive_designer(&r))
    });
    std::thread::sleep(Duration::from_secs(2));
    let cpu = cpu_over(&rig, Duration::from_secs_f64(seconds - 6.0));
    let ok = child.wait().is_ok_and(|s| s.success());
    let designer = work.and_then(|w| w.join().ok()).unwrap_or(Value::Null);
    let fl = floor_for(seconds / 4.0);
    let summary = io_summary(&lat);
    let (cycles, misses) = cycles_and_misses(&summary);
    json!({
        "designer": with, "ok": ok, "cycles": cycles, "misses": misses,
        "miss_rate": misses as f64 / cycles.max(1) as f64,
        "watchdog_trips": summary["watchdog_trips"], "e2e": stage(&summary, "e2e"),
        "cpu": cpu, "work": designer, "floor_miss_rate": fl.miss_fraction(),
    })
}

fn print_row(r: &Value) {
    let cpu = |n: &str| {
        r["cpu"][n]
            .as_f64()
            .map_or("-".into(), |c| format!("{:.0} %", c * 100.0))
    };
    eprintln!(
        "{:<8} misses {:>5} / {:>7} ({:.2e}, floor {:.1e})  trips {}  e2e p50 {:>5.1} p99 {:>6.1} µs  cpu io {} loop {} designer {}  {}",
        if r["designer"] == true {
            "designer"
        } else {
            "none"
        },
        r["misses"],
        r["cycles"],
        r["miss_rate"].as_f64().unwrap_or(0.0),
        r["floor_miss_rate"].as_f64().unwrap_or(0.0),
        r["watchdog_trips"],
        us(&r["e2e"]["p50_ns"]),
        us(&r["e2e"]["p99_ns"]),
        cpu("modalrt-io"),
        cpu("modalrt-loop"),
        cpu("modalrt-designer"),
        if r["work"].is_null() {
            String::new()
        } else {
            r["work"].to_string()
        },
    );
}

fn median_of(rows: &[Value], with: bool, key: &str) -> f64 {
    median(
        rows.iter()
            .filter(|r| r["designer"] == with)
            .filter_map(|r| r[key].as_f64()),
    )
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let seconds = num_arg(&args, "--seconds", 40.0, (30.0, 3600.0));
    let rounds = num_arg(&args, "--rounds", 2usize, (1, 100));
    let modalrt = service_binary("modalrt")
        .expect("build the workspace first: cargo build --release --workspace");
    let dir = std::env::temp_dir().join(format!("modalrt-dsg-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let mut rows = Vec::new();
    for _ in 0..rounds {
        for with in [false, true] {
            let r = run_one(&modalrt, &dir, with, seconds, rows.len());
            print_row(&r);
            rows.push(r);
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    let ratio = median_of(&rows, true, "miss_rate") / median_of(&rows, false, "miss_rate");
    let floor = median_of(&rows, false, "floor_miss_rate");
    eprintln!(
        "misses with / without the designer (medians of {rounds} rounds): {ratio:.2}; floor {floor:.1e}"
    );
    let out = json!({"machine": machine::describe(), "seconds": seconds, "runs": rows,
                     "misses_with_over_without": ratio});
    if args.iter().any(|a| a == "--json") {
        println!("{}", serde_json::to_string_pretty(&out).unwrap_or_default());
    }
}
