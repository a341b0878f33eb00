//! FRD as CSV.
//!
//! ```text
//! # modalrt frd v1
//! # outputs: sensor1 [V]; sensor2 [V]; acc [m/s^2]
//! # inputs: act1 [V]; stack [V]
//! freq_hz,G1_1_re,G1_1_im,G1_2_re,G1_2_im,...,coh1_1,coh1_2,...
//! 1,0.0123,-0.0004,...
//! ```
//!
//! `G{output}_{input}` is 1-based. Comment lines (`#`) are optional; they carry the channel
//! names and units (default names `y1…`, `u1…`, unit empty). The `coh{i}_{j}` columns are
//! optional (written by estimators). Columns may come in any order; every (output, input) pair
//! must have both `_re` and `_im`. Numbers are written in shortest round-trip form (lossless).

use super::frd::FrdError;
use super::{Channel, Frd, ReadError};
use num_complex::Complex64;
use std::fmt::Write;

fn channels_line(chs: &[Channel]) -> String {
    chs.iter()
        .map(|c| format!("{} [{}]", c.name, c.unit))
        .collect::<Vec<_>>()
        .join("; ")
}

/// Serialises an FRD as CSV text.
pub fn to_string(frd: &Frd) -> String {
    let (ny, nu) = (frd.ny(), frd.nu());
    let mut s = String::new();
    let _ = writeln!(s, "# modalrt frd v1");
    let _ = writeln!(s, "# outputs: {}", channels_line(frd.outputs()));
    let _ = writeln!(s, "# inputs: {}", channels_line(frd.inputs()));
    s.push_str("freq_hz");
    for i in 1..=ny {
        for j in 1..=nu {
            let _ = write!(s, ",G{i}_{j}_re,G{i}_{j}_im");
        }
    }
    if frd.has_coherence() {
        for i in 1..=ny {
            for j in 1..=nu {
                let _ = write!(s, ",coh{i}_{j}");
            }
        }
    }
    s.push('\n');
    for k in 0..frd.len() {
        let _ = write!(s, "{}", frd.freqs_hz()[k]);
        for i in 0..ny {
            for j in 0..nu {
                let g = frd.get(k, i, j);
                let _ = write!(s, ",{},{}", g.re, g.im);
            }
        }
        if frd.has_coherence() {
            for i in 0..ny {
                for j in 0..nu {
                    let _ = write!(s, ",{}", frd.coherence(k, i, j).unwrap_or(f64::NAN));
                }
            }
        }
        s.push('\n');
    }
    s
}

fn parse_channels(line: &str) -> Vec<Channel> {
    line.split(';')
        .map(str::trim)
        .filter(|t| !t.is_empty())
        .map(|t| match (t.find('['), t.rfind(']')) {
            (Some(a), Some(b)) if b > a => Channel::new(t[..a].trim(), t[a + 1..b].trim()),
            _ => Channel::new(t, ""),
        })
        .collect()
}

#[derive(Clone, Copy)]
enum Col {
    Freq,
    Re(usize, usize),
    Im(usize, usize),
    Coh(usize, usize),
}

fn parse_col(name: &str) -> Option<Col> {
    let name = name.trim();
    if name == "freq_hz" {
        return Some(Col::Freq);
    }
    let pair = |s: &str| -> Option<(usize, usize)> {
        let (a, b) = s.split_once('_')?;
        let (i, j) = (a.parse::<usize>().ok()?, b.parse::<usize>().ok()?);
        (i >= 1 && j >= 1).then_some((i - 1, j - 1))
    };
    if let Some(rest) = name.strip_prefix("coh") {
        return pair(rest).map(|(i, j)| Col::Coh(i, j));
    }
    let rest = name.strip_prefix('G')?;
    if let Some(p) = rest.strip_suffix("_re") {
        return pair(p).map(|(i, j)| Col::Re(i, j));
    }
    if let Some(p) = rest.strip_suffix("_im") {
        return pair(p).map(|(i, j)| Col::Im(i, j));
    }
    None
}

/// Most outputs, and most inputs, of an FRD file (CSV or UFF).
pub const MAX_FRD_CHANNELS: usize = 64;

