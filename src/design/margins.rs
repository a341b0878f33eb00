//! Classical margins of each modal loop, from the FRD: the loop gain of channel i with the
//! others open, L_i(jω) = K_i(e^{jωT}) e^{−jωTd} · T_y,iᵀ G_yu(jω) T_u,i, closed as u = K y
//! (positive feedback: the return difference is 1 − L). The margins are those of the
//! equivalent negative-feedback loop L' = −L, as python-control's `stability_margins` gives
//! them (tested against it): the gain margin at the phase crossovers (L' real negative), the
//! phase margin at the gain crossovers (|L'| = 1) — of each, the one closest to instability —,
//! the modulus margin min |1 + L'| and the sensitivity peak max 1/|1 + L'|, on the FRD grid
//! with crossings interpolated linearly between its points.

use super::predict::ModalLoop;
use crate::frf::Frd;
use nalgebra::DVector;
use num_complex::Complex64;
use serde::Serialize;

/// The margins of one loop.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Margins {
    /// Gain margin [dB] (the factor on L' that reaches −1), the crossing closest to 0 dB; none
    /// when the phase never crosses −180°.
    pub gain_margin_db: Option<f64>,
    /// Its frequency [Hz].
    pub phase_crossover_hz: Option<f64>,
    /// Phase margin [deg], the crossing closest to 0°; none when |L'| never crosses 1.
    pub phase_margin_deg: Option<f64>,
    /// Its frequency [Hz].
    pub gain_crossover_hz: Option<f64>,
    /// Modulus margin: the least distance of L' from −1, min |1 + L'|.
    pub modulus_margin: f64,
    /// Its frequency [Hz].
    pub modulus_margin_hz: f64,
    /// Sensitivity peak max |1/(1 + L')| [dB].
    pub sensitivity_peak_db: f64,
}

/// The loop gain L of modal channel `i` (with the others open) on the grid of `g_yu`.
pub fn loop_gain(g_yu: &Frd, lp: &ModalLoop, i: usize) -> Vec<Complex64> {
    let (tu, ty, bq): &(DVector<f64>, DVector<f64>, _) = &lp.channels[i];
    g_yu.freqs_hz()
        .iter()
        .enumerate()
        .map(|(k, &f)| {
            let delay = Complex64::from_polar(
                1.0,
                -2.0 * std::f64::consts::PI * f * lp.delay_samples as f64 / lp.fs,
            );
            bq.response(f, lp.fs) * delay * super::blend::blended(&g_yu.at(k), tu, ty)
        })
        .collect()
}

/// The margins of a positive-feedback loop gain `l` over `freqs` [Hz].
pub fn margins(freqs: &[f64], l: &[Complex64]) -> Margins {
    let neg: Vec<Complex64> = l.iter().map(|v| -v).collect();
    let lerp = |a: Complex64, b: Complex64, t: f64| a + (b - a) * t;
    // (margin, frequency) of the nearest crossover of each kind
    let mut gm: Option<(f64, f64)> = None;
    let mut pm: Option<(f64, f64)> = None;
    for k in 1..neg.len() {
        let (a, b) = (neg[k - 1], neg[k]);
        let (fa, fb) = (freqs[k - 1], freqs[k]);
        // a phase crossover: L' on the negative real axis
        if (a.im <= 0.0) != (b.im <= 0.0) && a.im != b.im {
            let t = a.im / (a.im - b.im);
            let x = lerp(a, b, t);
            if x.re < 0.0 {
                let g = -20.0 * x.norm().log10();
                if gm.is_none_or(|(old, _)| g.abs() < old.abs()) {
                    gm = Some((g, fa + t * (fb - fa)));
                }
            }
        }
        // a gain crossover: |L'| through 1
        let (ma, mb) = (a.norm() - 1.0, b.norm() - 1.0);
        if (ma <= 0.0) != (mb <= 0.0) && ma != mb {
            let t = ma / (ma - mb);
            let x = lerp(a, b, t);
            let p = (180.0 + x.arg().to_degrees() + 180.0).rem_euclid(360.0) - 180.0;
            if pm.is_none_or(|(old, _)| p.abs() < old.abs()) {
                pm = Some((p, fa + t * (fb - fa)));
            }
        }
    }
    let (mm, at) = neg
        .iter()
        .zip(freqs)
        .map(|(v, f)| ((Complex64::new(1.0, 0.0) + v).norm(), *f))
        .fold(
            (f64::INFINITY, f64::NAN),
            |m, x| if x.0 < m.0 { x } else { m },
        );
    Margins {
        gain_margin_db: gm.map(|g| g.0),
        phase_crossover_hz: gm.map(|g| g.1),
        phase_margin_deg: pm.map(|p| p.0),
        gain_crossover_hz: pm.map(|p| p.1),
        modulus_margin: mm,
        modulus_margin_hz: at,
        sensitivity_peak_db: -20.0 * mm.max(1e-300).log10(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_known_loop_has_its_analytic_margins() {
        // L' = 2 / (s + 1)³ (negative feedback): phase −180° at ω = √3, |L'| = 2/8 there, so
        // GM = 4 (12.04 dB); |L'| = 1 at ω = √(2^(2/3) − 1) = 0.7664, PM = 180° − 3·atan(ω)
        let w: Vec<f64> = (1..=40_000).map(|k| k as f64 * 1e-4).collect();
        let f: Vec<f64> = w.iter().map(|w| w / (2.0 * std::f64::consts::PI)).collect();
        let l: Vec<Complex64> = w
            .iter()
            .map(|&w| -Complex64::new(2.0, 0.0) / (Complex64::new(1.0, w)).powu(3))
            .collect();
        let m = margins(&f, &l);
        let gm = m.gain_margin_db.unwrap();
        assert!((gm - 20.0 * 4f64.log10()).abs() < 1e-3, "{gm}");
        let wpc = m.phase_crossover_hz.unwrap() * 2.0 * std::f64::consts::PI;
        assert!((wpc - 3f64.sqrt()).abs() < 1e-3, "{wpc}");
        let wc = (2f64.powf(2.0 / 3.0) - 1.0).sqrt();
        let pm = 180.0 - 3.0 * wc.atan().to_degrees();
        assert!((m.phase_margin_deg.unwrap() - pm).abs() < 1e-2, "{m:?}");
        assert!(m.modulus_margin > 0.0 && m.modulus_margin < 1.0);
        assert!((m.sensitivity_peak_db + 20.0 * m.modulus_margin.log10()).abs() < 1e-12);
    }

    #[test]
    fn a_loop_that_never_crosses_has_no_gain_or_phase_margin() {
        let f: Vec<f64> = (1..100).map(|k| k as f64).collect();
        let l = vec![Complex64::new(-0.1, 0.0); 99]; // L' = 0.1: never −1, never |1|
        let m = margins(&f, &l);
        assert_eq!((m.gain_margin_db, m.phase_margin_deg), (None, None));
        assert!((m.modulus_margin - 1.1).abs() < 1e-12);
    }
}
