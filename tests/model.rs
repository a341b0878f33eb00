//! Beam model physics: analytic cantilever, convergence, collocation, simulator vs G(jω).

mod common;

use common::{mag_phase_err, phasor};
use modalrt::model::eigen;
use modalrt::model::fem;
use modalrt::model::mesh::{Mesh, bare_section};
use modalrt::model::{BeamConfig, ModalModel, SimConfig, Simulator};
use num_complex::Complex64;
use std::f64::consts::PI;

const BETA_L: [f64; 5] = [
    1.875_104_068_7,
    4.694_091_132_9,
    7.854_757_438_2,
    10.995_540_734_9,
    14.137_168_391_0,
];

fn analytic_hz(cfg: &BeamConfig) -> Vec<f64> {
    let (ei, rho_a) = bare_section(cfg);
    let l = cfg.beam.length;
    BETA_L
        .iter()
        .map(|b| b * b / (2.0 * PI * l * l) * (ei / rho_a).sqrt())
        .collect()
}

fn uniform_with_elements(n: usize) -> BeamConfig {
    let mut cfg = BeamConfig::thesis_rig().uniform();
    cfg.mesh.elements = n;
    cfg
}

#[test]
fn uniform_beam_matches_analytic_cantilever_within_0p1_percent() {
    let cfg = uniform_with_elements(60);
    let model = ModalModel::from_config(&cfg).unwrap();
    let f = model.frequencies_hz();
    let a = analytic_hz(&cfg);
    // 435 × 30 × 2 mm aluminium: f1 ≈ 8.63 Hz
    assert!((a[0] - 8.63).abs() < 0.01, "analytic f1 = {}", a[0]);
    for i in 0..5 {
        let err = (f[i] / a[i] - 1.0).abs();
        assert!(
            err < 1e-3,
            "mode {}: FEM {} Hz vs analytic {} Hz ({:.4} %)",
            i + 1,
            f[i],
            a[i],
            100.0 * err
        );
    }
}

#[test]
fn mesh_convergence_is_monotone_from_above() {
    let a = analytic_hz(&uniform_with_elements(10));
    let mut prev = [f64::INFINITY; 5];
    for n in [4, 8, 16, 32, 64] {
        let f = ModalModel::from_config(&uniform_with_elements(n))
            .unwrap()
            .frequencies_hz();
        for i in 0..5 {
            let err = f[i] / a[i] - 1.0;
            // consistent-mass Hermite elements bound the frequencies from above
            assert!(
                err > -1e-7,
                "n = {n}, mode {}: below analytic ({err})",
                i + 1
            );
            assert!(
                err <= prev[i] + 1e-12,
                "n = {n}, mode {}: error grew {err} > {}",
                i + 1,
                prev[i]
            );
            prev[i] = err;
        }
    }
    assert!(prev[4] < 1e-4, "64 elements: mode 5 error {}", prev[4]);
}

#[test]
fn modes_are_mass_normalised_and_stiffness_orthogonal() {
    let cfg = BeamConfig::thesis_rig();
    let mesh = Mesh::build(&cfg);
    let asm = fem::assemble(
        &mesh,
        &[(
            mesh.node_at(cfg.accelerometer.position),
            cfg.accelerometer.mass,
        )],
    );
    let modes = eigen::solve(&asm.k, &asm.m, 8).unwrap();
    let mm = modes.shapes.transpose() * &asm.m * &modes.shapes;
    let kk = modes.shapes.transpose() * &asm.k * &modes.shapes;
    for i in 0..8 {
        for j in 0..8 {
            let want_m = if i == j { 1.0 } else { 0.0 };
            assert!(
                (mm[(i, j)] - want_m).abs() < 1e-9,
                "ΦᵀMΦ[{i},{j}] = {}",
                mm[(i, j)]
            );
            let want_k = if i == j { modes.omega[i].powi(2) } else { 0.0 };
            assert!(
                (kk[(i, j)] - want_k).abs() < 1e-7 * modes.omega[7].powi(2),
                "ΦᵀKΦ[{i},{j}]"
            );
        }
    }
}

#[test]
fn thesis_rig_first_five_modes_within_3_percent() {
    let model = ModalModel::from_config(&BeamConfig::thesis_rig()).unwrap();
    let f = model.frequencies_hz();
    assert!(model.n_modes() >= 8, "keeps modes above the isolable four");
    for (i, want) in [8.68, 53.2, 149.0, 296.0, 485.0].iter().enumerate() {
        let err = (f[i] / want - 1.0).abs();
        assert!(
            err < 0.03,
            "mode {}: {} Hz vs thesis {} Hz",
            i + 1,
            f[i],
            want
        );
    }
}

