//! Helpers shared by the integration tests.
#![allow(dead_code)]

use num_complex::Complex64;

/// Steady-state complex amplitude of `y` at frequency `f` (Hz), by least squares over the
/// samples `y[start..]` (times k/fs): y ≈ Re(A e^{j2πf t}).
pub fn phasor(y: &[f64], start: usize, f: f64, fs: f64) -> Complex64 {
    // integer number of periods for an unbiased single-bin DFT
    let per = fs / f;
    let n_per = ((y.len() - start) as f64 / per).floor();
    let n = (n_per * per).round() as usize;
    let mut acc = Complex64::new(0.0, 0.0);
    for k in start..start + n {
        let t = k as f64 / fs;
        acc += y[k] * Complex64::from_polar(1.0, -2.0 * std::f64::consts::PI * f * t);
    }
    acc * (2.0 / n as f64)
}

/// Relative magnitude error and phase error in degrees of `a` against `b`.
pub fn mag_phase_err(a: Complex64, b: Complex64) -> (f64, f64) {
    let mag = (a.norm() / b.norm() - 1.0).abs();
    let ph = (a / b).arg().to_degrees().abs();
    (mag, ph)
}
