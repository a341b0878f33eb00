//! The rig file's real-time settings are checked before anything runs: each refusal names the
//! setting and says why; and one real-time smoke run of the default strategy (it ran and
//! published status — no timing is asserted here, see bench/).

mod common;

use common::{bin, rig_pids, wait_for};
use modalrt::model::config::DEFAULT_BEAM_TOML;
use modalrt::rig::{LoopWait, RigConfig};
use modalrt::rt::WaitStrategy;
use std::process::{Command, Stdio};

/// Loads a rig file made of `body` (after the rig name, beam and rate).
fn load(body: &str) -> Result<RigConfig, String> {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("beam.toml"), DEFAULT_BEAM_TOML).unwrap();
    let p = dir.path().join("rig.toml");
    std::fs::write(
        &p,
        format!("rig = \"cfg\"\nbeam = \"beam.toml\"\nrate_hz = 10000.0\n{body}\n"),
    )
    .unwrap();
    RigConfig::load(&p).map_err(|e| e.to_string())
}

fn refused(body: &str, why: &str) {
    match load(body) {
        Ok(_) => panic!("accepted: {body}"),
        Err(e) => assert!(e.contains(why), "'{body}': expected '{why}' in: {e}"),
    }
}

#[test]
fn the_defaults_sleep_and_block_with_the_event_driven_loop_above_io() {
    let c = load("").unwrap();
    assert_eq!(c.io.wait, WaitStrategy::Sleep);
    assert_eq!(c.control.wait, LoopWait::Event);
    // woken by io's event, the loop preempts io the moment io notifies
    assert_eq!((c.io.rt.priority, c.control.rt.priority), (80, 85));
    // a spinning loop defaults below io, and above it on io's CPU is refused
    let hybrid = load("[loop]\nwait = { kind = \"spin_then_event\", spin_us = 20 }").unwrap();
    assert_eq!(hybrid.control.rt.priority, 70);
    refused(
        "[loop]\nwait = { kind = \"spin_then_event\", spin_us = 20 }\nrt = { priority = 85 }",
        "would hold off io's clock",
    );
    let apart = load(
        "[io]\nrt = { priority = 80, core = 1 }\n[loop]\nwait = { kind = \"spin_then_event\", spin_us = 20 }\nrt = { priority = 85, core = 0 }",
    )
    .unwrap();
    assert_eq!(apart.control.rt.priority, 85, "on a core of its own it may");
    assert!(c.io.rt.lock_memory && c.control.rt.lock_memory);
    assert_eq!(
        (c.io.rt.timer_slack_ns, c.control.rt.timer_slack_ns),
        (1, 1)
    );
    assert_eq!(
        c.channels().actuators,
        4,
        "channel counts from the beam file"
    );
    // the shipped simulator config is valid as it stands
    let sim = RigConfig::load(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/configs/sim.toml"
    )))
    .unwrap();
    assert_eq!(
        sim.io.rt.core, sim.control.rt.core,
        "io and loop share a CPU"
    );
}

#[test]
fn numbers_that_would_switch_a_check_off_or_reach_the_actuators_are_refused() {
    refused(
        "status_hz = 0.0001",
        "status_hz 0.0001 must be in [0.5, 1000]",
    );
    let limits = |tol: &str, lim: &str| {
        format!(
            "[loop.limits]\nmax_abs_dc_gain = 1000.0\nmax_actuator_limit_v = {lim}\nunit_norm_tol = {tol}\nmax_channels = 8"
        )
    };
    assert!(load(&limits("1e-6", "10.0")).is_ok());
    refused(&limits("nan", "10.0"), "loop.limits");
    refused(&limits("1e-6", "-1.0"), "loop.limits");
    refused(&limits("1e-6", "nan"), "loop.limits");
    refused("[loop]\nenable_ramp_ms = inf", "enable_ramp_ms");
    refused(
        "[io]\ndisturbance = { kind = \"random\", rms = nan, f_min = 1.0, f_max = 1000.0, seed = 7 }",
        "io.disturbance",
    );
    refused(
        "[io]\ndisturbance = { kind = \"multisine\", rms = 0.2, f_min = 1.0, f_max = 1000.0, period_s = 0.0 }",
        "io.disturbance",
    );
    refused("[designer]\nmargin_db = nan", "designer.margin_db");
    refused(
        "[designer]\namplitude_v = 11.0",
        "designer.amplitude_v = 11",
    );
    refused("[designer]\nnperseg = 1000", "power of two");
    assert!(load("[designer]\n").is_ok(), "the defaults are valid");
}

