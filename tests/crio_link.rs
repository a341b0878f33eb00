//! io over the cRIO link, through `modalrt up` with the emulated box (lockstep): what io
//! publishes is the simulator stepped as the box steps it, quantised by the box's converters,
//! bit for bit; the loop's set runs through the link; nothing is lost. No timing is asserted.

mod common;

use common::{bin, rig_pids};
use modalrt::crio::calibration::Calibration;
use modalrt::frf::timedata;
use modalrt::model::config::DEFAULT_BEAM_TOML;
use modalrt::model::{BeamConfig, ModalModel, Simulator};
use std::path::{Path, PathBuf};
use std::process::Command;

/// A rig over an emulated box on a free port: `backend` adds to the backend table, `io` to
/// `[io]`. Returns (rig name, config file, temp dir).
fn rig_over_the_link(tag: &str, backend: &str, io: &str) -> (String, PathBuf, tempfile::TempDir) {
    rig_file(
        tag,
        DEFAULT_BEAM_TOML,
        "kind = \"crio\", address = \"127.0.0.1:PORT\"",
        backend,
        io,
    )
}

/// A rig of beam `beam` and backend `{ kind … extra }` (PORT: a free port).
fn rig_file(
    tag: &str,
    beam: &str,
    kind: &str,
    extra: &str,
    io: &str,
) -> (String, PathBuf, tempfile::TempDir) {
    let body = format!(
        "[io]\nbackend = {{ {}{extra} }}\nlockstep_timeout_ms = 2000\n{io}\n[loop]\nenable_ramp_ms = 0.0",
        kind.replace("PORT", &common::free_port().to_string())
    );
    let r = common::TestRig::with_beam("c", tag, beam, &body);
    (r.name, r.config, r.dir)
}

/// `modalrt up` on `cfg` with `args` (`{dir}` is `dir`), stderr piped.
fn spawn_up(cfg: &Path, dir: &Path, args: &[&str]) -> std::process::Child {
    let d = dir.to_str().unwrap().to_string();
    Command::new(bin("modalrt"))
        .arg("up")
        .arg(cfg)
        .args(args.iter().map(|a| a.replace("{dir}", &d)))
        .arg("--latency-dir")
        .arg(dir.join("lat"))
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap()
}

/// Waits for `up` (at most 120 s: a hang fails here with the rig's own account); its exit
/// status and stderr. Checks that no process of the rig survives it.
fn finish(rig: &str, mut child: std::process::Child) -> (std::process::ExitStatus, String) {
    let status = common::wait_for(120.0, || child.try_wait().ok().flatten());
    if status.is_none() {
        let _ = child.kill(); // SIGKILL: up's children die with it (PR_SET_PDEATHSIG)
    }
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(status.is_some(), "up did not finish within 120 s: {err}");
    assert!(
        rig_pids(rig).is_empty(),
        "the emulator stopped with the rig"
    );
    (out.status, err)
}

/// A lockstep `up` over the link that must succeed: (stderr, dir).
fn up_over_the_link(
    tag: &str,
    backend: &str,
    io: &str,
    args: &[&str],
) -> (String, tempfile::TempDir) {
    let (rig, cfg, dir) = rig_over_the_link(tag, backend, io);
    let mut all = vec!["--lockstep"];
    all.extend_from_slice(args);
    let (status, err) = finish(&rig, spawn_up(&cfg, dir.path(), &all));
    assert!(status.success(), "{err}");
    (err, dir)
}

/// The number before `what` in the line of `process`'s summary that has it.
fn count_in(err: &str, process: &str, what: &str) -> u64 {
    err.lines()
        .filter(|l| l.starts_with(process))
        .find_map(|l| {
            let (before, _) = l.split_once(what)?;
            before.rsplit([' ', '(']).next()?.parse().ok()
        })
        .unwrap_or_else(|| panic!("no '{what}' from {process} in: {err}"))
}

