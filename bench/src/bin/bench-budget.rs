//! The latency budget of the sample → command path against the transport floor, interleaved in
//! one run: floor, rig, floor, rig, …, floor. The floor is the bare iceoryx2 round trip
//! (`modalrt latency floor`); the rig is `modalrt up` in real time — `spin` (io and the loop
//! busy-poll, SCHED_OTHER, unpinned: the configuration whose round trip the floor bounds) or
//! `default` (the shipped sleeping configuration), or either with `_round_trip` (the rig file's
//! `latency_budget = false`: the stages not stamped) — and each rig run's budget is read back from
//! its latency directory with the report's own code. Each rig run is compared with the mean of
//! the floors right before and right after it; where those two differ by more than 15 % the
//! host changed speed during the run, and the run is shown but left out of the medians.
//!
//! `cargo build --release --workspace && target/release/bench-budget [--seconds 5] [--rounds 2]
//!  [--modes spin,default] [--hogs 0|2] [--round-trips 200000] [--json]
//!  [--modalrt PATH,PATH…]` — with several `modalrt` builds (e.g. before and after a change),
//!  every round runs each of them, interleaved with the floors; default: the one beside this.

use modalrt::rig::service_binary;
use modalrt::rt::latency::RunSummary;
use modalrt::runtime::tools::latency_report::{self, Budget};
use modalrt::runtime::tools::pingpong;
use modalrt_bench::machine;
use modalrt_bench::rig_run::{arg, median, num_arg};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

fn rig_file(dir: &Path, rig: &str, mode: &str) -> PathBuf {
    let spin = (
        "wait = { kind = \"spin\" }\nrt = { priority = 0 }",
        "wait = { kind = \"spin\" }\nrt = { priority = 0 }",
    );
    let (top, io, lp) = match mode {
        "spin" => ("placement = \"any\"", spin.0, spin.1),
        // the same without the budget's stage stamps (only the round trip)
        "spin_round_trip" => (
            "placement = \"any\"\nlatency_budget = false",
            spin.0,
            spin.1,
        ),
        "default_round_trip" => ("latency_budget = false", "", ""),
        _ => ("", "", ""),
    };
    modalrt_bench::rig_run::rig_file(dir, rig, (top, io, lp))
}

fn floor(modalrt: &Path, round_trips: u64) -> pingpong::Floor {
    pingpong::ping(round_trips, |rig| {
        Command::new(modalrt)
            .args(["latency", "pong", "--rig", rig])
            .stdout(Stdio::null())
            .spawn()
    })
    .expect("the floor")
}

/// One rig run; its budget and io's e2e p50 [µs] (`None`: that build cannot run that mode,
/// e.g. a build before `latency_budget` existed).
fn rig(modalrt: &Path, dir: &Path, mode: &str, seconds: f64, i: usize) -> Option<(Budget, f64)> {
    let name = format!("budget{}-{i}", std::process::id());
    let cfg = rig_file(dir, &name, mode);
    let lat = dir.join(format!("lat{i}"));
    let st = Command::new(modalrt)
        .arg("up")
        .arg(&cfg)
        .args(["--seconds", &seconds.to_string()])
        .arg("--latency-dir")
        .arg(&lat)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .expect("modalrt up");
    if !st.success() {
        eprintln!("{}: modalrt up {mode} failed: left out", modalrt.display());
        return None;
    }
    let all = latency_report::summaries(&lat).ok()?;
    let e2e = all
        .iter()
        .find(|s| s.process == "io")
        .and_then(|s: &RunSummary| s.stages.iter().find(|(n, _)| n == "e2e"))
        .map_or(f64::NAN, |(_, s)| s.p50_ns as f64 / 1e3);
    Some((latency_report::budget(&all)?, e2e))
}

