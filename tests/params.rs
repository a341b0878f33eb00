//! The parameter-set contract: TOML round trip and every rejection reason.

use modalrt::control::params::{PARAMS_FORMAT, ParamError, ParamLimits, ParamSet};
use modalrt::control::{Biquad, ModalChannel};

fn good() -> ParamSet {
    let s = 0.5;
    ParamSet {
        format: PARAMS_FORMAT,
        version: 3,
        rate_hz: 10_000.0,
        n_actuators: 4,
        n_sensors: 4,
        actuators: vec!["act1".into(), "act2".into(), "act3".into(), "act4".into()],
        sensors: vec![
            "sensor1".into(),
            "sensor2".into(),
            "sensor3".into(),
            "sensor4".into(),
        ],
        actuator_limit_v: 10.0,
        channels: vec![ModalChannel {
            name: "mode3".into(),
            target_hz: 150.0,
            tu: vec![s, -s, s, s],
            ty: vec![s, -s, s, s],
            b: [0.0888, 0.1776, 0.0888],
            a: [1.0, -1.812, 0.828],
        }],
        report: None,
    }
}

fn check(p: &ParamSet) -> Result<(), ParamError> {
    p.validate(4, 4, 10_000.0, &ParamLimits::default(), Some(2))
}

#[test]
fn round_trip_and_accept() {
    let p = good();
    check(&p).unwrap();
    let back = ParamSet::from_toml_str(&p.to_toml().unwrap(), "p.toml").unwrap();
    assert_eq!(back, p);
}

#[test]
fn every_bad_set_is_rejected_with_its_reason() {
    let mut cases: Vec<(ParamSet, &str)> = Vec::new();
    let mut p = good();
    p.channels[0].tu[1] = f64::NAN;
    cases.push((p, "not finite"));
    let mut p = good();
    p.channels[0].b[0] = f64::INFINITY;
    cases.push((p, "biquad is not finite"));
    let mut p = good();
    p.channels[0].ty.pop();
    cases.push((p, "ty 3"));
    let mut p = good();
    p.n_sensors = 5;
    cases.push((p, "the rig has 4 × 4"));
    let mut p = good();
    p.channels[0].tu = vec![1.0, 1.0, 0.0, 0.0];
    cases.push((p, "‖tu‖ = 1.414"));
    let mut p = good();
    p.channels[0].a = [1.0, -2.0, 1.01];
    cases.push((p, "not strictly inside the unit circle"));
    let mut p = good();
    p.channels[0].a = [2.0, -1.812, 0.828];
    cases.push((p, "a₀ must be 1"));
    let mut p = good();
    p.channels[0].b = [10.0, 20.0, 10.0];
    cases.push((p, "static gain"));
    let mut p = good();
    p.version = 2;
    cases.push((p, "version 2 is not newer than the active version 2"));
    let mut p = good();
    p.rate_hz = 5000.0;
    cases.push((p, "designed for 5000 Hz"));
    let mut p = good();
    p.actuator_limit_v = 50.0;
    cases.push((p, "actuator_limit_v"));
    let mut p = good();
    p.format = 9;
    cases.push((p, "format 9"));
    for v in [0, u64::MAX] {
        let mut p = good();
        p.version = v;
        cases.push((p, "must be 1 … 9007199254740992"));
    }
    for (p, want) in cases {
        let e = check(&p).unwrap_err().to_string();
        assert!(e.contains(want), "'{e}' should say '{want}'");
    }
    let limits = ParamLimits {
        max_abs_dc_gain: 1.0,
        ..Default::default()
    };
    assert!(matches!(
        good().validate(4, 4, 10_000.0, &limits, None),
        Err(ParamError::Limit(_))
    ));
    // limits that would switch a check off are themselves refused
    for bad in [
        ParamLimits {
            unit_norm_tol: f64::NAN,
            ..Default::default()
        },
        ParamLimits {
            max_actuator_limit_v: -1.0,
            ..Default::default()
        },
        ParamLimits {
            max_abs_dc_gain: f64::INFINITY,
            ..Default::default()
        },
        ParamLimits {
            max_channels: 0,
            ..Default::default()
        },
    ] {
        let e = good()
            .validate(4, 4, 10_000.0, &bad, None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("must be"), "{e}");
    }
}

#[test]
fn malformed_files_are_clear_errors() {
    let e = ParamSet::from_toml_str("format = 1\nversion = \"x\"", "bad.toml")
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("bad.toml:"), "{e}");
    let e = ParamSet::load(std::path::Path::new("/nonexistent/p.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("/nonexistent/p.toml"));
}

#[test]
fn biquad_is_transposed_direct_form_two() {
    // y[k] = b0 x[k] + b1 x[k-1] + b2 x[k-2] - a1 y[k-1] - a2 y[k-2]
    let (b, a) = ([0.2, 0.3, -0.1], [1.0, -0.5, 0.25]);
    let mut bq = Biquad::new(b, a);
    let x: Vec<f64> = (0..50).map(|k| ((k * 7 % 11) as f64 - 5.0) * 0.1).collect();
    let mut y = vec![0.0; 50];
    for k in 0..50 {
        let xm = |d: usize| if k >= d { x[k - d] } else { 0.0 };
        let ym = |d: usize, y: &Vec<f64>| if k >= d { y[k - d] } else { 0.0 };
        y[k] = b[0] * x[k] + b[1] * xm(1) + b[2] * xm(2) - a[1] * ym(1, &y) - a[2] * ym(2, &y);
        let got = bq.process(x[k]);
        assert!((got - y[k]).abs() < 1e-15, "k {k}");
    }
    assert!(bq.is_stable());
    assert!((bq.dc_gain() - 0.4 / 0.75).abs() < 1e-15);
    assert!(
        !Biquad::new(b, [1.0, 0.0, 1.0]).is_stable(),
        "poles on the unit circle"
    );
}