#[test]
fn lockstep_through_the_emulated_box_is_the_simulator_bit_for_bit() {
    // a 5-sample 5 V pulse on the stack (exact in 16-bit counts), then free decay, open loop
    let pulse =
        "disturbance = { kind = \"impulse\", amplitude = 5.0, period_s = 1000.0, width = 5 }";
    let (err, dir) = up_over_the_link(
        "link",
        "",
        pulse,
        &["--seconds", "0.5", "--record", "{dir}/io.csv"],
    );
    assert!(
        err.contains("1 sessions, 5000 samples, 0 lost, 0 skipped for outages, 0 stale, 0 duplicate, 0 malformed"),
        "{err}"
    );
    let rec = dir.path().join("io.csv");
    let td = timedata::read(&rec).unwrap();
    assert_eq!(td.len(), 5000);
    // the box applies at sample k the command written after sample k − 1: the pulse is on
    // samples 1…5
    let mut beam = BeamConfig::from_toml_str(DEFAULT_BEAM_TOML, "beam").unwrap();
    beam.sim.adc_bits = 0;
    let mut sim = Simulator::from_config(&beam).unwrap();
    let ai = Calibration {
        bits: 16,
        ..Calibration::ai_12bit_10v()
    };
    let (mut u, mut y) = (vec![0.0; 5], vec![0.0; 5]);
    let cols: Vec<&[f64]> = ["sensor1", "sensor2", "sensor3", "sensor4", "acc"]
        .iter()
        .map(|c| td.column(c).unwrap())
        .collect();
    let seq = td.column("seq").unwrap();
    let mut moved = false;
    for k in 0..td.len() {
        assert_eq!(seq[k] as usize, k);
        u[4] = if (1..=5).contains(&k) { 5.0 } else { 0.0 };
        sim.measure(&u, &mut y);
        sim.advance();
        for (c, col) in cols.iter().enumerate() {
            let want = ai.to_volts(ai.to_counts(y[c]).0);
            assert_eq!(
                col[k].to_bits(),
                want.to_bits(),
                "sample {k}, channel {c}: {} vs {want}",
                col[k]
            );
        }
        moved |= cols[4][k].abs() > 0.1;
    }
    assert!(moved, "the pulse moves the accelerometer");
}

#[test]
fn every_frame_the_box_drops_or_corrupts_is_one_explicit_gap_in_the_log() {
    let faults = ", emulator_args = [\"--drop\", \"0.005\", \"--corrupt\", \"0.005\", \"--seed\", \"3\", \"--lockstep-timeout-ms\", \"20\"]";
    let (err, dir) = up_over_the_link(
        "drop",
        faults,
        "",
        &["--seconds", "0.4", "--log-dir", "{dir}/log"],
    );
    let log = dir.path().join("log");
    // the box's own count of frames it dropped or corrupted on purpose
    let dropped = count_in(&err, "modalrt-crio-emu: ", " dropped");
    let corrupted = count_in(&err, "modalrt-crio-emu: ", " corrupted on purpose");
    // io's: every corrupted frame failed its CRC
    assert_eq!(count_in(&err, "modalrt-io: ", " CRC)"), corrupted, "{err}");
    let v = modalrt::log::LogReader::open(&log).unwrap().verify();
    // frames lost before the first one io took move the log's start
    let gap_samples: u64 = v.gaps.iter().map(|g| g.1).sum::<u64>() + v.first_seq.unwrap();
    let range = v.last_seq.unwrap() + 1;
    eprintln!(
        "box dropped {dropped} and corrupted {corrupted} frames; the log has {} gaps covering {gap_samples} samples",
        v.gaps.len()
    );
    assert!(dropped >= 5 && corrupted >= 5, "{err}");
    assert_eq!(
        v.samples + gap_samples,
        range,
        "logged + gaps = the box's seq range: {v:?}"
    );
    assert_eq!(v.samples, 4000, "io published its 4000 samples");
    // frames lost after the last one io saw cannot show up as gaps
    let lost = dropped + corrupted;
    assert!(
        gap_samples <= lost && lost - gap_samples <= 2,
        "{gap_samples} in gaps vs {lost} dropped or corrupted"
    );
    assert!(v.unaccounted.is_empty() && v.crc_errors == 0);
}

