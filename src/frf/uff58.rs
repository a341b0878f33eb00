//! FRD as Universal File Format dataset 58 (ASCII), the interchange format of modal-test
//! software (pyuff, LMS Test.Lab, ME'scope).
//!
//! One record per (response, reference) pair: response node i → output i, reference node j →
//! input j (1-based; on reading, the distinct (node, direction) keys are sorted and numbered).
//! Written as function type 4 (FRF), complex double ordinates (type 6), even abscissa when the
//! grid is uniform and its start and step survive the header's `E13.5` fields, else uneven
//! (abscissa `E13.5` per point, so ≈ 6 significant digits). Data fields are `E20.11`, the
//! widths pyuff reads. Channel names and units go in records 9 (ordinate = output) and 10
//! (denominator = input). Reading accepts single and double precision, real or complex,
//! even or uneven, and free-format data lines.

use super::{Channel, Frd, ReadError};
use num_complex::Complex64;
use std::collections::BTreeMap;
use std::fmt::Write;

/// Fortran `Ew.d`: mantissa with `d` decimals, exponent sign and at least two digits.
fn fortran_e(x: f64, width: usize, decimals: usize) -> String {
    let s = format!("{:.*e}", decimals, x);
    let (mant, exp) = s.split_once('e').unwrap_or((&s, "0"));
    let e: i32 = exp.parse().unwrap_or(0);
    let sign = if e < 0 { '-' } else { '+' };
    format!("{:>width$}", format!("{mant}e{sign}{:02}", e.abs()))
}

fn parse_num(s: &str) -> Option<f64> {
    let t = s.trim().replace(['D', 'd'], "e");
    t.parse::<f64>().ok()
}

/// Splits a token like `1.0E+00-2.0E+00` into its numbers.
fn split_numbers(tok: &str) -> Vec<&str> {
    let b = tok.as_bytes();
    let mut out = Vec::new();
    let mut start = 0;
    for i in 1..b.len() {
        let sign = b[i] == b'+' || b[i] == b'-';
        let prev_exp = matches!(b[i - 1], b'e' | b'E' | b'd' | b'D');
        if sign && !prev_exp {
            out.push(&tok[start..i]);
            start = i;
        }
    }
    out.push(&tok[start..]);
    out
}

fn is_uniform(f: &[f64]) -> Option<(f64, f64)> {
    if f.len() < 2 {
        return None;
    }
    let df = (f[f.len() - 1] - f[0]) / (f.len() - 1) as f64;
    let head = |x: f64| parse_num(&fortran_e(x, 13, 5)).unwrap_or(f64::NAN);
    let (f0, d) = (head(f[0]), head(df));
    let exact = f
        .iter()
        .enumerate()
        .all(|(k, x)| (f0 + d * k as f64 - x).abs() <= 1e-9 * x.abs().max(1e-12));
    exact.then_some((f0, d))
}

fn label(c: &Channel) -> (String, String) {
    let clip = |s: &str| {
        s.chars()
            .filter(|c| c.is_ascii())
            .take(20)
            .collect::<String>()
    };
    let n = clip(&c.name);
    let u = clip(&c.unit);
    (
        if n.is_empty() { "NONE".into() } else { n },
        if u.is_empty() { "NONE".into() } else { u },
    )
}

/// Most points of one UFF-58 record.
pub const MAX_UFF_POINTS: i64 = 10_000_000;

