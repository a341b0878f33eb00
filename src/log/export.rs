//! Exports: CSV (MATLAB `readtable`, pandas) and NumPy `.npy` (one file per column).
//! Numbers are written losslessly (shortest round-trip decimal; `.npy` is the raw binary).

use super::format::Row;
use super::reader::LogReader;
use std::io::Write;
use std::path::Path;

/// The row's values in export column order, up to the modal channels (`n_modal` each of
/// modal_y and modal_u, NaN-padded), as f64.
pub fn row_values(r: &Row, n_modal: usize) -> Vec<f64> {
    let mut v = vec![r.seq as f64, r.t_sample_ns as f64];
    v.extend(&r.act);
    v.push(r.stack);
    v.extend(&r.sensors);
    v.push(r.acc);
    let m = |x: &[f64], i: usize| x.get(i).copied().unwrap_or(f64::NAN);
    v.extend((0..n_modal).map(|i| m(&r.modal_y, i)));
    v.extend((0..n_modal).map(|i| m(&r.modal_u, i)));
    v
}

/// Writes every row as CSV with the header of [`super::Layout::columns`] (of the widest row:
/// rows with fewer modal channels, e.g. before a parameter set was active, get `NaN` there).
/// Integers (seq, timestamps, version, flags) are written as integers.
pub fn csv(log: &LogReader, out: &Path) -> std::io::Result<u64> {
    let mut f = std::io::BufWriter::new(std::fs::File::create(out)?);
    let Some(layout) = log.layout() else {
        writeln!(f, "seq")?;
        return Ok(0);
    };
    writeln!(f, "{}", layout.columns().join(","))?;
    let mut n = 0;
    let pad = |f: &mut std::io::BufWriter<std::fs::File>, v: &[f64]| -> std::io::Result<()> {
        for i in 0..layout.n_modal {
            match v.get(i) {
                Some(x) => write!(f, ",{x}")?,
                None => write!(f, ",NaN")?,
            }
        }
        Ok(())
    };
    for r in log.rows() {
        write!(f, "{},{}", r.seq, r.t_sample_ns)?;
        for v in r
            .act
            .iter()
            .chain(std::iter::once(&r.stack))
            .chain(&r.sensors)
            .chain(std::iter::once(&r.acc))
        {
            write!(f, ",{v}")?;
        }
        pad(&mut f, &r.modal_y)?;
        pad(&mut f, &r.modal_u)?;
        writeln!(
            f,
            ",{},{},{},{},{}",
            r.param_version,
            r.t_cmd_rx_ns,
            r.t_cmd_tx_ns,
            r.flags,
            u8::from(r.has_command)
        )?;
        n += 1;
    }
    f.flush()?;
    Ok(n)
}

fn npy_header(descr: &str, n: usize) -> Vec<u8> {
    let dict = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': ({n},), }}");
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
/// version, flags and has_command, `<f8` for the signals.
pub fn npy(log: &LogReader, dir: &Path) -> std::io::Result<u64> {
    std::fs::create_dir_all(dir)?;
    let Some(layout) = log.layout() else {
        return Ok(0);
    };
    let cols = layout.columns();
    let rows: Vec<&Row> = log.rows().collect();
    let n = rows.len();
    let nf = cols.len() - 5;
    for (c, name) in cols.iter().enumerate() {
        let mut data = Vec::with_capacity(8 * n);
        if c < nf && c >= 2 {
            data.extend(npy_header("<f8", n));
            for r in &rows {
                data.extend_from_slice(&row_values(r, layout.n_modal)[c].to_le_bytes());
            }
        } else {
            data.extend(npy_header("<u8", n));
            for r in &rows {
                let v: u64 = match c {
                    0 => r.seq,
                    1 => r.t_sample_ns,
                    _ => match c - nf {
                        0 => r.param_version,
                        1 => r.t_cmd_rx_ns,
                        2 => r.t_cmd_tx_ns,
                        3 => r.flags as u64,
                        _ => u64::from(r.has_command),
                    },
                };
                data.extend_from_slice(&v.to_le_bytes());
            }
        }
        std::fs::write(dir.join(format!("{name}.npy")), data)?;
    }
    Ok(n as u64)
}
