//! The data-based modal designer: isolation, method agreement, delay and noise robustness, PPF
//! reference coefficients, closed-loop prediction against a time-domain closed loop, errors.

use modalrt::control::Biquad;
use modalrt::design::ppf::{Ppf, labview_order, tustin_second_order};
use modalrt::design::shapes::ShapeMethod;
use modalrt::design::{DesignError, DesignOptions, Gain, PpfSpec, design, isolation_db};
use modalrt::frf::identify::{self, SweepPlan};
use modalrt::frf::{Frd, frd::grid};
use modalrt::model::config::PatchConfig;
use modalrt::model::{BeamConfig, ModalModel, SimConfig, Simulator};
use nalgebra::DVector;
use num_complex::Complex64;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use std::f64::consts::PI;

struct Rig {
    model: ModalModel,
    sim: Simulator,
    frd: Frd,
    modes: Vec<f64>,
}

fn rig(cfg: &BeamConfig) -> Rig {
    let model = ModalModel::from_config(cfg).unwrap();
    let sim = Simulator::new(&model, &SimConfig::ideal(10_000.0)).unwrap();
    let frd = Frd::from_simulator(&sim, &model, grid(1.0, 1000.0, 0.05)).unwrap();
    let modes = model.frequencies_hz()[..4].to_vec();
    Rig {
        model,
        sim,
        frd,
        modes,
    }
}

fn thesis_rig() -> Rig {
    rig(&BeamConfig::thesis_rig())
}

fn opts(r: &Rig, target: usize) -> DesignOptions {
    DesignOptions {
        modes_hz: Some(r.modes.clone()),
        targets: vec![target],
        perf: Some((4, 4)),
        ..Default::default()
    }
}

fn dv(v: &[f64]) -> DVector<f64> {
    DVector::from_column_slice(v)
}

#[test]
fn every_target_isolates_the_other_three_by_60_db() {
    let r = thesis_rig();
    for t in 0..4 {
        let d = design(&r.frd, &opts(&r, t)).unwrap();
        let td = &d.targets[0];
        assert_eq!(td.isolated.len(), 3);
        assert_eq!(td.null_dims, (1, 1), "4 channels − 3 isolated modes");
        for (k, iso) in &td.isolation_db {
            assert!(*iso >= 60.0, "target {} mode {k}: {iso:.1} dB", t + 1);
        }
        // unit vectors, positive blended static gain, high efficiency
        assert!((dv(&td.tu).norm() - 1.0).abs() < 1e-12 && (dv(&td.ty).norm() - 1.0).abs() < 1e-12);
        assert!(td.blended_dc_gain > 0.0);
        assert!(td.efficiency > 0.9, "η = {}", td.efficiency);
        // a collocated rig blends the same way in and out
        let cos = dv(&td.tu).dot(&dv(&td.ty));
        assert!(cos > 0.999, "collocated: T_u ≈ T_y, cos {cos}");
    }
}

#[test]
fn the_undecoupled_branch_does_not_isolate() {
    let r = thesis_rig();
    let d = design(
        &r.frd,
        &DesignOptions {
            decouple: false,
            ..opts(&r, 2)
        },
    )
    .unwrap();
    let td = &d.targets[0];
    assert_eq!(td.null_dims, (4, 4));
    // maximal controllability (η = 1 by construction), but the other modes leak in: every
    // isolation at least 20 dB worse than the decoupled design's
    assert!(td.efficiency > 0.999);
    let dec = design(&r.frd, &opts(&r, 2)).unwrap();
    for ((k, a), (_, b)) in td.isolation_db.iter().zip(&dec.targets[0].isolation_db) {
        assert!(
            *a < 60.0 && *a + 20.0 < *b,
            "mode {k}: undecoupled {a:.1} dB vs decoupled {b:.1} dB"
        );
    }
}

