//! `modalrt latency report`: the per-process summaries (`*_summary.json`) a run wrote, a
//! percentile plot of every `.hgrm` file (HdrHistogram's plotter convention: value against
//! 1/(1 − percentile) on log axes; the maximum drawn one decade past the last percentile), and
//! the latency budget of the round trip ([`budget`], [`crate::rt::budget`]) beside the bare
//! round trip ([`pingpong`]) as a table and as stacked bars.

use super::pingpong;
use crate::rt::budget;
use crate::rt::latency::{RunSummary, Summary, read_hgrm};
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
    /// A file could not be written.
    #[error("cannot write into {path}: {message}")]
    Write {
        /// The directory.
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
    let own_plot = format!("{}_", budget::PROCESS); // the budget has its stacked bars
    for p in files(dir, ".hgrm")?.into_iter().filter(|p| {
        !p.file_name()
            .and_then(|n| n.to_str())
            .is_some_and(|n| n.starts_with(&own_plot))
    }) {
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

/// One stage of the budget [µs].
#[derive(Debug, Clone, serde::Serialize)]
pub struct BudgetRow {
    /// Stage name ([`budget::STAGES`]).
    pub stage: String,
    /// What it holds.
    pub meaning: String,
    /// Median.
    pub p50_us: f64,
    /// 90th percentile.
    pub p90_us: f64,
    /// 99th percentile.
    pub p99_us: f64,
    /// Mean.
    pub mean_us: f64,
    /// Its mean as a share of the mean round trip (held: of nothing, `None`).
    pub share: Option<f64>,
}

/// The latency budget of a run, with the transport floor when one was measured.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Budget {
    /// Round trips recorded.
    pub round_trips: u64,
    /// The stages of the round trip, in path order, then `held` (not part of it).
    pub stages: Vec<BudgetRow>,
    /// The round trip, tick → command received in io.
    pub round_trip: BudgetRow,
    /// The sum of the round trip's stage means [µs] (= its mean but for the 1 ns floor of
    /// each stage).
    pub sum_of_means_us: f64,
    /// The bare iceoryx2 round trip measured beside it (`floor_summary.json`).
    pub floor: Option<Summary>,
    /// Round trip p50 / bare round trip p50.
    pub ratio_p50: Option<f64>,
}

fn budget_row(stage: &str, s: &Summary, round_trip_mean: Option<f64>) -> BudgetRow {
    let i = budget::STAGES.iter().position(|n| *n == stage);
    let us = |v: u64| v as f64 / 1e3;
    BudgetRow {
        stage: stage.into(),
        meaning: i.map_or("", |i| budget::MEANING[i]).into(),
        p50_us: us(s.p50_ns),
        p90_us: us(s.p90_ns),
        p99_us: us(s.p99_ns),
        mean_us: s.mean_ns / 1e3,
        share: round_trip_mean.map(|m| s.mean_ns / m.max(1e-9)),
    }
}

/// The budget among a run's summaries (`None` if the run recorded none: a box that owns the
/// tick, or an io of an older build).
pub fn budget(summaries: &[RunSummary]) -> Option<Budget> {
    let b = summaries.iter().find(|s| s.process == budget::PROCESS)?;
    let get = |name: &str| b.stages.iter().find(|(n, _)| n == name).map(|(_, s)| *s);
    let rt = get(budget::STAGES[budget::ROUND_TRIP])?;
    let mut stages = Vec::new();
    let mut sum = 0.0;
    for (i, name) in budget::STAGES.iter().enumerate().take(budget::ROUND_TRIP) {
        let Some(s) = get(name).filter(|s| s.count > 0) else {
            continue; // not stamped (`latency_budget = false`)
        };
        let part_of_it = i != budget::HELD;
        if part_of_it {
            sum += s.mean_ns / 1e3;
        }
        stages.push(budget_row(name, &s, part_of_it.then_some(rt.mean_ns)));
    }
    let floor = summaries
        .iter()
        .find(|s| s.process == pingpong::PROCESS)
        .and_then(|f| f.stages.first().map(|(_, s)| *s))
        .filter(|s| s.count > 0);
    Some(Budget {
        round_trips: rt.count,
        stages,
        round_trip: budget_row(budget::STAGES[budget::ROUND_TRIP], &rt, Some(rt.mean_ns)),
        sum_of_means_us: sum,
        ratio_p50: floor.map(|f| rt.p50_ns as f64 / f.p50_ns.max(1) as f64),
        floor,
    })
}

/// The budget as a table.
pub fn render_budget(b: &Budget) -> String {
    let mut out = format!(
        "latency budget of the sample → command path ({} round trips) [µs]\n{:<17} {:>8} {:>8} {:>8} {:>8} {:>6}  what\n",
        b.round_trips, "stage", "p50", "p90", "p99", "mean", "share"
    );
    let row = |r: &BudgetRow| {
        let share = r
            .share
            .map_or("-".to_string(), |s| format!("{:.0}%", 100.0 * s));
        format!(
            "{:<17} {:>8.3} {:>8.3} {:>8.3} {:>8.3} {:>6}  {}\n",
            r.stage, r.p50_us, r.p90_us, r.p99_us, r.mean_us, share, r.meaning
        )
    };
    for r in &b.stages {
        out.push_str(&row(r));
    }
    out.push_str(&row(&b.round_trip));
    if b.stages.is_empty() {
        out.push_str("(the stages were not stamped: the rig file says latency_budget = false)\n");
    } else {
        out.push_str(&format!(
            "(the stage means sum to {:.3} µs; percentiles do not add up)\n",
            b.sum_of_means_us
        ));
    }
    match (&b.floor, b.ratio_p50) {
        (Some(f), Some(r)) => out.push_str(&format!(
            "bare iceoryx2 round trip (floor, {} round trips): p50 {:.3} µs, p99 {:.3} µs → round trip / floor at p50: {r:.2}×\n",
            f.count,
            f.p50_ns as f64 / 1e3,
            f.p99_ns as f64 / 1e3
        )),
        _ => out.push_str("no floor measured (modalrt latency report DIR --with-floor)\n"),
    }
    out
}

/// The budget as stacked bars — p50, p90, p99 and mean of each stage of the round trip — with
/// the bare round trip's p50 as a line.
pub fn plot_budget(b: &Budget, out: &Path) -> Result<(), ReportError> {
    let stages: Vec<&BudgetRow> = b.stages.iter().filter(|r| r.share.is_some()).collect();
    let bars = crate::figure::Bars {
        title: format!(
            "Latency budget, tick → command in io ({} round trips; round trip p50 {:.2} µs)",
            b.round_trips, b.round_trip.p50_us
        ),
        width: 1000,
        x_label: "µs (stage percentiles stacked; only the means add up exactly)".into(),
        rows: vec!["p50".into(), "p90".into(), "p99".into(), "mean".into()],
        segments: stages
            .iter()
            .map(|r| {
                (
                    r.stage.clone(),
                    vec![r.p50_us, r.p90_us, r.p99_us, r.mean_us],
                )
            })
            .collect(),
        reference: b.floor.map(|f| {
            let v = f.p50_ns as f64 / 1e3;
            (format!("bare round trip p50 {v:.2} µs"), v)
        }),
    };
    crate::figure::write_bars(&bars, out).map_err(|message| ReportError::Plot {
        path: out.display().to_string(),
        message,
    })
}

/// Writes a measured floor into `dir` as `floor_summary.json`, with its `.hgrm`.
pub fn write_floor(dir: &Path, floor: &pingpong::Floor) -> Result<(), ReportError> {
    let set = crate::rt::latency::StageSet {
        process: pingpong::PROCESS.into(),
        stages: vec![floor.rtt.clone()],
        misses: floor.lost,
        cycles: floor.round_trips,
        watchdog_trips: 0,
    };
    set.write(dir).map_err(|e| ReportError::Write {
        path: dir.display().to_string(),
        message: e.to_string(),
    })
}
