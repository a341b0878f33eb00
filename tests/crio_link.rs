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

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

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
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("beam.toml"), beam).unwrap();
    let rig = format!("c{}-{tag}", std::process::id());
    let cfg = dir.path().join("rig.toml");
    std::fs::write(
        &cfg,
        format!(
            "rig = \"{rig}\"\nbeam = \"beam.toml\"\nrate_hz = 10000.0\n[io]\n\
             backend = {{ {}{extra} }}\nlockstep_timeout_ms = 2000\n{io}\n[loop]\nenable_ramp_ms = 0.0\n",
            kind.replace("PORT", &free_port().to_string())
        ),
    )
    .unwrap();
    (rig, cfg, dir)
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
        std::fs::write(&p, params.to_toml()).unwrap();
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