#[test]
fn a_lost_link_is_one_gap_and_one_event_and_io_reconnects() {
    let (err, dir) = up_over_the_link(
        "disc",
        ", emulator_args = [\"--disconnect-at\", \"2000\"]",
        "",
        &["--seconds", "0.5", "--log-dir", "{dir}/log"],
    );
    assert!(
        err.contains(
            "modalrt-io: cRIO link: 2 sessions, 5000 samples, 0 lost, 1 skipped for outages"
        ),
        "{err}"
    );
    let log = dir.path().join("log");
    let v = modalrt::log::LogReader::open(&log).unwrap().verify();
    // lockstep: the box's clock stood still, so the outage is the one seq that marks it
    assert_eq!(v.gaps, vec![(2000, 1)], "{v:?}");
    assert_eq!((v.samples, v.last_seq), (5000, Some(5000)));
    let ev = common::events(&log);
    let reconnects: Vec<_> = ev.iter().filter(|e| e.contains("reconnected")).collect();
    assert_eq!(reconnects.len(), 1, "{ev:?}");
    assert!(reconnects[0].contains("session 2"), "{ev:?}");
}

#[test]
fn killing_io_lets_the_box_watchdog_ramp_the_outputs_to_zero() {
    // real time: the box's clock runs on without commands
    let (rig, cfg, dir) = rig_over_the_link("kill", "", "");
    let up = spawn_up(&cfg, dir.path(), &["--seconds", "60"]);
    let io = common::wait_for(30.0, || common::rig_pid(&rig, "modalrt-io")).expect("io runs");
    // until the box has served a second of the session
    std::thread::sleep(std::time::Duration::from_secs(1));
    common::kill9(io);
    let (status, err) = finish(&rig, up);
    assert!(!status.success(), "io died: up reports it: {err}");
    let ended = err
        .lines()
        .rfind(|l| l.starts_with("modalrt-crio-emu: ") && l.contains("ended at its sample"))
        .unwrap_or_else(|| panic!("no session end in: {err}"));
    // io's death stops its commands and closes the control connection at once: the box's
    // watchdog trips within K ticks, unless its connection check (every 1024 ticks) comes
    // first — then it ramps the same way without a trip. Either way the outputs ramp.
    assert!(
        ended.contains("the watchdog had ramped the outputs to zero")
            || ended.contains("(connection closed); the outputs ramped to zero"),
        "{ended}\n{err}"
    );
    if ended.contains("watchdog") {
        // consecutive misses, or (on a loaded machine, first) too many late ones in the window
        assert!(
            err.lines().any(|l| l.starts_with("modalrt-crio-emu: ")
                && l.contains(": watchdog: ")
                && l.contains("outputs ramped to zero")),
            "{err}"
        );
    }
}

