//! Free-decay time constants per mode from a recorded run, and the designs the decay tests
//! run (shared by the runtime and cRIO-link tests).

use modalrt::control::params::ParamSet;
use modalrt::design::{DesignOptions, design};
use modalrt::frf::{Frd, frd::grid, timedata};
use modalrt::model::config::DEFAULT_BEAM_TOML;
use modalrt::model::{BeamConfig, ModalModel, SimConfig, Simulator};
use std::path::Path;

/// The built-in beam without sensor noise or ADC, as TOML.
pub fn noise_free_beam_toml() -> String {
    DEFAULT_BEAM_TOML
        .replace("sensor_noise_std = 0.0005", "sensor_noise_std = 0.0")
        .replace("acc_noise_std = 0.0005", "acc_noise_std = 0.0")
        .replace("adc_bits = 16", "adc_bits = 0")
}

/// The built-in beam without sensor noise or ADC.
pub fn noise_free_beam() -> BeamConfig {
    BeamConfig::from_toml_str(&noise_free_beam_toml(), "beam").unwrap()
}

/// Designs target `t` (0-based) on the model's exact discrete FRD; returns (params, T_y per mode).
pub fn designed(targets: &[usize], version: u64) -> (ParamSet, Vec<Vec<f64>>) {
    let model = ModalModel::from_config(&noise_free_beam()).unwrap();
    let sim = Simulator::new(&model, &SimConfig::ideal(10_000.0)).unwrap();
    let frd = Frd::from_simulator(&sim, &model, grid(1.0, 1000.0, 0.05)).unwrap();
    let modes = model.frequencies_hz()[..4].to_vec();
    let o = |t: Vec<usize>| DesignOptions {
        modes_hz: Some(modes.clone()),
        targets: t,
        perf: Some((4, 4)),
        version,
        ..Default::default()
    };
    let d = design(&frd, &o(targets.to_vec())).unwrap();
    let ty = (0..4)
        .map(|k| design(&frd, &o(vec![k])).unwrap().targets[0].ty.clone())
        .collect();
    (d.params, ty)
}

/// Time constant of a decaying signal by backward energy integration: the time the remaining
/// energy ∫_t^∞ y² takes to fall by e⁻² (one τ for a pure exponential).
pub fn decay_tau(y: &[f64], start: usize, fs: f64) -> f64 {
    let mut e = vec![0.0; y.len() + 1];
    for k in (0..y.len()).rev() {
        e[k] = e[k + 1] + y[k] * y[k];
    }
    let target = e[start] * (-2.0f64).exp();
    let k = (start..y.len())
        .find(|&k| e[k] <= target)
        .expect("decays within the record");
    (k - start) as f64 / fs
}

/// Band-pass (constant skirt, Q = 2) around f so that spillover modes do not bias the decay.
pub fn bandpass(y: &[f64], f: f64, fs: f64) -> Vec<f64> {
    let w = 2.0 * std::f64::consts::PI * f / fs;
    let alpha = w.sin() / (2.0 * 2.0);
    let a0 = 1.0 + alpha;
    let mut bq = modalrt::control::Biquad::new(
        [alpha / a0, 0.0, -alpha / a0],
        [1.0, -2.0 * w.cos() / a0, (1.0 - alpha) / a0],
    );
    y.iter().map(|v| bq.process(*v)).collect()
}

pub fn mode_taus(record: &Path, ty: &[Vec<f64>], freqs: &[f64]) -> Vec<f64> {
    let td = timedata::read(record).unwrap();
    let sensors: Vec<&[f64]> = (1..=4)
        .map(|s| td.column(&format!("sensor{s}")).unwrap())
        .collect();
    let stack = td.column("stack").unwrap();
    let imp_end = stack.iter().rposition(|v| *v != 0.0).unwrap() + 1;
    (0..4)
        .map(|k| {
            let ym: Vec<f64> = (0..td.len())
                .map(|n| (0..4).map(|s| ty[k][s] * sensors[s][n]).sum())
                .collect();
            let bp = bandpass(&ym, freqs[k], 10_000.0);
            let start = imp_end + (3.0 * 10_000.0 / freqs[k]) as usize;
            decay_tau(&bp, start, 10_000.0)
        })
        .collect()
}
