//! HDF5 export for MATLAB (`h5read("a.h5", "/sensor1")`) and Python (`h5py`): one dataset per
//! column at the root (chunked, deflate with shuffle, Fletcher-32 checksums), attributes for
//! the sample rate, rig, run, creation time, and each column's name and unit; `/gaps/first`,
//! `/gaps/length`; `/events/seq`, `/events/text`; `/params/version`, `/params/active_from_seq`,
//! `/params/set` (every parameter version that answered a sample, the first sample it answered,
//! and the set itself as TOML, as the logger recorded it when it was published).
//! Written with the pure-Rust `hdf5-pure` (nothing to install), streamed: the metadata pass
//! first, then the rows in blocks of one chunk per column, so memory stays constant with the
//! log's length.

use super::export::{ExportError, OnRows, each_row, integer_tail, signal_values};
use super::format::{Layout, Row};
use super::reader::{Item, LogFiles};
use hdf5_pure::{AttrValue, File, FileBuilder, GroupBuilder, MaxExtent};
use std::path::Path;

/// Rows per chunk and per append (256 KiB of f64; hdf5-pure 0.47 encodes a chunk of exactly
/// 65 536 elements so that libhdf5 refuses to open it — checked with h5py).
pub const CHUNK: usize = 32_768;
/// Most event records exported (they are held in memory for `/events`).
pub const MAX_EVENTS: usize = 1_000_000;

/// What the first pass gathers besides the rows.
#[derive(Debug, Default)]
struct Meta {
    rows: u64,
    layout: Option<Layout>,
    gaps: Vec<(u64, u64)>,
    events: Vec<(u64, String)>,
    params: Vec<(u64, u64)>,
}

fn h5_err(path: &Path) -> impl Fn(hdf5_pure::Error) -> ExportError + '_ {
    move |e| ExportError::Write {
        path: path.display().to_string(),
        source: std::io::Error::other(e.to_string()),
    }
}

fn meta(log: &LogFiles) -> Result<Meta, ExportError> {
    let mut m = Meta::default();
    let mut s = log.stream();
    while let Some(item) = s.next_item()? {
        match item {
            Item::Rows(rows) => rows.iter().for_each(|r| m.row(r)),
            Item::Gap { first, len } => m.gaps.push((first, len)),
            Item::Event { seq, text } if m.events.len() < MAX_EVENTS => m.events.push((seq, text)),
            Item::Event { .. } | Item::Kernel { .. } => {}
        }
    }
    Ok(m)
}

impl Meta {
    /// The TOML of version `v` as the logger recorded it when it was published or loaded at
    /// start ("" if not).
    fn set_text(&self, v: u64) -> &str {
        self.events
            .iter()
            .rev()
            .find_map(|(_, t)| super::param_events::set_toml(t, v))
            .unwrap_or("")
    }

    fn row(&mut self, r: &Row) {
        self.rows += 1;
        let l = r.layout();
        self.layout = Some(self.layout.map_or(l, |w| w.widest(l)));
        let seen = self.params.iter().any(|p| p.0 == r.param_version);
        if r.has_command && !seen {
            self.params.push((r.param_version, r.seq));
        }
    }
}

/// A column's unit.
fn unit(name: &str) -> &'static str {
    match name {
        "seq" | "flags" | "has_command" | "param_version" | "loop_cycle" => "",
        n if n.ends_with("_ns") => "ns",
        _ => "V",
    }
}

pub(super) fn column_datasets(
    b: &mut FileBuilder,
    cols: &[String],
    nf: usize,
) -> Result<(), hdf5_pure::Error> {
    for (c, name) in cols.iter().enumerate() {
        let d = b.create_dataset(name);
        if (2..2 + nf).contains(&c) {
            d.with_f64_data(&[]);
        } else {
            d.with_u64_data(&[]);
        }
        d.with_shape(&[0])
            .with_maxshape(&[MaxExtent::Unlimited])
            .with_chunks(&[CHUNK as u64])
            .with_shuffle()
            .with_deflate(4)
            .with_fletcher32()
            .set_attr("name", AttrValue::VarLenString(name.clone()))
            .set_attr("unit", AttrValue::VarLenString(unit(name).into()));
    }
    Ok(())
}

/// A one-dimensional u64 dataset `name` of `g`.
fn u64_dataset(g: &mut GroupBuilder, name: &str, data: &[u64]) {
    g.create_dataset(name)
        .with_u64_data(data)
        .with_shape(&[data.len() as u64]);
}

