//! Exports: CSV (MATLAB `readtable`, pandas) and NumPy `.npy` (one file per column), streamed
//! in constant memory: a first pass counts the rows and finds the widest layout, a second
//! writes them (no more than counted, so a log still being written exports consistently).
//! Numbers are written losslessly (shortest round-trip decimal; `.npy` is the raw binary).

use super::format::{Layout, Row};
use super::reader::{Item, LogFiles, LogReadError};
use std::io::{BufWriter, Write};
use std::path::Path;

/// Why an export failed.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The log could not be read.
    #[error(transparent)]
    Read(#[from] LogReadError),
    /// An output could not be written.
    #[error("{path}: {source}")]
    Write {
        /// The output.
        path: String,
        /// Why.
        source: std::io::Error,
    },
}

fn write_err(path: &Path) -> impl Fn(std::io::Error) -> ExportError + '_ {
    move |source| ExportError::Write {
        path: path.display().to_string(),
        source,
    }
}

/// The row's signal values in export column order (after seq and t_sample_ns, before
/// param_version), each channel group padded with NaN to `l`'s counts.
pub fn signal_values(r: &Row, l: Layout) -> Vec<f64> {
    let mut v = Vec::with_capacity(l.n_act + l.n_sens + 2 + 2 * l.n_modal);
    let pad = |v: &mut Vec<f64>, x: &[f64], n: usize| {
        v.extend((0..n).map(|i| x.get(i).copied().unwrap_or(f64::NAN)));
    };
    pad(&mut v, &r.act, l.n_act);
    v.push(r.stack);
    pad(&mut v, &r.sensors, l.n_sens);
    v.push(r.acc);
    pad(&mut v, &r.modal_y, l.n_modal);
    pad(&mut v, &r.modal_u, l.n_modal);
    if l.commands {
        pad(&mut v, &r.cmd, l.n_act);
        pad(&mut v, &r.exc, l.n_act);
    }
    v
}

/// The row's values in the order of [`Layout::columns`] of `l`, as f64.
pub fn row_values(r: &Row, l: Layout) -> Vec<f64> {
    let mut v = vec![r.seq as f64, r.t_sample_ns as f64];
    v.extend(signal_values(r, l));
    v.extend(integer_tail(r, l).into_iter().map(|x| x as f64));
    v
}

/// param_version, t_cmd_rx_ns, t_cmd_tx_ns, flags, has_command (and loop_cycle when `l` has
/// commands).
pub(super) fn integer_tail(r: &Row, l: Layout) -> Vec<u64> {
    let mut v = vec![
        r.param_version,
        r.t_cmd_rx_ns,
        r.t_cmd_tx_ns,
        r.flags as u64,
        u64::from(r.has_command),
    ];
    if l.commands {
        v.push(r.loop_cycle);
    }
    v
}

/// Called with (rows written, rows in all) after each chunk of an export.
pub type OnRows<'a> = &'a mut dyn FnMut(u64, u64);

/// Streams at most `n` rows of the log to `f`, telling `progress` after each chunk.
pub(super) fn each_row(
    log: &LogFiles,
    n: u64,
    progress: OnRows,
    mut f: impl FnMut(&Row) -> Result<(), ExportError>,
) -> Result<(), ExportError> {
    let mut s = log.stream();
    let mut left = n;
    while left > 0
        && let Some(item) = s.next_item()?
    {
        if let Item::Rows(rows) = item {
            for r in rows.iter().take(left as usize) {
                f(r)?;
                left -= 1;
            }
            progress(n - left, n);
        }
    }
    Ok(())
}

/// Writes every row as CSV with the header of [`Layout::columns`] of the widest layout (rows
/// with fewer modal channels, e.g. before a parameter set was active, get `NaN` there).
/// Integers (seq, timestamps, version, flags) are written as integers. Returns the rows.
pub fn csv(log: &LogFiles, out: &Path, progress: OnRows) -> Result<u64, ExportError> {
    let v = log.verify()?;
    let e = write_err(out);
    let mut f = BufWriter::new(std::fs::File::create(out).map_err(&e)?);
    let Some(layout) = v.channels else {
        writeln!(f, "seq").map_err(&e)?;
        return Ok(0);
    };
    writeln!(f, "{}", layout.columns().join(",")).map_err(&e)?;
    each_row(log, v.samples, progress, |r| {
        let mut put = || -> std::io::Result<()> {
            write!(f, "{},{}", r.seq, r.t_sample_ns)?;
            for x in signal_values(r, layout) {
                write!(f, ",{x}")?;
            }
            for x in integer_tail(r, layout) {
                write!(f, ",{x}")?;
            }
            writeln!(f)
        };
        put().map_err(&e)
    })?;
    f.flush().map_err(&e)?;
    Ok(v.samples)
}

fn npy_header(descr: &str, n: u64) -> Vec<u8> {
    npy_header_of(descr, &n.to_string())
}

/// A NumPy v1 header of a one-dimensional array of `shape` elements (its text: a writer that
/// patches the count in at the end pads it to a fixed width).
pub(super) fn npy_header_of(descr: &str, shape: &str) -> Vec<u8> {
    let dict = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': ({shape},), }}");
    let mut h = dict.into_bytes();
    // magic (6) + version (2) + len (2) + header, padded with spaces to a multiple of 64, ending in \n
    let total = 10 + h.len() + 1;
    let pad = (64 - total % 64) % 64;
    h.extend(std::iter::repeat_n(b' ', pad));
    h.push(b'\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(h.len() as u16).to_le_bytes());
    out.extend(h);
    out
}

/// Writes one `.npy` per column into `dir` (`<column>.npy`): `<u8` for seq, timestamps,
/// version, flags and has_command, `<f8` for the signals. Returns the rows.
pub fn npy(log: &LogFiles, dir: &Path, progress: OnRows) -> Result<u64, ExportError> {
    let v = log.verify()?;
    std::fs::create_dir_all(dir).map_err(write_err(dir))?;
    let Some(layout) = v.channels else {
        return Ok(0);
    };
    let cols = layout.columns();
    let nf = layout.n_signals(); // the f64 columns
    let mut outs = Vec::with_capacity(cols.len());
    for (c, name) in cols.iter().enumerate() {
        let path = dir.join(format!("{name}.npy"));
        let mut f = BufWriter::new(std::fs::File::create(&path).map_err(write_err(&path))?);
        let float = (2..2 + nf).contains(&c);
        f.write_all(&npy_header(if float { "<f8" } else { "<u8" }, v.samples))
            .map_err(write_err(&path))?;
        outs.push((path, f));
    }
    let mut put = |c: usize, b: [u8; 8]| outs[c].1.write_all(&b).map_err(write_err(&outs[c].0));
    each_row(log, v.samples, progress, |r| {
        put(0, r.seq.to_le_bytes())?;
        put(1, r.t_sample_ns.to_le_bytes())?;
        for (i, x) in signal_values(r, layout).into_iter().enumerate() {
            put(2 + i, x.to_le_bytes())?;
        }
        for (i, x) in integer_tail(r, layout).into_iter().enumerate() {
            put(2 + nf + i, x.to_le_bytes())?;
        }
        Ok(())
    })?;
    for (p, mut f) in outs {
        f.flush().map_err(write_err(&p))?;
    }
    Ok(v.samples)
}