#[test]
fn the_closed_loop_through_the_link_damps_mode_3_as_the_simulator_does() {
    let pulse =
        "disturbance = { kind = \"impulse\", amplitude = 5.0, period_s = 1000.0, width = 5 }";
    // the same noise-free beam and 16-bit inputs on both sides (open loop: bit for bit); the
    // box's 16-bit outputs are all that differs
    let beam = DEFAULT_BEAM_TOML
        .replace("sensor_noise_std = 0.0005", "sensor_noise_std = 0.0")
        .replace("acc_noise_std = 0.0005", "acc_noise_std = 0.0");
    let (params, ty) = common::decay::designed(&[2], 1);
    let mut records = Vec::new();
    for (tag, kind) in [
        ("cl-link", "kind = \"crio\", address = \"127.0.0.1:PORT\""),
        ("cl-sim", "kind = \"sim\""),
    ] {
        let (rig, cfg, dir) = rig_file(tag, &beam, kind, "", pulse);
        let p = dir.path().join("p.toml");
        std::fs::write(&p, params.to_toml().unwrap()).unwrap();
        let rec = dir.path().join("io.csv");
        let mut all: Vec<&str> = vec!["--lockstep", "--seconds", "4", "--params"];
        all.extend([p.to_str().unwrap(), "--record", rec.to_str().unwrap()]);
        let (status, err) = finish(&rig, spawn_up(&cfg, dir.path(), &all));
        assert!(status.success(), "{err}");
        records.push((rec, dir));
    }
    let freqs = ModalModel::from_config(&common::decay::noise_free_beam())
        .unwrap()
        .frequencies_hz();
    let link = common::decay::mode_taus(&records[0].0, &ty, &freqs);
    let sim = common::decay::mode_taus(&records[1].0, &ty, &freqs);
    eprintln!("free-decay τ through the link {link:.4?} s, in-process {sim:.4?} s");
    for k in 0..4 {
        assert!(
            (link[k] / sim[k] - 1.0).abs() < 0.02,
            "mode {}: τ {:.4} s through the link vs {:.4} s",
            k + 1,
            link[k],
            sim[k]
        );
    }
    // and it is damped: open loop τ = 1/(ζω), ζ₃ = 0.006
    let open3 = 1.0 / (0.006 * 2.0 * std::f64::consts::PI * freqs[2]);
    assert!(
        link[2] * 3.0 <= open3,
        "mode 3 τ {:.4} s vs open {open3:.4} s",
        link[2]
    );
    // stack → acc: the accelerometer's ringing at mode 3 decays alike
    let acc_tau = |rec: &Path| {
        let td = timedata::read(rec).unwrap();
        let bp = common::decay::bandpass(td.column("acc").unwrap(), freqs[2], 10_000.0);
        common::decay::decay_tau(&bp, 200, 10_000.0)
    };
    let (a_link, a_sim) = (acc_tau(&records[0].0), acc_tau(&records[1].0));
    assert!(
        (a_link / a_sim - 1.0).abs() < 0.02,
        "acc at mode 3: τ {a_link:.4} s vs {a_sim:.4} s"
    );
}

/// `up` over the link that must fail: (stderr, dir).
fn up_fails(tag: &str, backend: &str, io: &str, args: &[&str]) -> (String, tempfile::TempDir) {
    let (rig, cfg, dir) = rig_over_the_link(tag, backend, io);
    let (status, err) = finish(&rig, spawn_up(&cfg, dir.path(), args));
    assert_eq!(status.code(), Some(1), "{err}");
    (err, dir)
}

/// Samples in a log directory (0 when the logger wrote none).
fn logged(log: &Path) -> u64 {
    modalrt::log::LogReader::open(log).map_or(0, |r| r.verify().samples)
}

#[test]
fn a_box_whose_layout_or_rate_is_not_the_rigs_is_refused_before_any_sample() {
    for (tag, emu, want) in [
        (
            "swap",
            "\"--accept-any\", \"--swap-inputs\", \"3,4\"",
            "channel layout differs: input 3: the box has 'sensor4' [V] 16 bits",
        ),
        (
            "extra",
            "\"--accept-any\", \"--extra-input\"",
            "the box has 6 inputs, the rig 5 (the box also has 'aux')",
        ),
        (
            "rate",
            "\"--accept-any\", \"--rate-hz\", \"5000\"",
            "the box runs at 5000 Hz, the rig at 10000 Hz",
        ),
    ] {
        for mode in [&["--lockstep"][..], &[]] {
            let mut args = vec!["--seconds", "1", "--log-dir", "{dir}/log"];
            args.extend_from_slice(mode);
            let (err, dir) = up_fails(tag, &format!(", emulator_args = [{emu}]"), "", &args);
            assert!(
                err.contains(want) && err.contains("refused"),
                "{tag}: {err}"
            );
            assert_eq!(logged(&dir.path().join("log")), 0, "{tag}: no sample");
        }
    }
}