#[test]
fn patches_are_collocated_symmetric_and_positive() {
    let model = ModalModel::from_config(&BeamConfig::thesis_rig()).unwrap();
    let np = 4;
    for f in [0.0, 30.0, 149.0, 700.0] {
        let g = model.transfer(f);
        for i in 0..np {
            for j in 0..np {
                let d = (g[(i, j)] - g[(j, i)]).norm();
                assert!(
                    d <= 1e-12 * g[(i, i)].norm(),
                    "G({f})[{i},{j}] not symmetric"
                );
            }
        }
    }
    let g0 = model.dc_gain();
    for i in 0..np {
        assert!(g0[(i, i)] > 0.0, "collocated DC gain {i} must be positive");
    }
    // the collocated pair's sensor row equals the actuator column times sensor/amplifier gain
    let cfg = BeamConfig::thesis_rig();
    let ratio = cfg.piezo.sensor_gain / cfg.piezo.amplifier_gain;
    for p in 0..np {
        for m in 0..model.n_modes() {
            let (c, b) = (model.c_pos[(p, m)], model.b[(m, p)]);
            assert!(
                (c - ratio * b).abs() <= 1e-9 * c.abs().max(1e-30),
                "patch {p} mode {m}"
            );
        }
    }
    // the accelerometer reads acceleration: no static gain
    assert!(g0.row(np).iter().all(|v| *v == 0.0));
}

#[test]
fn simulator_steady_sine_matches_g_of_jw() {
    let cfg = BeamConfig::thesis_rig();
    let model = ModalModel::from_config(&cfg).unwrap();
    let fs = 10_000.0;
    let t = 1.0 / fs;
    for &(f, input) in &[
        (5.0, 0usize),
        (20.0, 4),
        (50.0, 1),
        (125.0, 2),
        (250.0, 3),
        (400.0, 4),
        (500.0, 0),
    ] {
        let mut sim = Simulator::new(&model, &SimConfig::ideal(fs)).unwrap();
        let n = 200_000; // 20 s: mode-1 transients decay by e^-20
        let start = 180_000;
        let mut u = vec![0.0; model.n_inputs()];
        let mut y = vec![0.0; model.n_outputs()];
        let mut ys: Vec<Vec<f64>> = (0..model.n_outputs())
            .map(|_| Vec::with_capacity(n))
            .collect();
        for k in 0..n {
            u[input] = (2.0 * PI * f * k as f64 * t).cos();
            sim.step(&u, &mut y);
            for (o, v) in ys.iter_mut().zip(&y) {
                o.push(*v);
            }
        }
        let g = model.transfer(f);
        let hd = sim.frequency_response(f);
        let w = 2.0 * PI * f;
        let s = Complex64::new(0.0, w);
        let zoh = (Complex64::new(1.0, 0.0) - (-s * t).exp()) / (s * t);
        for o in 0..model.n_outputs() {
            let meas = phasor(&ys[o], start, f, fs);
            // the exact discrete response, to numerical precision
            let (m, p) = mag_phase_err(meas, hd[(o, input)]);
            assert!(m < 1e-4 && p < 1e-2, "f {f} out {o}: vs discrete {m} {p}°");
            if o < 4 {
                // the continuous G(jω) with the hold's e^{-jωT/2} sinc(ωT/2)
                let (m, p) = mag_phase_err(meas, g[(o, input)] * zoh);
                assert!(
                    m < 5e-3 && p < 0.5,
                    "f {f} out {o}: vs G(jω)·ZOH {:.4} % {p:.3}°",
                    100.0 * m
                );
                if f <= 20.0 {
                    let (m, p) = mag_phase_err(meas, g[(o, input)]);
                    assert!(
                        m < 5e-3 && p < 0.5,
                        "f {f} out {o}: vs G(jω) {:.4} % {p:.3}°",
                        100.0 * m
                    );
                }
            }
        }
    }
}

#[test]
fn step_response_settles_to_dc_gain() {
    let cfg = BeamConfig::thesis_rig();
    let model = ModalModel::from_config(&cfg).unwrap();
    let mut sim = Simulator::new(&model, &SimConfig::ideal(10_000.0)).unwrap();
    let mut u = vec![0.0; model.n_inputs()];
    u[1] = 1.0;
    let mut y = vec![0.0; model.n_outputs()];
    for _ in 0..300_000 {
        sim.step(&u, &mut y);
    }
    let g0 = model.dc_gain();
    for o in 0..4 {
        let rel = (y[o] / g0[(o, 1)] - 1.0).abs();
        assert!(rel < 1e-6, "sensor {o}: {} vs G(0) {}", y[o], g0[(o, 1)]);
    }
    assert!(
        y[4].abs() < 1e-6 * g0[(1, 1)].abs().max(1.0),
        "acceleration after settling: {}",
        y[4]
    );
}

