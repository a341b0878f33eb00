//! `modalrt log plot`: chosen channels of a log over time (each a min/max envelope per pixel
//! column, so a short spike is never drawn away; a gap breaks the line; parameter switches
//! marked) and their power spectral densities (Welch over the contiguous pieces: no segment
//! spans a gap).

use super::{LogReader, export, identify};
use crate::figure::{Axis, Figure, Marker, PALETTE, Panel, Series};
use crate::frf::psd::welch_psd;
use std::path::Path;

/// What to draw.
#[derive(Debug, Clone)]
pub struct PlotOptions {
    /// Column names, as the export names them (`acc`, `sensor2`, `modal_u1`, …).
    pub channels: Vec<String>,
    /// The window drawn [s from the log's first sample]; none: all of it.
    pub window: (Option<f64>, Option<f64>),
    /// Welch segment length for the PSD.
    pub nperseg: usize,
}

/// What was drawn.
#[derive(Debug, Clone, PartialEq)]
pub struct PlotSummary {
    /// Samples in the window.
    pub samples: usize,
    /// Contiguous pieces (gaps + 1).
    pub pieces: usize,
    /// Welch segments per channel (0: the pieces are shorter than a segment; no PSD).
    pub psd_segments: usize,
}

/// Points per drawn line (envelope pairs).
const COLUMNS: usize = 1500;

/// The window's rows as contiguous pieces of (seq, values per channel), with the switches.
type Pieces = (Vec<(u64, Vec<Vec<f64>>)>, Vec<(u64, u64)>);

fn pieces(log: &LogReader, opts: &PlotOptions, fs: f64) -> Result<Pieces, String> {
    let layout = log.layout().ok_or("the log holds no samples")?;
    let cols = layout.columns();
    let idx: Vec<usize> = opts
        .channels
        .iter()
        .map(|n| {
            cols.iter().position(|c| c == n).ok_or_else(|| {
                identify::LogFrdError::Column {
                    name: n.clone(),
                    have: cols.join(", "),
                }
                .to_string()
            })
        })
        .collect::<Result<_, _>>()?;
    let first = log.rows().next().map_or(0, |r| r.seq);
    let at = |s: Option<f64>, d: u64| s.map_or(d, |s| first.saturating_add((s * fs) as u64));
    let (lo, hi) = (at(opts.window.0, 0), at(opts.window.1, u64::MAX));
    let mut out: Vec<(u64, Vec<Vec<f64>>)> = Vec::new();
    let mut switches = Vec::new();
    let (mut prev, mut version) = (None::<u64>, None::<u64>);
    for r in log.rows().filter(|r| (lo..hi).contains(&r.seq)) {
        if prev.is_none_or(|p| r.seq != p + 1) {
            out.push((r.seq, vec![Vec::new(); idx.len()]));
        }
        // a row without its command carries no version: only answered rows switch
        if r.has_command {
            if version.is_some_and(|v| v != r.param_version) {
                switches.push((r.seq, r.param_version));
            }
            version = Some(r.param_version);
        }
        prev = Some(r.seq);
        let v = export::row_values(r, layout);
        let piece = &mut out.last_mut().expect("pushed above").1;
        for (p, &c) in piece.iter_mut().zip(&idx) {
            p.push(v[c]);
        }
    }
    Ok((out, switches))
}

/// The min/max envelope of `x` (starting at seq `s0`) in buckets of `per` samples, as (t, y).
fn envelope(x: &[f64], s0: u64, first: u64, fs: f64, per: usize) -> Vec<(f64, f64)> {
    let t = |i: usize| (s0 - first + i as u64) as f64 / fs;
    let mut pts = Vec::with_capacity(2 * x.len() / per + 2);
    for (b, chunk) in x.chunks(per.max(1)).enumerate() {
        let i0 = b * per;
        let (mut imin, mut imax) = (0, 0);
        for (i, v) in chunk.iter().enumerate() {
            if v < &chunk[imin] {
                imin = i;
            }
            if v > &chunk[imax] {
                imax = i;
            }
        }
        let (a, z) = (imin.min(imax), imin.max(imax));
        pts.push((t(i0 + a), chunk[a]));
        if z != a {
            pts.push((t(i0 + z), chunk[z]));
        }
    }
    pts
}