fn hogs(n: usize) -> Vec<Child> {
    (0..n)
        .filter_map(|_| {
            Command::new("sh")
                .args(["-c", "while :; do :; done"])
                .spawn()
                .ok()
        })
        .collect()
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let seconds = num_arg(&args, "--seconds", 5.0, (0.5, 600.0));
    let rounds = num_arg(&args, "--rounds", 2usize, (1, 50));
    let n_hogs = num_arg(&args, "--hogs", 0usize, (0, 8));
    let round_trips = num_arg(&args, "--round-trips", 200_000u64, (1_000, 10_000_000));
    let modes: Vec<String> = arg(&args, "--modes")
        .unwrap_or("spin")
        .split(',')
        .map(str::to_string)
        .collect();
    let builds: Vec<PathBuf> = match arg(&args, "--modalrt") {
        Some(list) => list.split(',').map(PathBuf::from).collect(),
        None => vec![service_binary("modalrt").expect("the modalrt binary")],
    };
    let modalrt = builds[0].clone();
    let dir = std::env::temp_dir().join(format!("modalrt-budget-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    let mut _load = hogs(n_hogs);
    let mut floors = vec![floor(&modalrt, round_trips)];
    let mut runs = Vec::new();
    let cells: Vec<(&PathBuf, &String)> = modes
        .iter()
        .flat_map(|m| builds.iter().map(move |b| (b, m)))
        .collect();
    for r in 0..rounds {
        for (j, (build, mode)) in cells.iter().enumerate() {
            let Some((b, e2e)) = rig(build, &dir, mode, seconds, r * cells.len() + j) else {
                continue;
            };
            floors.push(floor(&modalrt, round_trips));
            let n = floors.len();
            let (f0, f1) = (
                floors[n - 2].rtt.summary().p50_ns as f64 / 1e3,
                floors[n - 1].rtt.summary().p50_ns as f64 / 1e3,
            );
            let fl = (f0 + f1) / 2.0;
            // the host's speed changes through the day: a run whose two floors differ by more
            // than 15 % ran while it changed, and its ratio means nothing
            let steady = (f0 - f1).abs() <= 0.15 * fl;
            runs.push(json!({
                "round": r, "mode": mode, "build": build.display().to_string(), "e2e_p50_us": e2e,
                "round_trip_p50_us": b.round_trip.p50_us, "floor_p50_us": fl,
                "ratio": b.round_trip.p50_us / fl, "steady": steady, "budget": b,
            }));
        }
    }
    for mut h in _load.drain(..) {
        let _ = h.kill();
        let _ = h.wait();
    }
    let _ = std::fs::remove_dir_all(&dir);
    let labels: Vec<(String, String)> = cells
        .iter()
        .map(|(b, m)| (b.display().to_string(), m.to_string()))
        .collect();
    report(&args, &labels, &runs, &floors, (seconds, n_hogs));
}

fn report(
    args: &[String],
    cells: &[(String, String)],
    runs: &[Value],
    floors: &[pingpong::Floor],
    (seconds, n_hogs): (f64, usize),
) {
    let floor_p50: Vec<f64> = floors
        .iter()
        .map(|f| f.rtt.summary().p50_ns as f64 / 1e3)
        .collect();
    let per_mode: Vec<Value> = cells
        .iter()
        .map(|(b, m)| {
            let of = |k: &str| {
                median(
                    runs.iter()
                        .filter(|r| r["mode"] == m.as_str() && r["build"] == b.as_str())
                        .filter(|r| r["steady"] == true)
                        .filter_map(|r| r[k].as_f64()),
                )
            };
            let steady = runs
                .iter()
                .filter(|r| r["mode"] == m.as_str() && r["build"] == b.as_str())
                .filter(|r| r["steady"] == true)
                .count();
            json!({"build": b, "mode": m, "steady_runs": steady, "round_trip_p50_us": of("round_trip_p50_us"),
                   "e2e_p50_us": of("e2e_p50_us"), "ratio": of("ratio")})
        })
        .collect();
    let r = json!({
        "machine": machine::describe(), "seconds": seconds, "hogs": n_hogs,
        "floors_p50_us": floor_p50, "runs": runs, "medians": per_mode,
    });
    if args.iter().any(|a| a == "--json") {
        println!("{}", serde_json::to_string_pretty(&r).unwrap_or_default());
        return;
    }
    println!("machine: {}", r["machine"]);
    println!("hogs: {n_hogs}; floors p50 [µs]: {floor_p50:.3?}");
    for run in runs {
        println!(
            "\n## round {} — {} {}: round trip p50 {:.3} µs, floor (mean of its neighbours) {:.3} µs → {:.2}×{}; e2e p50 {:.2} µs",
            run["round"],
            run["build"].as_str().unwrap_or("?"),
            run["mode"].as_str().unwrap_or("?"),
            run["round_trip_p50_us"].as_f64().unwrap_or(f64::NAN),
            run["floor_p50_us"].as_f64().unwrap_or(f64::NAN),
            run["ratio"].as_f64().unwrap_or(f64::NAN),
            if run["steady"] == true {
                ""
            } else {
                " (the floors around it differ by > 15 %: not counted)"
            },
            run["e2e_p50_us"].as_f64().unwrap_or(f64::NAN),
        );
        if let Ok(b) = serde_json::from_value::<BudgetView>(run["budget"].clone()) {
            for s in b.stages.iter().chain([&b.round_trip]) {
                println!(
                    "{:<17} p50 {:>8.3}  p90 {:>8.3}  p99 {:>8.3}  mean {:>8.3}",
                    s.stage, s.p50_us, s.p90_us, s.p99_us, s.mean_us
                );
            }
        }
    }
    println!("\nmedians over the steady runs:");
    for m in &per_mode {
        println!("{m}");
    }
}

/// The parts of a [`Budget`] the table prints, read back from its JSON.
#[derive(serde::Deserialize)]
struct BudgetView {
    stages: Vec<RowView>,
    round_trip: RowView,
}

#[derive(serde::Deserialize)]
struct RowView {
    stage: String,
    p50_us: f64,
    p90_us: f64,
    p99_us: f64,
    mean_us: f64,
}
