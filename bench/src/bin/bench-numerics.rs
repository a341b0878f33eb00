//! Numerics benchmarks: simulator step, H1 estimation, FEM + eigen-solve.
//!
//! `cargo run --release -p modalrt-bench --bin bench-numerics [-- --json]`

use modalrt::frf::estimate::{self, Signal, WelchOptions};
use modalrt::frf::excite::band_limited_random;
use modalrt::model::{BeamConfig, ModalModel, Simulator};
use modalrt_bench::{Timing, machine, time};
use serde_json::json;
use std::hint::black_box;

fn sim_step(modes: usize, noisy: bool) -> Timing {
    let mut cfg = BeamConfig::thesis_rig();
    cfg.modes.count = modes;
    if !noisy {
        cfg.sim.sensor_noise_std = 0.0;
        cfg.sim.acc_noise_std = 0.0;
        cfg.sim.adc_bits = 0;
    }
    let mut sim = Simulator::from_config(&cfg).expect("rig");
    let mut u = [0.0; 5];
    let mut y = [0.0; 5];
    let n = 1_000_000u64;
    time(7, n, || {
        for k in 0..n {
            u[0] = if k & 1024 == 0 { 0.1 } else { -0.1 };
            sim.step(black_box(&u), &mut y);
        }
        black_box(&y);
    })
}

fn h1_5x5() -> Timing {
    let fs = 10_000.0;
    let n = 600_000;
    let inputs: Vec<Vec<f64>> = (0..5)
        .map(|s| band_limited_random(1.0, 1000.0, n, fs, 1.0, s))
        .collect();
    let cfg = BeamConfig::thesis_rig();
    let model = ModalModel::from_config(&cfg).expect("rig");
    let mut sim = Simulator::new(&model, &cfg.sim).expect("sim");
    let mut outputs: Vec<Vec<f64>> = (0..5).map(|_| Vec::with_capacity(n)).collect();
    let mut u = [0.0; 5];
    let mut y = [0.0; 5];
    for k in 0..n {
        for j in 0..5 {
            u[j] = inputs[j][k];
        }
        sim.step(&u, &mut y);
        for o in 0..5 {
            outputs[o].push(y[o]);
        }
    }
    let ins: Vec<Signal<'_>> = inputs
        .iter()
        .zip(&model.inputs)
        .map(|(d, c)| Signal {
            channel: c,
            data: d,
        })
        .collect();
    let outs: Vec<Signal<'_>> = outputs
        .iter()
        .zip(&model.outputs)
        .map(|(d, c)| Signal {
            channel: c,
            data: d,
        })
        .collect();
    let opts = WelchOptions::default();
    time(5, 1, || {
        black_box(estimate::h1(fs, &ins, &outs, &opts, (1.0, 1000.0)).expect("h1"));
    })
}

fn fem_eigen(elements: usize) -> Timing {
    let mut cfg = BeamConfig::thesis_rig();
    cfg.mesh.elements = elements;
    time(9, 1, || {
        black_box(ModalModel::from_config(&cfg).expect("rig"));
    })
}

/// The kernel's cycle; with `state`, also what the loop does for the replay each cycle (the
/// state taken before the step, stored into the command).
fn kernel_4x4_four_channels(state: bool) -> Timing {
    use modalrt::control::params::{ModalChannel, PARAMS_FORMAT, ParamSet};
    use modalrt::control::{Kernel, Prepared};
    let ch = |i: usize| ModalChannel {
        name: format!("mode{i}"),
        target_hz: 50.0 * i as f64,
        tu: vec![0.5, -0.5, 0.5, 0.5],
        ty: vec![0.5, 0.5, -0.5, 0.5],
        b: [0.0888, 0.1776, 0.0888],
        a: [1.0, -1.812, 0.828],
    };
    let p = ParamSet {
        format: PARAMS_FORMAT,
        version: 1,
        rate_hz: 10_000.0,
        n_actuators: 4,
        n_sensors: 4,
        actuators: vec![],
        sensors: vec![],
        actuator_limit_v: 10.0,
        channels: (1..=4).map(ch).collect(),
        report: None,
    };
    let prep =
        Prepared::from_params(&p, 4, 4, 10_000.0, &Default::default(), None, 0).expect("valid set");
    let mut k = Kernel::new(prep, 0);
    k.set_enabled(true);
    let (mut y, mut u, mut my, mut mu) = ([0.0; 8], [0.0; 8], [0.0; 8], [0.0; 8]);
    let mut cmd = modalrt::ipc::Command::zeroed();
    let n = 1_000_000u64;
    time(7, n, || {
        for i in 0..n {
            y[0] = if i & 64 == 0 { 0.01 } else { -0.01 };
            let from = state.then(|| k.state());
            k.step(black_box(&y), &[0.0; 8], &mut u, &mut my, &mut mu);
            if let Some(s) = from {
                cmd.set_kernel_state(&s);
                black_box(&cmd);
            }
        }
        black_box(&u);
    })
}

fn main() {
    let json_out = std::env::args().any(|a| a == "--json");
    let r = json!({
        "machine": machine::describe(),
        "sim_step_8_modes_ideal": sim_step(8, false),
        "sim_step_8_modes_noise_adc": sim_step(8, true),
        "sim_step_20_modes_ideal": sim_step(20, false),
        "sim_step_20_modes_noise_adc": sim_step(20, true),
        "h1_5x5_60s_10khz": h1_5x5(),
        "fem_eigen_100_elements": fem_eigen(100),
        "kernel_4_channels_4x4": kernel_4x4_four_channels(false),
        "kernel_4x4_with_replay_state": kernel_4x4_four_channels(true),
    });
    if json_out {
        println!("{}", serde_json::to_string_pretty(&r).expect("json"));
        return;
    }
    println!("machine: {}", r["machine"]);
    for (k, goal) in [
        ("sim_step_8_modes_ideal", "≤ 200 ns/step"),
        ("sim_step_8_modes_noise_adc", "≤ 200 ns/step"),
        ("sim_step_20_modes_ideal", "-"),
        ("sim_step_20_modes_noise_adc", "-"),
        ("h1_5x5_60s_10khz", "≤ 1 s"),
        ("fem_eigen_100_elements", "≤ 50 ms"),
        ("kernel_4_channels_4x4", "≤ 100 ns/cycle"),
        ("kernel_4x4_with_replay_state", "≤ 100 ns/cycle"),
    ] {
        let t = &r[k];
        let med = t["median_ns"].as_f64().unwrap_or(0.0);
        let shown = if med > 1e6 {
            format!("{:.2} ms", med / 1e6)
        } else {
            format!("{med:.1} ns")
        };
        println!(
            "{k:<30} median {shown:>12}  (min {:.1} ns, goal {goal})",
            t["min_ns"].as_f64().unwrap_or(0.0)
        );
    }
}