#[test]
fn the_log_records_what_the_box_applied_through_a_latched_fault_and_a_new_session() {
    // actuator 1 excited hard enough to saturate at the loop's 10 V limit; the box trips its
    // watchdog at sample 3000 (latched until io's START) and drops the link at 6000
    let (rig, cfg, dir) = rig_over_the_link(
        "applied",
        ", emulator_args = [\"--fault-at\", \"3000\", \"--disconnect-at\", \"6000\"]",
        "disturbance = { kind = \"random\", rms = 0.5, f_min = 1.0, f_max = 1000.0, seed = 3 }",
    );
    let mut text = std::fs::read_to_string(&cfg).unwrap();
    text.push_str("excitation = { actuator = 1, signal = { kind = \"random\", rms = 6.0, f_min = 1.0, f_max = 1000.0, seed = 12 } }\n");
    std::fs::write(&cfg, text).unwrap();
    let args = ["--lockstep", "--seconds", "1", "--log-dir", "{dir}/log"];
    let (status, err) = finish(&rig, spawn_up(&cfg, dir.path(), &args));
    assert!(status.success(), "{err}");
    let log = modalrt::log::LogReader::open(&dir.path().join("log")).unwrap();
    let rows: Vec<_> = log.rows().cloned().collect();
    assert_eq!(rows.len(), 10_000, "{err}");
    // the box's beam driven by the logged outputs gives the logged inputs bit for bit: the
    // log holds what reached the structure, not what io meant to send
    let mut beam = BeamConfig::from_toml_str(DEFAULT_BEAM_TOML, "beam").unwrap();
    beam.sim.adc_bits = 0;
    let mut sim = Simulator::from_config(&beam).unwrap();
    let ai = Calibration {
        bits: 16,
        ..Calibration::ai_12bit_10v()
    };
    let ao = Calibration::ao_16bit_10v();
    let (mut u, mut y) = (vec![0.0; 5], vec![0.0; 5]);
    for r in &rows {
        u[..4].copy_from_slice(&r.act);
        u[4] = r.stack;
        sim.measure(&u, &mut y);
        sim.advance();
        let got: Vec<f64> = r.sensors.iter().chain([&r.acc]).copied().collect();
        for (c, (g, w)) in got.iter().zip(&y).enumerate() {
            let w = ai.to_volts(ai.to_counts(*w).0);
            assert_eq!(
                g.to_bits(),
                w.to_bits(),
                "sample {} input {c}: {g} vs {w}",
                r.seq
            );
        }
        for v in r.act.iter().chain([&r.stack]) {
            assert_eq!(
                *v,
                ao.to_volts(ao.to_counts(*v).0),
                "sample {}: {v} is a count",
                r.seq
            );
        }
    }
    let act1: Vec<f64> = rows.iter().map(|r| r.act[0]).collect();
    assert!(
        act1.iter().any(|v| *v == 10.0 - 20.0 / 65536.0),
        "10 V reached the box as count 32767"
    );
    // the latch: one span of BOX_WATCHDOG from 3000, ramping from the held command
    let latched: Vec<u64> = rows
        .iter()
        .filter(|r| r.flags & modalrt::ipc::Sample::BOX_WATCHDOG != 0)
        .map(|r| r.seq)
        .collect();
    let (first, last) = (latched[0], *latched.last().unwrap());
    assert_eq!(first, 3000, "{latched:?}");
    assert_eq!(last - first + 1, latched.len() as u64, "one span");
    // act1 over the ramp is c·(50 − i)/50 toward zero for one held count c (§ 6)
    let counts: Vec<i16> = rows[3000..3050]
        .iter()
        .map(|r| ao.to_counts(r.act[0]).0)
        .collect();
    let ramp = |c: i16| -> Vec<i16> {
        (1..=50u64)
            .map(|i| modalrt::crio::applied::ramp_count(c, i, 50))
            .collect()
    };
    assert!(
        (i16::MIN..=i16::MAX).any(|c| ramp(c) == counts),
        "act1 over the ramp: {counts:?}"
    );
    assert!(
        counts[0] != 0,
        "the ramp starts from a command, not from zero"
    );
    assert!(
        rows[3049..=last as usize].iter().all(|r| r.act[0] == 0.0),
        "zero after the ramp"
    );
    assert!(
        rows[last as usize + 1..6000]
            .iter()
            .any(|r| r.act[0] != 0.0),
        "commands resume after START"
    );
    // the new session's first sample: the box applied nothing yet
    let after = rows.iter().position(|r| r.seq > 6000).unwrap();
    assert_eq!(rows[after].act, [0.0; 4], "seq {}", rows[after].seq);
    assert!(rows[after + 1].act[0] != 0.0);
    let ev = common::events(&dir.path().join("log"));
    assert!(
        ev.iter()
            .any(|e| e.contains("box fault code 5") && e.contains("at sample 3000")),
        "{ev:?}"
    );
    assert!(
        err.contains("modalrt-io: cRIO link: 2 sessions"),
        "START cleared the fault without a new session: {err}"
    );
}

