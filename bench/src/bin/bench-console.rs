//! The console's cost to the loop (issue 24), side by side in one run: the same real-time rig
//! without a console, then with `modalrt console` and three headless Chromium pages open on
//! it (every panel drawing at the page's frame rate), alternating `--rounds` times. Per
//! round: io's cycles, deadline misses, tick jitter p99 and e2e p50; with the console: its CPU
//! and the browser's. The machine's floor (a bare SCHED_FIFO thread at 10 kHz) is measured
//! in the same run.
//!
//! `cargo build --release --workspace && cargo run --release -p modalrt-bench --bin bench-console -- [--seconds 20] [--rounds 2] [--json]`

use modalrt::rig::service_binary;
use modalrt_bench::machine;
use modalrt_bench::rig_run::{arg, cpu_ticks, floor_for, num_arg};
use serde_json::{Value, json};
use std::io::{BufRead, BufReader, Read, Write};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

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

/// `modalrt console` on a free port; the child and its URL.
fn console(modalrt: &Path, rig: &str) -> (Child, String) {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let mut c = Command::new(modalrt)
        .args([
            "console",
            "--rig",
            rig,
            "--read-only",
            "--listen",
            &format!("127.0.0.1:{port}"),
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("run modalrt console");
    let mut line = String::new();
    let mut out = BufReader::new(c.stdout.take().unwrap());
    out.read_line(&mut line).unwrap();
    std::thread::spawn(move || std::io::copy(&mut out, &mut std::io::sink()));
    let url = line
        .split_whitespace()
        .find(|w| w.starts_with("http://"))
        .expect("the console's URL")
        .to_string();
    (c, url)
}

/// Headless Chromium with `pages` tabs on `url` (the first from the command line, the others
/// through the DevTools HTTP endpoint).
fn browser(url: &str, pages: usize, profile: &Path) -> Child {
    let mut c = Command::new("chromium")
        .args([
            "--headless=new",
            "--no-sandbox",
            "--disable-gpu",
            "--no-first-run",
            "--disable-extensions",
            "--remote-debugging-port=0",
            "--remote-debugging-address=127.0.0.1",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg(url)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("chromium (apt-get install chromium)");
    let mut err = BufReader::new(c.stderr.take().unwrap());
    let mut port = None;
    let mut line = String::new();
    while port.is_none() && err.read_line(&mut line).unwrap_or(0) > 0 {
        port = line
            .split("ws://127.0.0.1:")
            .nth(1)
            .and_then(|r| r.split('/').next())
            .and_then(|p| p.parse::<u16>().ok());
        line.clear();
    }
    std::thread::spawn(move || std::io::copy(&mut err, &mut std::io::sink()));
    let port = port.expect("chromium's DevTools port");
    for _ in 1..pages {
        let mut s = std::net::TcpStream::connect(("127.0.0.1", port)).unwrap();
        // the DevTools server may keep the connection open: the answer is not needed
        let _ = s.set_read_timeout(Some(Duration::from_secs(2)));
        write!(
            s,
            "PUT /json/new?{url} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nConnection: close\r\n\r\n"
        )
        .unwrap();
        let _ = s.read_to_string(&mut String::new());
    }
    c
}

/// CPU ticks of `pid` and every descendant.
fn tree_ticks(pid: u32) -> u64 {
    let mut total = cpu_ticks(pid).unwrap_or(0);
    let kids =
        std::fs::read_to_string(format!("/proc/{pid}/task/{pid}/children")).unwrap_or_default();
    for k in kids.split_whitespace().filter_map(|k| k.parse().ok()) {
        total += tree_ticks(k);
    }
    total
}

fn round(modalrt: &Path, dir: &Path, with: bool, seconds: f64, i: usize) -> Value {
    let rig = format!("bco{}-{i}-{}", std::process::id(), with as u8);
    let cfg = modalrt_bench::rig_run::rig_file(dir, &rig, ("", "", ""));
    let lat = dir.join(format!("lat-{rig}"));
    let mut child = up(modalrt, &cfg, &lat, seconds);
    let mut extra = json!({});
    std::thread::sleep(Duration::from_secs(2));
    if with {
        let (mut con, url) = console(modalrt, &rig);
        let mut b = browser(&url, 3, &dir.join(format!("chromium-{i}")));
        std::thread::sleep(Duration::from_secs(2));
        let (c0, b0) = (tree_ticks(con.id()), tree_ticks(b.id()));
        let window = (seconds - 6.0).max(2.0);
        std::thread::sleep(Duration::from_secs_f64(window));
        // SAFETY: sysconf has no preconditions
        let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as f64 * window;
        extra = json!({"console_cpu": (tree_ticks(con.id()) - c0) as f64 / hz,
                       "browser_cpu": (tree_ticks(b.id()) - b0) as f64 / hz});
        for c in [&mut b, &mut con] {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
    let _ = child.wait();
    let mut r = modalrt_bench::rig_run::io_round(&lat);
    r["console"] = json!(with);
    r["with"] = extra;
    r
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let seconds = num_arg(&args, "--seconds", 20.0, (10.0, 600.0));
    let rounds = num_arg(&args, "--rounds", 2usize, (1, 20));
    let modalrt = service_binary("modalrt").expect("build the workspace first");
    let dir = std::env::temp_dir().join(format!("bench-console-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut runs = Vec::new();
    for i in 0..rounds {
        for with in [false, true] {
            eprintln!(
                "round {}/{rounds}: {} console, {seconds} s",
                i + 1,
                if with { "with" } else { "without" }
            );
            runs.push(round(&modalrt, &dir, with, seconds, i));
        }
    }
    eprintln!("the machine's floor, 5 s");
    let f = floor_for(5.0);
    let out = json!({"machine": machine::describe(), "seconds": seconds, "runs": runs,
        "floor": {"miss_fraction": f.miss_fraction(), "wakeups": f.wakeups}});
    let _ = std::fs::remove_dir_all(&dir);
    if arg(&args, "--json").is_some() || args.iter().any(|a| a == "--json") {
        println!("{}", serde_json::to_string_pretty(&out).unwrap());
        return;
    }
    table(&out);
}

fn sum(out: &Value, with: bool, key: &str) -> f64 {
    out["runs"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["console"] == with)
        .map(|r| r[key].as_f64().unwrap_or(0.0))
        .sum()
}

fn table(out: &Value) {
    println!(
        "| console + 3 pages | cycles | misses | tick jitter p99 [µs] | e2e p50 [µs] | console CPU | browser CPU |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|");
    for r in out["runs"].as_array().unwrap() {
        let w = &r["with"];
        let pct = |v: &Value| {
            v.as_f64()
                .map_or("–".into(), |c| format!("{:.1} %", 100.0 * c))
        };
        println!(
            "| {} | {} | {} | {:.1} | {:.1} | {} | {} |",
            if r["console"] == true {
                "with"
            } else {
                "without"
            },
            r["cycles"],
            r["misses"],
            r["tick_jitter_p99_us"].as_f64().unwrap_or(0.0),
            r["e2e_p50_us"].as_f64().unwrap_or(0.0),
            pct(&w["console_cpu"]),
            pct(&w["browser_cpu"])
        );
    }
    let rate = |with| sum(out, with, "misses") / sum(out, with, "cycles").max(1.0);
    let (a, b) = (rate(false), rate(true));
    println!(
        "\nmiss fraction without {:.4} %, with {:.4} %: ratio {}; the machine's floor {:.4} %",
        100.0 * a,
        100.0 * b,
        if a > 0.0 {
            format!("{:.2}", b / a)
        } else {
            "– (none without)".into()
        },
        100.0 * out["floor"]["miss_fraction"].as_f64().unwrap_or(0.0)
    );
}
