//! Does the full rig (io + loop + logger, real time, 10 kHz) hold its deadline — per wait
//! strategy and placement, under standard loads — compared with the machine's own floor (a
//! bare SCHED_FIFO 10 kHz timer thread with no IPC) measured right after each run under the
//! same load? Loads: idle, two CPU hogs, observers (status + a Rust subscriber), designer numerics,
//! a Python `modalrt.live` subscriber. Reports misses, watchdog trips, e2e and tick jitter, and misses / floor.
//!
//! `cargo run --release -p modalrt-bench --bin bench-deadline -- [--seconds 10] [--json]
//!  [--only default,spin] [--loads idle,hogs]`

use modalrt::frf::Channel;
use modalrt::frf::estimate::{self, Signal, WelchOptions, Window};
use modalrt::ipc::Endpoints;
use modalrt::rig::service_binary;
use modalrt_bench::machine;
use modalrt_bench::rig_run::{arg, cycles_and_misses, floor_for, io_summary, stage, us};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// A wait strategy and placement: the `[io]` and `[loop]` lines of the rig file.
struct Strategy {
    name: &'static str,
    top: &'static str,
    io: &'static str,
    lp: &'static str,
}

const STRATEGIES: &[Strategy] = &[
    // the shipped defaults: sleep + event, SCHED_FIFO, io and loop on the last CPU, keeper
    Strategy {
        name: "default",
        top: "",
        io: "",
        lp: "",
    },
    Strategy {
        name: "shared_no_keeper",
        top: "",
        io: "rt = { priority = 80, lock_memory = true, idle_keeper = false }",
        lp: "",
    },
    Strategy {
        name: "separate_cpus",
        top: "placement = \"separate_cpus\"",
        io: "",
        lp: "",
    },
    Strategy {
        name: "unpinned",
        top: "placement = \"any\"",
        io: "",
        lp: "",
    },
    Strategy {
        name: "hybrid",
        top: "",
        io: "wait = { kind = \"sleep_spin\", margin_us = 20 }",
        lp: "wait = { kind = \"spin_then_event\", spin_us = 20 }",
    },
    // the previous design: both busy-poll as SCHED_OTHER, unpinned
    Strategy {
        name: "spin",
        top: "placement = \"any\"",
        io: "wait = { kind = \"spin\" }\nrt = { priority = 0 }",
        lp: "wait = { kind = \"spin\" }\nrt = { priority = 0 }",
    },
];

const LOADS: &[&str] = &["idle", "hogs", "observers", "designer", "python"];

/// A background load, running until dropped.
struct Load {
    stop: Arc<AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
    children: Vec<Child>,
}

