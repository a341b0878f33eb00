//! The soak (issue 19): a real-time rig — io, loop, logger, designer — for `--seconds` while
//! the logger is SIGSTOPped for 0.5–3 s at random moments (`--stops`) and the designer is
//! killed and its state corrupted in every way that once stopped or deafened it (its
//! `state.toml` a directory, a symlink to /dev/zero, garbage; a request id of u64::MAX; bodies
//! it cannot read). At the end every sample io published is in the log or in an explicit gap
//! (logged + gaps + unaccounted + missing at the end = io's published count, with missing at
//! the end 0), the end-of-run record is there, and io and the loop ran from start to end.
//! Accounting only, never timing: it holds on a loaded host. Exit 1 when it does not.
//!
//! `target/release/bench-soak [--seconds 600] [--stops 20] [--seed 1] [--dir D] [--json]`
//! (`.ci/run` runs `--seconds 60 --stops 4`).

use modalrt::ipc::{DesignerRequest, Endpoints};
use modalrt::log::LogReader;
use modalrt_bench::rig_run::{arg, num_arg, rig_processes};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A seeded xorshift: the moments and lengths of the faults.
struct Draw(u64);

impl Draw {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// What is done to the rig, and when [s from the start].
#[derive(Debug, Clone, Copy)]
enum Fault {
    StopLogger(f64),
    Designer(Corruption),
}

/// The designer's faults, each after a kill -9 (the state ones before it comes back).
#[derive(Debug, Clone, Copy)]
enum Corruption {
    StateIsADirectory,
    StateIsDevZero,
    StateIsGarbage,
    RequestIdMax,
    UnreadableBodies,
}

const CORRUPTIONS: [Corruption; 5] = [
    Corruption::StateIsDevZero,
    Corruption::StateIsGarbage,
    Corruption::RequestIdMax,
    Corruption::UnreadableBodies,
    Corruption::StateIsADirectory,
];

fn modalrt(name: &str) -> PathBuf {
    modalrt::rig::service_binary(name).expect("the workspace's binaries, built")
}

fn pid_of(rig: &str, name: &str) -> Option<u32> {
    rig_processes(rig)
        .into_iter()
        .find(|p| p.0 == name)
        .map(|p| p.1)
}

fn signal(pid: u32, sig: i32) {
    // SAFETY: kill(2) on a process of this soak's own rig
    unsafe { libc::kill(pid as i32, sig) };
}

/// The schedule: `stops` logger stops and each designer corruption, spread over the run.
fn schedule(seconds: f64, stops: usize, draw: &mut Draw) -> Vec<(f64, Fault)> {
    let span = (seconds - 8.0).max(1.0);
    let mut v: Vec<(f64, Fault)> = (0..stops)
        .map(|_| {
            let at = 3.0 + draw.next() * span;
            (at, Fault::StopLogger(0.5 + 2.5 * draw.next()))
        })
        .collect();
    for (i, c) in CORRUPTIONS.iter().enumerate() {
        let at = 3.0 + span * (i as f64 + 0.5) / CORRUPTIONS.len() as f64;
        v.push((at, Fault::Designer(*c)));
    }
    v.sort_by(|a, b| a.0.total_cmp(&b.0));
    v
}

/// The designer killed, and (before the supervisor brings it back) its state spoiled; the
/// request corruptions go to a live designer instead.
fn corrupt_designer(rig: &str, state_dir: &Path, c: Corruption) {
    if matches!(c, Corruption::RequestIdMax | Corruption::UnreadableBodies) {
        return hostile_requests(rig, c);
    }
    if let Some(p) = pid_of(rig, "modalrt-designer") {
        signal(p, libc::SIGKILL);
    }
    let state = state_dir.join("state.toml");
    let _ = std::fs::remove_file(&state).or_else(|_| std::fs::remove_dir_all(&state));
    match c {
        Corruption::StateIsADirectory => {
            let _ = std::fs::create_dir_all(state.join("x"));
            let _ = std::fs::write(state_dir.join("state.toml.corrupt"), "junk");
        }
        Corruption::StateIsDevZero => {
            let _ = std::os::unix::fs::symlink("/dev/zero", &state);
        }
        Corruption::StateIsGarbage => {
            let _ = std::fs::write(&state, [0xFFu8, 0xFE, b'[', b'[', 0]);
        }
        Corruption::RequestIdMax | Corruption::UnreadableBodies => {}
    }
}

/// Hostile requests on the rig's request service: an id of u64::MAX, bodies too long, not
/// UTF-8, of another layout.
fn hostile_requests(rig: &str, c: Corruption) {
    let Ok(ep) = Endpoints::new(rig, &format!("bench-soak-{}", std::process::id())) else {
        return;
    };
    let Ok(p) = ep
        .designer_requests()
        .and_then(|f| Endpoints::publisher(&f))
    else {
        return;
    };
    let mut msgs = Vec::new();
    if let Ok(r) = DesignerRequest::new(u64::MAX, "{\"op\":\"status\"}") {
        msgs.push(r);
    }
    if matches!(c, Corruption::UnreadableBodies)
        && let Ok(r) = DesignerRequest::new(7, "{}")
    {
        let (mut long, mut utf, mut layout) = (r, r, r);
        long.id = 1_000_000_001;
        long.len = u32::MAX;
        utf.id = 1_000_000_002;
        utf.body[..2].copy_from_slice(&[0xC3, 0x28]);
        utf.len = 2;
        layout.id = 1_000_000_003;
        layout.layout = 99;
        msgs.extend([long, utf, layout]);
    }
    use iceoryx2::port::update_connections::UpdateConnections;
    for m in msgs {
        let _ = p.update_connections();
        let _ = p.send_copy(m);
        std::thread::sleep(Duration::from_millis(100));
    }
    std::thread::sleep(Duration::from_millis(300));
}

/// Whether the designer still answers (`modalrt designer status`), or what the CLI said.
fn designer_answers(rig: &str) -> String {
    let o = Command::new(modalrt("modalrt"))
        .args(["designer", "status", "--rig", rig])
        .output();
    match o {
        Ok(o) if o.status.success() => "it answers `designer status`".into(),
        Ok(o) => format!(
            "`designer status`: {}",
            String::from_utf8_lossy(&o.stderr).trim()
        ),
        Err(e) => format!("`designer status`: {e}"),
    }
}

/// Applies the schedule while `up` runs; the faults done, and whether io and the loop kept
/// their pids throughout.
fn run_faults(
    rig: &str,
    state_dir: &Path,
    plan: &[(f64, Fault)],
    up: &mut Child,
) -> (Vec<String>, bool) {
    let t0 = Instant::now();
    let wait = |secs: f64| {
        while t0.elapsed().as_secs_f64() < secs {
            std::thread::sleep(Duration::from_millis(20));
        }
    };
    wait(2.0);
    let first = (pid_of(rig, "modalrt-io"), pid_of(rig, "modalrt-loop"));
    let mut done = Vec::new();
    for (at, f) in plan {
        wait(*at);
        if up.try_wait().ok().flatten().is_some() {
            break;
        }
        match f {
            Fault::StopLogger(len) => {
                if let Some(p) = pid_of(rig, "modalrt-logger") {
                    signal(p, libc::SIGSTOP);
                    std::thread::sleep(Duration::from_secs_f64(*len));
                    signal(p, libc::SIGCONT);
                    done.push(format!("{at:.1} s: logger stopped {len:.2} s"));
                }
            }
            Fault::Designer(c) => {
                corrupt_designer(rig, state_dir, *c);
                std::thread::sleep(Duration::from_millis(500));
                done.push(format!(
                    "{at:.1} s: designer {c:?}; {}",
                    designer_answers(rig)
                ));
            }
        }
    }
    let last = (pid_of(rig, "modalrt-io"), pid_of(rig, "modalrt-loop"));
    (done, first.0.is_some() && first == last)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let seconds = num_arg(&args, "--seconds", 600.0, (20.0, 86_400.0));
    let stops = num_arg(&args, "--stops", 20usize, (0, 1000));
    let mut draw = Draw(num_arg(&args, "--seed", 1u64, (1, u64::MAX)) | 1);
    let tmp = std::env::temp_dir().join(format!("bench-soak-{}", std::process::id()));
    let dir = arg(&args, "--dir").map_or(tmp, PathBuf::from);
    std::fs::create_dir_all(&dir).expect("the soak's directory");
    let rig = format!("soak{}", std::process::id());
    let cfg = dir.join("rig.toml");
    let beam = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/beam.toml");
    std::fs::write(&cfg, format!(
        "rig = \"{rig}\"\nbeam = \"{}\"\nrate_hz = 10000.0\n[io]\ndisturbance = {{ kind = \"random\", rms = 0.2, f_min = 1.0, f_max = 1000.0, seed = 3 }}\n[designer]\n",
        beam.display()
    )).expect("rig file");
    let run_dir = dir.join("run");
    let log = dir.join("log");
    let stderr = std::fs::File::create(dir.join("up.stderr")).expect("stderr file");
    let mut up = Command::new(modalrt("modalrt"))
        .arg("up")
        .arg(&cfg)
        .args(["--seconds", &seconds.to_string(), "--log-dir"])
        .arg(&log)
        .arg("--latency-dir")
        .arg(&run_dir)
        .stderr(Stdio::from(stderr))
        .spawn()
        .expect("modalrt up");
    let plan = schedule(seconds, stops, &mut draw);
    let (done, kept) = run_faults(&rig, &run_dir.join("designer"), &plan, &mut up);
    let status = up.wait().expect("up's exit");
    let report = judge(&log, &run_dir, status.success(), kept, &done, seconds);
    if args.iter().any(|a| a == "--json") {
        println!(
            "{}",
            serde_json::to_string_pretty(&report).unwrap_or_default()
        );
    } else {
        println!("{}", report["summary"].as_str().unwrap_or(""));
        for d in &done {
            println!("  {d}");
        }
    }
    if report["ok"] != json!(true) {
        eprintln!(
            "bench-soak: FAILED: {} (rig stderr in {})",
            report["failures"],
            dir.join("up.stderr").display()
        );
        std::process::exit(1);
    }
}

/// The accounting at the end, and what failed.
fn judge(log: &Path, run_dir: &Path, up_ok: bool, kept: bool, done: &[String], secs: f64) -> Value {
    let end: Value = std::fs::read_to_string(run_dir.join("io_end.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(Value::Null);
    let published = end["io_published"].as_u64().unwrap_or(0);
    let Ok(v) = LogReader::open(log).map(|r| r.verify()) else {
        return json!({"ok": false, "failures": ["no readable log"], "summary": "no log"});
    };
    let accounted = v.samples + v.gap_samples + v.unaccounted_samples + v.missing_at_end;
    let mut failures = Vec::new();
    let mut need = |ok: bool, what: &str| {
        if !ok {
            failures.push(what.to_string());
        }
    };
    need(up_ok, "modalrt up did not exit 0");
    need(kept, "io or the loop was restarted (or not found)");
    need(
        v.ended && v.clean_end,
        "no end-of-run record with io's count",
    );
    need(
        published > 0 && accounted == published,
        "logged + gaps + unaccounted + missing ≠ published",
    );
    need(v.missing_at_end == 0, "samples missing at the end");
    need(
        v.out_of_order_count == 0 && v.crc_errors == 0,
        "out of order or damaged chunks",
    );
    let summary = format!(
        "soak {secs:.0} s: io published {published}; the log has {} samples + {} in {} gaps + {} unaccounted + {} missing at the end = {accounted}; {} faults; {}",
        v.samples,
        v.gap_samples,
        v.gap_records,
        v.unaccounted_samples,
        v.missing_at_end,
        done.len(),
        if failures.is_empty() {
            "ok".to_string()
        } else {
            format!("FAILED: {}", failures.join("; "))
        }
    );
    json!({
        "ok": failures.is_empty(), "failures": failures, "summary": summary,
        "published": published, "logged": v.samples, "gap_samples": v.gap_samples,
        "gap_records": v.gap_records, "unaccounted": v.unaccounted_samples,
        "missing_at_end": v.missing_at_end, "faults": done,
        "machine": modalrt_bench::machine::describe(),
    })
}
