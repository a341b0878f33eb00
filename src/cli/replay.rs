//! `modalrt log replay`: audit a log bit for bit, or run another set over its samples.

use modalrt::control::ParamSet;
use modalrt::log::LogFiles;
use modalrt::log::replay::{self, Mode, Replayed, Report};
use modalrt::log::replay_out::WhatIfWriter;
use modalrt::runtime::shared::args;
use std::path::PathBuf;

/// The options of `Replay`.
#[derive(Debug, clap::Args)]
pub struct LogReplayArgs {
    /// Log directory (or one .mrtlog file).
    pub path: PathBuf,
    /// What-if: run this parameter set over the logged samples instead of the log's own sets
    /// (open loop: the structure would have responded differently); without it, an audit.
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Start of the samples compared or written [s from the log's first sample] (the kernel
    /// runs from the log's start either way).
    #[arg(long, value_parser = args::non_negative)]
    pub from: Option<f64>,
    /// End of the samples compared or written [s from the log's first sample].
    #[arg(long, value_parser = args::positive)]
    pub to: Option<f64>,
    /// Where the computed commands and modal signals go — a .csv, a .h5, or a directory of
    /// .npy (one per column), with the logged version and whether each equals the logged.
    #[arg(long, short)]
    pub out: Option<PathBuf>,
    /// What-if: re-simulate the closed loop on this rig file's beam model (e.g.
    /// configs/sim.toml), driven by the logged stack disturbance, and print the predicted
    /// stack → acc peaks beside the ones measured in the log.
    #[arg(long, requires = "params", conflicts_with = "frd")]
    pub model: Option<PathBuf>,
    /// What-if: predict the closed loop from this FRD (inputs: the actuators then the stack;
    /// outputs: the sensors then acc) for the log's set and the what-if set, beside the peaks
    /// measured in the log.
    #[arg(long, requires = "params")]
    pub frd: Option<PathBuf>,
    /// Print the report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Runs `log replay`: exit 1 (an error) when an audit finds a difference.
pub fn run(a: LogReplayArgs) -> Result<(), Box<dyn std::error::Error>> {
    let log = LogFiles::open(&a.path)?;
    let name = a.path.display().to_string();
    let range = seq_range(&log, a.from, a.to)?;
    let set = match &a.params {
        Some(p) => Some(ParamSet::load(p)?),
        None => None,
    };
    let fs = log.header().map_or(10_000.0, |h| h.fs_hz);
    if let (Some(s), Some(p)) = (&set, &a.params)
        && (s.rate_hz - fs).abs() > 1e-9 * fs
    {
        let (r, p) = (s.rate_hz, p.display());
        return Err(format!("{p}: discretised for {r} Hz; {name} was recorded at {fs} Hz").into());
    }
    if let Some(o) = &a.out
        && let (Ok(o), Ok(l)) = (std::path::absolute(o), std::path::absolute(&a.path))
        && o.starts_with(&l)
    {
        return Err(format!(
            "--out {}: inside the log {name}; write it elsewhere",
            o.display()
        )
        .into());
    }
    let mode = set
        .clone()
        .map_or(Mode::Audit, |s| Mode::WhatIf(Box::new(s)));
    let mut out = match (&a.out, &set) {
        (Some(o), Some(s)) => Some(WhatIfWriter::create(o, s.n_actuators, s.channels.len())?),
        (Some(o), None) => {
            let l = log.verify()?.channels.unwrap_or(modalrt::log::Layout::NONE);
            Some(WhatIfWriter::create(o, l.n_act, l.n_modal)?)
        }
        (None, _) => None,
    };
    let mut sink = |r: &Replayed| {
        if let Some(w) = out.as_mut() {
            w.push(r);
        }
    };
    let t0 = std::time::Instant::now();
    let report =
        replay::replay(&log, mode, range, &mut sink).map_err(|e| format!("{name}: {e}"))?;
    let secs = t0.elapsed().as_secs_f64();
    if let (Some(w), Some(o)) = (out, &a.out) {
        let n = w.finish()?;
        modalrt::say!("wrote {} ({n} rows)", o.display());
    }
    let named = |e: modalrt::design::whatif::WhatIfError| format!("{name}: {e}");
    let sim = match (&set, &a.model, &a.frd) {
        (Some(s), Some(m), _) => {
            Some(modalrt::design::whatif::resimulate(&log, s, m, range).map_err(named)?)
        }
        (Some(s), None, Some(f)) => {
            Some(modalrt::design::whatif::predict(&log, s, f, range).map_err(named)?)
        }
        _ => None,
    };
    if a.json {
        let j = serde_json::json!({ "report": report, "closed_loop": sim, "seconds": secs });
        println!("{}", serde_json::to_string_pretty(&j)?);
    } else {
        print_report(&name, &report, fs, secs);
        if let Some(s) = &sim {
            print!("{s}");
        }
    }
    if report.replayed == 0 {
        let why = report.unreplayable_spans.first().map_or_else(
            || format!("{} rows in the range, none with a command", report.rows),
            |s| {
                format!(
                    "{} rows with a command, none replayable: {}",
                    report.unreplayable, s.reason
                )
            },
        );
        return Err(format!("{name}: nothing replayed ({why})").into());
    }
    if report.mode == "audit" && !report.all_equal() {
        return Err(format!(
            "{name}: {} of {} replayed commands differ from the logged ones (first at sample {})",
            report.differing,
            report.replayed,
            report.differences.first().map_or(0, |d| d.seq)
        )
        .into());
    }
    Ok(())
}

/// The seq range of `from`/`to` [s from the log's first sample].
fn seq_range(
    log: &LogFiles,
    from: Option<f64>,
    to: Option<f64>,
) -> Result<(u64, u64), Box<dyn std::error::Error>> {
    let fs = log.header().map_or(10_000.0, |h| h.fs_hz);
    let mut s = log.stream();
    let mut first = None;
    while first.is_none()
        && let Some(item) = s.next_item()?
    {
        if let modalrt::log::reader::Item::Rows(r) = item {
            first = r.first().map(|r| r.seq);
        }
    }
    let first = first.unwrap_or(0);
    let at = |t: f64| first.saturating_add((t * fs).round().min(u64::MAX as f64) as u64);
    let (lo, hi) = (from.map_or(first, at), to.map_or(u64::MAX, at));
    if hi < lo {
        return Err(format!(
            "--to {} s is before --from {} s",
            to.unwrap_or(0.0),
            from.unwrap_or(0.0)
        )
        .into());
    }
    Ok((lo, hi))
}

fn print_report(name: &str, r: &Report, fs: f64, secs: f64) {
    println!("{name}: {} of the log's rows, {}", r.rows, r.mode);
    println!(
        "  replayed {} commands in {secs:.2} s ({:.0}× real time): {} bit-equal, {} differing",
        r.replayed,
        r.rows as f64 / fs / secs.max(1e-9),
        r.bit_equal,
        r.differing
    );
    for d in r.differences.iter().take(10) {
        println!(
            "    sample {}: {}{} logged {:e}, replayed {:e}",
            d.seq, d.signal, d.channel, d.logged, d.replayed
        );
    }
    println!(
        "  rows without a command (the kernel did not step): {}",
        r.without_command
    );
    println!("  not replayable: {} rows with a command", r.unreplayable);
    for s in &r.unreplayable_spans {
        println!(
            "    samples {} … {} ({} rows): {}",
            s.first, s.last, s.rows, s.reason
        );
    }
    let starts: Vec<String> = r.loop_starts.iter().map(u64::to_string).collect();
    println!(
        "  loop processes answered from sample {}; the replay resumed from {} kernel states",
        if starts.is_empty() {
            "—".into()
        } else {
            starts.join(", ")
        },
        r.resumed
    );
    for (v, at) in &r.versions {
        println!("    version {v} from sample {at}");
    }
    for (seq, t) in &r.events {
        println!("    event at {seq}: {t}");
    }
    if r.gap_samples > 0 {
        println!(
            "  gaps: {} records, {} samples",
            r.gaps.len(),
            r.gap_samples
        );
    }
    if r.damaged > 0 || r.truncated_bytes > 0 {
        println!(
            "  damaged places skipped: {}, incomplete bytes: {}",
            r.damaged, r.truncated_bytes
        );
    }
    for n in &r.notes {
        println!("  note: {n}");
    }
    if r.mode == "what-if" {
        println!(
            "  note: open loop — the structure would have responded differently to these commands"
        );
    }
}
