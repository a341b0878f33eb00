//! The `modalrt` command line, end to end.

mod common;

use std::path::Path;
use std::process::{Command, Output};

fn modalrt(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_modalrt"))
        .args(args)
        .output()
        .expect("run modalrt")
}

fn ok(args: &[&str]) -> String {
    let out = modalrt(args);
    assert!(
        out.status.success(),
        "modalrt {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

#[test]
fn beam_modes_json_has_the_thesis_frequencies() {
    let v: serde_json::Value = serde_json::from_str(&ok(&["beam", "modes", "--json"])).unwrap();
    let f: Vec<f64> = v["frequencies_hz"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert!(f.len() >= 8);
    for (got, want) in f.iter().zip([8.68, 53.2, 149.0, 296.0, 485.0]) {
        assert!((got / want - 1.0).abs() < 0.03, "{got} vs {want}");
    }
    assert_eq!(v["inputs"][4], "stack");
    assert_eq!(v["outputs"][4], "acc");
    let table = ok(&["beam", "modes"]);
    assert!(table.contains("b:act1") && table.contains("c:acc"));
}

#[test]
fn frd_model_to_uff_then_peaks() {
    let dir = tempfile::tempdir().unwrap();
    let uff = dir.path().join("model.uff");
    ok(&[
        "frd",
        "model",
        "--out",
        uff.to_str().unwrap(),
        "--f-max",
        "600",
        "--df",
        "0.05",
    ]);
    let v: serde_json::Value =
        serde_json::from_str(&ok(&["frd", "peaks", uff.to_str().unwrap(), "--json"])).unwrap();
    let p = v["peaks"].as_array().unwrap();
    assert_eq!(p.len(), 5, "{v}");
    let modes: serde_json::Value = serde_json::from_str(&ok(&["beam", "modes", "--json"])).unwrap();
    for (k, peak) in p.iter().enumerate() {
        let (got, want) = (
            peak["freq_hz"].as_f64().unwrap(),
            modes["frequencies_hz"][k].as_f64().unwrap(),
        );
        assert!((got / want - 1.0).abs() < 0.01);
    }
}

#[test]
fn frd_estimate_from_time_data_csv() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("t.csv");
    // y1 = 2 u1 (one sample late), y2 = -0.5 u1
    let u = modalrt::frf::excite::band_limited_random(1.0, 4000.0, 40_000, 10_000.0, 1.0, 9);
    let mut text = String::from("t,u1,y1,y2\n");
    for k in 0..u.len() {
        let prev = if k > 0 { u[k - 1] } else { 0.0 };
        text.push_str(&format!(
            "{},{},{},{}\n",
            k as f64 * 1e-4,
            u[k],
            2.0 * prev,
            -0.5 * u[k]
        ));
    }
    std::fs::write(&data, &text).unwrap();
    let out = dir.path().join("h.csv");
    let (d, o) = (data.to_str().unwrap(), out.to_str().unwrap());
    let estimate = [
        "frd", "estimate", "--data", d, "--fs", "10000", "--inputs", "u1", "--out", o,
    ];
    let band = ["--nperseg", "2048", "--f-min", "10", "--f-max", "3000"];
    ok(&[&estimate[..], &["--outputs", "y1,y2"], &band].concat());
    let frd = modalrt::frf::read(&out).unwrap();
    assert!(frd.has_coherence());
    assert_eq!(frd.outputs()[1].name, "y2");
    for k in 0..frd.len() {
        let f = frd.freqs_hz()[k];
        let want =
            num_complex::Complex64::from_polar(2.0, -2.0 * std::f64::consts::PI * f / 10_000.0);
        assert!((frd.get(k, 0, 0) - want).norm() < 2e-2, "f {f}");
        assert!((frd.get(k, 1, 0).re + 0.5).abs() < 1e-9);
        assert!(frd.coherence(k, 1, 0).unwrap() > 0.999);
    }
    // a sample whose spectra would overflow is named, not reported as "S_uu is singular"
    let big: String = text
        .lines()
        .enumerate()
        .map(|(i, l)| match i {
            8 => "0.0007,1e308,1.0,1.0\n".to_string(),
            _ => format!("{l}\n"),
        })
        .collect();
    std::fs::write(&data, big).unwrap();
    let o = modalrt(&[&estimate[..], &["--outputs", "y1"]].concat());
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("t.csv") && err.contains("'u1' has sample 1e308 at index 7"),
        "{err}"
    );
}

#[test]
fn bad_input_is_a_clear_error_not_a_panic() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.csv");
    std::fs::write(&bad, "freq_hz,G1_1_re,G1_1_im\n1,0.5,0.1\n2,nan,0.2\n").unwrap();
    let out = modalrt(&["frd", "peaks", bad.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("bad.csv:3:") && err.contains("NaN") && !err.contains("panicked"),
        "{err}"
    );
    let out = modalrt(&[
        "frd",
        "estimate",
        "--data",
        bad.to_str().unwrap(),
        "--inputs",
        "u",
        "--outputs",
        "y",
        "--out",
        "/tmp/x.csv",
    ]);
    assert_eq!(out.status.code(), Some(1));
    let out = modalrt(&["beam", "modes", "--config", "/nonexistent.toml"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent.toml"));
    let out = modalrt(&["frd", "simulate", "--out", "/tmp/x.csv", "--inputs", "act9"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown input 'act9'"));
    // a value out of its physical range names the file it came from
    let beam =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/beam.toml")).unwrap();
    let neg = dir.path().join("neg.toml");
    std::fs::write(
        &neg,
        beam.replacen("thickness = ", "thickness = -1.0 # ", 1),
    )
    .unwrap();
    let out = modalrt(&["beam", "modes", "--config", neg.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("neg.toml: ") && err.contains("thickness"),
        "{err}"
    );
    // a closed stdout ends a command quietly
    let mut child = Command::new(env!("CARGO_BIN_EXE_modalrt"))
        .args(["beam", "modes", "--json"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take()); // the reader is gone before the first line
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    // as `cat` does: done writing (exit 0) or ended by SIGPIPE, never a panic or an error line
    let sigpipe = std::os::unix::process::ExitStatusExt::signal(&out.status) == Some(libc::SIGPIPE);
    assert!(
        (out.status.success() || sigpipe) && err.is_empty(),
        "{:?}: {err}",
        out.status
    );
}

#[test]
fn every_command_has_help() {
    for args in [
        vec!["--help"],
        vec!["beam", "modes", "--help"],
        vec!["frd", "model", "--help"],
        vec!["frd", "simulate", "--help"],
        vec!["frd", "estimate", "--help"],
        vec!["frd", "peaks", "--help"],
        vec!["design", "--help"],
        vec!["ppf", "--help"],
    ] {
        let s = ok(&args);
        assert!(s.contains("Usage:"), "{args:?}");
    }
    assert!(Path::new(env!("CARGO_BIN_EXE_modalrt")).exists());
}

#[test]
fn design_writes_a_valid_parameter_set_json_and_plot() {
    let dir = tempfile::tempdir().unwrap();
    let frd = dir.path().join("m.csv");
    ok(&["frd", "model", "--discrete", "--out", frd.to_str().unwrap()]);
    let params = dir.path().join("p.toml");
    let plot = dir.path().join("bode.svg");
    let out = ok(&[
        "design",
        "--frd",
        frd.to_str().unwrap(),
        "--modes-hz",
        "8.755,54.18,150.07,291.41",
        "--target",
        "3",
        "--out",
        params.to_str().unwrap(),
        "--plot",
        plot.to_str().unwrap(),
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let d = &v["designs"][0];
    assert_eq!(d["target"], 3);
    assert_eq!(d["tu"].as_array().unwrap().len(), 4);
    for k in ["1", "2", "4"] {
        assert!(d["isolation_db"][k].as_f64().unwrap() >= 60.0);
    }
    assert!(
        d["ppf"]["b"][0].as_f64().unwrap() < 0.0,
        "C(z) of eq. 4.1 has negative gain"
    );
    let p = modalrt::control::ParamSet::load(&params).unwrap();
    p.validate(4, 4, 10_000.0, &Default::default(), None)
        .unwrap();
    assert!(std::fs::read_to_string(&plot).unwrap().contains("<svg"));
    let change = v["predicted_peak_change_db"][2]["change_db"]
        .as_f64()
        .unwrap();
    assert!(change < -15.0, "{change}");
    // manual PPF as in the thesis (g = 0.25, ζ_f = 0.2, ω_f on the mode) and several targets
    ok(&[
        "design",
        "--frd",
        frd.to_str().unwrap(),
        "--target",
        "2",
        "--target",
        "3",
        "--ppf",
        "kappa=0.25,zeta=0.2,wf=auto",
        "--out",
        params.to_str().unwrap(),
    ]);
    assert_eq!(
        modalrt::control::ParamSet::load(&params)
            .unwrap()
            .channels
            .len(),
        2
    );
    // errors
    let e = modalrt(&[
        "design",
        "--frd",
        frd.to_str().unwrap(),
        "--target",
        "9",
        "--out",
        params.to_str().unwrap(),
    ]);
    assert_eq!(e.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&e.stderr).contains("mode 9 does not exist"));
    let e = modalrt(&[
        "design",
        "--frd",
        frd.to_str().unwrap(),
        "--target",
        "3",
        "--ppf",
        "g=1",
        "--out",
        params.to_str().unwrap(),
    ]);
    assert!(String::from_utf8_lossy(&e.stderr).contains("zeta"));
}

#[test]
fn ppf_command_prints_the_thesis_reference() {
    let v: serde_json::Value = serde_json::from_str(&ok(&[
        "ppf",
        "--g",
        "0.12562814070351758",
        "--zeta",
        "0.1",
        "--wf-hz",
        "149",
        "--json",
    ]))
    .unwrap();
    let b0 = v["b"][0].as_f64().unwrap();
    assert!((b0 + 2.7213e-4).abs() < 1e-8, "{b0}");
    assert!((v["a"][1].as_f64().unwrap() + 1.97282545).abs() < 1e-8);
    assert_eq!(v["labview_den"][2], 1.0);
    let e = modalrt(&["ppf", "--g", "1", "--zeta", "0.1", "--wf-hz", "7000"]);
    assert_eq!(e.status.code(), Some(1));
}

#[test]
fn design_does_not_write_a_set_no_loop_would_take_and_warns_of_a_default_limit() {
    let dir = tempfile::tempdir().unwrap();
    let frd = dir.path().join("m.csv");
    let out = dir.path().join("p.toml");
    ok(&["frd", "model", "--out", frd.to_str().unwrap()]);
    let design = |limit: &str| {
        modalrt(&[
            "design",
            "--frd",
            frd.to_str().unwrap(),
            "--target",
            "3",
            "--actuator-limit",
            limit,
            "--out",
            out.to_str().unwrap(),
        ])
    };
    // above every loop's reach (max_actuator_limit_v ≤ 1000 V): refused, nothing written
    let o = design("1500");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("would be refused by any loop") && err.contains("actuator_limit_v 1500"),
        "{err}"
    );
    assert!(!out.exists(), "nothing written");
    // above the default limit only: written, with the setting that would accept it
    let o = design("50");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("[loop.limits] max_actuator_limit_v = 10 refuses this set; set max_actuator_limit_v ≥ 50"),
        "{err}"
    );
    assert!(out.exists());
}

#[test]
fn inputs_claiming_huge_sizes_are_refused_in_one_line_before_anything_is_allocated() {
    let dir = tempfile::tempdir().unwrap();
    let one_line = |args: &[&str], want: &str| {
        let o = modalrt(args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{args:?}: {err}");
        assert_eq!(err.lines().count(), 1, "{args:?}: one line: {err}");
        assert!(err.contains(want), "{args:?}: want '{want}' in {err}");
    };
    let out = dir.path().join("x.csv");
    let out = out.to_str().unwrap();
    one_line(
        &["frd", "model", "--df", "1e-6", "--out", out],
        "at most 1000000",
    );
    one_line(
        &["frd", "model", "--df", "nan", "--out", out],
        "need finite",
    );
    one_line(
        &["beam", "modes", "--config", "/dev/zero"],
        "more than 1048576 bytes",
    );
    let beam =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/beam.toml")).unwrap();
    let huge = dir.path().join("huge.toml");
    let text = beam.replacen("elements = ", "elements = 1000000 # was ", 1);
    std::fs::write(&huge, text).unwrap();
    one_line(
        &["beam", "modes", "--config", huge.to_str().unwrap()],
        "mesh.elements = 1000000 must be 2 … 1000",
    );
    let typo = dir.path().join("typo.toml");
    std::fs::write(
        &typo,
        beam.replacen("[mesh]", "[mesh]\nelements = \"many\"\n[mesh2]", 1),
    )
    .unwrap();
    one_line(
        &["beam", "modes", "--config", typo.to_str().unwrap()],
        "typo.toml: line ",
    );
}

/// Runs modalrt; a run longer than `secs` is killed and fails the test (a hang is a defect).
fn within(args: &[&str], secs: u64) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_modalrt"))
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let end = std::time::Instant::now() + std::time::Duration::from_secs(secs);
    while child.try_wait().unwrap().is_none() {
        if std::time::Instant::now() > end {
            child.kill().unwrap();
            panic!("{args:?} ran for more than {secs} s");
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child.wait_with_output().unwrap()
}

#[test]
fn numerical_extremes_end_in_one_line_errors_not_hangs() {
    use modalrt::frf;
    let dir = tempfile::tempdir().unwrap();
    let m = dir.path().join("m.csv");
    ok(&["frd", "model", "--out", m.to_str().unwrap()]);
    let frd = frf::read(&m).unwrap();
    let one_line = |o: Output, want: &str| {
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{err}");
        assert_eq!(err.lines().count(), 1, "one line: {err}");
        assert!(err.contains(want), "want '{want}' in {err}");
    };
    for (scale, cmd) in [(1e-160, "peaks"), (1e300, "design")] {
        let p = dir.path().join(format!("s{scale:e}.csv"));
        frf::write(&frd.scaled_by(|_| scale.into()), &p).unwrap();
        let f = p.to_str().unwrap();
        let o = match cmd {
            "peaks" => within(&["frd", "peaks", f], 60),
            _ => within(&["design", "--frd", f, "--target", "3"], 60),
        };
        one_line(o, "out of range");
    }
    // a huge PPF gain is refused before any eigenvalue search
    let o = within(
        &[
            "design",
            "--frd",
            m.to_str().unwrap(),
            "--target",
            "3",
            "--ppf",
            "g=1e308,zeta=0.7,wf=auto",
        ],
        60,
    );
    one_line(o, "g = 1e308 must be in (0, 1e9]");
}

#[test]
fn frd_plot_shows_the_coherence_and_design_warns_where_it_is_low() {
    use modalrt::frf;
    let dir = tempfile::tempdir().unwrap();
    let m = dir.path().join("m.csv");
    ok(&["frd", "model", "--out", m.to_str().unwrap()]);
    let frd = frf::read(&m).unwrap();
    // γ² = 0.5 at and around 150 Hz (mode 3), 0.99 elsewhere
    let n = frd.ny() * frd.nu();
    let coh: Vec<f64> = frd
        .freqs_hz()
        .iter()
        .flat_map(|f| std::iter::repeat_n(if (f - 150.0).abs() < 5.0 { 0.5 } else { 0.99 }, n))
        .collect();
    let c = dir.path().join("c.csv");
    frf::write(&frd.with_coherence(coh).unwrap(), &c).unwrap();
    let svg = dir.path().join("c.svg");
    let args = [
        "frd",
        "plot",
        c.to_str().unwrap(),
        "--out",
        svg.to_str().unwrap(),
    ];
    ok(&[&args[..], &["--outputs", "acc,1", "--inputs", "stack"]].concat());
    let text = std::fs::read_to_string(&svg).unwrap();
    assert!(
        text.contains("acc ← stack") && text.contains("sensor1 ← stack"),
        "labels"
    );
    assert!(text.contains("coherence γ²"), "the coherence panel");
    let o = modalrt(&[&args[..], &["--outputs", "nope"]].concat());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        o.status.code() == Some(1) && err.contains("no output 'nope' (have sensor1"),
        "{err}"
    );
    let p = dir.path().join("p.toml");
    let o = modalrt(&[
        "design",
        "--frd",
        c.to_str().unwrap(),
        "--target",
        "3",
        "--out",
        p.to_str().unwrap(),
    ]);
    let (out, err) = (
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr),
    );
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("warning") && err.contains("coherence 0.500 at mode 3"),
        "{err}"
    );
    assert!(!err.contains("at mode 1 "), "only where it is low: {err}");
    assert!(
        out.contains("3: 0.500") && out.contains("1: 0.990"),
        "{out}"
    );
}

#[test]
fn a_wrong_option_is_one_line_and_exit_1_in_the_cli_and_the_services() {
    let cases: [(&str, &[&str], &str); 6] = [
        (
            "modalrt",
            &["frd", "model", "--f-max", "abc"],
            "'--f-max <F_MAX>'",
        ),
        // a NaN or infinite identification length is refused, not replaced by the default
        (
            "modalrt",
            &["designer", "identify", "--seconds", "NaN", "--out", "x.csv"],
            "'--seconds <SECONDS>'",
        ),
        (
            "modalrt",
            &["designer", "identify", "--seconds", "inf", "--out", "x.csv"],
            "'--seconds <SECONDS>'",
        ),
        ("modalrt", &["nosuchcmd"], "'nosuchcmd'"),
        ("modalrt-io", &["--bogus"], "'--bogus'"),
        (
            "modalrt-logger",
            &["rig.toml", "--rotate-mb", "0"],
            "--rotate-mb",
        ),
    ];
    for (program, args, names) in cases {
        let o = Command::new(common::bin(program))
            .args(args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{program} {args:?}: {err}");
        assert_eq!(err.lines().count(), 1, "{program} {args:?}: {err}");
        assert!(err.starts_with("error: ") && err.contains(names), "{err}");
    }
    // help and version are not errors
    for args in [["--help"], ["--version"]] {
        let o = Command::new(common::bin("modalrt"))
            .args(args)
            .output()
            .unwrap();
        assert!(o.status.success() && !o.stdout.is_empty(), "{args:?}");
    }
}

#[test]
fn design_checks_a_set_against_the_rigs_limits_and_names_the_setting_without_one() {
    // sensors 1000× less sensitive: the PPF's static gain rises above the default limit (1000)
    let t = tempfile::tempdir().unwrap();
    let beam = modalrt::model::config::DEFAULT_BEAM_TOML
        .replace("sensor_gain = 1.0e6", "sensor_gain = 1.0e3");
    std::fs::write(t.path().join("beam.toml"), beam).unwrap();
    let p = |n: &str| t.path().join(n).to_str().unwrap().to_string();
    ok(&[
        "frd",
        "model",
        "--config",
        &p("beam.toml"),
        "--out",
        &p("g.csv"),
    ]);
    let o = modalrt(&[
        "design",
        "--frd",
        &p("g.csv"),
        "--target",
        "3",
        "--out",
        &p("a.toml"),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "a warning, not a refusal: {err}");
    assert!(
        err.contains(
            "default [loop.limits] max_abs_dc_gain = 1000 refuses this set; set max_abs_dc_gain ≥"
        ),
        "{err}"
    );
    assert!(Path::new(&p("a.toml")).is_file(), "the set is written");
    // against a rig: its limits decide
    let rig = |extra: &str| {
        let f = p("rig.toml");
        std::fs::write(
            &f,
            format!("rig = \"lim\"\nbeam = \"beam.toml\"\nrate_hz = 10000.0\n{extra}"),
        )
        .unwrap();
        f
    };
    let f = rig("");
    let o = modalrt(&[
        "design",
        "--frd",
        &p("g.csv"),
        "--target",
        "3",
        "--rig",
        &f,
        "--out",
        &p("b.toml"),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("would be refused by rig 'lim'"),
        "{err}"
    );
    let f = rig(
        "[loop.limits]\nmax_abs_dc_gain = 1e7\nmax_actuator_limit_v = 10.0\nunit_norm_tol = 1e-6\nmax_channels = 8\n",
    );
    ok(&[
        "design",
        "--frd",
        &p("g.csv"),
        "--target",
        "3",
        "--rig",
        &f,
        "--out",
        &p("c.toml"),
    ]);
    let o = modalrt(&[
        "design",
        "--frd",
        &p("g.csv"),
        "--target",
        "3",
        "--param-version",
        "next",
        "--out",
        &p("d.toml"),
    ]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("--param-version next needs --rig"));
}

#[test]
fn a_full_stderr_never_makes_a_panic() {
    // /dev/full refuses every write (ENOSPC): messages are dropped, the exit code stays honest
    let full = || {
        std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/full")
            .unwrap()
    };
    let missing = Command::new(common::bin("modalrt"))
        .args(["frd", "peaks", "/nonexistent.csv"])
        .stderr(full())
        .status()
        .unwrap();
    assert_eq!(
        missing.code(),
        Some(1),
        "an error is exit 1, not a panic's 101"
    );
    let dir = tempfile::tempdir().unwrap();
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/sim.toml");
    let up = Command::new(common::bin("modalrt"))
        .arg("up")
        .arg(&config)
        .args(["--rig", &format!("full-{}", std::process::id())])
        .args(["--lockstep", "--seconds", "0.2", "--latency-dir"])
        .arg(dir.path())
        .stderr(full())
        .status()
        .unwrap();
    assert_eq!(up.code(), Some(0), "up with its stderr on a full disk");
}
