//! Bode plots of an FRD: magnitude and unwrapped phase of every chosen channel over log
//! frequency, the coherence underneath when the FRD carries it, the modes marked — as a
//! [`Figure`] written to SVG or PNG. The panels ([`bode_panels`]) are shared with the design
//! plots and the demo.

use super::Frd;
use crate::figure::{Axis, Figure, Marker, PALETTE, Panel, Series, unwrapped_phase_deg};
use num_complex::Complex64;
use plotters::style::RGBColor;
use std::path::Path;

/// Indices of a peak-preserving decimation for plotting: at most `bins` log-spaced frequency
/// bins, in each the point of largest magnitude.
pub fn decimate_idx(freqs: &[f64], v: &[Complex64], bins: usize) -> Vec<usize> {
    if freqs.is_empty() {
        return Vec::new();
    }
    let (f0, f1) = (freqs[0].max(1e-3), freqs[freqs.len() - 1].max(1e-3));
    let span = (f1 / f0).ln().max(1e-12);
    let mut out = Vec::with_capacity(bins);
    let mut cur: Option<(usize, usize)> = None; // (bin, index)
    for (i, f) in freqs.iter().enumerate() {
        let b = (((f.max(f0) / f0).ln() / span) * bins as f64) as usize;
        match cur {
            Some((cb, ci)) if cb == b => {
                if v[i].norm() > v[ci].norm() {
                    cur = Some((b, i));
                }
            }
            Some((_, ci)) => {
                out.push(ci);
                cur = Some((b, i));
            }
            None => cur = Some((b, i)),
        }
    }
    if let Some((_, ci)) = cur {
        out.push(ci);
    }
    out
}

/// Magnitude [dB].
pub fn db(c: &Complex64) -> f64 {
    20.0 * c.norm().max(1e-300).log10()
}

/// Phase [deg], wrapped to (−180, 180].
pub fn phase_deg(c: &Complex64) -> f64 {
    c.arg().to_degrees()
}

/// One curve of a Bode plot.
#[derive(Debug, Clone)]
pub struct Curve<'a> {
    /// Legend text.
    pub label: String,
    /// Frequencies [Hz] of `values`.
    pub freqs: &'a [f64],
    /// Values.
    pub values: &'a [Complex64],
    /// Colour.
    pub color: RGBColor,
    /// Dashed (a prediction).
    pub dashed: bool,
}

fn freq_axis(label: bool) -> Axis {
    Axis {
        label: if label {
            "frequency [Hz]".into()
        } else {
            String::new()
        },
        log: true,
        range: None,
    }
}

/// Magnitude [dB] and unwrapped phase [deg] panels of `curves`, `markers` on both (e.g. the
/// modes).
pub fn bode_panels(title: &str, curves: &[Curve<'_>], markers: &[Marker]) -> Vec<Panel> {
    let (mut mag, mut ph) = (Vec::new(), Vec::new());
    let mut top = f64::NEG_INFINITY;
    for c in curves {
        let freqs = c.freqs;
        let idx = decimate_idx(freqs, c.values, 1500);
        let phase = unwrapped_phase_deg(c.values);
        let m: Vec<(f64, f64)> = idx.iter().map(|&i| (freqs[i], db(&c.values[i]))).collect();
        top = m
            .iter()
            .map(|p| p.1)
            .filter(|v| v.is_finite())
            .fold(top, f64::max);
        let p: Vec<(f64, f64)> = idx.iter().map(|&i| (freqs[i], phase[i])).collect();
        let s = |pts| Series {
            label: c.label.clone(),
            color: c.color,
            width: 2,
            dashed: c.dashed,
            points: pts,
        };
        mag.push(s(m));
        let mut phs = s(p);
        (phs.label, phs.width) = (String::new(), 1);
        ph.push(phs);
    }
    // a deep notch must not squeeze the peaks: at most 160 dB shown
    let lo = mag
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p.1))
        .filter(|v| v.is_finite())
        .fold(f64::INFINITY, f64::min);
    let range = top
        .is_finite()
        .then(|| ((lo - 5.0).max(top - 160.0), top + 5.0));
    vec![
        Panel {
            title: title.into(),
            height: 300,
            x: freq_axis(false),
            y: Axis {
                label: "magnitude [dB]".into(),
                log: false,
                range,
            },
            series: mag,
            markers: markers.to_vec(),
        },
        Panel {
            title: String::new(),
            height: 200,
            x: freq_axis(true),
            y: Axis {
                label: "phase [deg]".into(),
                log: false,
                range: None,
            },
            series: ph,
            markers: markers.to_vec(),
        },
    ]
}

/// Most curves in one plot (each output × input pair is one).
pub const MAX_CURVES: usize = 64;

type Pair = (usize, usize);

/// The Bode figure of the (output, input) pairs (0-based) of `frd`, its coherence underneath
/// when it has one, `markers` on every panel.
pub fn frd_figure(frd: &Frd, pairs: &[Pair], markers: &[Marker]) -> Result<Figure, String> {
    if pairs.is_empty() || pairs.len() > MAX_CURVES {
        return Err(format!(
            "plot 1 … {MAX_CURVES} channel pairs, not {}",
            pairs.len()
        ));
    }
    let f = frd.freqs_hz();
    let values: Vec<Vec<Complex64>> = pairs
        .iter()
        .map(|&(i, j)| (0..frd.len()).map(|k| frd.get(k, i, j)).collect())
        .collect();
    let curves: Vec<Curve<'_>> = values
        .iter()
        .zip(pairs)
        .enumerate()
        .map(|(n, (v, &(i, j)))| Curve {
            label: format!("{} ← {}", frd.outputs()[i].name, frd.inputs()[j].name),
            freqs: f,
            values: v,
            color: PALETTE[n % PALETTE.len()],
            dashed: false,
        })
        .collect();
    let mut panels = bode_panels("FRD", &curves, markers);
    if frd.has_coherence() {
        panels.push(coherence_panel(frd, pairs, markers));
    }
    Ok(Figure {
        width: 1000,
        panels,
    })
}

/// Writes the Bode plot of the pairs of `frd` to `path` (.svg or .png).
pub fn frd_plot(path: &Path, frd: &Frd, pairs: &[Pair], markers: &[Marker]) -> Result<(), String> {
    crate::figure::write(&frd_figure(frd, pairs, markers)?, path)
}

fn coherence_panel(frd: &Frd, pairs: &[Pair], markers: &[Marker]) -> Panel {
    let f = frd.freqs_hz();
    let series = pairs
        .iter()
        .enumerate()
        .map(|(n, &(i, j))| {
            // the lowest coherence per plotting bin: a dip is what the eye must see
            let dip: Vec<Complex64> = (0..frd.len())
                .map(|k| Complex64::new(1.0 - frd.coherence(k, i, j).unwrap_or(1.0), 0.0))
                .collect();
            let pts = decimate_idx(f, &dip, 1500)
                .into_iter()
                .map(|k| (f[k], 1.0 - dip[k].re))
                .collect();
            Series::line("", PALETTE[n % PALETTE.len()], 1, pts)
        })
        .collect();
    Panel {
        title: String::new(),
        height: 200,
        x: freq_axis(true),
        y: Axis {
            label: "coherence γ²".into(),
            log: false,
            range: Some((0.0, 1.02)),
        },
        series,
        markers: markers.to_vec(),
    }
}
