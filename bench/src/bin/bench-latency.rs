//! End-to-end latency of the 10 kHz sample → command path, side by side in one run:
//! iceoryx2 (the real modalrt-io and modalrt-loop processes, real time) and the same path over
//! UDP loopback and over a Unix datagram socket (an io-like clock process and an echo process,
//! both busy-polling, like the iceoryx2 pair).
//!
//! `cargo build --release --workspace && cargo run --release -p modalrt-bench --bin bench-latency -- --seconds 10 --json`

use modalrt::model::{BeamConfig, Simulator};
use modalrt::rig::service_binary;
use modalrt::rt::clock::{WaitStrategy, wait_until};
use modalrt::rt::latency::{Stage, Summary};
use modalrt::rt::now_ns;
use modalrt_bench::machine;
use serde_json::{Value, json};
use std::net::UdpSocket;
use std::os::unix::net::UnixDatagram;
use std::path::Path;
use std::process::{Child, Command};
use std::time::Duration;

const WORDS: usize = 26; // seq, t_sample, 24 values: the size of a modalrt sample

trait Link {
    fn send(&self, b: &[u8]) -> bool;
    fn recv(&self, b: &mut [u8]) -> Option<usize>;
}

impl Link for UdpSocket {
    fn send(&self, b: &[u8]) -> bool {
        UdpSocket::send(self, b).is_ok()
    }
    fn recv(&self, b: &mut [u8]) -> Option<usize> {
        UdpSocket::recv(self, b).ok()
    }
}

impl Link for UnixDatagram {
    fn send(&self, b: &[u8]) -> bool {
        UnixDatagram::send(self, b).is_ok()
    }
    fn recv(&self, b: &mut [u8]) -> Option<usize> {
        UnixDatagram::recv(self, b).ok()
    }
}

fn encode(seq: u64, t: u64, vals: &[f64], out: &mut [u8; WORDS * 8]) {
    out[..8].copy_from_slice(&seq.to_le_bytes());
    out[8..16].copy_from_slice(&t.to_le_bytes());
    for (i, v) in vals.iter().take(WORDS - 2).enumerate() {
        out[16 + 8 * i..24 + 8 * i].copy_from_slice(&v.to_le_bytes());
    }
}

fn word(b: &[u8], i: usize) -> u64 {
    u64::from_le_bytes(b[8 * i..8 * i + 8].try_into().unwrap_or([0; 8]))
}

/// The io side of a socket baseline: 10 kHz spin clock, beam step, send, poll for the answer.
fn io_side(link: &dyn Link, seconds: f64) -> (Stage, u64, u64) {
    let cfg = BeamConfig::thesis_rig();
    let mut sim = Simulator::from_config(&cfg).expect("rig");
    let (nu, ny) = (sim.n_inputs(), sim.n_outputs());
    let mut u = vec![0.0; nu];
    let mut y = vec![0.0; ny];
    let period = 100_000u64;
    let n = (seconds * 10_000.0) as u64;
    let mut e2e = Stage::new("e2e");
    let mut misses = 0;
    let mut buf = [0u8; WORDS * 8];
    let mut rx = [0u8; WORDS * 8];
    let t0 = now_ns() + 2_000_000;
    let mut last_t_sample = 0u64;
    let mut answered = true;
    for k in 0..n {
        let deadline = t0 + k * period;
        let mut got = false;
        wait_until(deadline, WaitStrategy::Spin, || {
            while let Some(len) = link.recv(&mut rx) {
                if len >= 16 && k > 0 && word(&rx, 0) == k - 1 && !got {
                    got = true;
                    // the same definition as modalrt-io's e2e: sample tick → the answer's send
                    // stamp (word 1, the echo's CLOCK_MONOTONIC)
                    e2e.record_with_deadline(
                        word(&rx, 1).saturating_sub(last_t_sample).max(1),
                        period,
                    );
                    for (i, v) in u.iter_mut().enumerate().take(4) {
                        *v = f64::from_bits(word(&rx, 2 + i));
                    }
                }
            }
        });
        if k > 0 && !got {
            misses += 1;
        }
        answered = answered && got;
        let t_sample = now_ns();
        sim.step(&u, &mut y);
        encode(k, t_sample, &y, &mut buf);
        last_t_sample = t_sample;
        link.send(&buf);
    }
    (e2e, n, misses)
}

/// The loop side: busy-poll, answer each sample with a command of the same size.
fn echo_side(link: &dyn Link, seconds: f64) {
    let mut rx = [0u8; WORDS * 8];
    let mut tx = [0u8; WORDS * 8];
    let end = now_ns() + ((seconds + 5.0) * 1e9) as u64;
    while now_ns() < end {
        if let Some(len) = link.recv(&mut rx) {
            if len >= 16 {
                let seq = word(&rx, 0);
                // a trivial "kernel": negate the sensors into the actuators
                let vals: Vec<f64> = (0..WORDS - 2)
                    .map(|i| -f64::from_bits(word(&rx, 2 + i)))
                    .collect();
                encode(seq, now_ns(), &vals, &mut tx);
                link.send(&tx);
            }
        } else {
            std::hint::spin_loop();
        }
    }
}

