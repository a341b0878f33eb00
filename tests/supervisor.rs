//! `modalrt up` as a supervisor, in lockstep: a SIGKILLed logger and loop come back (one gap,
//! exact accounting, the same parameter version, the watchdog released), and no path — a
//! missing binary, io failing at start, SIGTERM during start-up, SIGKILL of `up` itself —
//! leaves a process behind. Every test has its own rig name. Timing is never asserted.

mod common;

use common::{bin, kill9, rig_pid, rig_pids, wait_for};
use modalrt::frf::timedata;
use modalrt::log::LogReader;
use std::path::{Path, PathBuf};
use std::process::Command;

type Rig = common::TestRig;

fn rig(tag: &str, extra: &str) -> Rig {
    Rig::new("s", tag, extra)
}

fn up(r: &Rig, extra: &[&str]) -> common::Reap {
    r.up_lockstep(extra)
}

/// Kills `name` and waits until the supervisor has started a new one; returns the new pid.
fn kill_and_await_restart(rig: &str, name: &str) -> u32 {
    let old = wait_for(20.0, || rig_pid(rig, name)).unwrap_or_else(|| panic!("{name} runs"));
    kill9(old);
    wait_for(20.0, || rig_pid(rig, name).filter(|p| *p != old))
        .unwrap_or_else(|| panic!("{name} was restarted"))
}

#[test]
fn a_killed_logger_and_loop_come_back_with_one_gap_and_the_same_parameter_set() {
    // the loop stays down ≥ 400 ms (back-off) = ≥ 8 lockstep timeouts of 50 ms: the watchdog
    // (4 misses) trips
    let r = rig(
        "restart",
        "[io]\ndisturbance = { kind = \"random\", rms = 0.2, f_min = 1.0, f_max = 1000.0, seed = 4 }\n\
         lockstep_timeout_ms = 50\nwatchdog_misses = 4\nwatchdog_ramp_samples = 10\n\
         [supervise]\nbackoff_ms = 400\nmax_backoff_ms = 400\n",
    );
    let p = common::mode3_params(r.dir.path());
    let (log, rec) = (r.dir.path().join("log"), r.dir.path().join("io.csv"));
    let mut child = up(
        &r,
        &[
            "--seconds",
            "100000",
            "--params",
            p.to_str().unwrap(),
            "--log-dir",
            log.to_str().unwrap(),
            "--record",
            rec.to_str().unwrap(),
        ],
    );
    std::thread::sleep(std::time::Duration::from_millis(800));
    kill_and_await_restart(&r.name, "modalrt-logger");
    std::thread::sleep(std::time::Duration::from_millis(800));
    kill_and_await_restart(&r.name, "modalrt-loop");
    std::thread::sleep(std::time::Duration::from_millis(1500));
    // SAFETY: kill(2) on our own child
    unsafe { libc::kill(child.0.id() as i32, libc::SIGTERM) };
    let out = child.0.wait().unwrap();
    let mut err = String::new();
    std::io::Read::read_to_string(child.0.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert!(
        out.success(),
        "up exits 0 after restarts and SIGTERM: {err}"
    );
    assert!(
        err.contains("restarted modalrt-logger") && err.contains("restarted modalrt-loop"),
        "{err}"
    );
    // the verdict: a lockstep loop that was gone missed samples — not the design's data
    let verdict = err
        .lines()
        .find(|l| l.contains("modalrt: run: "))
        .unwrap_or_default();
    assert!(
        verdict.contains("run: invalid:")
            && verdict.contains("misses in lockstep")
            && verdict.contains("2 process restarts")
            && verdict.contains("in 1 log gap;"),
        "{verdict}"
    );
    assert!(rig_pids(&r.name).is_empty(), "nothing left behind");

    // accounting: what io published = logged + one gap
    let td = timedata::read(&rec).unwrap();
    let published = td.len() as u64;
    let v = LogReader::open(&log).unwrap().verify();
    assert_eq!(v.gaps.len(), 1, "exactly one gap: {:?}", v.gaps);
    assert!(v.unaccounted.is_empty() && v.crc_errors == 0, "{v:?}");
    assert_eq!((v.first_seq, v.last_seq), (Some(0), Some(published - 1)));
    assert_eq!(
        v.samples + v.gaps[0].1,
        published,
        "logged + gap = published"
    );

    // control: the same version before and after the loop's restart, watchdog on then off
    let flags: Vec<u32> = td
        .column("flags")
        .unwrap()
        .iter()
        .map(|f| *f as u32)
        .collect();
    let version = td.column("applied_param_version").unwrap();
    assert!(
        version[1..].iter().all(|v| *v == 1.0),
        "version 1 throughout, never open loop"
    );
    // (a loop starved by parallel tests may trip it too: judge the last trip, not the first)
    assert!(
        flags.iter().any(|f| f & 1 != 0),
        "the loop's outage trips the watchdog"
    );
    let off = flags.iter().rposition(|f| f & 1 != 0).expect("tripped") + 1;
    assert!(
        off < flags.len() && flags[off..].iter().all(|f| f & 1 == 0),
        "released at the end"
    );
    let act1 = td.column("act1").unwrap();
    assert!(
        act1[off..].iter().any(|a| *a != 0.0),
        "the restarted loop drives"
    );

    // the restarts are events in the log and in io's summary
    let ev = common::events(&log);
    assert!(ev.iter().any(|e| e.starts_with("up: 1 restarts")), "{ev:?}");
    assert!(ev.iter().any(|e| e.starts_with("up: 2 restarts")), "{ev:?}");
    assert!(
        ev.iter().any(|e| e == "io: watchdog on") && ev.iter().any(|e| e == "io: watchdog off"),
        "{ev:?}"
    );
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(r.dir.path().join("run/io_summary.json")).unwrap(),
    )
    .unwrap();
    assert!(
        summary["watchdog_trips"].as_u64().unwrap() >= 1,
        "{summary}"
    );
}