#[test]
fn svd_and_thesis_methods_agree() {
    let r = thesis_rig();
    for t in 0..4 {
        let a = design(&r.frd, &opts(&r, t)).unwrap();
        let b = design(
            &r.frd,
            &DesignOptions {
                method: ShapeMethod::Thesis { seed: 7 },
                ..opts(&r, t)
            },
        )
        .unwrap();
        let (a, b) = (&a.targets[0], &b.targets[0]);
        for (x, y) in [(&a.tu, &b.tu), (&a.ty, &b.ty)] {
            let cos = dv(x).dot(&dv(y)).abs();
            assert!(cos >= 0.999, "target {}: |cos| = {cos}", t + 1);
        }
        for (k, iso) in &b.isolation_db {
            assert!(
                *iso >= 60.0,
                "thesis method, target {} mode {k}: {iso:.1} dB",
                t + 1
            );
        }
    }
}

#[test]
fn svd_is_invariant_to_io_delay() {
    let r = thesis_rig();
    let tau = 2.0 / 10_000.0;
    let delayed = r
        .frd
        .scaled_by(|f| Complex64::from_polar(1.0, -2.0 * PI * f * tau));
    let plain = design(&r.frd, &opts(&r, 2)).unwrap();
    for t in 0..4 {
        let d = design(&delayed, &opts(&r, t)).unwrap();
        for (k, iso) in &d.targets[0].isolation_db {
            assert!(
                *iso >= 60.0,
                "delayed FRD, target {} mode {k}: {iso:.1} dB",
                t + 1
            );
        }
    }
    let d = design(&delayed, &opts(&r, 2)).unwrap();
    let cos = dv(&d.targets[0].tu).dot(&dv(&plain.targets[0].tu));
    assert!(cos > 0.9999, "same T_u with and without delay: {cos}");
}

fn with_noise(frd: &Frd, rel: f64, seed: u64) -> Frd {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut data = Vec::with_capacity(frd.len() * frd.ny() * frd.nu());
    for k in 0..frd.len() {
        for i in 0..frd.ny() {
            for j in 0..frd.nu() {
                let (a, b): (f64, f64) = (
                    StandardNormal.sample(&mut rng),
                    StandardNormal.sample(&mut rng),
                );
                let n = Complex64::new(a, b) * (rel / 2f64.sqrt());
                data.push(frd.get(k, i, j) * (1.0 + n));
            }
        }
    }
    Frd::new(
        frd.freqs_hz().to_vec(),
        frd.outputs().to_vec(),
        frd.inputs().to_vec(),
        data,
    )
    .unwrap()
}

#[test]
fn one_percent_noise_still_isolates_by_30_db() {
    let r = thesis_rig();
    let noisy = with_noise(&r.frd, 0.01, 42);
    let g_yu = r.frd.select(&[0, 1, 2, 3], &[0, 1, 2, 3]).unwrap();
    for t in 0..4 {
        let d = design(&noisy, &opts(&r, t)).unwrap();
        let td = &d.targets[0];
        // as reported from the noisy data, and as achieved on the true plant
        for (k, iso) in &td.isolation_db {
            assert!(
                *iso >= 30.0,
                "noisy report, target {} mode {k}: {iso:.1} dB",
                t + 1
            );
            let true_iso = isolation_db(&g_yu, &dv(&td.tu), &dv(&td.ty), &r.modes, t, k - 1);
            assert!(
                true_iso >= 30.0,
                "true plant, target {} mode {k}: {true_iso:.1} dB",
                t + 1
            );
        }
    }
}

