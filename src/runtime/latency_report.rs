//! `modalrt latency report`: the per-process summaries (`*_summary.json`) a run wrote, and a
//! percentile plot of every `.hgrm` file (HdrHistogram's plotter convention: value against
//! 1/(1 − percentile) on log axes; the maximum drawn one decade past the last percentile).

use crate::rt::latency::{RunSummary, read_hgrm};
use std::path::Path;

/// Why a report could not be made.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// A file or the directory is unreadable.
    #[error("cannot read {path}: {message}")]
    Read {
        /// The path.
        path: String,
        /// Why.
        message: String,
    },
    /// No summaries in the directory.
    #[error("no *_summary.json in {0}")]
    Empty(String),
    /// Plotting failed.
    #[error("plot {path}: {message}")]
    Plot {
        /// The SVG file.
        path: String,
        /// Why.
        message: String,
    },
}

fn read_err(p: &Path, e: impl std::fmt::Display) -> ReportError {
    ReportError::Read {
        path: p.display().to_string(),
        message: e.to_string(),
    }
}

/// Files in `dir` whose names end with `suffix`, sorted.
fn files(dir: &Path, suffix: &str) -> Result<Vec<std::path::PathBuf>, ReportError> {
    let mut v: Vec<_> = std::fs::read_dir(dir)
        .map_err(|e| read_err(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.ends_with(suffix))
        })
        .collect();
    v.sort();
    Ok(v)
}

/// Every process's summary in `dir`, by process name.
pub fn summaries(dir: &Path) -> Result<Vec<RunSummary>, ReportError> {
    let mut out = Vec::new();
    for p in files(dir, "_summary.json")? {
        let meta = std::fs::metadata(&p).map_err(|e| read_err(&p, e))?;
        if meta.len() > 16 << 20 {
            return Err(read_err(&p, "larger than 16 MiB"));
        }
        let text = std::fs::read_to_string(&p).map_err(|e| read_err(&p, e))?;
        out.push(serde_json::from_str::<RunSummary>(&text).map_err(|e| read_err(&p, e))?);
    }
    if out.is_empty() {
        return Err(ReportError::Empty(dir.display().to_string()));
    }
    out.sort_by(|a, b| a.process.cmp(&b.process));
    Ok(out)
}

/// One curve per `.hgrm` file: (x = 1/(1 − p), y = µs); the maximum sits a decade right of
/// the last finite x.
/// A named percentile curve.
type Curve = (String, Vec<(f64, f64)>);

fn curves(dir: &Path) -> Result<Vec<Curve>, ReportError> {
    let mut out = Vec::new();
    for p in files(dir, ".hgrm")? {
        let text = std::fs::read_to_string(&p).map_err(|e| read_err(&p, e))?;
        let mut pts: Vec<(f64, f64)> = Vec::new();
        for r in read_hgrm(&text) {
            let x = if r.percentile < 1.0 {
                1.0 / (1.0 - r.percentile)
            } else {
                10.0 * pts.last().map_or(1.0, |p| p.0)
            };
            pts.push((x.max(1.0), r.value_us.max(0.01)));
        }
        let name = p
            .file_stem()
            .and_then(|n| n.to_str())
            .unwrap_or("?")
            .to_string();
        if !pts.is_empty() {
            out.push((name, pts));
        }
    }
    Ok(out)
}

/// Percentile curves of every `.hgrm` file in `dir`, as SVG.
pub fn plot_percentiles(dir: &Path, out: &Path) -> Result<(), ReportError> {
    use plotters::prelude::*;
    let curves = curves(dir)?;
    let xmax = curves
        .iter()
        .flat_map(|c| c.1.iter().map(|p| p.0))
        .fold(10.0, f64::max);
    let ymax = curves
        .iter()
        .flat_map(|c| c.1.iter().map(|p| p.1))
        .fold(1.0, f64::max);
    let err = |e: String| ReportError::Plot {
        path: out.display().to_string(),
        message: e,
    };
    let root = SVGBackend::new(out, (1000, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let mut chart = ChartBuilder::on(&root)
        .caption("Latency percentiles", ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(
            (1.0..xmax * 1.2).log_scale(),
            (0.01..ymax * 1.5).log_scale(),
        )
        .map_err(|e| err(e.to_string()))?;
    chart
        .configure_mesh()
        .x_desc("1/(1 − percentile)  (10 = p90, 100 = p99, 1000 = p99.9; last point: max)")
        .y_desc("latency [µs]")
        .draw()
        .map_err(|e| err(e.to_string()))?;
    for (i, (name, pts)) in curves.iter().enumerate() {
        let c = Palette99::pick(i).to_rgba();
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(2)))
            .map_err(|e| err(e.to_string()))?
            .label(name.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| err(e.to_string()))?;
    root.present().map_err(|e| err(e.to_string()))
}
