//! Positive position feedback (thesis eq. 4.1): C(s) = −g ω_f² / (s² + 2ζ_f ω_f s + ω_f²),
//! its tuning from the blended FRD, Tustin discretisation and the thesis's LabVIEW ordering.
//!
//! Sign convention. modalrt makes the blended plant's static gain positive (see
//! [`super::blend`]) and the loop applies the biquad as the feedback law u = K(z)·y. PPF is
//! positive feedback on such a plant, so K(s) = −C(s) = +g ω_f²/(…): the parameter file holds
//! K(z). `modalrt ppf` prints C(z) itself (negative gain), as eq. 4.1 writes it. The thesis's
//! LabVIEW arrays are C(z) reversed: `[b₂, b₁, b₀]`, `[a₂, a₁, 1]` ("one − in the system, no −
//! in the feedback, one − in the PPF").

use crate::control::Biquad;
use num_complex::Complex64;
use serde::Serialize;
use std::f64::consts::PI;

/// PPF parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Ppf {
    /// Gain g (the static gain of −C, modal actuator V per modal sensor V).
    pub g: f64,
    /// Damping ratio ζ_f.
    pub zeta: f64,
    /// Corner frequency ω_f [rad/s].
    pub wf: f64,
}

/// Why a PPF cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PpfError {
    /// A parameter is out of range.
    #[error("invalid PPF: {0}")]
    Invalid(String),
    /// The discrete filter would be unstable (e.g. ω_f at or above Nyquist).
    #[error("the discretised PPF is unstable (poles on or outside the unit circle)")]
    Unstable,
}

/// k·ω²/(s² + 2ζωs + ω²) by Tustin at `fs` (prewarped at ω when asked), normalised a₀ = 1.
pub fn tustin_second_order(
    k: f64,
    zeta: f64,
    w: f64,
    fs: f64,
    prewarp: bool,
) -> ([f64; 3], [f64; 3]) {
    let c = if prewarp {
        w / (w / (2.0 * fs)).tan()
    } else {
        2.0 * fs
    };
    let (c2, w2) = (c * c, w * w);
    let a0 = c2 + 2.0 * zeta * w * c + w2;
    let a1 = 2.0 * (w2 - c2);
    let a2 = c2 - 2.0 * zeta * w * c + w2;
    let n = k * w2 / a0;
    ([n, 2.0 * n, n], [1.0, a1 / a0, a2 / a0])
}

/// Coefficients in the thesis's LabVIEW ordering (reversed arrays).
pub fn labview_order(b: &[f64; 3], a: &[f64; 3]) -> ([f64; 3], [f64; 3]) {
    ([b[2], b[1], b[0]], [a[2], a[1], a[0]])
}

/// Largest PPF gain g accepted (a modal DC gain of 1e-9 V/V would need ~1e9; beyond it the
/// closed-loop eigenvalues leave the range f64 represents well).
pub const MAX_GAIN: f64 = 1e9;
/// Largest filter damping ζ_f accepted.
pub const MAX_ZETA: f64 = 100.0;

/// A number as a reader wants it in a message: scientific when very large or small.
fn short(x: f64) -> String {
    if x != 0.0 && x.is_finite() && !(1e-4..1e6).contains(&x.abs()) {
        format!("{x:e}")
    } else {
        format!("{x}")
    }
}

impl Ppf {
    /// Checks 0 < g ≤ [`MAX_GAIN`], 0 < ζ_f ≤ [`MAX_ZETA`], 0 < ω_f < π·fs.
    pub fn validate(&self, fs: f64) -> Result<(), PpfError> {
        if !(self.g.is_finite() && self.g > 0.0 && self.g <= MAX_GAIN) {
            return Err(PpfError::Invalid(format!(
                "g = {} must be in (0, {MAX_GAIN:e}]",
                short(self.g)
            )));
        }
        if !(self.zeta.is_finite() && self.zeta > 0.0 && self.zeta <= MAX_ZETA) {
            return Err(PpfError::Invalid(format!(
                "ζ_f = {} must be in (0, {MAX_ZETA}]",
                short(self.zeta)
            )));
        }
        if !(self.wf.is_finite() && self.wf > 0.0 && self.wf < PI * fs) {
            return Err(PpfError::Invalid(format!(
                "ω_f = {:.1} Hz must be in (0, fs/2 = {} Hz)",
                self.wf / (2.0 * PI),
                fs / 2.0
            )));
        }
        Ok(())
    }

    /// C(s) of eq. 4.1 at s.
    pub fn c_of_s(&self, s: Complex64) -> Complex64 {
        let w2 = self.wf * self.wf;
        -self.g * w2 / (s * s + 2.0 * self.zeta * self.wf * s + w2)
    }

    /// C(z) by Tustin: (b, a) with a₀ = 1 (negative gain, as eq. 4.1).
    pub fn c_of_z(&self, fs: f64, prewarp: bool) -> Result<([f64; 3], [f64; 3]), PpfError> {
        self.validate(fs)?;
        let (b, a) = tustin_second_order(-self.g, self.zeta, self.wf, fs, prewarp);
        if !Biquad::new(b, a).is_stable() {
            return Err(PpfError::Unstable);
        }
        Ok((b, a))
    }

    /// The feedback law K(z) = −C(z) for u = K y on a positive-gain blended plant.
    pub fn feedback(&self, fs: f64, prewarp: bool) -> Result<Biquad, PpfError> {
        let (b, a) = self.c_of_z(fs, prewarp)?;
        Ok(Biquad::new([-b[0], -b[1], -b[2]], a))
    }

    /// The tuning rule for a single mode at ω_i with static loop gain κ = g·G_m(0):
    /// ζ_f = √κ, ω_f = ω_i/√(1 − κ), g = κ / G_m(0). Needs 0 < κ < 1 and G_m(0) > 0.
    pub fn tune(kappa: f64, w_target: f64, blended_dc_gain: f64) -> Result<Ppf, PpfError> {
        if !(kappa > 0.0 && kappa < 1.0) {
            return Err(PpfError::Invalid(format!("κ = {kappa} must be in (0, 1)")));
        }
        if !(blended_dc_gain.is_finite() && blended_dc_gain > 0.0) {
            return Err(PpfError::Invalid(format!(
                "the blended static gain {blended_dc_gain} must be positive to tune a PPF"
            )));
        }
        Ok(Ppf {
            g: kappa / blended_dc_gain,
            zeta: kappa.sqrt(),
            wf: w_target / (1.0 - kappa).sqrt(),
        })
    }
}