#[test]
fn six_patches_isolate_three_modes_in_a_three_dimensional_null_space() {
    let mut cfg = BeamConfig::thesis_rig();
    cfg.patches = (0..6)
        .map(|i| PatchConfig {
            start: 0.01 + 0.07 * i as f64,
            length: 0.05,
        })
        .collect();
    let r = rig(&cfg);
    assert_eq!((r.frd.ny(), r.frd.nu()), (7, 7));
    let o = DesignOptions {
        actuators: (0..6).collect(),
        sensors: (0..6).collect(),
        modes_hz: Some(r.modes.clone()),
        targets: vec![1],
        isolate: Some(vec![0, 2, 3]),
        perf: Some((6, 6)),
        ..Default::default()
    };
    let d = design(&r.frd, &o).unwrap();
    let td = &d.targets[0];
    assert_eq!(td.null_dims, (3, 3), "6 channels − 3 isolated modes");
    for (k, iso) in &td.isolation_db {
        assert!(*iso >= 60.0, "6 patches, mode {k}: {iso:.1} dB");
    }
    // more freedom than four patches: at least as efficient as the 4-patch design of mode 2
    let four = design(&thesis_rig().frd, &opts(&thesis_rig(), 1)).unwrap();
    assert!(td.efficiency > 0.9 && td.efficiency >= four.targets[0].efficiency - 0.05);
    assert!(d.peak_changes[1].change_db < -15.0, "{:?}", d.peak_changes);
}

#[test]
fn several_targets_in_one_run_share_the_parameter_set() {
    let r = thesis_rig();
    let d = design(
        &r.frd,
        &DesignOptions {
            targets: vec![1, 2],
            ..opts(&r, 0)
        },
    )
    .unwrap();
    assert_eq!(d.params.channels.len(), 2);
    assert_eq!(d.params.channels[0].name, "mode2");
    d.params
        .validate(4, 4, 10_000.0, &Default::default(), None)
        .unwrap();
    assert!(d.peak_changes[1].change_db < -15.0 && d.peak_changes[2].change_db < -15.0);
    assert!(d.peak_changes[0].change_db.abs() < 1.0 && d.peak_changes[3].change_db.abs() < 1.0);
    assert!(d.static_loop_gain < 1.0);
}

#[test]
fn ppf_auto_on_mode_3_damps_15_db_and_leaves_the_others() {
    let r = thesis_rig();
    let d = design(&r.frd, &opts(&r, 2)).unwrap();
    let ch = &d.peak_changes;
    assert!(
        ch[2].change_db <= -15.0,
        "mode 3: {:.2} dB",
        ch[2].change_db
    );
    for k in [0, 1, 3] {
        assert!(
            ch[k].change_db.abs() < 1.0,
            "mode {}: {:.3} dB",
            k + 1,
            ch[k].change_db
        );
    }
    // the documented rule: κ = 0.5, ζ_f = √κ, ω_f = ω_3/√(1−κ)
    let p = &d.targets[0].ppf;
    assert!((d.targets[0].kappa - 0.5).abs() < 1e-12);
    assert!((p.zeta - 0.5f64.sqrt()).abs() < 1e-12);
    assert!((p.wf / (2.0 * PI * r.modes[2]) - 1.0 / 0.5f64.sqrt()).abs() < 1e-12);
    assert!(
        (d.static_loop_gain - 0.5).abs() < 0.05,
        "λ_max = {}",
        d.static_loop_gain
    );
    // reproducible run to run
    let again = design(&r.frd, &opts(&r, 2)).unwrap();
    assert_eq!(again.params, d.params);
}

