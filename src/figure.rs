//! Figures as data, drawn by one renderer into SVG or PNG (plotters; the font, DejaVu Sans, is
//! built into the binary: nothing is looked up on the machine or the network). A figure is a
//! column of panels; a panel has line series over linear or log axes, vertical markers (modes,
//! parameter switches) and a legend strip above it that never covers the data. A NaN in a
//! series breaks its line — a gap is never bridged. Log axes label 1, 2 and 5 of each decade
//! only, so labels never run into one another. Another file extension than `.svg` or `.png` is
//! refused with one line, never written under a wrong name.

use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

/// A figure: panels stacked vertically.
#[derive(Debug, Clone, Default)]
pub struct Figure {
    /// Width [px].
    pub width: u32,
    /// The panels, top first.
    pub panels: Vec<Panel>,
}

/// One chart.
#[derive(Debug, Clone, Default)]
pub struct Panel {
    /// Caption (may be empty).
    pub title: String,
    /// Height [px].
    pub height: u32,
    /// Horizontal axis.
    pub x: Axis,
    /// Vertical axis.
    pub y: Axis,
    /// Lines.
    pub series: Vec<Series>,
    /// Vertical lines with a label (a mode, a parameter switch).
    pub markers: Vec<Marker>,
}

/// An axis.
#[derive(Debug, Clone, Default)]
pub struct Axis {
    /// Label with its unit.
    pub label: String,
    /// Logarithmic.
    pub log: bool,
    /// Fixed range; none: from the data, padded.
    pub range: Option<(f64, f64)>,
}

/// A line.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend text (empty: not in the legend).
    pub label: String,
    /// Colour.
    pub color: RGBColor,
    /// Stroke width [px].
    pub width: u32,
    /// Dashed (a prediction, a reference).
    pub dashed: bool,
    /// (x, y); a NaN y breaks the line.
    pub points: Vec<(f64, f64)>,
}

/// A vertical marker.
#[derive(Debug, Clone)]
pub struct Marker {
    /// Where.
    pub x: f64,
    /// Its label, written at the top.
    pub label: String,
}

/// Colours in the order series take them.
pub const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];

static FONT: std::sync::Once = std::sync::Once::new();

fn font() {
    FONT.call_once(|| {
        let bytes: &'static [u8] = include_bytes!("../assets/DejaVuSans.ttf");
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, bytes);
    });
}

fn err(e: impl std::fmt::Display) -> String {
    e.to_string()
}

impl Series {
    /// A solid line of `width` px.
    pub fn line(label: &str, color: RGBColor, width: u32, points: Vec<(f64, f64)>) -> Self {
        Series {
            label: label.into(),
            color,
            width,
            dashed: false,
            points,
        }
    }

    /// The same, dashed.
    pub fn dashed(mut self) -> Self {
        self.dashed = true;
        self
    }
}

/// The figure format `path` names (`.svg`, `.png`): check before long work.
pub fn check_path(path: &Path) -> Result<(), String> {
    format(path).map(|_| ())
}

/// Whether `path` is an SVG (else a PNG); any other extension is refused.
fn format(path: &Path) -> Result<bool, String> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("svg") => Ok(true),
        Some("png") => Ok(false),
        _ => Err(format!(
            "{}: a figure is written as .svg or .png (PDF: convert the SVG, e.g. rsvg-convert -f pdf)",
            path.display()
        )),
    }
}

/// Writes `fig` to `path`: SVG for `.svg`, PNG for `.png`; any other extension is refused.
pub fn write(fig: &Figure, path: &Path) -> Result<(), String> {
    let svg = format(path)?;
    font();
    let h: u32 = fig.panels.iter().map(|p| p.height).sum::<u32>().max(1);
    let w = fig.width.max(200);
    let drawn = if svg {
        render(fig, SVGBackend::new(path, (w, h)).into_drawing_area())
    } else {
        render(fig, BitMapBackend::new(path, (w, h)).into_drawing_area())
    };
    drawn.map_err(|e| format!("{}: {e}", path.display()))
}

fn render<DB: DrawingBackend>(fig: &Figure, root: DrawingArea<DB, Shift>) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(err)?;
    let mut rest = root.clone();
    for p in &fig.panels {
        let (area, below) = rest.split_vertically(p.height);
        panel(&area, p)?;
        rest = below;
    }
    root.present().map_err(err)
}

/// The finite range of some values, padded by 5 % (log: positive ones, padded by a factor).
fn range(values: impl Iterator<Item = f64>, log: bool) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite() && (!log || *v > 0.0))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if !lo.is_finite() {
        return if log { (1.0, 10.0) } else { (0.0, 1.0) };
    }
    if log {
        return (lo / 1.2, (hi * 1.2).max(lo * 2.0));
    }
    let pad = ((hi - lo) * 0.05).max(1e-12 + lo.abs() * 1e-3);
    (lo - pad, hi + pad)
}

