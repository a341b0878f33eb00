//! `modalrt log verify | export | frd | plot`

use clap::Subcommand;
use modalrt::frf::{
    self,
    estimate::{WelchOptions, Window},
};
use modalrt::log::{LogFiles, LogReader, export, identify};
use modalrt::runtime::shared::args;
use std::path::PathBuf;

#[derive(Debug, Subcommand)]
pub enum LogCmd {
    /// Check every chunk's CRC and the sequence numbers; list the gaps.
    Verify(LogVerifyArgs),
    /// Export to CSV (MATLAB readtable, pandas), NumPy (.npy per column) or HDF5 (MATLAB
    /// h5read, h5py: a dataset per column, rate, names, units, gaps, events, parameter versions).
    Export(LogExportArgs),
    /// H1 estimate (Welch) from a logged run.
    Frd(LogFrdArgs),
    /// Draw channels over time (min/max envelope, gaps left open, parameter switches marked)
    /// and their power spectral densities, as .svg or .png.
    Plot(LogPlotArgs),
    /// Replay the log through the loop's own kernel: audit every command bit for bit
    /// against the sets the log recorded (exit 1 on a difference), or, with --params, what
    /// another set would have commanded on the same samples (--out), and its closed loop
    /// re-simulated (--model) or predicted (--frd).
    Replay(super::replay::LogReplayArgs),
    /// Record a rig on another machine through its bridge (the rig's `[bridge]`), into the
    /// same log format as its own logger: lossless when the network is, gaps explicit when not.
    Record(LogRecordArgs),
}

/// The options of `Record`.
#[derive(Debug, clap::Args)]
pub struct LogRecordArgs {
    /// Rig name.
    #[arg(long, default_value = "sim")]
    pub rig: String,
    /// Log directory (files log-00000.mrtlog, …).
    #[arg(long)]
    pub log_dir: PathBuf,
    /// Stop after this many seconds (default: at Ctrl-C).
    #[arg(long, value_parser = modalrt::runtime::shared::args::positive)]
    pub seconds: Option<f64>,
    /// When --log-dir holds another run's log: refuse, or log into <dir>.2, <dir>.3, …
    #[arg(long, value_enum, default_value_t = modalrt::log::writer::UsedDir::Refuse)]
    pub on_used_log_dir: modalrt::log::writer::UsedDir,
    #[command(flatten)]
    pub remote: super::remote::RemoteArgs,
}

/// The options of `Verify`.
#[derive(Debug, clap::Args)]
pub struct LogVerifyArgs {
    /// Log directory (or one .mrtlog file).
    pub path: PathBuf,
    /// JSON: {"samples", "first_seq", "last_seq", "gaps": [[first, len]], "crc_errors", …}.
    #[arg(long)]
    pub json: bool,
}

/// The options of `Export`.
#[derive(Debug, clap::Args)]
pub struct LogExportArgs {
    /// Log directory (or one .mrtlog file).
    pub path: PathBuf,
    /// CSV file to write.
    #[arg(long)]
    pub csv: Option<PathBuf>,
    /// Directory for one .npy per column.
    #[arg(long)]
    pub npy: Option<PathBuf>,
    /// HDF5 file to write.
    #[arg(long)]
    h5: Option<PathBuf>,
}

/// The options of `Frd`.
#[derive(Debug, clap::Args)]
pub struct LogFrdArgs {
    /// Log directory (or one .mrtlog file).
    pub path: PathBuf,
    /// Input columns, e.g. act1 or stack.
    #[arg(long, value_delimiter = ',', required = true)]
    pub inputs: Vec<String>,
    /// Output columns, e.g. sensor1,sensor2,acc.
    #[arg(long, value_delimiter = ',', required = true)]
    pub outputs: Vec<String>,
    /// Sample rate [Hz] (default: the rate recorded in the log; given, it must match it).
    #[arg(long, value_parser = args::positive)]
    pub fs: Option<f64>,
    /// Welch segment length (16 … 2^22).
    #[arg(long, default_value_t = 16384, value_parser = clap::value_parser!(u32).range(16..=1 << 22))]
    pub nperseg: u32,
    /// Overlap, a fraction in [0, 1).
    #[arg(long, default_value_t = 0.5, value_parser = args::fraction)]
    pub overlap: f64,
    /// Lowest frequency kept [Hz] (default: where the inputs' PSD rises above 60 dB under
    /// its peak: the band the run excited).
    #[arg(long, value_parser = args::non_negative)]
    pub f_min: Option<f64>,
    /// Highest frequency kept [Hz] (default: where the inputs' PSD falls 60 dB under its
    /// peak; beyond it S_uu is singular).
    #[arg(long, value_parser = args::band_edge)]
    pub f_max: Option<f64>,
    /// FRD file to write (.csv or .uff).
    #[arg(long, short)]
    pub out: PathBuf,
}

