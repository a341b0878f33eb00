//! Second-order IIR section in transposed direct form II, f64.
//!
//! y[k] = b₀x[k] + s₁;  s₁ ← b₁x[k] − a₁y[k] + s₂;  s₂ ← b₂x[k] − a₂y[k]   (a₀ = 1)

use num_complex::Complex64;
use serde::{Deserialize, Serialize};

/// A biquad with its state. `Copy`, no allocation: fit for the 10 kHz cycle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Biquad {
    /// Numerator b₀, b₁, b₂.
    pub b: [f64; 3],
    /// Denominator 1, a₁, a₂ (a₀ is always 1).
    pub a: [f64; 3],
    #[serde(skip)]
    s: [f64; 2],
}

impl Biquad {
    /// The zero filter (b = 0, a = [1, 0, 0]).
    pub const ZERO: Biquad = Biquad {
        b: [0.0; 3],
        a: [1.0, 0.0, 0.0],
        s: [0.0; 2],
    };

    /// A section from coefficients normalised so a₀ = 1 (a₀ is not checked here; see
    /// [`Biquad::is_stable`] and [`crate::control::ParamSet::validate`]).
    pub fn new(b: [f64; 3], a: [f64; 3]) -> Self {
        Biquad { b, a, s: [0.0; 2] }
    }

    /// One sample.
    #[inline(always)]
    pub fn process(&mut self, x: f64) -> f64 {
        let y = self.b[0] * x + self.s[0];
        self.s[0] = self.b[1] * x - self.a[1] * y + self.s[1];
        self.s[1] = self.b[2] * x - self.a[2] * y;
        y
    }

    /// Clears the state.
    pub fn reset(&mut self) {
        self.s = [0.0; 2];
    }

    /// The internal state (s₁, s₂).
    pub fn state(&self) -> [f64; 2] {
        self.s
    }

    /// Sets the internal state, e.g. to carry it over into new coefficients.
    pub fn set_state(&mut self, s: [f64; 2]) {
        self.s = s;
    }

    /// Both poles strictly inside the unit circle (Jury test for z² + a₁z + a₂).
    pub fn is_stable(&self) -> bool {
        let (a1, a2) = (self.a[1], self.a[2]);
        a2.abs() < 1.0 && a1.abs() < 1.0 + a2
    }

    /// Static gain B(1)/A(1).
    pub fn dc_gain(&self) -> f64 {
        self.b.iter().sum::<f64>() / self.a.iter().sum::<f64>()
    }

    /// Frequency response at `f_hz` for sample rate `fs`.
    pub fn response(&self, f_hz: f64, fs: f64) -> Complex64 {
        let zi = Complex64::from_polar(1.0, -2.0 * std::f64::consts::PI * f_hz / fs);
        let num = self.b[0] + zi * (self.b[1] + zi * self.b[2]);
        let den = self.a[0] + zi * (self.a[1] + zi * self.a[2]);
        num / den
    }
}
