//! The Zenoh bridge at full rate (issue 23), side by side in one run: the same real-time rig
//! without a bridge, then with the bridge and a remote subscriber (samples) and a remote
//! logger-like reader (commands), alternating `--rounds` times. Per round: io's cycles,
//! misses and tick jitter; with the bridge: samples and bytes per second through Zenoh, the
//! bridge's CPU, lost blocks, and `--publishes` remote parameter publishes timed from the
//! client (signed write → the bridge's acceptance; → the loop's verdict on status, which comes
//! at the rig's 10 Hz status rate).
//!
//! `cargo build --release --workspace && cargo run --release -p modalrt-bench --bin bench-bridge -- [--seconds 15] [--rounds 2] [--publishes 20] [--json]`

use modalrt::ipc::{Command as Cmd, Sample};
use modalrt::rig::service_binary;
use modalrt::runtime::bridge::auth::Credentials;
use modalrt::runtime::bridge::remote::{RemoteRig, publish_params};
use modalrt_bench::machine;
use modalrt_bench::rig_run::{arg, cpu_over, num_arg};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const SECRET: &str = "bench-secret-0123456789";

fn rig_file(dir: &Path, rig: &str, port: Option<u16>) -> PathBuf {
    let top = match port {
        Some(p) => {
            let creds = dir.join("bench.creds");
            std::fs::write(&creds, format!("bench:{SECRET}\n")).unwrap();
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(&creds, std::fs::Permissions::from_mode(0o600)).unwrap();
            format!(
                "[bridge]\nlisten = [\"tcp/127.0.0.1:{p}\"]\ncredentials = \"{}\"\n",
                creds.display()
            )
        }
        None => String::new(),
    };
    modalrt_bench::rig_run::rig_file(dir, rig, (&top, "", ""))
}

fn up(modalrt: &Path, cfg: &Path, lat: &Path, seconds: f64) -> Child {
    Command::new(modalrt)
        .arg("up")
        .arg(cfg)
        .args(["--seconds", &seconds.to_string()])
        .arg("--latency-dir")
        .arg(lat)
        .stderr(Stdio::null())
        .spawn()
        .expect("run modalrt up")
}

/// Percentiles of some durations [ms].
fn pcts(mut v: Vec<f64>) -> Value {
    v.sort_by(f64::total_cmp);
    let at = |q: f64| {
        v.get(((v.len() as f64 - 1.0) * q).round() as usize)
            .copied()
    };
    json!({"n": v.len(), "p50_ms": at(0.5), "p99_ms": at(0.99), "max_ms": v.last()})
}