#[test]
fn unsafe_or_impossible_strategies_are_refused_with_the_reason() {
    // a SCHED_FIFO spinner is throttled by the kernel: refused unless the core is isolated
    refused("[io]\nwait = { kind = \"spin\" }", "throttled");
    refused("[loop]\nwait = { kind = \"spin\" }", "throttled");
    assert!(load("[io]\nwait = { kind = \"spin\" }\nrt = { priority = 0 }").is_ok());
    assert!(
        load("[io]\nwait = { kind = \"spin\" }\nrt = { priority = 80, core = 1, isolated = true }")
            .is_ok()
    );
    let keeper = modalrt::rt::RtSettings {
        idle_keeper: true,
        core: None,
        ..Default::default()
    };
    assert!(
        keeper
            .validate("io.rt", false)
            .unwrap_err()
            .contains("needs a core")
    );
    // unpinned: no default keeper, no cores
    let any = load("placement = \"any\"").unwrap();
    assert_eq!(
        (any.io.rt.core, any.control.rt.core, any.io.rt.idle_keeper),
        (None, None, false)
    );
    let sep = load("placement = \"separate_cpus\"").unwrap();
    assert_eq!(
        sep.control.rt.core,
        sep.io.rt.core.map(|c| c.saturating_sub(1))
    );
    refused("[io]\nrt = { priority = 100 }", "1…99");
    refused(
        "[io]\nwait = { kind = \"sleep_spin\", margin_us = 100 }",
        "below the sample period",
    );
    refused(
        "[loop]\nwait = { kind = \"spin_then_event\", spin_us = 0 }",
        "≥ 1",
    );
    refused(
        "[loop]\nwait = { kind = \"spin_then_event\", spin_us = 150 }",
        "below the sample period",
    );
    refused("[io]\nwait = { kind = \"yield\" }", "yield");
    refused("[io]\nbackend = \"sim\"", "backend");
    refused(
        "[io]\nbackend = { kind = \"crio\", address = \"box\" }",
        "not ip:port",
    );
    refused(
        "[io]\nbackend = { kind = \"crio\", ai_bits = 20 }",
        "ai_bits",
    );
    refused("[io]\nbackend = { kind = \"ethercat\" }", "ethercat");
    assert!(
        load("[io]\nbackend = { kind = \"crio\" }").is_ok(),
        "defaults: the emulator on localhost"
    );
    refused(
        "[supervise]\nio = \"restart\"",
        "supervise.io must be \"stop\"",
    );
    refused(
        "[supervise]\nbackoff_ms = 5000\nmax_backoff_ms = 100",
        "backoff_ms",
    );
    refused(
        "[loop]\nexcitation = { actuator = 5, signal = { kind = \"none\" } }",
        "does not exist",
    );
    refused("[channels]\nactuators = 3\nsensors = 3", "patch pairs");
    assert!(load("[loop]\nwait = { kind = \"spin_then_event\", spin_us = 20 }").is_ok());
}

#[test]
fn the_default_strategy_runs_in_real_time_and_publishes_status() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("beam.toml"), DEFAULT_BEAM_TOML).unwrap();
    let rig = format!("rt{}-smoke", std::process::id());
    let cfg = dir.path().join("rig.toml");
    std::fs::write(
        &cfg,
        format!("rig = \"{rig}\"\nbeam = \"beam.toml\"\nrate_hz = 10000.0\n"),
    )
    .unwrap();
    let lat = dir.path().join("lat");
    let mut up = common::Reap(
        Command::new(bin("modalrt"))
            .arg("up")
            .arg(&cfg)
            .args(["--seconds", "1", "--latency-dir"])
            .arg(&lat)
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let seen = wait_for(30.0, || {
        let o = Command::new(bin("modalrt"))
            .args(["status", "--rig", &rig, "--json"])
            .output()
            .ok()?;
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).ok()?;
        v.as_array()?
            .iter()
            .any(|s| s["source"] == "io" && s["lockstep"] == false)
            .then_some(())
    });
    let status = up.0.wait().unwrap();
    let mut err = String::new();
    std::io::Read::read_to_string(up.0.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert!(seen.is_some(), "io published status while running");
    assert!(status.success(), "{err}");
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(lat.join("io_summary.json")).unwrap())
            .unwrap();
    assert_eq!(
        s["cycles"], 10_000,
        "1 s at 10 kHz: every tick taken, late or not"
    );
    assert!(s["watchdog_trips"].is_u64() && s["misses"].is_u64());
    assert!(rig_pids(&rig).is_empty());
}
