//! The bare iceoryx2 round trip with modalrt's payloads and service settings, between two
//! processes that busy-poll: the transport floor under the end-to-end figures of `latency`
//! (the library's [`pingpong`], as `modalrt latency floor` runs it; the peer is this binary).
//!
//! `cargo run --release -p modalrt-bench --bin bench-pingpong [-- --n 200000 --json]`

use modalrt::runtime::tools::pingpong;
use modalrt_bench::machine;
use serde_json::json;
use std::time::Duration;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.get(1).map(String::as_str) == Some("--pong") {
        let _ = pingpong::pong(&args[2], Duration::from_secs(600), &|| false);
        return;
    }
    let n = modalrt_bench::rig_run::num_arg(&args, "--n", 200_000u64, (1, 100_000_000));
    let exe = std::env::current_exe().expect("exe");
    let f = pingpong::ping(n, |rig| {
        std::process::Command::new(&exe)
            .args(["--pong", rig])
            .spawn()
    })
    .expect("the round trip");
    let s = f.rtt.summary();
    let r = json!({"machine": machine::describe(), "round_trips": n, "lost": f.lost, "rtt": s});
    if args.iter().any(|a| a == "--json") {
        println!("{}", serde_json::to_string_pretty(&r).unwrap_or_default());
    } else {
        println!("machine: {}", r["machine"]);
        println!(
            "iceoryx2 round trip ({} × Sample → Command): p50 {:.2} µs, p99 {:.2} µs, p99.9 {:.2} µs, max {:.1} µs, lost {}",
            n,
            s.p50_ns as f64 / 1e3,
            s.p99_ns as f64 / 1e3,
            s.p999_ns as f64 / 1e3,
            s.max_ns as f64 / 1e3,
            f.lost
        );
    }
}