/// A tick label of a log axis: 1, 2 and 5 of each decade, nothing between.
pub fn log_label(v: f64) -> String {
    if !(v > 0.0) {
        return String::new();
    }
    let m = v / 10f64.powf(v.log10().floor());
    if [1.0, 2.0, 5.0].iter().any(|k| (m - k).abs() < 1e-6 * k) {
        short(v)
    } else {
        String::new()
    }
}

/// A number in few characters: 0.5, 20, 1k, 2.5e-05.
pub fn short(v: f64) -> String {
    let a = v.abs();
    if a >= 1e4 || (a < 1e-3 && a > 0.0) {
        format!("{v:.1e}")
    } else if a >= 1000.0 && (v / 1000.0).fract() == 0.0 {
        format!("{}k", v / 1000.0)
    } else if v.fract() == 0.0 {
        format!("{v:.0}")
    } else {
        format!("{}", (v * 1000.0).round() / 1000.0)
    }
}

/// The lines of a series, split at NaNs.
fn pieces(points: &[(f64, f64)]) -> Vec<&[(f64, f64)]> {
    points
        .split(|p| !p.1.is_finite() || !p.0.is_finite())
        .filter(|s| !s.is_empty())
        .collect()
}

fn panel<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, p: &Panel) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let (legend, chart_area) =
        area.split_vertically(if p.series.iter().any(|s| !s.label.is_empty()) {
            24
        } else {
            0
        });
    draw_legend(&legend, &p.series)?;
    let xs = p.series.iter().flat_map(|s| s.points.iter().map(|q| q.0));
    let ys = p.series.iter().flat_map(|s| s.points.iter().map(|q| q.1));
    let (x0, x1) = p.x.range.unwrap_or_else(|| range(xs, p.x.log));
    let (y0, y1) = p.y.range.unwrap_or_else(|| range(ys, p.y.log));
    match (p.x.log, p.y.log) {
        (true, true) => chart(&chart_area, p, (x0..x1).log_scale(), (y0..y1).log_scale()),
        (true, false) => chart(&chart_area, p, (x0..x1).log_scale(), y0..y1),
        (false, true) => chart(&chart_area, p, x0..x1, (y0..y1).log_scale()),
        (false, false) => chart(&chart_area, p, x0..x1, y0..y1),
    }
}

fn chart<DB, X, Y>(area: &DrawingArea<DB, Shift>, p: &Panel, x: X, y: Y) -> Result<(), String>
where
    DB: DrawingBackend,
    DB::ErrorType: 'static,
    X: plotters::coord::ranged1d::AsRangedCoord<Value = f64>,
    Y: plotters::coord::ranged1d::AsRangedCoord<Value = f64>,
    X::CoordDescType: plotters::coord::ranged1d::ValueFormatter<f64>,
    Y::CoordDescType: plotters::coord::ranged1d::ValueFormatter<f64>,
{
    let mut c = ChartBuilder::on(area)
        .caption(&p.title, ("sans-serif", 16))
        .margin(8)
        .x_label_area_size(if p.x.label.is_empty() { 20 } else { 40 })
        .y_label_area_size(64)
        .build_cartesian_2d(x, y)
        .map_err(err)?;
    let (xlog, ylog) = (p.x.log, p.y.log);
    let fx = move |v: &f64| if xlog { log_label(*v) } else { short(*v) };
    let fy = move |v: &f64| if ylog { log_label(*v) } else { short(*v) };
    c.configure_mesh()
        .x_desc(p.x.label.as_str())
        .y_desc(p.y.label.as_str())
        .x_labels(12)
        .y_labels(8)
        .x_label_formatter(&fx)
        .y_label_formatter(&fy)
        .label_style(("sans-serif", 12))
        .draw()
        .map_err(err)?;
    let (ylo, yhi) = (c.y_range().start, c.y_range().end);
    for m in &p.markers {
        c.draw_series(DashedLineSeries::new(
            [(m.x, ylo), (m.x, yhi)],
            4,
            4,
            RGBColor(120, 120, 120).stroke_width(1),
        ))
        .map_err(err)?;
        c.draw_series(std::iter::once(Text::new(
            m.label.clone(),
            (m.x, yhi),
            ("sans-serif", 12).into_font().color(&RGBColor(80, 80, 80)),
        )))
        .map_err(err)?;
    }
    for s in &p.series {
        let style = s.color.stroke_width(s.width.max(1));
        for piece in pieces(&s.points) {
            if s.dashed {
                c.draw_series(DashedLineSeries::new(piece.iter().copied(), 6, 4, style))
                    .map_err(err)?;
            } else {
                c.draw_series(LineSeries::new(piece.iter().copied(), style))
                    .map_err(err)?;
            }
        }
    }
    Ok(())
}

fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    series: &[Series],
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let mut x = 72i32;
    for s in series.iter().filter(|s| !s.label.is_empty()) {
        let y = 12i32;
        let style = s.color.stroke_width(s.width.max(1));
        area.draw(&PathElement::new(vec![(x, y), (x + 22, y)], style))
            .map_err(err)?;
        let f: TextStyle = ("sans-serif", 13).into_font().into();
        area.draw(&Text::new(s.label.clone(), (x + 28, y - 7), f.clone()))
            .map_err(err)?;
        let (w, _) = area.estimate_text_size(&s.label, &f).map_err(err)?;
        x += 28 + w as i32 + 18;
    }
    Ok(())
}

/// Degrees of a complex value's phase, unwrapped along a series (no ±180° jumps).
pub fn unwrapped_phase_deg(values: &[num_complex::Complex64]) -> Vec<f64> {
    let mut out: Vec<f64> = Vec::with_capacity(values.len());
    let mut prev_raw = 0.0;
    for v in values {
        let raw = v.arg().to_degrees();
        let q = match out.last() {
            None => raw,
            Some(last) => last + ((raw - prev_raw + 180.0).rem_euclid(360.0) - 180.0),
        };
        out.push(q);
        prev_raw = raw;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use num_complex::Complex64;

    #[test]
    fn log_axes_label_1_2_5_and_short_numbers() {
        let labels: Vec<String> = [1.0, 1.5, 2.0, 3.0, 5.0, 10.0, 90.0, 100.0, 2000.0]
            .iter()
            .map(|v| log_label(*v))
            .collect();
        assert_eq!(labels, ["1", "", "2", "", "5", "10", "", "100", "2k"]);
        assert_eq!(
            (short(0.25), short(1e308), short(12.0)),
            ("0.25".into(), "1.0e308".into(), "12".into())
        );
    }

    #[test]
    fn the_phase_is_unwrapped_across_180_degrees() {
        let v: Vec<Complex64> = (0..400)
            .map(|k| Complex64::from_polar(1.0, -(k as f64) * 0.02))
            .collect();
        let p = unwrapped_phase_deg(&v);
        assert!(
            (p[399] - (-399.0 * 0.02f64).to_degrees()).abs() < 1e-9,
            "{}",
            p[399]
        );
        assert!(p.windows(2).all(|w| (w[1] - w[0]).abs() < 2.0), "no jumps");
    }

    #[test]
    fn svg_and_png_are_written_and_another_extension_is_refused() {
        let t = tempfile::tempdir().unwrap();
        let fig = Figure {
            width: 400,
            panels: vec![Panel {
                title: "t".into(),
                height: 300,
                x: Axis {
                    label: "f [Hz]".into(),
                    log: true,
                    range: None,
                },
                y: Axis::default(),
                series: vec![Series::line(
                    "a",
                    PALETTE[0],
                    2,
                    vec![(1.0, 1.0), (10.0, f64::NAN), (100.0, 3.0), (1000.0, 2.0)],
                )],
                markers: vec![Marker {
                    x: 50.0,
                    label: "3".into(),
                }],
            }],
        };
        write(&fig, &t.path().join("a.svg")).unwrap();
        write(&fig, &t.path().join("a.png")).unwrap();
        let png = std::fs::read(t.path().join("a.png")).unwrap();
        assert_eq!(&png[1..4], b"PNG", "a real PNG, not an SVG under its name");
        let svg = std::fs::read_to_string(t.path().join("a.svg")).unwrap();
        assert!(svg.starts_with("<svg") || svg.contains("<svg"));
        let e = write(&fig, &t.path().join("a.pdf")).unwrap_err();
        assert!(
            e.contains("a.pdf: a figure is written as .svg or .png"),
            "{e}"
        );
        assert!(!t.path().join("a.pdf").exists());
    }
}

/// A stacked horizontal bar chart: one bar per row, made of the same segments in each row
/// (a latency budget: a row per statistic, a segment per stage), with an optional reference
/// line across all rows (the transport floor).
#[derive(Debug, Clone, Default)]
pub struct Bars {
    /// Caption.
    pub title: String,
    /// Width [px] (the height follows from the rows and the legend).
    pub width: u32,
    /// The value axis' label with its unit.
    pub x_label: String,
    /// Row names, top first.
    pub rows: Vec<String>,
    /// Segments in stacking order: (legend text, one value ≥ 0 per row).
    pub segments: Vec<(String, Vec<f64>)>,
    /// A vertical reference line: (label, value).
    pub reference: Option<(String, f64)>,
}

/// Writes `bars` to `path` (`.svg` or `.png`; any other extension is refused).
pub fn write_bars(bars: &Bars, path: &Path) -> Result<(), String> {
    let svg = format(path)?;
    font();
    let legend_rows = bars.segments.len().div_ceil(3) as u32;
    let h = 80 + 48 * bars.rows.len().max(1) as u32 + 20 * legend_rows;
    let w = bars.width.max(400);
    let drawn = if svg {
        render_bars(bars, SVGBackend::new(path, (w, h)).into_drawing_area())
    } else {
        render_bars(bars, BitMapBackend::new(path, (w, h)).into_drawing_area())
    };
    drawn.map_err(|e| format!("{}: {e}", path.display()))
}

fn render_bars<DB: DrawingBackend>(b: &Bars, root: DrawingArea<DB, Shift>) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(err)?;
    let legend_h = 20 * b.segments.len().div_ceil(3) as u32 + 8;
    let (chart_area, legend) = root.split_vertically(root.dim_in_pixel().1 - legend_h);
    let n = b.rows.len().max(1);
    let total = |r: usize| -> f64 {
        b.segments
            .iter()
            .map(|s| s.1.get(r).copied().unwrap_or(0.0))
            .filter(|v| v.is_finite() && *v > 0.0)
            .sum()
    };
    let reference = b.reference.as_ref().map_or(0.0, |r| r.1);
    let xmax = (0..n).map(total).fold(reference, f64::max).max(1e-9) * 1.08;
    let rows = b.rows.clone();
    let fy = move |v: &f64| {
        let i = (n as f64 - 0.5 - *v).round();
        if (*v - (n as f64 - 0.5 - i)).abs() < 1e-6 && i >= 0.0 && (i as usize) < rows.len() {
            rows[i as usize].clone()
        } else {
            String::new()
        }
    };
    let mut c = ChartBuilder::on(&chart_area)
        .caption(&b.title, ("sans-serif", 16))
        .margin(8)
        .x_label_area_size(40)
        .y_label_area_size(110)
        .build_cartesian_2d(0.0..xmax, 0.0..n as f64)
        .map_err(err)?;
    c.configure_mesh()
        .disable_y_mesh()
        .x_desc(b.x_label.as_str())
        .x_labels(10)
        .x_label_formatter(&|v: &f64| short(*v))
        .y_labels(2 * n + 1)
        .y_label_formatter(&fy)
        .label_style(("sans-serif", 12))
        .draw()
        .map_err(err)?;
    for r in 0..n {
        let (y0, y1) = ((n - 1 - r) as f64 + 0.2, (n - 1 - r) as f64 + 0.8);
        let mut x = 0.0;
        for (i, (_, values)) in b.segments.iter().enumerate() {
            let v = values.get(r).copied().unwrap_or(0.0);
            if !(v.is_finite() && v > 0.0) {
                continue;
            }
            let color = PALETTE[i % PALETTE.len()].mix(if i < PALETTE.len() { 0.9 } else { 0.5 });
            c.draw_series(std::iter::once(Rectangle::new(
                [(x, y0), (x + v, y1)],
                color.filled(),
            )))
            .map_err(err)?;
            x += v;
        }
    }
    if let Some((label, v)) = &b.reference {
        c.draw_series(DashedLineSeries::new(
            [(*v, 0.0), (*v, n as f64)],
            5,
            4,
            BLACK.stroke_width(2),
        ))
        .map_err(err)?;
        c.draw_series(std::iter::once(Text::new(
            label.clone(),
            (*v, n as f64),
            ("sans-serif", 12).into_font(),
        )))
        .map_err(err)?;
    }
    bar_legend(&legend, &b.segments)?;
    root.present().map_err(err)
}

fn bar_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    segments: &[(String, Vec<f64>)],
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let col_w = (area.dim_in_pixel().0 as i32 - 120) / 3;
    for (i, (label, _)) in segments.iter().enumerate() {
        let (x, y) = (110 + col_w * (i % 3) as i32, 4 + 20 * (i / 3) as i32);
        let color = PALETTE[i % PALETTE.len()].mix(if i < PALETTE.len() { 0.9 } else { 0.5 });
        area.draw(&Rectangle::new([(x, y), (x + 14, y + 12)], color.filled()))
            .map_err(err)?;
        area.draw(&Text::new(
            label.clone(),
            (x + 20, y),
            ("sans-serif", 13).into_font(),
        ))
        .map_err(err)?;
    }
    Ok(())
}