fn run(sim: &mut Simulator, n: usize) -> Vec<f64> {
    let mut u = vec![0.0; sim.n_inputs()];
    let mut y = vec![0.0; sim.n_outputs()];
    let mut out = Vec::new();
    for k in 0..n {
        u[0] = (k as f64 * 0.01).sin();
        u[4] = if k % 1000 < 10 { 1.0 } else { 0.0 };
        sim.step(&u, &mut y);
        out.extend_from_slice(&y);
    }
    out
}

#[test]
fn same_seed_gives_bit_identical_output() {
    let cfg = BeamConfig::thesis_rig();
    assert!(cfg.sim.sensor_noise_std > 0.0 && cfg.sim.adc_bits > 0);
    let a = run(&mut Simulator::from_config(&cfg).unwrap(), 5000);
    let b = run(&mut Simulator::from_config(&cfg).unwrap(), 5000);
    assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()));
    let mut other = cfg.clone();
    other.sim.seed += 1;
    let c = run(&mut Simulator::from_config(&other).unwrap(), 5000);
    assert!(a.iter().zip(&c).filter(|(x, y)| x != y).count() > 1000);
    // reset replays the same noise
    let mut s = Simulator::from_config(&cfg).unwrap();
    let _ = run(&mut s, 123);
    s.reset();
    assert_eq!(run(&mut s, 5000), a);
    // … and a reseed is the other seed's run: the next sample's noise, drawn ahead by
    // `advance` (off io's real-time path), is drawn again from the new stream
    s.reset();
    let (zeros, mut y) = (vec![0.0; s.n_inputs()], vec![0.0; s.n_outputs()]);
    s.measure(&zeros, &mut y); // from rest with no input the state stays at rest …
    s.advance(); // … and the old stream's draws for the next sample are made
    s.reseed(other.sim.seed);
    assert_eq!(run(&mut s, 5000), c);
}

#[test]
fn output_delay_shifts_by_exact_samples() {
    let model = ModalModel::from_config(&BeamConfig::thesis_rig()).unwrap();
    let mut c0 = SimConfig::ideal(10_000.0);
    let a = run(&mut Simulator::new(&model, &c0).unwrap(), 3000);
    c0.delay_samples = 3;
    let b = run(&mut Simulator::new(&model, &c0).unwrap(), 3000);
    let ny = model.n_outputs();
    assert!(b[..3 * ny].iter().all(|v| *v == 0.0));
    assert_eq!(&b[3 * ny..], &a[..a.len() - 3 * ny]);
}

#[test]
fn adc_quantises_and_clips() {
    let model = ModalModel::from_config(&BeamConfig::thesis_rig()).unwrap();
    let mut c = SimConfig::ideal(10_000.0);
    c.adc_bits = 8;
    c.adc_range = 0.05;
    let lsb = 2.0 * 0.05 / 256.0;
    let mut sim = Simulator::new(&model, &c).unwrap();
    let y = run(&mut sim, 20_000);
    assert!(sim.clipped() > 0, "clipping is counted");
    assert!(
        y.iter()
            .all(|v| ((v / lsb) - (v / lsb).round()).abs() < 1e-9)
    );
    assert!(y.iter().all(|v| *v >= -0.05 && *v <= 0.05 - lsb + 1e-15));
    assert!(y.iter().any(|v| *v == -0.05), "drive large enough to clip");
}

#[test]
fn bad_configs_are_clear_errors() {
    let base = modalrt::model::config::DEFAULT_BEAM_TOML;
    let cases = [
        (
            base.replace("length = 0.435", "length = -1.0"),
            "beam.length",
        ),
        (
            base.replace("elements = 60", "elements = 60\nbogus = 3"),
            "unknown field",
        ),
        (
            base.replace("start = 0.310", "start = 0.420"),
            "past the tip",
        ),
        (base.replace("start = 0.110", "start = 0.030"), "overlap"),
        (
            base.replace("default_damping = 0.005", "default_damping = 1.5"),
            "damping",
        ),
        (
            base.replace("rate_hz = 10000.0", "rate_hz = 0.0"),
            "rate_hz",
        ),
        (base.replace("[beam]", "[beam"), "configs/x.toml"),
        // a huge value is named as written, not as 309 digits
        (
            base.replace("youngs_modulus = 69e9", "youngs_modulus = -1e308"),
            "got -1e308",
        ),
    ];
    for (text, want) in cases {
        let e = BeamConfig::from_toml_str(&text, "configs/x.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains(want), "error '{e}' should mention '{want}'");
    }
    let e = BeamConfig::load(Some(std::path::Path::new("/nonexistent/beam.toml"))).unwrap_err();
    assert!(e.to_string().contains("/nonexistent/beam.toml"));
}
