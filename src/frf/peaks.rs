//! Resonance detection on an FRD.
//!
//! The indicator is the largest singular value of the FRD after scaling every output row and
//! input column to unit RMS over frequency (so a channel in m/s² does not drown the piezo
//! volts). Peaks are local maxima whose prominence over the surrounding minima exceeds a
//! threshold; the frequency is refined by a parabola through log-magnitudes, the damping is the
//! half-power estimate ζ ≈ (f₂ − f₁)/(2 f_n) with −3 dB crossings interpolated linearly.

use super::Frd;
use crate::linalg::{NotConverged, sigma_max};
use nalgebra::DMatrix;
use serde::Serialize;

/// A detected resonance.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Peak {
    /// Refined resonance frequency [Hz].
    pub freq_hz: f64,
    /// Half-power damping estimate, if both −3 dB crossings were found.
    pub zeta: Option<f64>,
    /// Grid steps across the half-power band (f₂ − f₁)/df: below [`RESOLVED_BINS`] the grid
    /// is too coarse for ζ, which is then an upper bound rather than an estimate.
    pub bandwidth_bins: Option<f64>,
    /// Indicator value at the peak (normalised units).
    pub magnitude: f64,
    /// Prominence [dB].
    pub prominence_db: f64,
    /// Grid index of the peak.
    pub index: usize,
}

/// Grid steps across the half-power band below which ζ is not resolved.
pub const RESOLVED_BINS: f64 = 3.0;

/// Detection settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PeakOptions {
    /// Minimum prominence [dB].
    pub min_prominence_db: f64,
    /// Ignore peaks below this frequency [Hz].
    pub f_min: f64,
    /// Ignore peaks above this frequency [Hz].
    pub f_max: f64,
}

impl Default for PeakOptions {
    fn default() -> Self {
        PeakOptions {
            min_prominence_db: 6.0,
            f_min: 0.0,
            f_max: f64::INFINITY,
        }
    }
}

/// The peak indicator per frequency: σ_max of the RMS-normalised FRD.
pub fn indicator(frd: &Frd) -> Result<Vec<f64>, NotConverged> {
    let (ny, nu, nf) = (frd.ny(), frd.nu(), frd.len());
    let mut row = vec![0.0; ny];
    let mut col = vec![0.0; nu];
    for k in 0..nf {
        for i in 0..ny {
            for j in 0..nu {
                let a = frd.get(k, i, j).norm_sqr();
                row[i] += a;
                col[j] += a;
            }
        }
    }
    let inv = |v: f64| {
        if v > 0.0 {
            1.0 / (v / nf as f64).sqrt()
        } else {
            0.0
        }
    };
    let row: Vec<f64> = row.into_iter().map(inv).collect();
    let col: Vec<f64> = col.into_iter().map(inv).collect();
    (0..nf)
        .map(|k| {
            let m = DMatrix::from_fn(ny, nu, |i, j| frd.get(k, i, j) * (row[i] * col[j]));
            sigma_max(m)
        })
        .collect()
}

/// Finds the resonances of an FRD, lowest first.
pub fn find_peaks(frd: &Frd, opts: &PeakOptions) -> Result<Vec<Peak>, NotConverged> {
    let s = indicator(frd)?;
    let f = frd.freqs_hz();
    let n = s.len();
    let db = |x: f64| 20.0 * x.max(1e-300).log10();
    let mut peaks = Vec::new();
    for k in 1..n.saturating_sub(1) {
        if !(s[k] > s[k - 1] && s[k] >= s[k + 1]) || f[k] < opts.f_min || f[k] > opts.f_max {
            continue;
        }
        // prominence: walk to each side until a higher value, tracking the minimum
        let side_min = |range: &mut dyn Iterator<Item = usize>| {
            let mut m = s[k];
            for q in range {
                if s[q] > s[k] {
                    break;
                }
                m = m.min(s[q]);
            }
            m
        };
        let left = side_min(&mut (0..k).rev());
        let right = side_min(&mut (k + 1..n));
        let prom = db(s[k]) - db(left.max(right));
        if prom < opts.min_prominence_db {
            continue;
        }
        // parabolic refinement in log magnitude
        let (a, b, c) = (s[k - 1].ln(), s[k].ln(), s[k + 1].ln());
        let den = a - 2.0 * b + c;
        let off = if den < 0.0 {
            (0.5 * (a - c) / den).clamp(-0.5, 0.5)
        } else {
            0.0
        };
        let fk = if off >= 0.0 {
            f[k] + off * (f[k + 1] - f[k])
        } else {
            f[k] + off * (f[k] - f[k - 1])
        };
        let half = s[k] / std::f64::consts::SQRT_2;
        let cross = |range: &mut dyn Iterator<Item = usize>, step: isize| -> Option<f64> {
            for q in range {
                let p = (q as isize - step) as usize;
                if s[q] > s[k] {
                    return None;
                }
                if s[q] <= half {
                    let t = (s[p] - half) / (s[p] - s[q]);
                    return Some(f[p] + t * (f[q] - f[p]));
                }
            }
            None
        };
        let f1 = cross(&mut (0..k).rev(), -1);
        let f2 = cross(&mut (k + 1..n), 1);
        let zeta = match (f1, f2) {
            (Some(a), Some(b)) => Some((b - a) / (2.0 * fk)),
            _ => None,
        };
        let df = (f[k + 1] - f[k - 1]) / 2.0;
        peaks.push(Peak {
            freq_hz: fk,
            zeta,
            bandwidth_bins: f1.zip(f2).map(|(a, b)| (b - a) / df),
            magnitude: s[k],
            prominence_db: prom,
            index: k,
        });
    }
    Ok(peaks)
}
