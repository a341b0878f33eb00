//! The bare iceoryx2 round trip with modalrt's payloads and service settings, between two
//! processes that busy-poll: the transport floor under the end-to-end figures of `latency`.
//!
//! `cargo run --release -p modalrt-bench --bin bench-pingpong [-- --n 200000 --json]`

use modalrt::ipc::{Command, Endpoints, Sample};
use modalrt::rt::latency::Stage;
use modalrt::rt::now_ns;
use modalrt_bench::machine;
use serde_json::json;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let n: u64 = modalrt_bench::rig_run::arg(&args, "--n")
        .and_then(|s| s.parse().ok())
        .unwrap_or(200_000);
    if args.get(1).map(String::as_str) == Some("--pong") {
        let rig = &args[2];
        let ep = Endpoints::new(rig, "pong").expect("node");
        let sub = Endpoints::subscriber(&ep.samples().expect("samples"), 64).expect("sub");
        let publ = Endpoints::publisher(&ep.commands().expect("commands")).expect("pub");
        let end = now_ns() + 120_000_000_000;
        while now_ns() < end {
            if let Ok(Some(s)) = sub.receive() {
                let c = Command {
                    seq: s.seq,
                    t_rx_ns: now_ns(),
                    ..Command::zeroed()
                };
                if s.seq == u64::MAX {
                    break;
                }
                let _ = publ.send_copy(c);
            }
        }
        return;
    }
    let rig = format!("pp{}", std::process::id());
    let ep = Endpoints::new(&rig, "ping").expect("node");
    let publ = Endpoints::publisher(&ep.samples().expect("samples")).expect("pub");
    let sub = Endpoints::subscriber(&ep.commands().expect("commands"), 64).expect("sub");
    let mut child = std::process::Command::new(std::env::current_exe().expect("exe"))
        .args(["--pong", &rig])
        .spawn()
        .expect("spawn");
    std::thread::sleep(std::time::Duration::from_millis(500));
    let mut rtt = Stage::new("rtt");
    let mut lost = 0u64;
    for k in 0..n {
        let t0 = now_ns();
        let _ = publ.send_copy(Sample {
            seq: k,
            t_sample_ns: t0,
            ..Sample::zeroed()
        });
        let deadline = t0 + 10_000_000;
        loop {
            if let Ok(Some(c)) = sub.receive()
                && c.seq == k
            {
                rtt.record(now_ns() - t0);
                break;
            }
            if now_ns() > deadline {
                lost += 1;
                break;
            }
        }
    }
    let _ = publ.send_copy(Sample {
        seq: u64::MAX,
        ..Sample::zeroed()
    });
    let _ = child.wait();
    let s = rtt.summary();
    let r = json!({"machine": machine::describe(), "round_trips": n, "lost": lost, "rtt": s});
    if args.iter().any(|a| a == "--json") {
        println!("{}", serde_json::to_string_pretty(&r).unwrap_or_default());
    } else {
        println!("machine: {}", r["machine"]);
        println!(
            "iceoryx2 round trip ({} × Sample → Command): p50 {:.2} µs, p99 {:.2} µs, p99.9 {:.2} µs, max {:.1} µs, lost {lost}",
            n,
            s.p50_ns as f64 / 1e3,
            s.p99_ns as f64 / 1e3,
            s.p999_ns as f64 / 1e3,
            s.max_ns as f64 / 1e3
        );
    }
}