/// Serialises an FRD as UFF-58 records, one per (output, input) pair.
pub fn to_string(frd: &Frd) -> String {
    let mut s = String::new();
    let even = is_uniform(frd.freqs_hz());
    let n = frd.len();
    for i in 0..frd.ny() {
        for j in 0..frd.nu() {
            let (on, ou) = label(&frd.outputs()[i]);
            let (inn, iu) = label(&frd.inputs()[j]);
            let _ = writeln!(s, "{:>6}\n{:>6}{:74}", -1, 58, "");
            let _ = writeln!(s, "{:<80}", "modalrt FRD");
            let _ = writeln!(s, "{:<80}", format!("{on} / {inn}"));
            let _ = writeln!(s, "{:<80}", "NONE");
            let _ = writeln!(s, "{:<80}", format!("{ou} / {iu}"));
            let _ = writeln!(s, "{:<80}", "NONE");
            let _ = writeln!(
                s,
                "{:>5}{:>10}{:>5}{:>10} {:<10}{:>10}{:>4} {:<10}{:>10}{:>4}",
                4,
                i * frd.nu() + j + 1,
                1,
                0,
                "NONE",
                i + 1,
                0,
                "NONE",
                j + 1,
                0
            );
            let (f0, df) = even.unwrap_or((0.0, 0.0));
            let _ = writeln!(
                s,
                "{:>10}{:>10}{:>10}{}{}{}",
                6,
                n,
                i32::from(even.is_some()),
                fortran_e(f0, 13, 5),
                fortran_e(df, 13, 5),
                fortran_e(0.0, 13, 5)
            );
            let axis = |s: &mut String, t: i32, l: &str, u: &str| {
                let _ = writeln!(s, "{:>10}{:>5}{:>5}{:>5} {:<20} {:<20}", t, 0, 0, 0, l, u);
            };
            axis(&mut s, 18, "Frequency", "Hz");
            axis(&mut s, 0, &on, &ou);
            axis(&mut s, 0, &inn, &iu);
            axis(&mut s, 0, "NONE", "NONE");
            if even.is_some() {
                let vals: Vec<f64> = (0..n)
                    .flat_map(|k| {
                        let g = frd.get(k, i, j);
                        [g.re, g.im]
                    })
                    .collect();
                for chunk in vals.chunks(4) {
                    for v in chunk {
                        s.push_str(&fortran_e(*v, 20, 11));
                    }
                    s.push('\n');
                }
            } else {
                for k in 0..n {
                    let g = frd.get(k, i, j);
                    let _ = writeln!(
                        s,
                        "{}{}{}",
                        fortran_e(frd.freqs_hz()[k], 13, 5),
                        fortran_e(g.re, 20, 11),
                        fortran_e(g.im, 20, 11)
                    );
                }
            }
            let _ = writeln!(s, "{:>6}", -1);
        }
    }
    s
}

struct Record {
    line: usize,
    key_out: (i64, i64),
    key_in: (i64, i64),
    out_label: Option<Channel>,
    in_label: Option<Channel>,
    freqs: Vec<f64>,
    values: Vec<Complex64>,
}

fn field(line: &str, a: usize, b: usize) -> &str {
    let end = b.min(line.len());
    if a >= end {
        ""
    } else {
        line.get(a..end).unwrap_or("")
    }
}

fn axis_label(line: &str) -> Option<Channel> {
    // Format(I10,3I5,2(1X,A20)): label at 26..46, unit at 47..67
    let l = field(line, 26, 46).trim();
    let u = field(line, 47, 67).trim();
    if l.is_empty() || l == "NONE" {
        return None;
    }
    Some(Channel::new(l, if u == "NONE" { "" } else { u }))
}

/// Parses a UFF file's bytes: each line is decoded on its own (UTF-8, or Latin-1 where it is
/// not — old writers put `µ` as byte 0xB5 into names), so a stray byte never stops the read,
/// and a binary dataset (58b) is refused by name before its binary body is looked at.
pub fn parse_bytes(bytes: &[u8], path: &str) -> Result<Frd, ReadError> {
    let text: Vec<std::borrow::Cow<'_, str>> = bytes
        .split(|b| *b == b'\n')
        .map(|l| match std::str::from_utf8(l) {
            Ok(s) => std::borrow::Cow::Borrowed(s),
            Err(_) => std::borrow::Cow::Owned(l.iter().map(|&b| b as char).collect()),
        })
        .collect();
    parse(&text.join("\n"), path)
}

