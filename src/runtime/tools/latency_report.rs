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
    #[error("{message}")]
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
    use crate::figure::{Axis, Figure, PALETTE, Panel, Series};
    let series = curves(dir)?
        .into_iter()
        .enumerate()
        .map(|(i, (name, pts))| Series::line(&name, PALETTE[i % PALETTE.len()], 2, pts))
        .collect();
    let panel = Panel {
        title: "Latency percentiles".into(),
        height: 600,
        x: Axis {
            label: "1/(1 − percentile)  (10 = p90, 100 = p99, 1000 = p99.9; last point: max)"
                .into(),
            log: true,
            range: None,
        },
        y: Axis {
            label: "latency [µs]".into(),
            log: true,
            range: None,
        },
        series,
        markers: Vec::new(),
    };
    let fig = Figure {
        width: 1000,
        panels: vec![panel],
    };
    crate::figure::write(&fig, out).map_err(|message| ReportError::Plot {
        path: out.display().to_string(),
        message,
    })
}
