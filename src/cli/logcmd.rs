//! `modalrt log verify | export | frd`

use clap::Subcommand;
use modalrt::frf::{
    self,
    estimate::{WelchOptions, Window},
};
use modalrt::log::{LogFiles, LogReader, export, identify};
use modalrt::runtime::args;
use std::path::PathBuf;

#[derive(Debug, Subcommand)]
pub enum LogCmd {
    /// Check every chunk's CRC and the sequence numbers; list the gaps.
    Verify {
        /// Log directory (or one .mrtlog file).
        path: PathBuf,
        /// JSON: {"samples", "first_seq", "last_seq", "gaps": [[first, len]], "crc_errors", …}.
        #[arg(long)]
        json: bool,
    },
    /// Export to CSV (MATLAB readtable, pandas), NumPy (.npy per column) or HDF5 (MATLAB
    /// h5read, h5py: a dataset per column, rate, names, units, gaps, events, parameter versions).
    Export {
        /// Log directory (or one .mrtlog file).
        path: PathBuf,
        /// CSV file to write.
        #[arg(long)]
        csv: Option<PathBuf>,
        /// Directory for one .npy per column.
        #[arg(long)]
        npy: Option<PathBuf>,
        /// HDF5 file to write.
        #[arg(long)]
        h5: Option<PathBuf>,
    },
    /// H1 estimate (Welch) from a logged run.
    Frd {
        /// Log directory (or one .mrtlog file).
        path: PathBuf,
        /// Input columns, e.g. act1 or stack.
        #[arg(long, value_delimiter = ',', required = true)]
        inputs: Vec<String>,
        /// Output columns, e.g. sensor1,sensor2,acc.
        #[arg(long, value_delimiter = ',', required = true)]
        outputs: Vec<String>,
        /// Sample rate [Hz] (default: the rate recorded in the log; given, it must match it).
        #[arg(long, value_parser = args::positive)]
        fs: Option<f64>,
        /// Welch segment length (16 … 2^22).
        #[arg(long, default_value_t = 16384, value_parser = clap::value_parser!(u32).range(16..=1 << 22))]
        nperseg: u32,
        /// Overlap, a fraction in [0, 1).
        #[arg(long, default_value_t = 0.5, value_parser = args::fraction)]
        overlap: f64,
        /// Lowest frequency kept [Hz].
        #[arg(long, default_value_t = 0.0, value_parser = args::non_negative)]
        f_min: f64,
        /// Highest frequency kept [Hz] (default: Nyquist).
        #[arg(long, default_value_t = f64::INFINITY, value_parser = args::band_edge)]
        f_max: f64,
        /// FRD file to write (.csv or .uff).
        #[arg(long, short)]
        out: PathBuf,
    },
}

pub fn run(cmd: LogCmd) -> Result<(), Box<dyn std::error::Error>> {
    match cmd {
        LogCmd::Verify { path, json } => {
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
        LogCmd::Export { path, csv, npy, h5 } => {
            if csv.is_none() && npy.is_none() && h5.is_none() {
                return Err("give --csv FILE, --npy DIR and/or --h5 FILE".into());
            }
            let log = LogFiles::open(&path)?;
            if let Some(c) = csv {
                let n = export::csv(&log, &c)?;
                eprintln!("wrote {} ({n} rows)", c.display());
            }
            if let Some(d) = npy {
                let n = export::npy(&log, &d)?;
                eprintln!("wrote {} ({n} rows, one .npy per column)", d.display());
            }
            if let Some(h) = h5 {
                let n = modalrt::log::h5::h5(&log, &h)?;
                eprintln!("wrote {} ({n} rows, one dataset per column)", h.display());
            }
            Ok(())
        }
        LogCmd::Frd {
            path,
            inputs,
            outputs,
            fs,
            nperseg,
            overlap,
            f_min,
            f_max,
            out,
        } => {
            let log = LogReader::open(&path)?;
            let fs = sample_rate(&path, fs, log.fs_hz())?;
            let v = log.verify();
            if !v.gaps.is_empty() || !v.unaccounted.is_empty() {
                eprintln!("warning: the log has gaps; H1 runs over the samples as recorded");
            }
            let opts = WelchOptions {
                nperseg: nperseg as usize,
                overlap,
                window: Window::Hann,
                detrend: true,
            };
            let frd = identify::h1(&log, &inputs, &outputs, fs, &opts, (f_min, f_max))?;
            frf::write(&frd, &out)?;
            eprintln!(
                "wrote {} ({} frequencies, {} × {}, with coherence)",
                out.display(),
                frd.len(),
                frd.ny(),
                frd.nu()
            );
            Ok(())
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
    match (v.ended, &v.end_of_run, v.missing_at_end) {
        (true, Some(e), 0) => println!(
            "  end of run: io published {} samples; the log accounts for every one",
            e.io_published
        ),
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