/// The options of `Plot`.
#[derive(Debug, clap::Args)]
pub struct LogPlotArgs {
    /// Log directory (or one .mrtlog file).
    pub path: PathBuf,
    /// Columns, e.g. stack,acc or sensor1,modal_u1 (`log export --csv` names them).
    #[arg(long, value_delimiter = ',', default_value = "stack,acc")]
    pub channels: Vec<String>,
    /// Start of the window [s from the first sample].
    #[arg(long, value_parser = args::non_negative)]
    pub from: Option<f64>,
    /// End of the window [s from the first sample].
    #[arg(long, value_parser = args::positive)]
    pub to: Option<f64>,
    /// Welch segment length for the PSD (16 … 2^22).
    #[arg(long, default_value_t = 8192, value_parser = clap::value_parser!(u32).range(16..=1 << 22))]
    pub nperseg: u32,
    /// Figure to write (.svg or .png).
    #[arg(long, short)]
    pub out: PathBuf,
}

pub fn run(cmd: LogCmd) -> Result<(), Box<dyn std::error::Error>> {
    match cmd {
        LogCmd::Verify(a) => verify(a),
        LogCmd::Export(a) => export(a),
        LogCmd::Frd(a) => frd(a),
        LogCmd::Plot(a) => plot(a),
        LogCmd::Record(a) => record(a),
        LogCmd::Replay(a) => super::replay::run(a),
    }
}