fn summary_json(s: &Summary, cycles: u64, misses: u64) -> Value {
    json!({
        "cycles": cycles, "misses": misses,
        "miss_rate": misses as f64 / cycles.max(1) as f64,
        "p50_ns": s.p50_ns, "p99_ns": s.p99_ns, "p999_ns": s.p999_ns, "p9999_ns": s.p9999_ns, "max_ns": s.max_ns,
        "mean_ns": s.mean_ns,
    })
}

fn pin_to(core: usize) {
    let _ = modalrt::rt::setup::apply(&modalrt::rt::RtSettings {
        core: Some(core),
        ..Default::default()
    });
}

fn socket_run(kind: &str, seconds: f64, dir: &Path, pin: bool) -> Result<Value, String> {
    let me = std::env::current_exe().map_err(|e| e.to_string())?;
    if pin {
        pin_to(0);
    }
    let pin_arg = if pin { "1" } else { "-" };
    let (link, mut child): (Box<dyn Link>, Child) = match kind {
        "udp" => {
            let a = UdpSocket::bind("127.0.0.1:0").map_err(|e| e.to_string())?;
            let b = UdpSocket::bind("127.0.0.1:0").map_err(|e| e.to_string())?;
            let (pa, pb) = (
                a.local_addr().map_err(|e| e.to_string())?,
                b.local_addr().map_err(|e| e.to_string())?,
            );
            drop(b);
            a.connect(pb).map_err(|e| e.to_string())?;
            a.set_nonblocking(true).map_err(|e| e.to_string())?;
            let child = Command::new(&me)
                .args([
                    "--echo-udp",
                    &pb.to_string(),
                    &pa.to_string(),
                    &seconds.to_string(),
                    pin_arg,
                ])
                .spawn()
                .map_err(|e| e.to_string())?;
            (Box::new(a), child)
        }
        _ => {
            let pa = dir.join("io.sock");
            let pb = dir.join("loop.sock");
            let _ = std::fs::remove_file(&pa);
            let a = UnixDatagram::bind(&pa).map_err(|e| e.to_string())?;
            let child = Command::new(&me)
                .args([
                    "--echo-unix",
                    pb.to_str().unwrap_or(""),
                    pa.to_str().unwrap_or(""),
                    &seconds.to_string(),
                    pin_arg,
                ])
                .spawn()
                .map_err(|e| e.to_string())?;
            for _ in 0..200 {
                if a.connect(&pb).is_ok() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
            a.set_nonblocking(true).map_err(|e| e.to_string())?;
            (Box::new(a), child)
        }
    };
    std::thread::sleep(Duration::from_millis(300));
    let (e2e, cycles, misses) = io_side(link.as_ref(), seconds);
    let _ = child.kill();
    let _ = child.wait();
    Ok(summary_json(&e2e.summary(), cycles, misses))
}

fn iceoryx_run(seconds: f64, dir: &Path, pin: bool) -> Result<Value, String> {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let beam = repo.join("configs/beam.toml");
    let rig = format!("bench{}", std::process::id());
    let cfg = dir.join("rig.toml");
    std::fs::write(
        &cfg,
        format!(
            // both busy-poll as SCHED_OTHER, like the socket pairs (a like-for-like transport
            // comparison; the deadline benchmark compares the wait strategies)
            "rig = \"{rig}\"\nbeam = \"{}\"\nrate_hz = 10000.0\nplacement = \"any\"\n[io]\ndisturbance = {{ kind = \"random\", rms = 0.2, f_min = 1.0, f_max = 1000.0, seed = 7 }}\nwait = {{ kind = \"spin\" }}\n{}\n[loop]\nwait = {{ kind = \"spin\" }}\n{}\n",
            beam.display(),
            if pin { "rt = { core = 0, priority = 0 }" } else { "rt = { priority = 0 }" },
            if pin { "rt = { core = 1, priority = 0 }" } else { "rt = { priority = 0 }" },
        ),
    )
    .map_err(|e| e.to_string())?;
    let lat = dir.join("lat");
    let mut lp = Command::new(service_binary("modalrt-loop")?)
        .arg(&cfg)
        .arg("--latency-dir")
        .arg(&lat)
        .spawn()
        .map_err(|e| e.to_string())?;
    std::thread::sleep(Duration::from_millis(300));
    let io = Command::new(service_binary("modalrt-io")?)
        .arg(&cfg)
        .args(["--seconds", &seconds.to_string(), "--latency-dir"])
        .arg(&lat)
        .status()
        .map_err(|e| e.to_string())?;
    // SAFETY: kill(2) on our own child
    unsafe { libc::kill(lp.id() as i32, libc::SIGTERM) };
    let _ = lp.wait();
    if !io.success() {
        return Err(format!("modalrt-io exited with {io}"));
    }
    let text = std::fs::read_to_string(lat.join("io_summary.json")).map_err(|e| e.to_string())?;
    let s: modalrt::rt::latency::RunSummary =
        serde_json::from_str(&text).map_err(|e| e.to_string())?;
    let e2e = s
        .stages
        .iter()
        .find(|(n, _)| n == "e2e")
        .map(|x| x.1)
        .ok_or("no e2e stage")?;
    let mut v = summary_json(&e2e, s.cycles, s.misses);
    v["stages"] = serde_json::to_value(&s.stages).unwrap_or(Value::Null);
    Ok(v)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.len() >= 5 && (args[1] == "--echo-udp" || args[1] == "--echo-unix") {
        let secs: f64 = args[4].parse().unwrap_or(10.0);
        if let Some(c) = args.get(5).and_then(|c| c.parse::<usize>().ok()) {
            pin_to(c);
        }
        if args[1] == "--echo-udp" {
            let Ok(s) = UdpSocket::bind(&args[2]) else {
                return;
            };
            let _ = s.connect(&args[3]);
            let _ = s.set_nonblocking(true);
            echo_side(&s, secs);
        } else {
            let _ = std::fs::remove_file(&args[2]);
            let Ok(s) = UnixDatagram::bind(&args[2]) else {
                return;
            };
            let _ = s.connect(&args[3]);
            let _ = s.set_nonblocking(true);
            echo_side(&s, secs);
        }
        return;
    }
    let seconds = modalrt_bench::rig_run::arg(&args, "--seconds")
        .and_then(|s| s.parse().ok())
        .unwrap_or(10.0);
    let json_out = args.iter().any(|a| a == "--json");
    let dir = std::env::temp_dir().join(format!("modalrt-latency-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    // --pin: io on core 0, loop on core 1 (iceoryx2 path only; pinning the socket pair made it
    // much worse on this VM)
    let pin = args.iter().any(|a| a == "--pin");
    let ice = iceoryx_run(seconds, &dir, pin).unwrap_or_else(|e| json!({"error": e}));
    let udp = socket_run("udp", seconds, &dir, false).unwrap_or_else(|e| json!({"error": e}));
    let unix = socket_run("unix", seconds, &dir, false).unwrap_or_else(|e| json!({"error": e}));
    let _ = std::fs::remove_dir_all(&dir);
    let ratio = |k: &str, v: &Value| -> Value {
        match (v[k].as_f64(), ice[k].as_f64()) {
            (Some(a), Some(b)) if b > 0.0 => json!(a / b),
            _ => Value::Null,
        }
    };
    let r = json!({
        "machine": machine::describe(),
        "seconds": seconds,
        "iceoryx2_pinned": pin,
        "rate_hz": 10000,
        "iceoryx2": ice,
        "udp": udp,
        "unix": unix,
        "ratio_udp_over_iceoryx2": {"p50": ratio("p50_ns", &udp), "p99": ratio("p99_ns", &udp)},
        "ratio_unix_over_iceoryx2": {"p50": ratio("p50_ns", &unix), "p99": ratio("p99_ns", &unix)},
    });
    if json_out {
        println!("{}", serde_json::to_string_pretty(&r).unwrap_or_default());
        return;
    }
    println!("machine: {}", r["machine"]);
    println!(
        "{:<9} {:>9} {:>7} {:>9} {:>9} {:>9} {:>10} {:>10}",
        "path", "cycles", "misses", "p50 µs", "p99 µs", "p99.9 µs", "p99.99 µs", "max µs"
    );
    for (name, v) in [
        ("iceoryx2", &r["iceoryx2"]),
        ("udp", &r["udp"]),
        ("unix", &r["unix"]),
    ] {
        let us = |k: &str| v[k].as_f64().unwrap_or(f64::NAN) / 1e3;
        println!(
            "{:<9} {:>9} {:>7} {:>9.2} {:>9.2} {:>9.2} {:>10.2} {:>10.2}",
            name,
            v["cycles"],
            v["misses"],
            us("p50_ns"),
            us("p99_ns"),
            us("p999_ns"),
            us("p9999_ns"),
            us("max_ns")
        );
    }
    println!(
        "UDP / iceoryx2 at p50: {:.1}×   Unix / iceoryx2 at p50: {:.1}×",
        r["ratio_udp_over_iceoryx2"]["p50"]
            .as_f64()
            .unwrap_or(f64::NAN),
        r["ratio_unix_over_iceoryx2"]["p50"]
            .as_f64()
            .unwrap_or(f64::NAN)
    );
}
