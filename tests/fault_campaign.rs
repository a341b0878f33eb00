//! The fault campaign (issue 12), in lockstep, each fault with an asserted outcome: kill -9 of
//! the logger, the loop and io at a seeded random cycle (exact accounting, safe outputs, the
//! rig's reaction), two rigs at once (no cross-talk), and a full disk under the logger (a
//! 1 MiB tmpfs: a clear message, a log that still verifies, no process left). SIGTERM during
//! start-up is in `tests/supervisor.rs`, kill -9 of the designer in each of its phases in
//! `tests/designer.rs`. Set `MODALRT_FAULT_SEED` to replay another draw; the seed and the
//! cycles are printed.

mod common;

use common::{await_seq, bin, kill9, rig_pid, rig_pids, wait_for};
use modalrt::frf::timedata;
use modalrt::log::LogFiles;
use rand::{RngExt, SeedableRng};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

type Rig = common::TestRig;

fn rig(tag: &str, extra: &str) -> Rig {
    let body = format!(
        "[io]\n\
         disturbance = {{ kind = \"random\", rms = 0.2, f_min = 1.0, f_max = 1000.0, seed = 8 }}\n\
         lockstep_timeout_ms = 50\nwatchdog_misses = 4\nwatchdog_ramp_samples = 10\n\
         [supervise]\nbackoff_ms = 200\nmax_backoff_ms = 200\n{extra}"
    );
    Rig::new("f", tag, &body)
}

fn up(r: &Rig, extra: &[&str]) -> common::Reap {
    r.up_lockstep(extra)
}

/// The cycle a fault strikes at: drawn from the campaign's seed and the fault's name.
fn cycle(fault: &str) -> u64 {
    let seed: u64 = std::env::var("MODALRT_FAULT_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(12);
    let salt = fault
        .bytes()
        .fold(seed, |h, b| h.wrapping_mul(31).wrapping_add(b as u64));
    let c = rand_chacha::ChaCha8Rng::seed_from_u64(salt).random_range(5_000..40_000);
    eprintln!("fault campaign: seed {seed}, {fault} at cycle {c}");
    c
}

fn finish(mut child: common::Reap) -> (std::process::ExitStatus, String) {
    // SAFETY: kill(2) on our own child
    unsafe { libc::kill(child.0.id() as i32, libc::SIGTERM) };
    let status = child.0.wait().unwrap();
    let mut err = String::new();
    std::io::Read::read_to_string(child.0.stderr.as_mut().unwrap(), &mut err).unwrap();
    (status, err)
}

/// Kills `name` at the drawn cycle and waits for its successor; returns the new pid.
fn strike(r: &Rig, name: &str) -> u32 {
    await_seq(&r.name, cycle(name));
    let old = rig_pid(&r.name, name).unwrap_or_else(|| panic!("{name} runs"));
    kill9(old);
    wait_for(30.0, || rig_pid(&r.name, name).filter(|p| *p != old))
        .unwrap_or_else(|| panic!("{name} was restarted"))
}

fn paths(r: &Rig) -> (PathBuf, PathBuf) {
    (r.dir.path().join("log"), r.dir.path().join("io.csv"))
}

fn run_args<'a>(log: &'a Path, rec: &'a Path, extra: &[&'a str]) -> Vec<&'a str> {
    let mut a = vec!["--seconds", "100000", "--log-dir", log.to_str().unwrap()];
    a.extend(["--record", rec.to_str().unwrap()]);
    a.extend(extra);
    a
}

#[test]
fn the_logger_killed_at_a_random_cycle_leaves_exactly_one_gap() {
    let r = rig("logger", "");
    let (log, rec) = paths(&r);
    let child = up(&r, &run_args(&log, &rec, &[]));
    strike(&r, "modalrt-logger");
    std::thread::sleep(Duration::from_millis(800));
    let (status, err) = finish(child);
    assert!(status.success(), "{err}");
    assert!(rig_pids(&r.name).is_empty(), "nothing left behind");
    let published = timedata::read(&rec).unwrap().len() as u64;
    let v = LogFiles::open(&log).unwrap().verify().unwrap();
    assert_eq!(v.gap_records, 1, "{:?}", v.gaps);
    assert!(v.unaccounted.is_empty() && v.crc_errors == 0 && v.out_of_order.is_empty());
    assert_eq!((v.first_seq, v.last_seq), (Some(0), Some(published - 1)));
    assert_eq!(
        v.samples + v.gap_samples,
        published,
        "logged + gap = published"
    );
}

#[test]
fn the_loop_killed_at_a_random_cycle_leaves_the_actuators_safe() {
    let r = rig("loop", "");
    let p = common::mode3_params(r.dir.path());
    let (log, rec) = paths(&r);
    let child = up(
        &r,
        &run_args(&log, &rec, &["--params", p.to_str().unwrap()]),
    );
    strike(&r, "modalrt-loop");
    std::thread::sleep(Duration::from_millis(1200));
    let (status, err) = finish(child);
    assert!(status.success(), "{err}");
    assert!(err.contains("restarted modalrt-loop"), "{err}");
    assert!(rig_pids(&r.name).is_empty(), "nothing left behind");
    let td = timedata::read(&rec).unwrap();
    let flags = td.column("flags").unwrap();
    let tripped: Vec<usize> = (0..flags.len())
        .filter(|&k| (flags[k] as u32) & 1 != 0)
        .collect();
    assert!(!tripped.is_empty(), "the outage trips io's watchdog");
    let limit = 10.0; // the set's actuator_limit_v
    for a in 1..=4 {
        let act = td.column(&format!("act{a}")).unwrap();
        assert!(
            act.iter().all(|x| x.is_finite() && x.abs() <= limit),
            "act{a} within ±{limit} V"
        );
        // ramped to exactly zero within the ramp (10 samples) of the trip, and held there
        let last = *tripped.last().unwrap();
        let first = tripped[0];
        if last > first + 10 {
            assert!(
                act[first + 10..=last].iter().all(|x| *x == 0.0),
                "act{a} safe while tripped"
            );
        }
    }
    let v = LogFiles::open(&log).unwrap().verify().unwrap();
    assert_eq!(
        (v.samples, v.gap_records),
        (td.len() as u64, 0),
        "the logger saw everything"
    );
}