/// Parses UFF text; `path` names the source in errors. Datasets other than 58 are skipped.
pub fn parse(text: &str, path: &str) -> Result<Frd, ReadError> {
    let err = |line: usize, message: String| ReadError::Parse {
        path: path.to_string(),
        line,
        message,
    };
    let lines: Vec<&str> = text.lines().collect();
    let mut records = Vec::new();
    let mut p = 0;
    while p < lines.len() {
        if lines[p].trim() != "-1" {
            if lines[p].trim().is_empty() {
                p += 1;
                continue;
            }
            return Err(err(
                p + 1,
                format!(
                    "expected a dataset delimiter '    -1', found '{}'",
                    lines[p].trim()
                ),
            ));
        }
        let start = p + 1;
        let end = (start..lines.len())
            .find(|&q| lines[q].trim() == "-1")
            .ok_or_else(|| {
                err(
                    p + 1,
                    "dataset is not closed by '    -1' (truncated file?)".into(),
                )
            })?;
        let kind = lines.get(start).map(|l| l.trim()).unwrap_or("");
        let kind_tok = kind.split_whitespace().next().unwrap_or("");
        if kind_tok == "58b"
            || (kind_tok == "58" && kind.len() > 6 && kind.as_bytes().get(6) == Some(&b'b'))
        {
            return Err(err(
                start + 1,
                "binary dataset 58b is not supported; export ASCII 58".into(),
            ));
        }
        if kind_tok == "58" {
            records.push(parse_record(&lines[start..end], start, &err)?);
        }
        p = end + 1;
    }
    if records.is_empty() {
        return Err(err(0, "no dataset 58 records".into()));
    }
    let mut out_keys: BTreeMap<(i64, i64), Option<Channel>> = BTreeMap::new();
    let mut in_keys: BTreeMap<(i64, i64), Option<Channel>> = BTreeMap::new();
    for r in &records {
        let e = out_keys.entry(r.key_out).or_insert(None);
        if e.is_none() {
            *e = r.out_label.clone();
        }
        let e = in_keys.entry(r.key_in).or_insert(None);
        if e.is_none() {
            *e = r.in_label.clone();
        }
    }
    let oi: BTreeMap<(i64, i64), usize> =
        out_keys.keys().enumerate().map(|(i, k)| (*k, i)).collect();
    let ii: BTreeMap<(i64, i64), usize> =
        in_keys.keys().enumerate().map(|(i, k)| (*k, i)).collect();
    let (ny, nu) = (oi.len(), ii.len());
    let most = crate::frf::csv_io::MAX_FRD_CHANNELS;
    if ny > most || nu > most {
        return Err(err(
            0,
            format!("{ny} response × {nu} reference nodes: at most {most} of each"),
        ));
    }
    let freqs = records[0].freqs.clone();
    let nf = freqs.len();
    let mut slots: Vec<Option<usize>> = vec![None; ny * nu];
    for (r_idx, r) in records.iter().enumerate() {
        if r.freqs.len() != nf
            || r.freqs
                .iter()
                .zip(&freqs)
                .any(|(a, b)| (a - b).abs() > 1e-9 * b.abs().max(1e-12))
        {
            return Err(err(
                r.line,
                format!(
                    "record has a different frequency axis from the first record (line {})",
                    records[0].line
                ),
            ));
        }
        let (i, j) = (oi[&r.key_out], ii[&r.key_in]);
        if slots[i * nu + j].replace(r_idx).is_some() {
            return Err(err(
                r.line,
                format!(
                    "duplicate record for response node {} / reference node {}",
                    r.key_out.0, r.key_in.0
                ),
            ));
        }
    }
    for i in 0..ny {
        for j in 0..nu {
            if slots[i * nu + j].is_none() {
                let ko = out_keys.keys().nth(i).map(|k| k.0).unwrap_or(0);
                let ki = in_keys.keys().nth(j).map(|k| k.0).unwrap_or(0);
                return Err(err(
                    0,
                    format!("missing pair: no record for response node {ko} / reference node {ki}"),
                ));
            }
        }
    }
    let mut data = Vec::with_capacity(nf * ny * nu);
    for k in 0..nf {
        for p in 0..ny * nu {
            data.push(records[slots[p].unwrap_or(0)].values[k]);
        }
    }
    let outputs = out_keys
        .values()
        .enumerate()
        .map(|(i, c)| {
            c.clone()
                .unwrap_or_else(|| Channel::new(format!("y{}", i + 1), ""))
        })
        .collect();
    let inputs = in_keys
        .values()
        .enumerate()
        .map(|(j, c)| {
            c.clone()
                .unwrap_or_else(|| Channel::new(format!("u{}", j + 1), ""))
        })
        .collect();
    Frd::new(freqs, outputs, inputs, data).map_err(|e| err(0, e.to_string()))
}

