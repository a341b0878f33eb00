//! Bode plots of an FRD (plotters, SVG): magnitude and phase of every chosen channel over log
//! frequency, and the coherence underneath when the FRD carries it. The helpers (peak-keeping
//! decimation, dB, phase) are shared with the design plots.

use super::Frd;
use num_complex::Complex64;
use plotters::prelude::*;
use std::path::Path;

/// Peak-preserving decimation for plotting: at most `bins` log-spaced frequency bins, in each
/// the point of largest magnitude.
pub fn decimate(freqs: &[f64], v: &[Complex64], bins: usize) -> Vec<(f64, Complex64)> {
    let (f0, f1) = (freqs[0].max(1e-3), freqs[freqs.len() - 1].max(1e-3));
    let span = (f1 / f0).ln().max(1e-12);
    let mut out: Vec<(f64, Complex64)> = Vec::with_capacity(bins);
    let mut cur: Option<(usize, f64, Complex64)> = None;
    for (f, c) in freqs.iter().zip(v) {
        let b = (((f.max(f0) / f0).ln() / span) * bins as f64) as usize;
        match cur {
            Some((cb, _, cc)) if cb == b => {
                if c.norm() > cc.norm() {
                    cur = Some((b, *f, *c));
                }
            }
            Some((_, cf, cc)) => {
                out.push((cf, cc));
                cur = Some((b, *f, *c));
            }
            None => cur = Some((b, *f, *c)),
        }
    }
    if let Some((_, cf, cc)) = cur {
        out.push((cf, cc));
    }
    out
}

/// Magnitude [dB].
pub fn db(c: &Complex64) -> f64 {
    20.0 * c.norm().max(1e-300).log10()
}

/// Phase [deg].
pub fn phase_deg(c: &Complex64) -> f64 {
    c.arg().to_degrees()
}

/// The palette curves cycle through.
pub const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(23, 190, 207),
    RGBColor(140, 86, 75),
    RGBColor(127, 127, 127),
];

/// Most curves in one plot (each output × input pair is one).
pub const MAX_CURVES: usize = 64;

type Pair = (usize, usize);

fn err(e: impl std::fmt::Display) -> String {
    e.to_string()
}

/// Writes the Bode plot of the (output, input) pairs (0-based) of `frd` to `path`.
pub fn frd_svg(path: &Path, frd: &Frd, pairs: &[Pair]) -> Result<(), String> {
    if pairs.is_empty() || pairs.len() > MAX_CURVES {
        return Err(format!(
            "plot 1 … {MAX_CURVES} channel pairs, not {}",
            pairs.len()
        ));
    }
    let f = frd.freqs_hz();
    let curves: Vec<Vec<Complex64>> = pairs
        .iter()
        .map(|&(i, j)| (0..frd.len()).map(|k| frd.get(k, i, j)).collect())
        .collect();
    let coh = frd.has_coherence();
    let h = if coh { 900 } else { 640 };
    let root = SVGBackend::new(path, (1000, h)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let (top, rest) = root.split_vertically(360);
    let (mid, bottom) = rest.split_vertically(280);
    let (f0, f1) = (f[0].max(1e-3), f[f.len() - 1].max(2e-3));
    let label = |(i, j): Pair| format!("{} ← {}", frd.outputs()[i].name, frd.inputs()[j].name);
    let (lo, hi) = curves
        .iter()
        .flat_map(|c| c.iter().map(db))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    let (lo, hi) = ((lo - 5.0).max(hi - 160.0), hi + 5.0);
    let mut mag = ChartBuilder::on(&top)
        .caption("FRD", ("sans-serif", 18))
        .margin(8)
        .y_label_area_size(60)
        .build_cartesian_2d((f0..f1).log_scale(), lo..hi)
        .map_err(err)?;
    mag.configure_mesh()
        .y_desc("magnitude [dB]")
        .draw()
        .map_err(err)?;
    for (n, (c, &p)) in curves.iter().zip(pairs).enumerate() {
        let col = PALETTE[n % PALETTE.len()];
        let pts = decimate(f, c, 1500);
        mag.draw_series(LineSeries::new(
            pts.iter().map(|(x, v)| (*x, db(v))),
            col.stroke_width(2),
        ))
        .map_err(err)?
        .label(label(p))
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], col.stroke_width(2)));
    }
    mag.configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(err)?;
    let mut ph = ChartBuilder::on(&mid)
        .margin(8)
        .x_label_area_size(if coh { 0 } else { 40 })
        .y_label_area_size(60)
        .build_cartesian_2d((f0..f1).log_scale(), -180.0..180.0)
        .map_err(err)?;
    ph.configure_mesh()
        .x_desc("frequency [Hz]")
        .y_desc("phase [deg]")
        .draw()
        .map_err(err)?;
    for (n, c) in curves.iter().enumerate() {
        let pts = decimate(f, c, 1500);
        let col = PALETTE[n % PALETTE.len()];
        ph.draw_series(LineSeries::new(
            pts.iter().map(|(x, v)| (*x, phase_deg(v))),
            col.stroke_width(1),
        ))
        .map_err(err)?;
    }
    if coh {
        coherence_chart(&bottom, frd, pairs, (f0, f1))?;
    }
    root.present().map_err(err)
}

fn coherence_chart<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    frd: &Frd,
    pairs: &[Pair],
    (f0, f1): (f64, f64),
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let mut ch = ChartBuilder::on(area)
        .margin(8)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d((f0..f1).log_scale(), 0.0..1.02)
        .map_err(err)?;
    ch.configure_mesh()
        .x_desc("frequency [Hz]")
        .y_desc("coherence γ²")
        .draw()
        .map_err(err)?;
    let f = frd.freqs_hz();
    for (n, &(i, j)) in pairs.iter().enumerate() {
        let col = PALETTE[n % PALETTE.len()];
        // the lowest coherence per plotting bin: a dip is what the eye must see
        let v: Vec<Complex64> = (0..frd.len())
            .map(|k| Complex64::new(1.0 - frd.coherence(k, i, j).unwrap_or(1.0), 0.0))
            .collect();
        let pts = decimate(f, &v, 1500);
        ch.draw_series(LineSeries::new(
            pts.iter().map(|(x, c)| (*x, 1.0 - c.re)),
            col.stroke_width(1),
        ))
        .map_err(err)?;
    }
    Ok(())
}