impl Drop for Load {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for c in &mut self.children {
            let _ = c.kill();
            let _ = c.wait();
        }
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

fn start_load(kind: &str, rig: &str, modalrt: &Path) -> Load {
    let stop = Arc::new(AtomicBool::new(false));
    let mut load = Load {
        stop: Arc::clone(&stop),
        threads: Vec::new(),
        children: Vec::new(),
    };
    match kind {
        "hogs" => {
            for _ in 0..2 {
                let c = Command::new("sh")
                    .args(["-c", "while :; do :; done"])
                    .spawn();
                load.children.extend(c.ok());
            }
        }
        "observers" => {
            // `modalrt status` at 10 Hz, and a subscriber polling the samples every 5 ms
            let (m, r, s) = (modalrt.to_path_buf(), rig.to_string(), Arc::clone(&stop));
            load.threads.push(std::thread::spawn(move || {
                while !s.load(Ordering::Relaxed) {
                    let _ = Command::new(&m)
                        .args(["status", "--rig", &r])
                        .stdout(Stdio::null())
                        .stderr(Stdio::null())
                        .status();
                    std::thread::sleep(Duration::from_millis(100));
                }
            }));
            let (r, s) = (rig.to_string(), Arc::clone(&stop));
            load.threads.push(std::thread::spawn(move || {
                let ep = Endpoints::new(&r, "bench-subscriber").expect("node");
                let sub =
                    Endpoints::subscriber(&ep.samples().expect("samples"), 1024).expect("sub");
                let mut n = 0u64;
                while !s.load(Ordering::Relaxed) {
                    while let Ok(Some(_)) = sub.receive() {
                        n += 1;
                    }
                    std::thread::sleep(Duration::from_millis(5));
                }
                std::hint::black_box(n);
            }));
        }
        "python" => {
            // modalrt.live (the official iceoryx2 Python binding) taking every sample
            let py = "import modalrt.live, sys\n\
                      for b in modalrt.live.subscribe(sys.argv[1], wait_s=30, timeout_s=None): pass";
            let c = Command::new("python3")
                .args(["-c", py, rig])
                .env(
                    "PYTHONPATH",
                    Path::new(env!("CARGO_MANIFEST_DIR")).join("../python"),
                )
                .stdout(Stdio::null())
                .spawn();
            match c {
                Ok(c) => load.children.push(c),
                Err(e) => eprintln!("no python3 ({e}): the python load is idle"),
            }
        }
        "designer" => {
            // an FRD estimate on 60 s of 10 kHz data (1 input, 5 outputs) every 2 s
            let s = Arc::clone(&stop);
            load.threads.push(std::thread::spawn(move || {
                let n = 600_000;
                let u: Vec<f64> = (0..n)
                    .map(|k| ((k * 7919) % 1000) as f64 / 500.0 - 1.0)
                    .collect();
                let ys: Vec<Vec<f64>> = (0..5)
                    .map(|o| u.iter().map(|v| v * (o as f64 + 1.0)).collect())
                    .collect();
                let ci = Channel::new("u", "V");
                let co: Vec<Channel> = (0..5).map(|o| Channel::new(format!("y{o}"), "V")).collect();
                let opts = WelchOptions {
                    nperseg: 16384,
                    overlap: 0.5,
                    window: Window::Hann,
                    detrend: true,
                };
                while !s.load(Ordering::Relaxed) {
                    let ins = [Signal {
                        channel: &ci,
                        data: &u,
                    }];
                    let outs: Vec<Signal<'_>> = ys
                        .iter()
                        .zip(&co)
                        .map(|(d, c)| Signal {
                            channel: c,
                            data: d,
                        })
                        .collect();
                    let _ = std::hint::black_box(estimate::h1(
                        10_000.0,
                        &ins,
                        &outs,
                        &opts,
                        (1.0, 1000.0),
                    ));
                    for _ in 0..20 {
                        if s.load(Ordering::Relaxed) {
                            break;
                        }
                        std::thread::sleep(Duration::from_millis(100));
                    }
                }
            }));
        }
        _ => {}
    }
    load
}

fn rig_file(dir: &Path, rig: &str, s: &Strategy) -> PathBuf {
    modalrt_bench::rig_run::rig_file(dir, rig, (s.top, s.io, s.lp))
}

/// One rig run under a load, then the floor under the same load.
fn run_one(modalrt: &Path, dir: &Path, s: &Strategy, load: &str, seconds: f64, i: usize) -> Value {
    let rig = format!("deadline{}-{i}", std::process::id());
    let cfg = rig_file(dir, &rig, s);
    let lat = dir.join(format!("lat{i}"));
    let log = dir.join(format!("log{i}"));
    let _load = start_load(load, &rig, modalrt);
    std::thread::sleep(Duration::from_millis(300));
    let out = Command::new(modalrt)
        .arg("up")
        .arg(&cfg)
        .args(["--seconds", &seconds.to_string()])
        .arg("--latency-dir")
        .arg(&lat)
        .arg("--log-dir")
        .arg(&log)
        .stderr(Stdio::piped())
        .output()
        .expect("run modalrt up");
    let fl = floor_for(seconds / 2.0);
    let summary = io_summary(&lat);
    let (cycles, misses) = cycles_and_misses(&summary);
    let rate = misses as f64 / cycles.max(1) as f64;
    let floor_rate = fl.miss_fraction();
    let _ = std::fs::remove_dir_all(&log);
    json!({
        "strategy": s.name, "load": load, "ok": out.status.success(),
        "cycles": cycles, "misses": misses, "miss_rate": rate,
        "watchdog_trips": summary["watchdog_trips"],
        "e2e": stage(&summary, "e2e"), "tick_jitter": stage(&summary, "tick_jitter"),
        "floor": {"wakeups": fl.wakeups, "late_period": fl.late_period, "miss_rate": floor_rate,
                  "longest_late_run": fl.longest_late_run, "p99_ns": fl.lateness.p99_ns,
                  "p999_ns": fl.lateness.p999_ns, "max_ns": fl.lateness.max_ns},
        "misses_over_floor": if fl.late_period > 0 { json!(rate / floor_rate) } else { json!(null) },
    })
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let seconds: f64 = arg(&args, "--seconds")
        .and_then(|s| s.parse::<f64>().ok())
        .unwrap_or(10.0)
        .clamp(1.0, 3600.0);
    let only: Option<Vec<&str>> = arg(&args, "--only").map(|s| s.split(',').collect());
    let loads: Vec<&str> = arg(&args, "--loads").map_or(LOADS.to_vec(), |s| s.split(',').collect());
    let modalrt = service_binary("modalrt")
        .expect("build the workspace first: cargo build --release --workspace");
    let dir = tempfile_dir();
    let mut rows = Vec::new();
    let mut i = 0;
    let mut rtt = Vec::new();
    for load in &loads {
        for s in STRATEGIES
            .iter()
            .filter(|s| only.as_ref().is_none_or(|o| o.contains(&s.name)))
        {
            if *load == "idle" && s.name == "spin" {
                rtt.push(pingpong()); // the transport floor, right before the spinning rig
            }
            let mut r = run_one(&modalrt, &dir, s, load, seconds, i);
            if *load == "idle"
                && s.name == "spin"
                && let Some(p50) = rtt.last().and_then(|v| v["rtt"]["p50_ns"].as_f64())
            {
                let e2e = r["e2e"]["p50_ns"].as_f64().unwrap_or(0.0);
                r["e2e_over_pingpong_p50"] = json!(e2e / p50);
                eprintln!(
                    "pingpong round trip p50 {:.2} µs; spin e2e p50 / round trip = {:.2}",
                    p50 / 1e3,
                    e2e / p50
                );
            }
            i += 1;
            eprintln!(
                "{:<10} {:<15} misses {:>6} / {:>7} ({:.2e})  trips {:>3}  e2e p50 {:>6.1} p99 {:>7.1} p99.9 {:>8.1} max {:>8.1} µs  jitter p99 {:>7.1} µs | floor {:.2e} (run {}) → ×{}",
                r["load"].as_str().unwrap_or(""),
                r["strategy"].as_str().unwrap_or(""),
                r["misses"],
                r["cycles"],
                r["miss_rate"].as_f64().unwrap_or(0.0),
                r["watchdog_trips"],
                us(&r["e2e"]["p50_ns"]),
                us(&r["e2e"]["p99_ns"]),
                us(&r["e2e"]["p999_ns"]),
                us(&r["e2e"]["max_ns"]),
                us(&r["tick_jitter"]["p99_ns"]),
                r["floor"]["miss_rate"].as_f64().unwrap_or(0.0),
                r["floor"]["longest_late_run"],
                r["misses_over_floor"]
                    .as_f64()
                    .map_or("-".into(), |x| format!("{x:.1}")),
            );
            rows.push(r);
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    let out = json!({"machine": machine::describe(), "seconds": seconds, "rate_hz": 10000, "pingpong": rtt, "runs": rows});
    if args.iter().any(|a| a == "--json") {
        println!("{}", serde_json::to_string_pretty(&out).unwrap_or_default());
    }
}

/// The bare iceoryx2 round trip (`bench --bin bench-pingpong`), as its JSON.
fn pingpong() -> Value {
    service_binary("bench-pingpong")
        .ok()
        .and_then(|p| {
            Command::new(p)
                .args(["--n", "100000", "--json"])
                .stderr(Stdio::null())
                .output()
                .ok()
        })
        .and_then(|o| serde_json::from_slice(&o.stdout).ok())
        .unwrap_or(Value::Null)
}

fn tempfile_dir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("modalrt-deadline-{}", std::process::id()));
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}
