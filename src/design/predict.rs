//! Closed-loop prediction from data: P_cl = G_zw + G_zu K (I − G_yu K)⁻¹ G_yw on the FRD grid,
//! with K(e^{jωT}) = Σᵢ T_u,i Kᵢ(e^{jωT}) e^{−jωT·d} T_y,iᵀ the blended, discretised loop
//! (positive-feedback convention u = K y, d samples of loop delay; the runtime has d = 1).

use super::blend::blended;
use crate::control::Biquad;
use crate::frf::Frd;
use nalgebra::{DMatrix, DVector};
use num_complex::Complex64;
use serde::Serialize;

/// The modal controller as the loop runs it.
#[derive(Debug, Clone)]
pub struct ModalLoop {
    /// (T_u, T_y, K(z)) per modal channel.
    pub channels: Vec<(DVector<f64>, DVector<f64>, Biquad)>,
    /// Loop rate [Hz].
    pub fs: f64,
    /// Samples between a measurement and the command that answers it taking effect.
    pub delay_samples: u32,
}

impl ModalLoop {
    /// The loop a parameter set runs, `delay_samples` of loop delay.
    pub fn from_params(set: &crate::control::params::ParamSet, delay_samples: u32) -> Self {
        ModalLoop {
            channels: set
                .channels
                .iter()
                .map(|c| {
                    (
                        DVector::from_vec(c.tu.clone()),
                        DVector::from_vec(c.ty.clone()),
                        c.biquad(),
                    )
                })
                .collect(),
            fs: set.rate_hz,
            delay_samples,
        }
    }

    /// K at `f_hz`, n_u × n_y.
    pub fn k_at(&self, f_hz: f64, nu: usize, ny: usize) -> DMatrix<Complex64> {
        let delay = Complex64::from_polar(
            1.0,
            -2.0 * std::f64::consts::PI * f_hz * self.delay_samples as f64 / self.fs,
        );
        let mut k = DMatrix::from_element(nu, ny, Complex64::new(0.0, 0.0));
        for (tu, ty, bq) in &self.channels {
            let c = bq.response(f_hz, self.fs) * delay;
            for a in 0..nu {
                for s in 0..ny {
                    k[(a, s)] += c * tu[a] * ty[s];
                }
            }
        }
        k
    }
}

/// The four blocks of the plant FRD around the loop (same frequency grid).
#[derive(Debug, Clone)]
pub struct LoopPlant {
    /// Actuators → sensors.
    pub g_yu: Frd,
    /// Disturbance → sensors (n_y × 1).
    pub g_yw: Frd,
    /// Actuators → performance (1 × n_u).
    pub g_zu: Frd,
    /// Disturbance → performance (1 × 1).
    pub g_zw: Frd,
}

/// Open and predicted closed performance channel on the FRD grid.
#[derive(Debug, Clone)]
pub struct Prediction {
    /// Frequencies [Hz].
    pub freqs_hz: Vec<f64>,
    /// G_zw.
    pub open: Vec<Complex64>,
    /// P_cl.
    pub closed: Vec<Complex64>,
    /// Smallest |det(I − G_yu K)| over the grid (near 0: close to instability).
    pub min_return_difference: f64,
}

/// P_cl on every grid point.
pub fn closed_loop(plant: &LoopPlant, lp: &ModalLoop) -> Prediction {
    let (ny, nu) = (plant.g_yu.ny(), plant.g_yu.nu());
    let mut closed = Vec::with_capacity(plant.g_yu.len());
    let mut open = Vec::with_capacity(plant.g_yu.len());
    let mut min_rd = f64::INFINITY;
    for (k, &f) in plant.g_yu.freqs_hz().iter().enumerate() {
        let kk = lp.k_at(f, nu, ny);
        let gyu = plant.g_yu.at(k);
        let gyw = plant.g_yw.at(k);
        let gzu = plant.g_zu.at(k);
        let gzw = plant.g_zw.get(k, 0, 0);
        let m = DMatrix::<Complex64>::identity(ny, ny) - &gyu * &kk;
        // one LU gives both the return difference and the solve
        let lu = m.lu();
        min_rd = min_rd.min(lu.determinant().norm());
        let x = lu
            .solve(&gyw)
            .unwrap_or_else(|| DMatrix::from_element(ny, 1, Complex64::new(f64::NAN, 0.0)));
        let p = gzw + (gzu * &kk * x)[(0, 0)];
        closed.push(p);
        open.push(gzw);
    }
    Prediction {
        freqs_hz: plant.g_yu.freqs_hz().to_vec(),
        open,
        closed,
        min_return_difference: min_rd,
    }
}

/// Peak of the performance channel near one mode, open and closed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PeakChange {
    /// 1-based index in the mode list.
    pub mode: usize,
    /// Listed resonance [Hz].
    pub freq_hz: f64,
    /// Open-loop peak [dB].
    pub open_db: f64,
    /// Closed-loop peak [dB].
    pub closed_db: f64,
    /// closed − open [dB] (negative: damped).
    pub change_db: f64,
}

/// The window [f(1−δ), f(1+δ)] searched around each listed mode: δ = 10 %, or less to stay
/// clear of the neighbouring listed modes.
pub fn window(modes_hz: &[f64], k: usize) -> (f64, f64) {
    let f = modes_hz[k];
    let mut delta: f64 = 0.10;
    for (j, &g) in modes_hz.iter().enumerate() {
        if j != k {
            delta = delta.min(0.45 * (g - f).abs() / f);
        }
    }
    (f * (1.0 - delta), f * (1.0 + delta))
}

/// Largest |v| over the frequencies in [lo, hi] [dB].
pub fn peak_db(freqs: &[f64], v: &[Complex64], lo: f64, hi: f64) -> f64 {
    let m = freqs
        .iter()
        .zip(v)
        .filter(|(f, _)| **f >= lo && **f <= hi)
        .map(|(_, c)| c.norm())
        .fold(0.0, f64::max);
    20.0 * m.max(1e-300).log10()
}

/// Peak change at every listed mode.
pub fn peak_changes(pred: &Prediction, modes_hz: &[f64]) -> Vec<PeakChange> {
    (0..modes_hz.len())
        .map(|k| {
            let (lo, hi) = window(modes_hz, k);
            let open_db = peak_db(&pred.freqs_hz, &pred.open, lo, hi);
            let closed_db = peak_db(&pred.freqs_hz, &pred.closed, lo, hi);
            PeakChange {
                mode: k + 1,
                freq_hz: modes_hz[k],
                open_db,
                closed_db,
                change_db: closed_db - open_db,
            }
        })
        .collect()
}

/// The blended channel T_yᵀ G_yu T_u on the whole grid.
pub fn blended_channel(g_yu: &Frd, tu: &DVector<f64>, ty: &DVector<f64>) -> Vec<Complex64> {
    (0..g_yu.len())
        .map(|k| blended(&g_yu.at(k), tu, ty))
        .collect()
}