/// Draws `opts.channels` of `log` into `out` (.svg or .png).
pub fn plot(log: &LogReader, opts: &PlotOptions, out: &Path) -> Result<PlotSummary, String> {
    let fs = log
        .fs_hz()
        .ok_or("the log holds no file header with a sample rate")?;
    let (pieces, switches) = pieces(log, opts, fs)?;
    let samples: usize = pieces.iter().map(|p| p.1.first().map_or(0, Vec::len)).sum();
    if samples == 0 {
        return Err("no samples in the window".into());
    }
    let first = log.rows().next().map_or(0, |r| r.seq);
    let per = samples.div_ceil(COLUMNS);
    let (mut time, mut psd, mut segments) = (Vec::new(), Vec::new(), 0);
    for (c, name) in opts.channels.iter().enumerate() {
        let color = PALETTE[c % PALETTE.len()];
        let mut pts = Vec::new();
        for (s0, cols) in &pieces {
            if !pts.is_empty() {
                pts.push((f64::NAN, f64::NAN)); // a gap is never bridged
            }
            pts.extend(envelope(&cols[c], *s0, first, fs, per));
        }
        time.push(Series::line(name, color, 1, pts));
        let parts: Vec<&[f64]> = pieces.iter().map(|p| p.1[c].as_slice()).collect();
        if let Some(p) = welch_psd(&parts, fs, opts.nperseg) {
            segments = p.segments;
            let pts = p
                .freqs
                .iter()
                .zip(&p.density)
                .skip(1)
                .map(|(f, d)| (*f, if *d > 0.0 { *d } else { f64::NAN }))
                .collect();
            psd.push(Series::line(name, color, 1, pts));
        }
    }
    let markers = switches
        .iter()
        .map(|(s, v)| Marker {
            x: (s - first) as f64 / fs,
            label: format!("v{v}"),
        })
        .collect();
    let title = format!(
        "{} over time ({samples} samples at {fs} Hz)",
        opts.channels.join(", ")
    );
    let mut panels = vec![time_panel(title, time, markers)];
    if !psd.is_empty() {
        panels.push(psd_panel(opts.nperseg, segments, psd));
    }
    crate::figure::write(
        &Figure {
            width: 1000,
            panels,
        },
        out,
    )?;
    Ok(PlotSummary {
        samples,
        pieces: pieces.len(),
        psd_segments: segments,
    })
}

/// The channels over time, the parameter switches marked.
fn time_panel(title: String, series: Vec<Series>, markers: Vec<Marker>) -> Panel {
    Panel {
        title,
        height: 360,
        x: Axis {
            label: "time [s from the log's first sample]".into(),
            ..Default::default()
        },
        y: Axis {
            label: "value [V]".into(),
            ..Default::default()
        },
        series,
        markers,
    }
}

/// The channels' power spectral densities on log axes.
fn psd_panel(nperseg: usize, segments: usize, series: Vec<Series>) -> Panel {
    Panel {
        title: format!("PSD (Welch, {nperseg} samples per segment, {segments} segments)"),
        height: 360,
        x: Axis {
            label: "frequency [Hz]".into(),
            log: true,
            range: None,
        },
        y: Axis {
            label: "PSD [V²/Hz]".into(),
            log: true,
            range: None,
        },
        series,
        markers: Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_envelope_keeps_a_one_sample_spike_and_its_time() {
        let mut x = vec![0.0; 1000];
        x[537] = 5.0;
        x[12] = -1.0;
        let e = envelope(&x, 100, 100, 1000.0, 100);
        assert!(e.contains(&(0.537, 5.0)), "{e:?}");
        assert!(e.contains(&(0.012, -1.0)));
        assert!(e.len() <= 20);
        assert!(e.windows(2).all(|w| w[0].0 < w[1].0), "time goes forward");
    }
}
