//! Bode plots of a design (plotters, SVG): the blended channel against the performance channel
//! (the thesis's Fig. 3.6 / 4.1) and the predicted open vs closed performance channel.

use crate::frf::plot::{db, decimate, phase_deg};
use num_complex::Complex64;
use plotters::prelude::*;
use std::path::Path;

/// One curve.
pub struct Curve<'a> {
    /// Legend text.
    pub label: String,
    /// Values on the shared frequency grid.
    pub values: &'a [Complex64],
    /// Colour.
    pub color: RGBColor,
}

/// Writes an SVG with, per panel, magnitude [dB] and phase [deg] over log frequency.
/// `panels` are (title, curves) pairs stacked vertically.
pub fn bode_svg(
    path: &Path,
    freqs: &[f64],
    panels: &[(String, Vec<Curve<'_>>)],
) -> Result<(), String> {
    let h = 420 * panels.len() as u32;
    let root = SVGBackend::new(path, (1000, h)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let rows = root.split_evenly((panels.len(), 1));
    let (f0, f1) = (freqs[0].max(1e-3), freqs[freqs.len() - 1]);
    for (area, (title, curves)) in rows.iter().zip(panels) {
        let (mag_area, ph_area) = area.split_vertically(260);
        let (lo, hi) = curves
            .iter()
            .flat_map(|c| c.values.iter().map(db))
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                (a.min(v), b.max(v))
            });
        let (lo, hi) = ((lo - 5.0).max(hi - 160.0), hi + 5.0);
        let mut mag = ChartBuilder::on(&mag_area)
            .caption(title, ("sans-serif", 18))
            .margin(8)
            .x_label_area_size(0)
            .y_label_area_size(60)
            .build_cartesian_2d((f0..f1).log_scale(), lo..hi)
            .map_err(|e| e.to_string())?;
        mag.configure_mesh()
            .y_desc("magnitude [dB]")
            .draw()
            .map_err(|e| e.to_string())?;
        for c in curves {
            let col = c.color;
            let pts = decimate(freqs, c.values, 1500);
            mag.draw_series(LineSeries::new(
                pts.iter().map(|(f, v)| (*f, db(v))),
                col.stroke_width(2),
            ))
            .map_err(|e| e.to_string())?
            .label(c.label.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], col.stroke_width(2)));
        }
        mag.configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(|e| e.to_string())?;
        let mut ph = ChartBuilder::on(&ph_area)
            .margin(8)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d((f0..f1).log_scale(), -180.0..180.0)
            .map_err(|e| e.to_string())?;
        ph.configure_mesh()
            .x_desc("frequency [Hz]")
            .y_desc("phase [deg]")
            .draw()
            .map_err(|e| e.to_string())?;
        for c in curves {
            let pts = decimate(freqs, c.values, 1500);
            ph.draw_series(LineSeries::new(
                pts.iter().map(|(f, v)| (*f, phase_deg(v))),
                c.color.stroke_width(1),
            ))
            .map_err(|e| e.to_string())?;
        }
    }
    root.present().map_err(|e| e.to_string())
}