#[test]
fn a_box_that_refuses_or_falls_silent_is_retried_with_back_off_and_then_given_up() {
    let limits = ", max_reconnects = 3, reconnect_backoff_ms = 10";
    // REJECT (busy) on every HELLO after a live session
    let (err, dir) = up_fails(
        "rej",
        &format!(
            "{limits}, emulator_args = [\"--reject-after\", \"1\", \"--disconnect-at\", \"2000\"]"
        ),
        "",
        &["--lockstep", "--seconds", "10", "--log-dir", "{dir}/log"],
    );
    assert!(
        err.contains("gave up after 4 failed attempts in a row (io.backend.max_reconnects = 3)")
            && err.contains("code 4, busy"),
        "{err}"
    );
    assert_eq!(
        logged(&dir.path().join("log")),
        2000,
        "the live session's samples are logged"
    );
    // START, then never a frame (real time)
    let (err, _) = up_fails(
        "silent",
        &format!("{limits}, emulator_args = [\"--silent-after-start\"]"),
        "",
        &["--seconds", "30"],
    );
    assert!(
        err.contains("gave up after 4 failed attempts")
            && err.contains("no valid sample frame for 1000 ms after START"),
        "{err}"
    );
}

#[test]
fn seconds_end_a_real_time_run_whatever_the_link_does() {
    // a box that never sends a frame, and no limit on attempts that would end it first
    let (rig, cfg, dir) = rig_over_the_link(
        "secs",
        ", max_reconnects = 1000, emulator_args = [\"--silent-after-start\"]",
        "",
    );
    let (_status, err) = finish(&rig, spawn_up(&cfg, dir.path(), &["--seconds", "1"]));
    assert!(
        err.contains("--seconds ran out while no sample came from the box"),
        "{err}"
    );
}

#[test]
fn frames_from_another_port_of_the_box_are_taken_and_a_seq_jump_is_a_new_session_not_a_gap() {
    let (err, _) = up_over_the_link(
        "port",
        ", emulator_args = [\"--frames-from-other-port\"]",
        "",
        &["--seconds", "0.3"],
    );
    assert!(err.contains("1 sessions, 3000 samples, 0 lost"), "{err}");
    // one frame's seq jumps to 2⁶⁴ − 10: a protocol error, the session restarts
    let (err, dir) = up_over_the_link(
        "jump",
        ", emulator_args = [\"--seq-jump-at\", \"1500\"]",
        "",
        &["--seconds", "0.3", "--log-dir", "{dir}/log"],
    );
    assert!(
        err.contains("protocol error: sample seq 18446744073709551606 after 1499"),
        "{err}"
    );
    assert!(
        err.contains("2 sessions, 3000 samples, 0 lost") && err.contains("1 seq jumps"),
        "{err}"
    );
    let v = modalrt::log::LogReader::open(&dir.path().join("log"))
        .unwrap()
        .verify();
    assert_eq!(
        (v.samples, v.gaps.clone()),
        (3000, vec![(1500, 1)]),
        "{v:?}"
    );
}