/// A string dataset `name` of `g`, left out when there are no strings.
fn text_dataset(g: &mut GroupBuilder, name: &str, texts: &[&str]) -> Result<(), hdf5_pure::Error> {
    if !texts.is_empty() {
        g.create_dataset(name).with_strings(texts)?;
    }
    Ok(())
}

fn metadata_groups(b: &mut FileBuilder, m: &Meta) -> Result<(), hdf5_pure::Error> {
    let mut g = b.create_group("gaps");
    let (first, len): (Vec<u64>, Vec<u64>) = m.gaps.iter().copied().unzip();
    u64_dataset(&mut g, "first", &first);
    u64_dataset(&mut g, "length", &len);
    b.add_group(g.finish());
    let mut g = b.create_group("events");
    let seq: Vec<u64> = m.events.iter().map(|e| e.0).collect();
    u64_dataset(&mut g, "seq", &seq);
    let texts: Vec<&str> = m.events.iter().map(|e| e.1.as_str()).collect();
    text_dataset(&mut g, "text", &texts)?;
    b.add_group(g.finish());
    let mut g = b.create_group("params");
    let (v, at): (Vec<u64>, Vec<u64>) = m.params.iter().copied().unzip();
    u64_dataset(&mut g, "version", &v);
    u64_dataset(&mut g, "active_from_seq", &at);
    let sets: Vec<&str> = v.iter().map(|&v| m.set_text(v)).collect();
    text_dataset(&mut g, "set", &sets)?;
    b.add_group(g.finish());
    Ok(())
}

/// Writes the log as HDF5 to `out`; returns the rows.
pub fn h5(log: &LogFiles, out: &Path, progress: OnRows) -> Result<u64, ExportError> {
    let m = meta(log)?;
    let e = h5_err(out);
    let layout = m.layout.unwrap_or(Layout::NONE);
    let cols = layout.columns();
    let mut b = FileBuilder::new();
    if let Some(h) = log.header() {
        b.set_attr("rate_hz", AttrValue::F64(h.fs_hz));
        b.set_attr("rig", AttrValue::VarLenString(h.rig.clone()));
        b.set_attr("run_id", AttrValue::VarLenString(h.run_id.to_string()));
        b.set_attr("created_unix_ns", AttrValue::U64(h.created_ns));
    }
    b.set_attr("samples", AttrValue::U64(m.rows));
    b.set_attr("columns", AttrValue::VarLenString(cols.join(",")));
    column_datasets(&mut b, &cols, layout.n_signals()).map_err(&e)?;
    metadata_groups(&mut b, &m).map_err(&e)?;
    b.write(out).map_err(&e)?;
    write_rows(log, out, (&cols, layout), m.rows, progress)?;
    Ok(m.rows)
}

/// Appends the rows, one block of [`CHUNK`] per column at a time.
fn write_rows(
    log: &LogFiles,
    out: &Path,
    (cols, layout): (&[String], Layout),
    n: u64,
    progress: OnRows,
) -> Result<(), ExportError> {
    let e = h5_err(out);
    let file = File::open_rw(out).map_err(&e)?;
    let nf = layout.n_signals();
    let mut ints: Vec<Vec<u64>> = (0..cols.len() - nf)
        .map(|_| Vec::with_capacity(CHUNK))
        .collect();
    let mut floats: Vec<Vec<f64>> = (0..nf).map(|_| Vec::with_capacity(CHUNK)).collect();
    let flush = |ints: &mut Vec<Vec<u64>>, floats: &mut Vec<Vec<f64>>| {
        for (c, name) in cols.iter().enumerate() {
            let mut d = file.dataset(name).map_err(&e)?;
            match c {
                0 | 1 => d.append(&ints[c]),
                c if c < 2 + nf => d.append(&floats[c - 2]),
                c => d.append(&ints[c - nf]),
            }
            .map_err(&e)?;
        }
        ints.iter_mut().for_each(Vec::clear);
        floats.iter_mut().for_each(Vec::clear);
        Ok::<(), ExportError>(())
    };
    each_row(log, n, progress, |r| {
        ints[0].push(r.seq);
        ints[1].push(r.t_sample_ns);
        for (i, x) in signal_values(r, layout).into_iter().enumerate() {
            floats[i].push(x);
        }
        for (i, x) in integer_tail(r, layout).into_iter().enumerate() {
            ints[2 + i].push(x);
        }
        if ints[0].len() == CHUNK {
            flush(&mut ints, &mut floats)?;
        }
        Ok(())
    })?;
    if !ints[0].is_empty() {
        flush(&mut ints, &mut floats)?;
    }
    file.close().map_err(&e)
}
