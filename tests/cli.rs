//! The `modalrt` command line, end to end.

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
    std::fs::write(&data, text).unwrap();
    let out = dir.path().join("h.csv");
    ok(&[
        "frd",
        "estimate",
        "--data",
        data.to_str().unwrap(),
        "--fs",
        "10000",
        "--inputs",
        "u1",
        "--outputs",
        "y1,y2",
        "--nperseg",
        "2048",
        "--f-min",
        "10",
        "--f-max",
        "3000",
        "--out",
        out.to_str().unwrap(),
    ]);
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
    ] {
        let s = ok(&args);
        assert!(s.contains("Usage:"), "{args:?}");
    }
    assert!(Path::new(env!("CARGO_BIN_EXE_modalrt")).exists());
}