#[test]
fn io_killed_at_a_random_cycle_stops_the_rig_with_a_complete_log() {
    let r = rig("io", "");
    let (log, rec) = paths(&r);
    let mut child = up(&r, &run_args(&log, &rec, &[]));
    let at = cycle("modalrt-io");
    await_seq(&r.name, at);
    kill9(rig_pid(&r.name, "modalrt-io").expect("io runs"));
    let status = wait_for(30.0, || child.0.try_wait().unwrap()).expect("up ends with io");
    let mut err = String::new();
    std::io::Read::read_to_string(child.0.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert!(
        !status.success(),
        "io's death is an error of the run: {err}"
    );
    assert!(err.contains("modalrt-io"), "{err}");
    assert!(rig_pids(&r.name).is_empty(), "nothing left behind");
    let v = LogFiles::open(&log).unwrap().verify().unwrap();
    assert!(
        v.samples > at,
        "{} samples logged, io reached {at}",
        v.samples
    );
    assert_eq!(v.first_seq, Some(0));
    assert_eq!(
        v.last_seq,
        Some(v.samples - 1),
        "every sample io published, no hole"
    );
    assert_eq!(
        (v.gap_records, v.crc_errors, v.unaccounted.len()),
        (0, 0, 0)
    );
}

#[test]
fn two_rigs_at_once_do_not_cross_talk() {
    let (a, b) = (rig("twoa", ""), rig("twob", ""));
    let args = |r: &Rig| {
        let log = r.dir.path().join("log");
        let mut c = Command::new(bin("modalrt"));
        c.arg("up")
            .arg(&r.config)
            .args(["--lockstep", "--seconds", "5", "--latency-dir"]);
        c.arg(r.dir.path().join("run")).arg("--log-dir").arg(&log);
        c.stderr(Stdio::null());
        (c, log)
    };
    let ((mut ca, la), (mut cb, lb)) = (args(&a), args(&b));
    let (pa, pb) = (ca.spawn().unwrap(), cb.spawn().unwrap());
    let (oa, ob) = (
        pa.wait_with_output().unwrap(),
        pb.wait_with_output().unwrap(),
    );
    assert!(oa.status.success() && ob.status.success());
    let (va, vb) = (
        LogFiles::open(&la).unwrap().verify().unwrap(),
        LogFiles::open(&lb).unwrap().verify().unwrap(),
    );
    for (v, r) in [(&va, &a), (&vb, &b)] {
        assert_eq!(v.rig.as_deref(), Some(r.name.as_str()));
        assert_eq!(
            (v.samples, v.gap_records, v.out_of_order.len()),
            (50_000, 0, 0)
        );
        assert_eq!((v.first_seq, v.last_seq), (Some(0), Some(49_999)));
    }
    assert_ne!(va.run_id, vb.run_id);
}

/// A 1 MiB tmpfs, unmounted on drop; `None` without the right to mount.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(at: &Path) -> Option<Tmpfs> {
        std::fs::create_dir_all(at).unwrap();
        let ok = Command::new("mount")
            .args(["-t", "tmpfs", "-o", "size=1m", "tmpfs"])
            .arg(at)
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        ok.then(|| Tmpfs(at.to_path_buf()))
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

#[test]
fn a_full_disk_stops_the_logger_loudly_and_leaves_a_log_that_verifies() {
    let r = rig("full", "max_restarts = 2\n");
    let disk = r.dir.path().join("disk");
    let Some(_fs) = Tmpfs::mount(&disk) else {
        common::skip(
            "a_full_disk_stops_the_logger",
            "cannot mount a tmpfs here (not root?)",
        );
        return;
    };
    let log = disk.join("log");
    let out = Command::new(bin("modalrt"))
        .arg("up")
        .arg(&r.config)
        .args(["--lockstep", "--seconds", "60", "--latency-dir"])
        .arg(r.dir.path().join("run"))
        .arg("--log-dir")
        .arg(&log)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    eprintln!("{err}");
    assert!(
        !out.status.success(),
        "a rig that cannot log does not end well: {err}"
    );
    assert!(
        err.contains("No space left on device") && err.contains("log-0000"),
        "the message names the cause and the file: {err}"
    );
    assert!(err.contains("modalrt-logger"), "{err}");
    assert!(rig_pids(&r.name).is_empty(), "nothing left behind");
    let v = LogFiles::open(&log).unwrap().verify().unwrap();
    assert!(v.samples > 1000, "what fitted was logged: {}", v.samples);
    assert_eq!(
        (v.first_seq, v.crc_errors, v.out_of_order.len()),
        (Some(0), 0, 0)
    );
    assert!(
        v.unaccounted.is_empty(),
        "every sample on disk is accounted: {v:?}"
    );
}