/// A directory with `modalrt` and the given service binaries copied from the build.
fn install(dir: &Path, services: &[&str]) -> PathBuf {
    for name in std::iter::once("modalrt").chain(services.iter().copied()) {
        std::fs::copy(bin(name), dir.join(name)).unwrap();
    }
    dir.join("modalrt")
}

fn up_from(modalrt: &Path, r: &Rig, extra: &[&str]) -> std::process::Output {
    Command::new(modalrt)
        .arg("up")
        .arg(&r.config)
        .args(["--lockstep", "--seconds", "2", "--latency-dir"])
        .arg(r.dir.path().join("run"))
        .args(extra)
        .output()
        .unwrap()
}

#[test]
fn a_missing_io_binary_fails_before_anything_starts() {
    let r = rig("nobin", "");
    let bins = tempfile::tempdir().unwrap();
    let m = install(bins.path(), &["modalrt-loop", "modalrt-logger"]);
    let log = r.dir.path().join("log");
    let out = up_from(&m, &r, &["--log-dir", log.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("modalrt-io not found"), "{err}");
    assert_eq!(
        err.lines().filter(|l| l.starts_with("error")).count(),
        1,
        "{err}"
    );
    assert!(rig_pids(&r.name).is_empty());
    assert!(!log.exists(), "the logger never started");
}

#[test]
fn io_failing_at_start_stops_the_loop_and_the_logger() {
    let r = rig("iofail", "");
    let bins = tempfile::tempdir().unwrap();
    let m = install(bins.path(), &["modalrt-loop", "modalrt-logger"]);
    let io = bins.path().join("modalrt-io");
    std::fs::write(&io, "#!/bin/sh\nexit 3\n").unwrap();
    std::fs::set_permissions(&io, std::os::unix::fs::PermissionsExt::from_mode(0o755)).unwrap();
    let log = r.dir.path().join("log");
    let out = up_from(&m, &r, &["--log-dir", log.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("modalrt-io exited (exit status 3)"), "{err}");
    assert!(
        err.contains("modalrt-loop:") && err.contains("modalrt-logger:"),
        "both ran and stopped: {err}"
    );
    assert!(rig_pids(&r.name).is_empty(), "{:?} left", rig_pids(&r.name));
}

#[test]
fn sigterm_during_start_up_leaves_no_process() {
    let r = rig("early", "");
    let log = r.dir.path().join("log");
    let mut child = up(
        &r,
        &["--seconds", "100000", "--log-dir", log.to_str().unwrap()],
    );
    wait_for(20.0, || rig_pid(&r.name, "modalrt-logger")).expect("the logger starts first");
    // SAFETY: kill(2) on our own child
    unsafe { libc::kill(child.0.id() as i32, libc::SIGTERM) };
    let status = child.0.wait().unwrap();
    assert!(status.success(), "a signal is a clean stop");
    assert!(rig_pids(&r.name).is_empty(), "{:?} left", rig_pids(&r.name));
    assert!(
        rig_pid(&r.name, "modalrt-io").is_none(),
        "io never outlives up"
    );
}

#[test]
fn sigterm_while_io_and_the_designer_start_is_a_clean_stop() {
    // the simulated rig's start-up work: a 32 768-sample multisine disturbance for io (once a
    // sum of 10⁸ cosines, seconds under load: SIGTERM outlasted the grace) and a designer
    // creating its services (a signal then interrupted iceoryx2: exit 1)
    let extra = "[io]\ndisturbance = { kind = \"multisine\", rms = 0.2, f_min = 1.0, \
                 f_max = 1000.0, period_s = 3.2768 }\n[designer]\n";
    for (i, after_ms) in [0u64, 20, 60].into_iter().enumerate() {
        let r = rig(&format!("startup{i}"), extra);
        let child = up(&r, &["--seconds", "100000"]);
        wait_for(20.0, || rig_pid(&r.name, "modalrt-io")).expect("io starts");
        std::thread::sleep(std::time::Duration::from_millis(after_ms));
        let (status, err) = common::stop_with_stderr(child);
        assert!(
            status.success(),
            "SIGTERM {after_ms} ms into io's start-up: {err}"
        );
        assert!(rig_pids(&r.name).is_empty(), "{:?} left", rig_pids(&r.name));
    }
}

#[test]
fn children_die_with_a_sigkilled_up() {
    let r = rig("orphan", "");
    let mut child = up(&r, &["--seconds", "100000"]);
    wait_for(20.0, || rig_pid(&r.name, "modalrt-io")).expect("io starts");
    child.0.kill().unwrap(); // SIGKILL: no cleanup code of up runs
    child.0.wait().unwrap();
    let gone = wait_for(20.0, || rig_pids(&r.name).is_empty().then_some(()));
    assert!(gone.is_some(), "{:?} survived up", rig_pids(&r.name));
}

#[test]
fn a_second_up_on_the_same_rig_refuses_with_the_pid_of_the_first() {
    let r = rig("twice", "");
    let first = up(&r, &["--seconds", "100000"]);
    common::await_seq(&r.name, 1000); // the first rig runs, past its start-up
    let out = Command::new(bin("modalrt"))
        .arg("up")
        .arg(&r.config)
        .args(["--lockstep", "--seconds", "1", "--latency-dir"])
        .arg(r.dir.path().join("run2"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    let want = format!("rig '{}' is already up (pid {})", r.name, first.0.id());
    assert!(err.contains(&want), "{err}");
    assert!(
        !r.dir.path().join("run2").exists(),
        "refused before anything started"
    );
    let (status, err) = common::stop_with_stderr(first);
    assert!(
        status.success(),
        "the first rig was not disturbed: {status:?} {err}"
    );
}

#[test]
fn an_activation_sample_in_the_past_is_refused_unless_asked() {
    let r = rig("past", "");
    let p = common::mode3_params(r.dir.path());
    let rig_up = up(&r, &["--seconds", "100000"]);
    wait_for(20.0, || rig_pid(&r.name, "modalrt-loop")).expect("the loop runs");
    std::thread::sleep(std::time::Duration::from_secs(1));
    let publish = |extra: &[&str]| {
        Command::new(bin("modalrt"))
            .args(["params", "publish"])
            .arg(&p)
            .args(["--rig", &r.name, "--activate-at", "1"])
            .args(extra)
            .output()
            .unwrap()
    };
    let o = publish(&[]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("--activate-at 1 is in the past"), "{err}");
    let o = publish(&["--past-ok"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(rig_up.stop());
}

#[test]
fn too_little_shared_memory_is_refused_with_the_figure_needed_not_a_sigbus() {
    // a mount namespace of its own with a 16 MiB /dev/shm: a second, independent iceoryx2 root
    let r = rig("shm", "[designer]\n");
    let script = format!(
        "mount -t tmpfs -o size=16m tmpfs /dev/shm && exec {} up {} --lockstep --seconds 1 --latency-dir {}",
        bin("modalrt").display(),
        r.config.display(),
        r.dir.path().join("run").display()
    );
    let out = Command::new("unshare")
        .args(["-m", "sh", "-c", &script])
        .output()
        .ok()
        .filter(|o| !String::from_utf8_lossy(&o.stderr).contains("unshare failed"));
    let Some(out) = out else {
        common::skip(
            "the small /dev/shm test",
            "unshare -m is not available here",
        );
        return;
    };
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    use modalrt::ipc::services::{rig_publishers, shm_needed};
    let need = shm_needed(&rig_publishers(false, true)).div_ceil(1 << 20);
    assert!(need > 16, "the estimate of what the rig takes: {need} MiB");
    assert!(
        err.contains(&format!(
            "/dev/shm has 16 MiB free; this rig's iceoryx2 services need about {need} MiB"
        )),
        "{err}"
    );
}

#[test]
fn strict_passes_a_clean_run_and_fails_a_degraded_one() {
    let r = rig("strict", "");
    let mut clean = up(&r, &["--seconds", "0.5", "--strict"]);
    let status = clean.0.wait().unwrap();
    let mut err = String::new();
    std::io::Read::read_to_string(clean.0.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert!(
        status.success() && err.contains("run: clean — 5000 samples"),
        "{err}"
    );
    // a logger killed and back: a gap and a restart, nothing lost — degraded, so --strict fails
    let log = r.dir.path().join("log");
    let child = up(
        &r,
        &[
            "--seconds",
            "100000",
            "--strict",
            "--log-dir",
            log.to_str().unwrap(),
        ],
    );
    std::thread::sleep(std::time::Duration::from_millis(500));
    kill_and_await_restart(&r.name, "modalrt-logger");
    // until the new logger has logged past the outage (its gap record): before that, what the
    // killed one never wrote would be missing at the end — honestly invalid, but not this case
    wait_for(30.0, || {
        let v = LogReader::open(&log).ok()?.verify();
        (v.gap_records >= 1 && v.samples > 0).then_some(())
    })
    .expect("the restarted logger records the gap");
    let (status, err) = common::stop_with_stderr(child);
    let verdict = err
        .lines()
        .find(|l| l.contains("modalrt: run: "))
        .unwrap_or_default();
    assert!(
        verdict.contains("run: degraded:") && verdict.contains("1 process restart"),
        "{verdict}"
    );
    assert_eq!(status.code(), Some(1), "--strict on a degraded run: {err}");
    assert!(err.contains("--strict: the run was not clean"), "{err}");
}