/// What a remote reader got over `window`: samples, commands, bytes, lost blocks.
fn read_remote(rig: &RemoteRig, window: Duration) -> Value {
    let (mut s, mut c) = (
        rig.subscribe::<Sample>().unwrap(),
        rig.subscribe::<Cmd>().unwrap(),
    );
    let (mut ns, mut nc, mut bytes) = (0u64, 0u64, 0u64);
    let t0 = Instant::now();
    while t0.elapsed() < window {
        while let Some(v) = s.next(Duration::ZERO) {
            ns += v.len() as u64;
            bytes += 72 + 192 * v.len() as u64;
        }
        while let Some(v) = c.next(Duration::ZERO) {
            nc += v.len() as u64;
            bytes += 72 + 320 * v.len() as u64;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let secs = t0.elapsed().as_secs_f64();
    json!({"samples_per_s": ns as f64 / secs, "commands_per_s": nc as f64 / secs,
           "mb_per_s": bytes as f64 / secs / 1e6,
           "lost_blocks": s.gaps.lost_blocks + c.gaps.lost_blocks})
}

/// `n` remote publishes: (write → bridge acceptance, write → loop verdict) [ms].
fn publishes(rig: &RemoteRig, set: &Path, n: usize) -> Value {
    let creds = Credentials::parse(&format!("bench:{SECRET}")).unwrap();
    let mut set = modalrt::control::params::ParamSet::load(set).unwrap();
    let (mut taken, mut verdict) = (Vec::new(), Vec::new());
    for i in 0..n {
        set.version = i as u64 + 1;
        let t0 = Instant::now();
        let msg = modalrt::ipc::ParamsMsg::from_params(&set, 0).unwrap();
        if rig.write(&msg, &creds, None).is_ok() {
            taken.push(t0.elapsed().as_secs_f64() * 1e3);
        }
        set.version = (n + i) as u64 + 1;
        let t1 = Instant::now();
        if publish_params(rig, &set, 0, &creds, None, Duration::from_secs(5)).is_ok() {
            verdict.push(t1.elapsed().as_secs_f64() * 1e3);
        }
    }
    json!({"to_bridge": pcts(taken), "to_loop_verdict": pcts(verdict)})
}

fn round(modalrt: &Path, dir: &Path, bridge: bool, seconds: f64, n_pub: usize, i: usize) -> Value {
    let rig = format!("bbr{}-{i}-{}", std::process::id(), bridge as u8);
    let port = 18000 + (std::process::id() % 1000) as u16 + i as u16;
    let cfg = rig_file(dir, &rig, bridge.then_some(port));
    let lat = dir.join(format!("lat-{rig}"));
    let mut child = up(modalrt, &cfg, &lat, seconds);
    let mut extra = json!({});
    std::thread::sleep(Duration::from_secs(2));
    if bridge {
        let r = RemoteRig::connect(&format!("tcp/127.0.0.1:{port}"), &rig, None).unwrap();
        let window = Duration::from_secs_f64((seconds - 6.0).max(2.0) / 2.0);
        let cpu = std::thread::scope(|s| {
            let h = s.spawn(|| cpu_over(&rig, window));
            extra["remote"] = read_remote(&r, window);
            h.join().unwrap()
        });
        extra["bridge_cpu"] = cpu["modalrt-bridge"].clone();
        extra["publish"] = publishes(&r, &dir.join("p.toml"), n_pub);
    }
    let _ = child.wait();
    let mut r = modalrt_bench::rig_run::io_round(&lat);
    r["bridge"] = json!(bridge);
    r["with"] = extra;
    r
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let seconds = num_arg(&args, "--seconds", 15.0, (8.0, 600.0));
    let rounds = num_arg(&args, "--rounds", 2usize, (1, 20));
    let n_pub = num_arg(&args, "--publishes", 20usize, (1, 1000));
    let modalrt = service_binary("modalrt").expect("build the workspace first");
    let dir = tempfile_dir();
    // the parameter set the publishes send (mode 3 on the model's FRD)
    let (frd, p) = (dir.join("m.csv"), dir.join("p.toml"));
    for a in [
        vec!["frd", "model", "--out", frd.to_str().unwrap()],
        vec![
            "design",
            "--frd",
            frd.to_str().unwrap(),
            "--target",
            "3",
            "--out",
            p.to_str().unwrap(),
        ],
    ] {
        let ok = Command::new(&modalrt)
            .args(&a)
            .stdout(Stdio::null())
            .status();
        assert!(ok.is_ok_and(|s| s.success()), "modalrt {a:?}");
    }
    let mut runs = Vec::new();
    for i in 0..rounds {
        for bridge in [false, true] {
            eprintln!(
                "round {}/{rounds}: {} bridge, {seconds} s",
                i + 1,
                if bridge { "with" } else { "without" }
            );
            runs.push(round(&modalrt, &dir, bridge, seconds, n_pub, i));
        }
    }
    let out = json!({"machine": machine::describe(), "seconds": seconds, "runs": runs});
    let _ = std::fs::remove_dir_all(&dir);
    if arg(&args, "--json").is_some() || args.iter().any(|a| a == "--json") {
        println!("{}", serde_json::to_string_pretty(&out).unwrap());
        return;
    }
    table(&out);
}

fn tempfile_dir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("bench-bridge-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn table(out: &Value) {
    println!(
        "| bridge | cycles | misses | tick jitter p99 [µs] | e2e p50 [µs] | samples/s remote | MB/s | lost blocks | bridge CPU | publish → bridge p50/p99 [ms] | publish → loop verdict p50/p99 [ms] |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for r in out["runs"].as_array().unwrap() {
        let w = &r["with"];
        let f = |v: &Value| v.as_f64().map_or("–".into(), |x| format!("{x:.1}"));
        let pp = |v: &Value| format!("{} / {}", f(&v["p50_ms"]), f(&v["p99_ms"]));
        println!(
            "| {} | {} | {} | {:.1} | {:.1} | {} | {} | {} | {} | {} | {} |",
            if r["bridge"] == true {
                "with"
            } else {
                "without"
            },
            r["cycles"],
            r["misses"],
            r["tick_jitter_p99_us"].as_f64().unwrap_or(0.0),
            r["e2e_p50_us"].as_f64().unwrap_or(0.0),
            f(&w["remote"]["samples_per_s"]),
            f(&w["remote"]["mb_per_s"]),
            w["remote"]["lost_blocks"],
            w["bridge_cpu"]
                .as_f64()
                .map_or("–".into(), |c| format!("{:.1} %", 100.0 * c)),
            pp(&w["publish"]["to_bridge"]),
            pp(&w["publish"]["to_loop_verdict"]),
        );
    }
}
