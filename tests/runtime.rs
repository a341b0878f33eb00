//! The runtime over iceoryx2, in lockstep: closed-loop damping, parameter swaps at a documented
//! sample, rejected sets, the watchdog after a SIGKILL and a restarted loop. Every test has its
//! own rig name (its own services). Timing is never asserted here (see bench/).

mod common;

use common::bin;
use common::decay::{designed, mode_taus, noise_free_beam};
use modalrt::control::params::ParamSet;
use modalrt::frf::timedata;
use modalrt::model::ModalModel;
use modalrt::model::config::DEFAULT_BEAM_TOML;
use std::path::Path;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

type Rig = common::TestRig;

/// A noise-free rig (beam + runtime config) with a unique name.
fn rig(tag: &str, io_extra: &str) -> Rig {
    let beam = DEFAULT_BEAM_TOML
        .replace("sensor_noise_std = 0.0005", "sensor_noise_std = 0.0")
        .replace("acc_noise_std = 0.0005", "acc_noise_std = 0.0")
        .replace("adc_bits = 16", "adc_bits = 0");
    let body = format!("[io]\n{io_extra}\n[loop]\nenable_ramp_ms = 0.0");
    Rig::with_beam("t", tag, &beam, &body)
}

fn up(r: &Rig, extra: &[&str]) -> Output {
    let out = Command::new(bin("modalrt"))
        .arg("up")
        .arg(&r.config)
        .args(["--lockstep", "--latency-dir"])
        .arg(r.dir.path().join("lat"))
        .args(extra)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "up failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

#[test]
fn lockstep_closed_loop_damps_mode_3_and_leaves_the_others() {
    // one 5-sample pulse on the stack at t = 0, then free decay for 8 s
    let r = rig(
        "damp",
        // lockstep is reproducible while no command times out: give a loaded machine 2 s
        "disturbance = { kind = \"impulse\", amplitude = 5.0, period_s = 1000.0, width = 5 }\n\
         lockstep_timeout_ms = 2000",
    );
    let (params, ty) = designed(&[2], 1);
    let p = r.dir.path().join("p.toml");
    std::fs::write(&p, params.to_toml().unwrap()).unwrap();
    let open = r.dir.path().join("open.csv");
    let closed = r.dir.path().join("closed.csv");
    up(&r, &["--seconds", "8", "--record", open.to_str().unwrap()]);
    up(
        &r,
        &[
            "--seconds",
            "8",
            "--record",
            closed.to_str().unwrap(),
            "--params",
            p.to_str().unwrap(),
        ],
    );
    let freqs = ModalModel::from_config(&noise_free_beam())
        .unwrap()
        .frequencies_hz();
    let t_open = mode_taus(&open, &ty, &freqs);
    let t_closed = mode_taus(&closed, &ty, &freqs);
    eprintln!("free-decay τ open {t_open:.4?} s, closed {t_closed:.4?} s");
    // the open loop matches the model: τ = 1/(ζω) (band-pass ringing adds a little)
    let zeta = [0.012, 0.008, 0.006, 0.005];
    for k in 0..4 {
        let tau = 1.0 / (zeta[k] * 2.0 * std::f64::consts::PI * freqs[k]);
        assert!(
            (t_open[k] / tau - 1.0).abs() < 0.15,
            "mode {} open τ {:.4} s vs 1/(ζω) {tau:.4} s",
            k + 1,
            t_open[k]
        );
    }
    assert!(
        t_closed[2] * 3.0 <= t_open[2],
        "mode 3: τ {:.4} s → {:.4} s",
        t_open[2],
        t_closed[2]
    );
    for k in [0, 1, 3] {
        let change = t_closed[k] / t_open[k] - 1.0;
        assert!(
            change.abs() < 0.10,
            "mode {}: τ {:.4} → {:.4} s ({:+.1} %)",
            k + 1,
            t_open[k],
            t_closed[k],
            100.0 * change
        );
    }
    // lockstep is bit-reproducible
    let again = r.dir.path().join("again.csv");
    up(
        &r,
        &[
            "--seconds",
            "8",
            "--record",
            again.to_str().unwrap(),
            "--params",
            p.to_str().unwrap(),
        ],
    );
    let strip = |f: &Path| -> Vec<String> {
        std::fs::read_to_string(f)
            .unwrap()
            .lines()
            .map(|l| {
                let mut c: Vec<&str> = l.split(',').collect();
                c.remove(1); // wall-clock timestamp
                c.join(",")
            })
            .collect()
    };
    let (a, b) = (strip(&closed), strip(&again));
    assert_eq!(a.len(), b.len(), "same length");
    if let Some(i) = (0..a.len()).find(|&i| a[i] != b[i]) {
        panic!(
            "same closed loop, bit for bit: row {i} differs\n{}\n{}",
            a[i], b[i]
        );
    }
}

fn publish(r: &Rig, file: &Path, extra: &[&str]) -> Child {
    Command::new(bin("modalrt"))
        .args(["params", "publish"])
        .arg(file)
        .args(["--rig", &r.name])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

#[test]
fn parameter_swap_takes_effect_at_the_documented_sample() {
    let r = rig(
        "swap",
        // a command timing out would shift the swap by a sample: 2 s for a loaded machine
        "disturbance = { kind = \"random\", rms = 0.2, f_min = 1.0, f_max = 1000.0, seed = 3 }\n\
         lockstep_timeout_ms = 2000",
    );
    let (p1, _) = designed(&[2], 1);
    let (p2, _) = designed(&[1, 2], 2);
    let (f1, f2) = (r.dir.path().join("p1.toml"), r.dir.path().join("p2.toml"));
    std::fs::write(&f1, p1.to_toml().unwrap()).unwrap();
    std::fs::write(&f2, p2.to_toml().unwrap()).unwrap();
    const S: u64 = 100_000;
    // the publisher waits for the loop and keeps offering the set (history 1)
    let pubp = publish(
        &r,
        &f2,
        &["--activate-at", &S.to_string(), "--timeout", "30"],
    );
    let rec = r.dir.path().join("rec.csv");
    up(
        &r,
        &[
            "--seconds",
            "15",
            "--record",
            rec.to_str().unwrap(),
            "--params",
            f1.to_str().unwrap(),
        ],
    );
    let out = pubp.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "publish: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let td = timedata::read(&rec).unwrap();
    let seq = td.column("seq").unwrap();
    let ver = td.column("applied_param_version").unwrap();
    // the command answering sample S (the first with version 2) is applied by io in sample S + 1
    for (s, v) in seq.iter().zip(ver) {
        let (s, v) = (*s as u64, *v as u64);
        if s == 0 {
            continue;
        }
        let want = if s <= S { 1 } else { 2 };
        assert_eq!(v, want, "sample {s}");
    }
}

#[test]
fn invalid_sets_are_rejected_with_their_reason_and_the_loop_keeps_the_old_one() {
    let r = rig(
        "reject",
        "disturbance = { kind = \"none\" }\nlockstep_timeout_ms = 5",
    );
    let (good, _) = designed(&[2], 1);
    let f0 = r.dir.path().join("p0.toml");
    std::fs::write(&f0, good.to_toml().unwrap()).unwrap();
    let upc = common::Reap(
        Command::new(bin("modalrt"))
            .arg("up")
            .arg(&r.config)
            .args([
                "--lockstep",
                "--seconds",
                "100000",
                "--params",
                f0.to_str().unwrap(),
            ])
            .arg("--latency-dir")
            .arg(r.dir.path().join("lat"))
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let mut bad: Vec<(ParamSet, &str)> = Vec::new();
    let mut p = good.clone();
    p.version = 2;
    p.channels[0].tu[0] = f64::NAN;
    bad.push((p, "not finite"));
    let mut p = good.clone();
    p.version = 3;
    p.channels[0].ty.pop();
    bad.push((p, "dimension"));
    let mut p = good.clone();
    p.version = 4;
    p.channels[0].tu = vec![1.0, 1.0, 0.0, 0.0];
    bad.push((p, "is not 1"));
    let mut p = good.clone();
    p.version = 5;
    p.channels[0].a = [1.0, -2.0, 1.05];
    bad.push((p, "unit circle"));
    let mut p = good.clone();
    p.version = 6;
    p.channels[0].b = [1e3, 2e3, 1e3];
    bad.push((p, "static gain"));
    let mut p = good.clone();
    p.version = 1;
    bad.push((p, "not newer"));
    for (i, (p, why)) in bad.iter().enumerate() {
        let f = r.dir.path().join(format!("bad{i}.toml"));
        std::fs::write(&f, p.to_toml().unwrap()).unwrap();
        let out = publish(&r, &f, &["--timeout", "20"])
            .wait_with_output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains(why),
            "set {i}: expected a rejection with '{why}', got: {err}"
        );
    }
    let status = Command::new(bin("modalrt"))
        .args(["status", "--rig", &r.name, "--json"])
        .output()
        .unwrap();
    let v: serde_json::Value = serde_json::from_slice(&status.stdout).unwrap();
    let lp = v
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["source"] == "loop")
        .unwrap();
    assert_eq!(lp["active_version"], 1, "the loop kept its last good set");
    // a valid, newer set is still taken
    let mut p = good.clone();
    p.version = 7;
    let f = r.dir.path().join("good7.toml");
    std::fs::write(&f, p.to_toml().unwrap()).unwrap();
    let out = publish(&r, &f, &["--timeout", "20"])
        .wait_with_output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(upc.stop(), "up stops cleanly on SIGTERM");
}

fn spawn(name: &str, r: &Rig, extra: &[&str]) -> Child {
    Command::new(bin(name))
        .arg(&r.config)
        .arg("--lockstep")
        .args(extra)
        .stderr(Stdio::null())
        .spawn()
        .unwrap()
}

#[test]
fn watchdog_zeroes_outputs_after_a_sigkill_and_a_restarted_loop_resumes() {
    let r = rig(
        "watchdog",
        "disturbance = { kind = \"random\", rms = 0.2, f_min = 1.0, f_max = 1000.0, seed = 5 }\nlockstep_timeout_ms = 40\nwatchdog_misses = 10\nwatchdog_ramp_samples = 20",
    );
    let (params, _) = designed(&[2], 1);
    let p = r.dir.path().join("p.toml");
    std::fs::write(&p, params.to_toml().unwrap()).unwrap();
    let rec = r.dir.path().join("rec.csv");
    let mut lp = spawn("modalrt-loop", &r, &["--params", p.to_str().unwrap()]);
    let io = common::Reap(spawn(
        "modalrt-io",
        &r,
        &["--record", rec.to_str().unwrap(), "--seconds", "1000"],
    ));
    std::thread::sleep(Duration::from_millis(600));
    lp.kill().unwrap(); // SIGKILL
    lp.wait().unwrap();
    // ≥ 10 misses + 20 ramp samples at 40 ms each (a 40 ms timeout: a loop merely starved by
    // parallel tests, before the kill or after the restart, does not read as a miss)
    std::thread::sleep(Duration::from_millis(2000));
    let lp2 = common::Reap(spawn(
        "modalrt-loop",
        &r,
        &["--params", p.to_str().unwrap()],
    ));
    let t = Instant::now();
    std::thread::sleep(Duration::from_millis(600));
    let io_ok = io.stop();
    let lp2_ok = lp2.stop();
    assert!(io_ok && lp2_ok, "io and the restarted loop stop cleanly");
    assert!(t.elapsed() < Duration::from_secs(30));
    let td = timedata::read(&rec).unwrap();
    let flags: Vec<u32> = td
        .column("flags")
        .unwrap()
        .iter()
        .map(|v| *v as u32)
        .collect();
    let acts: Vec<[f64; 4]> = (0..td.len())
        .map(|n| [1, 2, 3, 4].map(|a| td.column(&format!("act{a}")).unwrap()[n]))
        .collect();
    // the run of misses that the kill started is the one that ends in the watchdog
    let watchdog_on = flags
        .iter()
        .position(|f| f & 1 != 0)
        .expect("the kill turns the watchdog on");
    let first_miss = (0..watchdog_on)
        .rev()
        .take_while(|&n| flags[n] & 2 != 0)
        .last()
        .unwrap_or(watchdog_on);
    assert!(
        acts[first_miss - 1].iter().any(|v| *v != 0.0),
        "the loop was driving before the kill"
    );
    // watchdog exactly at the 10th consecutive miss; outputs zero 20 ramp samples later
    assert!(flags[first_miss..first_miss + 9].iter().all(|f| f & 1 == 0));
    assert!(
        flags[first_miss + 9] & 1 != 0,
        "watchdog on at the 10th miss"
    );
    let zero_from = first_miss + 9 + 19;
    assert!(
        acts[zero_from].iter().all(|v| *v == 0.0),
        "outputs zero by the end of the ramp"
    );
    assert!(
        acts[first_miss + 9 + 5].iter().any(|v| *v != 0.0),
        "ramped, not cut"
    );
    // the restarted loop reattaches: misses stop, the watchdog clears, the loop drives again
    let resumed = (zero_from..flags.len())
        .find(|&n| flags[n] & 3 == 0)
        .expect("commands resume");
    assert!(
        flags[resumed..].iter().all(|f| f & 3 == 0),
        "no misses after the restart"
    );
    assert!(acts[resumed..].iter().any(|a| a.iter().any(|v| *v != 0.0)));
}

/// Busy threads, one per `n`, until the returned flag is set.
fn hogs(
    n: usize,
) -> (
    std::sync::Arc<std::sync::atomic::AtomicBool>,
    Vec<std::thread::JoinHandle<()>>,
) {
    use std::sync::atomic::{AtomicBool, Ordering};
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    let t = (0..n)
        .map(|_| {
            let s = std::sync::Arc::clone(&stop);
            std::thread::spawn(move || {
                let mut x = 0u64;
                while !s.load(Ordering::Relaxed) {
                    x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
                    std::hint::black_box(x);
                }
            })
        })
        .collect();
    (stop, t)
}

#[test]
fn lockstep_runs_are_bit_identical_under_load_with_the_loop_stopped_for_200_ms() {
    // the default lockstep timeout: a stall of the loop is waited out, never a miss (with the
    // old 20 ms default this run had 9 misses, and the two runs differed)
    let r = rig(
        "determ",
        "disturbance = { kind = \"random\", rms = 0.5, f_min = 1.0, f_max = 1000.0, seed = 9 }",
    );
    let (params, _) = designed(&[2], 1);
    let p = r.dir.path().join("p.toml");
    std::fs::write(&p, params.to_toml().unwrap()).unwrap();
    let (stop, threads) = hogs(2);
    let mut logs = Vec::new();
    for run in 0..2 {
        let log = r.dir.path().join(format!("log{run}"));
        let mut child = common::up_lockstep(
            &r.config,
            r.dir.path(),
            &[
                "--seconds",
                "3",
                "--params",
                p.to_str().unwrap(),
                "--log-dir",
                log.to_str().unwrap(),
            ],
        );
        common::await_seq(&r.name, 10_000);
        let lp = common::rig_pid(&r.name, "modalrt-loop").expect("the loop runs");
        // SAFETY: kill(2) on this test's own rig process
        unsafe { libc::kill(lp as i32, libc::SIGSTOP) };
        std::thread::sleep(Duration::from_millis(200));
        // SAFETY: as above
        unsafe { libc::kill(lp as i32, libc::SIGCONT) };
        let status = child.0.wait().unwrap();
        let mut err = String::new();
        let _ = std::io::Read::read_to_string(child.0.stderr.as_mut().unwrap(), &mut err);
        assert!(status.success(), "{err}");
        assert!(
            err.contains("30000 samples, 0 misses"),
            "no miss from the stall: {err}"
        );
        logs.push(log);
    }
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    threads.into_iter().for_each(|t| t.join().unwrap());
    let rows = |l: &Path| -> Vec<_> {
        modalrt::log::LogReader::open(l)
            .unwrap()
            .rows()
            .map(|r| {
                let f = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                (
                    r.seq,
                    r.flags,
                    r.has_command,
                    r.param_version,
                    f(&r.act),
                    r.stack.to_bits(),
                    f(&r.sensors),
                    r.acc.to_bits(),
                    f(&r.modal_y),
                    f(&r.modal_u),
                )
            })
            .collect()
    };
    let (a, b) = (rows(&logs[0]), rows(&logs[1]));
    assert_eq!(a.len(), 30_000);
    assert!(
        a == b,
        "the two runs differ from sample {:?}",
        a.iter().zip(&b).position(|(x, y)| x != y)
    );
}

fn latency(args: &[&str], dir: &Path) -> serde_json::Value {
    let out = Command::new(bin("modalrt"))
        .arg("latency")
        .args(args)
        .arg(dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "latency {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn the_latency_budget_accounts_for_every_round_trip_and_its_stages_add_up_to_it() {
    let r = rig("budget", "");
    up(&r, &["--seconds", "1"]);
    let lat = r.dir.path().join("lat");
    let plot = r.dir.path().join("budget.svg");
    let v = latency(
        &[
            "report",
            "--json",
            "--with-floor",
            "--round-trips",
            "3000",
            "--budget-plot",
            plot.to_str().unwrap(),
        ],
        &lat,
    );
    let b = &v["budget"];
    // 10 000 samples: each but the last answered, and applied at the next tick
    assert_eq!(b["round_trips"], 9999, "{b}");
    let stages = b["stages"].as_array().unwrap();
    let names: Vec<&str> = stages
        .iter()
        .map(|s| s["stage"].as_str().unwrap())
        .collect();
    assert_eq!(names, &modalrt::rt::budget::STAGES[..9]);
    let summary: Vec<(String, serde_json::Value)> = serde_json::from_value(
        v["processes"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["process"] == "budget")
            .unwrap()["stages"]
            .clone(),
    )
    .unwrap();
    assert!(
        summary.iter().all(|(_, s)| s["count"] == 9999),
        "{summary:?}"
    );
    // the round trip is the sum of its eight stages in every record; the means (HdrHistogram,
    // 3 significant digits) agree to its resolution plus the 1 ns floor of each stage
    let rt_mean = b["round_trip"]["mean_us"].as_f64().unwrap();
    let sum = b["sum_of_means_us"].as_f64().unwrap();
    assert!(
        (sum - rt_mean).abs() <= 0.002 * rt_mean + 0.008,
        "{sum} vs {rt_mean}"
    );
    let shares: f64 = stages.iter().filter_map(|s| s["share"].as_f64()).sum();
    assert!((shares - 1.0).abs() < 0.01, "shares {shares}");
    // the floor measured beside it: every round trip back or counted lost, the ratio its own
    let floor = &b["floor"];
    let fp = v["processes"].as_array().unwrap();
    let f = fp.iter().find(|p| p["process"] == "floor").unwrap();
    assert_eq!(f["cycles"], 3000);
    assert_eq!(
        floor["count"].as_u64().unwrap() + f["misses"].as_u64().unwrap(),
        3000
    );
    let ratio = b["ratio_p50"].as_f64().unwrap();
    let expect =
        b["round_trip"]["p50_us"].as_f64().unwrap() * 1e3 / floor["p50_ns"].as_f64().unwrap();
    assert!((ratio - expect).abs() < 1e-9, "{ratio} vs {expect}");
    let svg = std::fs::read_to_string(&plot).unwrap();
    for s in ["io_publish", "cmd_transport", "bare round trip p50"] {
        assert!(svg.contains(s), "{s} not in the plot");
    }
}

#[test]
fn without_the_stage_stamps_the_budget_is_the_round_trip_alone() {
    let beam = DEFAULT_BEAM_TOML.to_string();
    let r = Rig::with_beam("t", "rtonly", &beam, "latency_budget = false");
    up(&r, &["--seconds", "0.5"]);
    let v = latency(&["report", "--json"], &r.dir.path().join("lat"));
    let b = &v["budget"];
    assert_eq!(b["round_trips"], 4999, "{b}");
    assert_eq!(b["stages"].as_array().unwrap().len(), 0, "{b}");
    assert!(b["round_trip"]["p50_us"].as_f64().unwrap() > 0.0);
    // io's own stage of the backend's read needs the stamps it no longer takes
    let io = v["processes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["process"] == "io")
        .unwrap();
    let compute = io["stages"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s[0] == "io_compute")
        .unwrap();
    assert_eq!(compute[1]["count"], 0);
    let missing = Command::new(bin("modalrt"))
        .args(["latency", "report", "--with-floor"])
        .arg(r.dir.path().join("nowhere"))
        .output()
        .unwrap();
    assert_eq!(missing.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&missing.stderr).contains("no such directory"));
}