/// A fake box on a free port that answers a HELLO with `answer` (bytes, sent one every
/// `drip`), or never when `answer` is empty.
fn fake_box(answer: Vec<u8>, drip: std::time::Duration) -> (u16, std::thread::JoinHandle<()>) {
    use std::io::{Read, Write};
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = l.local_addr().unwrap().port();
    let t = std::thread::spawn(move || {
        let Ok((mut s, _)) = l.accept() else { return };
        let mut hello = [0u8; 72];
        let _ = s.read_exact(&mut hello);
        for b in &answer {
            if s.write_all(&[*b]).is_err() {
                return;
            }
            std::thread::sleep(drip);
        }
        std::thread::sleep(std::time::Duration::from_secs(if answer.is_empty() {
            5
        } else {
            0
        }));
    });
    (port, t)
}

#[test]
fn a_box_that_never_answers_or_drips_its_accept_is_given_up_on_and_sigterm_is_heard() {
    use modalrt::crio::control::{Accept, Control, channel_map};
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("beam.toml"), DEFAULT_BEAM_TOML).unwrap();
    let rig_at = |tag: &str, port: u16| {
        let rig = format!("c{}-{tag}", std::process::id());
        let cfg = dir.path().join(format!("{tag}.toml"));
        std::fs::write(
            &cfg,
            format!(
                "rig = \"{rig}\"\nbeam = \"beam.toml\"\nrate_hz = 10000.0\n[io]\n\
             backend = {{ kind = \"crio\", address = \"127.0.0.1:{port}\", emulator = false }}\n"
            ),
        )
        .unwrap();
        (rig, cfg)
    };
    let (port, t) = fake_box(Vec::new(), std::time::Duration::ZERO);
    let (rig, cfg) = rig_at("mute", port);
    let (status, err) = finish(&rig, spawn_up(&cfg, dir.path(), &["--seconds", "1"]));
    assert_eq!(status.code(), Some(1), "{err}");
    assert!(
        err.contains(&format!(
            "no ACCEPT or REJECT from the box at 127.0.0.1:{port} within 2000 ms of HELLO"
        )),
        "{err}"
    );
    t.join().unwrap();
    // an ACCEPT one byte every 300 ms: io's 2 s deadline holds, whatever the bytes
    let ai = Calibration {
        bits: 16,
        ..Calibration::ai_12bit_10v()
    };
    let accept = Control::Accept(Accept {
        session: 7,
        box_time_ns: 0,
        rate_hz: 10_000,
        udp_port: 9,
        watchdog_consecutive: 20,
        watchdog_late_permille: 50,
        watchdog_ramp: 50,
        watchdog_window: 1000,
        late_after_ns: 100_000,
        channels: channel_map(4, &ai, &Calibration::ao_16bit_10v()),
    })
    .encode();
    let (port, t) = fake_box(accept.clone(), std::time::Duration::from_millis(300));
    let (rig, cfg) = rig_at("drip", port);
    let (status, err) = finish(&rig, spawn_up(&cfg, dir.path(), &["--seconds", "1"]));
    assert_eq!(status.code(), Some(1), "{err}");
    assert!(err.contains("within 2000 ms of HELLO"), "{err}");
    t.join().unwrap();
    // and SIGTERM during that handshake is a clean stop
    let (port, t) = fake_box(accept, std::time::Duration::from_millis(300));
    let (rig, cfg) = rig_at("term", port);
    let up = spawn_up(&cfg, dir.path(), &["--seconds", "1"]);
    let io = common::wait_for(10.0, || common::rig_pid(&rig, "modalrt-io")).expect("io runs");
    std::thread::sleep(std::time::Duration::from_millis(400));
    let _ = std::process::Command::new("kill")
        .arg(up.id().to_string())
        .status();
    let (status, err) = finish(&rig, up);
    assert!(
        status.success() && !err.contains("SIGKILL"),
        "io (pid {io}) heard SIGTERM in its handshake: {err}"
    );
    t.join().unwrap();
}

