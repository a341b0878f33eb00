//! io over the cRIO link, through `modalrt up` with the emulated box (lockstep): what io
//! publishes is the simulator stepped as the box steps it, quantised by the box's converters,
//! bit for bit; the loop's set runs through the link; nothing is lost. No timing is asserted.

mod common;

use common::{bin, rig_pids};
use modalrt::crio::calibration::Calibration;
use modalrt::frf::timedata;
use modalrt::model::config::DEFAULT_BEAM_TOML;
use modalrt::model::{BeamConfig, Simulator};
use std::process::Command;

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A rig over an emulated box on a free port: `backend` adds to the backend table, `io` to
/// `[io]`; runs `up --lockstep` with `args` (`{dir}` is the temp dir) and returns (stderr, dir).
fn up_over_the_link(
    tag: &str,
    backend: &str,
    io: &str,
    args: &[&str],
) -> (String, tempfile::TempDir) {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("beam.toml"), DEFAULT_BEAM_TOML).unwrap();
    let rig = format!("c{}-{tag}", std::process::id());
    let cfg = dir.path().join("rig.toml");
    std::fs::write(
        &cfg,
        format!(
            "rig = \"{rig}\"\nbeam = \"beam.toml\"\nrate_hz = 10000.0\n[io]\n\
             backend = {{ kind = \"crio\", address = \"127.0.0.1:{}\"{backend} }}\nlockstep_timeout_ms = 2000\n{io}\n",
            free_port()
        ),
    )
    .unwrap();
    let d = dir.path().to_str().unwrap().to_string();
    let mut child = Command::new(bin("modalrt"))
        .arg("up")
        .arg(&cfg)
        .arg("--lockstep")
        .args(args.iter().map(|a| a.replace("{dir}", &d)))
        .arg("--latency-dir")
        .arg(dir.path().join("lat"))
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // a hang fails here, with the rig's own account, instead of stalling the suite
    let status = common::wait_for(120.0, || child.try_wait().ok().flatten());
    if status.is_none() {
        let _ = child.kill(); // SIGKILL: up's children die with it (PR_SET_PDEATHSIG)
    }
    let out = child.wait_with_output().unwrap();
    assert!(
        status.is_some(),
        "up did not finish within 120 s: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "{err}");
    assert!(
        rig_pids(&rig).is_empty(),
        "the emulator stopped with the rig"
    );
    (err, dir)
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
        err.contains("0 lost, 0 stale, 0 duplicate, 0 malformed"),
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
fn every_frame_the_box_drops_is_one_explicit_gap_in_the_log() {
    let faults = ", emulator_args = [\"--drop\", \"0.005\", \"--seed\", \"3\", \"--lockstep-timeout-ms\", \"20\"]";
    let (err, dir) = up_over_the_link(
        "drop",
        faults,
        "",
        &["--seconds", "0.4", "--log-dir", "{dir}/log"],
    );
    let log = dir.path().join("log");
    // the box's own count of frames it dropped on purpose
    let dropped: u64 = err
        .lines()
        .find_map(|l| {
            l.strip_prefix("modalrt-crio-emu: ")
                .and_then(|l| l.split(" samples, ").nth(1))
        })
        .and_then(|l| l.split(" dropped").next())
        .and_then(|n| n.trim().parse().ok())
        .unwrap_or_else(|| panic!("no emulator summary in: {err}"));
    let v = modalrt::log::LogReader::open(&log).unwrap().verify();
    let gap_samples: u64 = v.gaps.iter().map(|g| g.1).sum();
    let range = v.last_seq.unwrap() + 1;
    eprintln!(
        "box dropped {dropped} frames; the log has {} gaps covering {gap_samples} samples",
        v.gaps.len()
    );
    assert!(dropped >= 5, "{dropped} frames dropped: {err}");
    assert_eq!(
        v.samples + gap_samples,
        range,
        "logged + gaps = the box's seq range: {v:?}"
    );
    assert_eq!(v.samples, 4000, "io published its 4000 samples");
    // frames dropped after the last one io saw cannot show up as gaps
    assert!(
        gap_samples <= dropped && dropped - gap_samples <= 2,
        "{gap_samples} in gaps vs {dropped} dropped"
    );
    assert!(v.unaccounted.is_empty() && v.crc_errors == 0);
}