fn record(a: LogRecordArgs) -> Result<(), Box<dyn std::error::Error>> {
    use modalrt::runtime::bridge::remote::RemoteFeed;
    use modalrt::runtime::process::logger::{LoggerArgs, run_feed};
    use modalrt::runtime::shared::args::RigArgs;
    modalrt::runtime::shared::service::init_tracing();
    let rig = a
        .remote
        .connect(&a.rig)?
        .ok_or("log record records a rig on another machine: give --remote tcp/<host>:<port> (on the rig's own host, `modalrt up --log-dir` runs its logger)")?;
    let info = rig.info()?;
    let fs_hz = info["rate_hz"]
        .as_f64()
        .filter(|f| f.is_finite() && *f > 0.0 && *f <= 1e6);
    let fs_hz =
        fs_hz.ok_or_else(|| format!("the bridge at {} sent no valid rate_hz", rig.endpoint()))?;
    let feed = RemoteFeed::new(&rig)?;
    let mut opts = LoggerArgs::new(RigArgs::default(), a.log_dir.clone());
    opts.on_used_log_dir = a.on_used_log_dir;
    let run = modalrt::log::writer::RunInfo {
        run_id: modalrt::log::RunId::new(),
        rig: a.rig.clone(),
        fs_hz,
    };
    // at Ctrl-C or --seconds: samples end first, their commands (a block behind) 0.3 s later
    let signal = modalrt::rt::signals::termination_flag();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let (draining, flag) = (
        std::sync::Arc::clone(&feed.draining),
        std::sync::Arc::clone(&stop),
    );
    let end = a
        .seconds
        .map(|s| std::time::Instant::now() + std::time::Duration::from_secs_f64(s));
    std::thread::spawn(move || {
        use std::sync::atomic::Ordering::Relaxed;
        while !signal.load(Relaxed) && end.is_none_or(|e| std::time::Instant::now() < e) {
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        draining.store(true, Relaxed);
        std::thread::sleep(std::time::Duration::from_millis(300));
        flag.store(true, Relaxed);
    });
    let r = run_feed(Box::new(feed), &opts, run, &stop)?;
    modalrt::say!("recorded {r} from rig '{}' at {}", a.rig, rig.endpoint());
    Ok(())
}

fn verify(a: LogVerifyArgs) -> Result<(), Box<dyn std::error::Error>> {
    let LogVerifyArgs { path, json } = a;
    let v = LogFiles::open(&path)?.verify()?;
    if json {
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        print_verify(&path, &v);
    }
    if let Some((s, want)) = v.out_of_order.first() {
        return Err(format!(
            "{}: seq goes backwards or repeats ({} places, the first: {s} where {want} or later was due): not one run's log",
            path.display(),
            v.out_of_order_count
        )
        .into());
    }
    Ok(())
}

fn export(a: LogExportArgs) -> Result<(), Box<dyn std::error::Error>> {
    let LogExportArgs { path, csv, npy, h5 } = a;
    if csv.is_none() && npy.is_none() && h5.is_none() {
        return Err("give --csv FILE, --npy DIR and/or --h5 FILE".into());
    }
    let log = LogFiles::open(&path)?;
    if let Some(c) = csv {
        let n = export::csv(&log, &c, &mut rows_progress(&c))?;
        modalrt::say!("wrote {} ({n} rows)", c.display());
    }
    if let Some(d) = npy {
        let n = export::npy(&log, &d, &mut rows_progress(&d))?;
        modalrt::say!("wrote {} ({n} rows, one .npy per column)", d.display());
    }
    if let Some(h) = h5 {
        let n = modalrt::log::h5::h5(&log, &h, &mut rows_progress(&h))?;
        modalrt::say!("wrote {} ({n} rows, one dataset per column)", h.display());
    }
    Ok(())
}

fn frd(a: LogFrdArgs) -> Result<(), Box<dyn std::error::Error>> {
    let LogFrdArgs {
        path,
        inputs,
        outputs,
        fs,
        nperseg,
        overlap,
        f_min,
        f_max,
        out,
    } = a;
    let log = LogReader::open(&path)?;
    let fs = sample_rate(&path, fs, log.fs_hz())?;
    let v = log.verify();
    if !v.gaps.is_empty() || !v.unaccounted.is_empty() {
        modalrt::say!("warning: the log has gaps; H1 runs over the samples as recorded");
    }
    let opts = WelchOptions {
        nperseg: nperseg as usize,
        overlap,
        window: Window::Hann,
        detrend: true,
    };
    let band = match (f_min, f_max) {
        (Some(lo), Some(hi)) => (lo, hi),
        (lo, hi) => {
            let (a, b) = identify::excited_band(&log, &inputs, fs, opts.nperseg)?;
            let band = (lo.unwrap_or(a), hi.unwrap_or(b));
            modalrt::say!(
                "band {:.2} … {:.2} Hz: where the inputs are excited (--f-min/--f-max to choose)",
                band.0,
                band.1
            );
            band
        }
    };
    let frd = identify::h1(&log, &inputs, &outputs, fs, &opts, band)
        .map_err(|e| format!("{e} (--f-min/--f-max)"))?;
    frf::write(&frd, &out)?;
    modalrt::say!(
        "wrote {} ({} frequencies, {} × {}, with coherence)",
        out.display(),
        frd.len(),
        frd.ny(),
        frd.nu()
    );
    Ok(())
}

fn plot(a: LogPlotArgs) -> Result<(), Box<dyn std::error::Error>> {
    let LogPlotArgs {
        path,
        channels,
        from,
        to,
        nperseg,
        out,
    } = a;
    modalrt::figure::check_path(&out)?;
    let log = LogReader::open(&path)?;
    let opts = modalrt::log::plot::PlotOptions {
        channels,
        window: (from, to),
        nperseg: nperseg as usize,
    };
    let s = modalrt::log::plot::plot(&log, &opts, &out)
        .map_err(|e| format!("{}: {e}", path.display()))?;
    modalrt::say!(
        "wrote {} ({} samples in {} piece{}; PSD over {} segments)",
        out.display(),
        s.samples,
        s.pieces,
        if s.pieces == 1 { "" } else { "s" },
        s.psd_segments
    );
    Ok(())
}

/// An export's progress: a bar on a terminal, a line per quarter when stderr is not one.
fn rows_progress(out: &std::path::Path) -> impl FnMut(u64, u64) + use<> {
    use std::io::IsTerminal;
    let tty = std::io::stderr().is_terminal();
    let what = format!("writing {}", out.display());
    let bar = indicatif::ProgressBar::new(1);
    if let Ok(s) = indicatif::ProgressStyle::with_template(
        "{msg} [{bar:30}] {percent:>3}% {pos}/{len} rows ({eta} left)",
    ) {
        bar.set_style(s.progress_chars("=> "));
    }
    bar.set_message(what.clone());
    let mut quarter = 0;
    move |done, total| {
        bar.set_length(total.max(1));
        bar.set_position(done);
        if done >= total {
            bar.finish_and_clear();
        }
        let q = 4 * done / total.max(1);
        if !tty && q > quarter {
            quarter = q;
            modalrt::say!("{what}: {done} of {total} rows");
        }
    }
}

/// The sample rate for H1: the log's; an `--fs` that disagrees with it is refused.
fn sample_rate(
    path: &std::path::Path,
    given: Option<f64>,
    logged: Option<f64>,
) -> Result<f64, String> {
    match (given, logged) {
        (Some(g), Some(l)) if g != l => Err(format!(
            "{}: recorded at {l} Hz, --fs says {g} Hz",
            path.display()
        )),
        (_, Some(l)) => Ok(l),
        (Some(g), None) => Ok(g),
        (None, None) => Err(format!(
            "{}: the log holds no file header with a sample rate; give --fs",
            path.display()
        )),
    }
}

fn print_verify(path: &std::path::Path, v: &modalrt::log::Verify) {
    println!(
        "{}: run {} (rig '{}', {} Hz), {} files, {} samples, seq {} … {}, {} gaps ({} samples), {} CRC errors, {} unaccounted ranges ({} samples), {} events{}",
        path.display(),
        v.run_id.as_deref().unwrap_or("-"),
        v.rig.as_deref().unwrap_or("-"),
        v.fs_hz.unwrap_or(f64::NAN),
        v.files,
        v.samples,
        v.first_seq.map_or("-".into(), |s| s.to_string()),
        v.last_seq.map_or("-".into(), |s| s.to_string()),
        v.gap_records,
        v.gap_samples,
        v.crc_errors,
        v.unaccounted.len(),
        v.unaccounted_samples,
        v.events,
        if v.truncated_bytes > 0 {
            format!(", {} bytes of an incomplete last chunk", v.truncated_bytes)
        } else {
            String::new()
        }
    );
    for (f, l) in &v.gaps {
        println!("  gap: {l} samples from {f}");
    }
    for (f, l) in &v.unaccounted {
        println!("  lost (damaged chunk): {l} samples from {f}");
    }
    for (s, want) in &v.out_of_order {
        println!("  out of order: seq {s} where {want} or later was due");
    }
    for i in &v.missing_files {
        println!("  missing file: {}", modalrt::log::writer::file_name(*i));
    }
    if v.missing_at_start > 0 {
        println!(
            "  INCOMPLETE: the first {} samples io published are missing from the log",
            v.missing_at_start
        );
    }
    match (v.ended, &v.end_of_run, v.missing_at_end) {
        (true, Some(e), 0) if v.missing_at_start == 0 => println!(
            "  end of run: io published {} samples; the log accounts for every one",
            e.io_published
        ),
        (true, Some(_), 0) => {}
        (true, Some(e), n) => println!(
            "  INCOMPLETE: io published {} samples up to seq {}; the last {n} are missing from the log",
            e.io_published,
            e.io_last_seq.unwrap_or(0)
        ),
        (true, None, _) => {
            println!("  end of run: io did not report its last sample (killed or failed)")
        }
        (false, ..) => println!(
            "  the run did not end cleanly: no end-of-run record (modalrt up was killed, or the run is still going)"
        ),
    }
}