#[test]
fn ppf_reference_coefficients_of_the_thesis() {
    // App. B: k·g / (s²/W² + 2η s/W + 1), W = 2π·149, g = 0.05, η = 0.10, k = 1/0.398, Tustin 10 kHz
    let (b, a) = tustin_second_order(0.05 / 0.398, 0.10, 2.0 * PI * 149.0, 10_000.0, false);
    let want_b = [2.7213e-4, 5.4425e-4, 2.7213e-4];
    for i in 0..3 {
        assert!((b[i] / want_b[i] - 1.0).abs() < 2e-4, "b[{i}] = {}", b[i]);
    }
    assert_eq!(a[0], 1.0);
    assert!(
        (a[1] + 1.97282545).abs() < 1e-8 && (a[2] - 0.98148996).abs() < 1e-8,
        "a = {a:?}"
    );
    // eq. 4.1 carries the minus sign; the LabVIEW arrays are reversed
    let ppf = Ppf {
        g: 0.05 / 0.398,
        zeta: 0.10,
        wf: 2.0 * PI * 149.0,
    };
    let (cb, ca) = ppf.c_of_z(10_000.0, false).unwrap();
    assert!((cb[0] + b[0]).abs() < 1e-15 && ca == a);
    let (ln, ld) = labview_order(&cb, &ca);
    assert_eq!(ln, [cb[2], cb[1], cb[0]]);
    assert_eq!(ld, [a[2], a[1], 1.0]);
    // the feedback law is −C: static gain +k·g, and matches C(s) at low frequency
    let k = ppf.feedback(10_000.0, false).unwrap();
    assert!((k.dc_gain() - 0.05 / 0.398).abs() < 1e-12);
    let s = Complex64::new(0.0, 2.0 * PI * 20.0);
    assert!((k.response(20.0, 10_000.0) + ppf.c_of_s(s)).norm() < 1e-3 * ppf.c_of_s(s).norm());
    // prewarping puts the discrete resonance exactly at ω_f
    let (pb, pa) = tustin_second_order(1.0, 0.10, 2.0 * PI * 1000.0, 10_000.0, true);
    let h = Biquad::new(pb, pa).response(1000.0, 10_000.0);
    assert!(
        (h.arg() + PI / 2.0).abs() < 1e-9,
        "−90° at ω_f with prewarping"
    );
    // invalid and unstable filters are refused
    assert!(Ppf { g: -1.0, ..ppf }.c_of_z(10_000.0, false).is_err());
    assert!(Ppf { zeta: 0.0, ..ppf }.c_of_z(10_000.0, false).is_err());
    assert!(
        Ppf {
            wf: 2.0 * PI * 6000.0,
            ..ppf
        }
        .c_of_z(10_000.0, false)
        .is_err()
    );
}

/// The closed loop as the runtime runs it: sample k measured, command applied from k + 1.
fn time_domain_closed_loop(
    sim: &mut Simulator,
    params: &modalrt::control::ParamSet,
    f: f64,
) -> f64 {
    sim.reset();
    let fs = 10_000.0;
    let mut filters: Vec<Biquad> = params.channels.iter().map(|c| c.biquad()).collect();
    let mut u = vec![0.0; 5];
    let mut y = vec![0.0; 5];
    let n = 250_000;
    let start = 230_000;
    let mut acc = Vec::with_capacity(n);
    for k in 0..n {
        u[4] = (2.0 * PI * f * k as f64 / fs).cos();
        sim.step(&u, &mut y);
        acc.push(y[4]);
        let mut cmd = [0.0; 4];
        for (c, bq) in params.channels.iter().zip(filters.iter_mut()) {
            let ym: f64 = c.ty.iter().zip(&y[..4]).map(|(t, v)| t * v).sum();
            let um = bq.process(ym);
            for a in 0..4 {
                cmd[a] += c.tu[a] * um;
            }
        }
        u[..4].copy_from_slice(&cmd);
    }
    // amplitude at f over whole periods
    let per = fs / f;
    let m = (((n - start) as f64 / per).floor() * per).round() as usize;
    let z: Complex64 = (start..start + m)
        .map(|k| acc[k] * Complex64::from_polar(1.0, -2.0 * PI * f * k as f64 / fs))
        .sum();
    20.0 * (z.norm() * 2.0 / m as f64).log10()
}