/// Parses CSV text; `path` names the source in errors.
pub fn parse(text: &str, path: &str) -> Result<Frd, ReadError> {
    let err = |line: usize, message: String| ReadError::Parse {
        path: path.to_string(),
        line,
        message,
    };
    let mut outputs = None;
    let mut inputs = None;
    let mut header: Option<(usize, Vec<Col>)> = None;
    let mut freqs = Vec::new();
    let mut rows: Vec<(usize, Vec<f64>)> = Vec::new();
    for (n, raw) in text.lines().enumerate() {
        let line_no = n + 1;
        let line = raw.trim();
        if line.is_empty() {
            continue;
        }
        if let Some(c) = line.strip_prefix('#') {
            let c = c.trim();
            if let Some(v) = c.strip_prefix("outputs:") {
                outputs = Some(parse_channels(v));
            } else if let Some(v) = c.strip_prefix("inputs:") {
                inputs = Some(parse_channels(v));
            }
            continue;
        }
        match &header {
            None => {
                let cols: Vec<Col> = line
                    .split(',')
                    .map(|c| {
                        parse_col(c)
                            .ok_or_else(|| err(line_no, format!("unknown column '{}'", c.trim())))
                    })
                    .collect::<Result<_, _>>()?;
                header = Some((line_no, cols));
            }
            Some((_, cols)) => {
                let vals: Vec<&str> = line.split(',').collect();
                if vals.len() != cols.len() {
                    return Err(err(
                        line_no,
                        format!("{} fields, header has {}", vals.len(), cols.len()),
                    ));
                }
                let mut row = Vec::with_capacity(vals.len());
                for (c, v) in vals.iter().enumerate() {
                    let x: f64 = v.trim().parse().map_err(|_| {
                        err(
                            line_no,
                            format!("field {} '{}' is not a number", c + 1, v.trim()),
                        )
                    })?;
                    if !x.is_finite() {
                        return Err(err(
                            line_no,
                            format!("field {} is {x}: NaN and infinity are not allowed", c + 1),
                        ));
                    }
                    row.push(x);
                }
                rows.push((line_no, row));
            }
        }
    }
    let (hline, cols) =
        header.ok_or_else(|| err(0, "no header line (freq_hz,G1_1_re,…)".into()))?;
    let freq_col = cols
        .iter()
        .position(|c| matches!(c, Col::Freq))
        .ok_or_else(|| err(hline, "no freq_hz column".into()))?;
    let (mut ny, mut nu) = (0, 0);
    for c in &cols {
        if let Col::Re(i, j) | Col::Im(i, j) = *c {
            ny = ny.max(i + 1);
            nu = nu.max(j + 1);
        }
    }
    if ny == 0 {
        return Err(err(hline, "no G{i}_{j}_re/_im columns".into()));
    }
    if ny > MAX_FRD_CHANNELS || nu > MAX_FRD_CHANNELS {
        return Err(err(
            hline,
            format!("{ny} outputs × {nu} inputs: at most {MAX_FRD_CHANNELS} of each"),
        ));
    }
    let mut re_idx = vec![None; ny * nu];
    let mut im_idx = vec![None; ny * nu];
    let mut coh_idx = vec![None; ny * nu];
    for (c, col) in cols.iter().enumerate() {
        let (slot, i, j) = match *col {
            Col::Re(i, j) => (&mut re_idx, i, j),
            Col::Im(i, j) => (&mut im_idx, i, j),
            Col::Coh(i, j) if i < ny && j < nu => (&mut coh_idx, i, j),
            Col::Coh(i, j) => {
                return Err(err(
                    hline,
                    format!("coh{}_{} has no G column", i + 1, j + 1),
                ));
            }
            Col::Freq => continue,
        };
        if slot[i * nu + j].replace(c).is_some() {
            return Err(err(
                hline,
                format!("duplicate column for pair ({}, {})", i + 1, j + 1),
            ));
        }
    }
    for i in 0..ny {
        for j in 0..nu {
            if re_idx[i * nu + j].is_none() || im_idx[i * nu + j].is_none() {
                return Err(err(
                    hline,
                    format!(
                        "missing pair G{}_{}: the header needs both _re and _im",
                        i + 1,
                        j + 1
                    ),
                ));
            }
        }
    }
    let has_coh = coh_idx.iter().any(Option::is_some);
    if has_coh && coh_idx.iter().any(Option::is_none) {
        return Err(err(hline, "coherence columns are incomplete".into()));
    }
    if rows.is_empty() {
        return Err(err(hline, "no data rows".into()));
    }
    let mut data = Vec::with_capacity(rows.len() * ny * nu);
    let mut coh = Vec::new();
    for (idx, (line_no, row)) in rows.iter().enumerate() {
        let f = row[freq_col];
        if f < 0.0 || (idx > 0 && f <= freqs[idx - 1]) {
            return Err(err(
                *line_no,
                format!("frequency {f} Hz is negative or not strictly increasing"),
            ));
        }
        freqs.push(f);
        for p in 0..ny * nu {
            data.push(Complex64::new(
                row[re_idx[p].unwrap_or(0)],
                row[im_idx[p].unwrap_or(0)],
            ));
            if has_coh {
                coh.push(row[coh_idx[p].unwrap_or(0)]);
            }
        }
    }
    let name_or = |v: Option<Vec<Channel>>, n: usize, prefix: &str, what: &str| match v {
        Some(v) if v.len() == n => Ok(v),
        Some(v) => Err(err(
            0,
            format!(
                "the '# {what}:' line names {} channels, the data has {n}",
                v.len()
            ),
        )),
        None => Ok((1..=n)
            .map(|i| Channel::new(format!("{prefix}{i}"), ""))
            .collect()),
    };
    let outputs = name_or(outputs, ny, "y", "outputs")?;
    let inputs = name_or(inputs, nu, "u", "inputs")?;
    // a value's error names the line of its frequency
    let at = |e: FrdError| {
        let k = match e {
            FrdError::NonFinite { freq_index, .. }
            | FrdError::Range { freq_index, .. }
            | FrdError::Coherence { freq_index, .. } => Some(freq_index),
            _ => None,
        };
        err(
            k.and_then(|k| rows.get(k)).map_or(0, |r| r.0),
            e.to_string(),
        )
    };
    let frd = Frd::new(freqs, outputs, inputs, data).map_err(at)?;
    if has_coh {
        frd.with_coherence(coh).map_err(at)
    } else {
        Ok(frd)
    }
}