fn parse_record(
    lines: &[&str],
    offset: usize,
    err: &dyn Fn(usize, String) -> ReadError,
) -> Result<Record, ReadError> {
    // lines[0] = "58", then records 1..11, then data
    let ln = |i: usize| offset + i + 1;
    if lines.len() < 12 {
        return Err(err(
            ln(0),
            "dataset 58 header is truncated (needs 11 header records)".into(),
        ));
    }
    let r6 = lines[6];
    let ints6: Vec<i64> = {
        let fixed = [
            (0, 5),
            (5, 15),
            (15, 20),
            (20, 30),
            (41, 51),
            (51, 55),
            (66, 76),
            (76, 80),
        ];
        let parsed: Option<Vec<i64>> = fixed
            .iter()
            .map(|&(a, b)| {
                let f = field(r6, a, b).trim();
                if f.is_empty() {
                    Some(0)
                } else {
                    f.parse().ok()
                }
            })
            .collect();
        match parsed {
            Some(v) if r6.len() >= 66 => v,
            _ => {
                let t: Vec<&str> = r6.split_whitespace().collect();
                if t.len() < 10 {
                    return Err(err(
                        ln(6),
                        "record 6 (DOF identification) is malformed".into(),
                    ));
                }
                let g = |i: usize| t[i].parse::<i64>().ok();
                match (g(0), g(1), g(2), g(3), g(5), g(6), g(8), g(9)) {
                    (Some(a), Some(b), Some(c), Some(d), Some(e), Some(f), Some(h), Some(i)) => {
                        vec![a, b, c, d, e, f, h, i]
                    }
                    _ => {
                        return Err(err(
                            ln(6),
                            "record 6 (DOF identification) is malformed".into(),
                        ));
                    }
                }
            }
        }
    };
    if ints6[0] != 4 {
        return Err(err(
            ln(6),
            format!(
                "function type {} is not a frequency response function (4)",
                ints6[0]
            ),
        ));
    }
    let t7: Vec<&str> = lines[7].split_whitespace().collect();
    if t7.len() < 5 {
        return Err(err(ln(7), "record 7 (data form) is malformed".into()));
    }
    let int7 = |i: usize| {
        t7[i]
            .parse::<i64>()
            .map_err(|_| err(ln(7), format!("record 7 field {} is not an integer", i + 1)))
    };
    let num7 = |i: usize| {
        parse_num(t7[i])
            .ok_or_else(|| err(ln(7), format!("record 7 field {} is not a number", i + 1)))
    };
    let (ord_type, npts, spacing) = (int7(0)?, int7(1)?, int7(2)?);
    let complex = match ord_type {
        2 | 4 => false,
        5 | 6 => true,
        t => {
            return Err(err(
                ln(7),
                format!("ordinate data type {t} is not supported (2, 4, 5, 6)"),
            ));
        }
    };
    if npts <= 0 {
        return Err(err(
            ln(7),
            format!("number of points {npts} must be positive"),
        ));
    }
    if npts > MAX_UFF_POINTS {
        return Err(err(
            ln(7),
            format!("number of points {npts}: at most {MAX_UFF_POINTS} per record"),
        ));
    }
    let npts = npts as usize;
    let even = match spacing {
        0 => false,
        1 => true,
        s => return Err(err(ln(7), format!("abscissa spacing {s} must be 0 or 1"))),
    };
    let (xmin, dx) = (num7(3)?, num7(4)?);
    let per = usize::from(!even) + if complex { 2 } else { 1 };
    let mut vals = Vec::new(); // grows with the values present, not with what the header claims
    for (q, line) in lines.iter().enumerate().skip(12) {
        for tok in line.split_whitespace() {
            for t in split_numbers(tok) {
                let v = parse_num(t).ok_or_else(|| err(ln(q), format!("'{t}' is not a number")))?;
                if !v.is_finite() {
                    return Err(err(
                        ln(q),
                        format!("value {v}: NaN and infinity are not allowed"),
                    ));
                }
                vals.push(v);
            }
        }
    }
    if vals.len() != npts * per {
        return Err(err(
            ln(lines.len().saturating_sub(1)),
            format!(
                "record announces {npts} points ({} values), found {} values (truncated?)",
                npts * per,
                vals.len()
            ),
        ));
    }
    let mut freqs = Vec::with_capacity(npts);
    let mut values = Vec::with_capacity(npts);
    for k in 0..npts {
        let row = &vals[k * per..(k + 1) * per];
        let (f, rest) = if even {
            (xmin + dx * k as f64, row)
        } else {
            (row[0], &row[1..])
        };
        freqs.push(f);
        values.push(Complex64::new(rest[0], if complex { rest[1] } else { 0.0 }));
    }
    if let Some(k) = (1..npts).find(|&k| freqs[k] <= freqs[k - 1]) {
        return Err(err(
            ln(12),
            format!("frequencies not strictly increasing at point {}", k + 1),
        ));
    }
    Ok(Record {
        line: ln(0),
        key_out: (ints6[4], ints6[5]),
        key_in: (ints6[6], ints6[7]),
        out_label: axis_label(lines[9]),
        in_label: axis_label(lines[10]),
        freqs,
        values,
    })
}