#[test]
fn prediction_matches_the_time_domain_closed_loop() {
    let mut r = thesis_rig();
    let d = design(&r.frd, &opts(&r, 2)).unwrap();
    let pred = d.prediction.as_ref().unwrap();
    // the same design from an identified (noisy, ADC) FRD predicts the same closed loop
    let cfg = BeamConfig::thesis_rig();
    let mut noisy_sim = Simulator::new(&r.model, &cfg.sim).unwrap();
    let id = identify::identify(
        &mut noisy_sim,
        &r.model,
        &[0, 1, 2, 3, 4],
        &SweepPlan::default(),
        &mut |_| {},
    )
    .unwrap();
    let d_id = design(&id.frd, &opts(&r, 2)).unwrap();
    let pred_id = d_id.prediction.as_ref().unwrap();
    for f in [r.modes[0], r.modes[1], 140.0, r.modes[2], 165.0, r.modes[3]] {
        let k = pred
            .freqs_hz
            .iter()
            .position(|x| (x - f).abs() < 0.026)
            .unwrap_or_else(|| r.frd.nearest(f));
        let fk = pred.freqs_hz[k];
        let predicted = 20.0 * pred.closed[k].norm().log10();
        let measured = time_domain_closed_loop(&mut r.sim, &d.params, fk);
        assert!(
            (predicted - measured).abs() < 0.05,
            "{fk} Hz: predicted {predicted:.3} dB, closed loop {measured:.3} dB"
        );
        // the identified-FRD design, run on the true rig, and its own prediction
        let kk = pred_id
            .freqs_hz
            .iter()
            .enumerate()
            .min_by(|a, b| (a.1 - fk).abs().total_cmp(&(b.1 - fk).abs()))
            .unwrap()
            .0;
        let fi = pred_id.freqs_hz[kk];
        let measured_id = time_domain_closed_loop(&mut r.sim, &d_id.params, fi);
        let predicted_id = 20.0 * pred_id.closed[kk].norm().log10();
        assert!(
            (predicted_id - measured_id).abs() < 0.5,
            "identified FRD at {fi} Hz: predicted {predicted_id:.3} dB, closed loop {measured_id:.3} dB"
        );
    }
    assert!(d_id.peak_changes[2].change_db < -15.0);
}

#[test]
fn design_errors_are_explicit() {
    let r = thesis_rig();
    let five = Some(vec![r.modes[0], r.modes[1], r.modes[2], r.modes[3], 477.0]);
    let cases: Vec<(DesignOptions, &str)> = vec![
        (
            DesignOptions {
                modes_hz: five,
                ..opts(&r, 2)
            },
            "at most 3 can be isolated",
        ),
        (
            DesignOptions {
                targets: vec![7],
                ..opts(&r, 2)
            },
            "mode 8 does not exist",
        ),
        (
            DesignOptions {
                targets: vec![],
                ..opts(&r, 2)
            },
            "no target",
        ),
        (
            DesignOptions {
                actuators: vec![0, 1, 2, 9],
                ..opts(&r, 2)
            },
            "actuator 10 does not exist",
        ),
        (
            DesignOptions {
                modes_hz: Some(vec![2000.0]),
                ..opts(&r, 0)
            },
            "outside the FRD's frequency range",
        ),
        (
            DesignOptions {
                ppf: PpfSpec::Manual {
                    gain: Gain::Kappa(1.5),
                    zeta: 0.2,
                    wf_hz: None,
                },
                ..opts(&r, 2)
            },
            "static loop gain",
        ),
        (
            DesignOptions {
                ppf: PpfSpec::Manual {
                    gain: Gain::Absolute(10.0),
                    zeta: 0.0,
                    wf_hz: None,
                },
                ..opts(&r, 2)
            },
            "must be in (0, ",
        ),
        (
            DesignOptions {
                ppf: PpfSpec::Auto { kappa: 1.0 },
                ..opts(&r, 2)
            },
            "κ = 1",
        ),
        (
            DesignOptions {
                ppf: PpfSpec::Manual {
                    gain: Gain::Absolute(1.0),
                    zeta: 0.2,
                    wf_hz: Some(5000.0),
                },
                ..opts(&r, 2)
            },
            "fs/2",
        ),
    ];
    for (o, want) in cases {
        let e = design(&r.frd, &o).unwrap_err();
        assert!(e.to_string().contains(want), "'{e}' should say '{want}'");
    }
    assert!(matches!(
        design(&r.frd, &DesignOptions { ppf: PpfSpec::Manual { gain: Gain::Kappa(1.5), zeta: 0.2, wf_hz: None }, ..opts(&r, 2) }),
        Err(DesignError::Unstable(l)) if l > 1.0
    ));
}