/// `modalrt crio conformance` against an emulator started with `emu` (lockstep): its output.
fn conformance(emu: &[&str], lockstep: bool) -> (bool, String) {
    let port = common::free_port();
    let mut box_ = common::Reap(
        Command::new(bin("modalrt-crio-emu"))
            .args([
                "--listen",
                &format!("127.0.0.1:{port}"),
                "--lockstep-timeout-ms",
                "50",
            ])
            .args(emu)
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap(),
    );
    let _ = common::wait_for(5.0, || {
        std::net::TcpStream::connect(("127.0.0.1", port)).ok()
    });
    let mut c = Command::new(bin("modalrt"));
    c.args([
        "crio",
        "conformance",
        "--address",
        &format!("127.0.0.1:{port}"),
    ]);
    if lockstep {
        c.arg("--lockstep");
    }
    let out = c.output().unwrap();
    let _ = &mut box_;
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
    )
}

#[test]
fn conformance_passes_the_emulator_and_names_what_a_defective_box_gets_wrong() {
    let (ok, text) = conformance(&[], true);
    assert!(
        ok && text.contains("13 passed, 0 failed, 0 skipped"),
        "{text}"
    );
    let (ok, text) = conformance(&["--accept-any", "--swap-inputs", "1,2"], true);
    assert!(!ok, "{text}");
    for want in [
        "FAIL  handshake: channel layout differs: input 1: the box has 'sensor2'",
        "FAIL  reject-layout: got ACCEPT (want REJECT code 3)",
        "FAIL  reject-rate: got ACCEPT (want REJECT code 2)",
        "skip  watchdog: no session",
    ] {
        assert!(text.contains(want), "{want}: {text}");
    }
    let (ok, text) = conformance(&["--silent-after-start"], true);
    assert!(
        !ok && text.contains("FAIL  first-frame: no valid sample frame"),
        "{text}"
    );
    let (ok, text) = conformance(&["--frames-from-other-port"], true);
    assert!(ok, "frames from another port are allowed (§ 2): {text}");
}

#[test]
fn two_crio_rigs_run_side_by_side_and_a_taken_port_is_refused_before_anything_starts() {
    // port 0: each up takes a free port for its emulated box
    let runs: Vec<_> = ["side1", "side2"]
        .iter()
        .map(|tag| {
            let (rig, cfg, dir) = rig_file(
                tag,
                DEFAULT_BEAM_TOML,
                "kind = \"crio\", address = \"127.0.0.1:0\"",
                "",
                "",
            );
            let child = spawn_up(&cfg, dir.path(), &["--lockstep", "--seconds", "0.3"]);
            (rig, child, dir)
        })
        .collect();
    for (rig, child, _dir) in runs {
        let (status, err) = finish(&rig, child);
        assert!(status.success(), "{err}");
        assert!(err.contains("1 sessions, 3000 samples"), "{err}");
    }
    // a fixed port someone holds
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let (rig, cfg, dir) = rig_file(
        "taken",
        DEFAULT_BEAM_TOML,
        &format!("kind = \"crio\", address = \"127.0.0.1:{port}\""),
        "",
        "",
    );
    let (status, err) = finish(
        &rig,
        spawn_up(&cfg, dir.path(), &["--lockstep", "--seconds", "0.3"]),
    );
    assert_eq!(status.code(), Some(1), "{err}");
    assert!(
        err.contains("is not free") && err.contains("--crio-address 127.0.0.1:0"),
        "{err}"
    );
    assert!(!err.contains("loop pid"), "nothing was started: {err}");
    // --crio-address moves it
    let (status, err) = finish(
        &rig,
        spawn_up(
            &cfg,
            dir.path(),
            &[
                "--lockstep",
                "--seconds",
                "0.3",
                "--crio-address",
                "127.0.0.1:0",
            ],
        ),
    );
    assert!(status.success(), "{err}");
    drop(taken);
}
