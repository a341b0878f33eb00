//! A what-if replay's output, streamed as the exports write a log: CSV, one `.npy` per column
//! or HDF5 (a dataset per column). Columns: `seq`, `t_sample_ns`, `cmd1…` (the commands the
//! set would have sent), `modal_y1…`, `modal_u1…`, `logged_version` (the version the run
//! actually ran), `equal_to_logged` (1 where the computed command is bit-equal to the logged).

use super::export::ExportError;
use super::replay::Replayed;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};

/// An output's format, from its name: `.csv`, `.h5`/`.hdf5`, otherwise a directory of `.npy`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutFormat {
    /// One CSV file.
    Csv,
    /// A directory with one `.npy` per column.
    Npy,
    /// One HDF5 file.
    H5,
}

impl OutFormat {
    /// The format `path` names.
    pub fn of(path: &Path) -> OutFormat {
        match path.extension().and_then(|e| e.to_str()) {
            Some("csv") => OutFormat::Csv,
            Some("h5" | "hdf5") => OutFormat::H5,
            _ => OutFormat::Npy,
        }
    }
}

/// Rows per HDF5 append.
const BLOCK: usize = super::h5::CHUNK;

/// Streams computed commands into an output.
pub struct WhatIfWriter {
    path: PathBuf,
    format: OutFormat,
    cols: Vec<String>,
    nf: usize,
    n_act: usize,
    n_modal: usize,
    rows: u64,
    ints: Vec<Vec<u64>>,
    floats: Vec<Vec<f64>>,
    csv: Option<BufWriter<File>>,
    npy: Vec<(PathBuf, BufWriter<File>)>,
    h5: Option<hdf5_pure::File>,
    error: Option<ExportError>,
}

fn err(path: &Path) -> impl Fn(std::io::Error) -> ExportError + '_ {
    move |source| ExportError::Write {
        path: path.display().to_string(),
        source,
    }
}

fn h5err(path: &Path) -> impl Fn(hdf5_pure::Error) -> ExportError + '_ {
    move |e| ExportError::Write {
        path: path.display().to_string(),
        source: std::io::Error::other(e.to_string()),
    }
}

/// An `.npy` header whose shape has room for any row count (rewritten at the end).
fn npy_header(descr: &str, n: u64) -> Vec<u8> {
    super::export::npy_header_of(descr, &format!("{n:>20}"))
}

impl WhatIfWriter {
    /// An output for commands of `n_act` actuators and `n_modal` channels.
    pub fn create(path: &Path, n_act: usize, n_modal: usize) -> Result<Self, ExportError> {
        let mut cols = vec!["seq".to_string(), "t_sample_ns".to_string()];
        cols.extend((1..=n_act).map(|i| format!("cmd{i}")));
        cols.extend((1..=n_modal).map(|i| format!("modal_y{i}")));
        cols.extend((1..=n_modal).map(|i| format!("modal_u{i}")));
        cols.extend(["logged_version".to_string(), "equal_to_logged".to_string()]);
        let nf = n_act + 2 * n_modal;
        let format = OutFormat::of(path);
        let mut w = WhatIfWriter {
            path: path.to_path_buf(),
            format,
            ints: vec![Vec::new(); 4],
            floats: vec![Vec::new(); nf],
            cols,
            nf,
            n_act,
            n_modal,
            rows: 0,
            csv: None,
            npy: Vec::new(),
            h5: None,
            error: None,
        };
        w.open()?;
        Ok(w)
    }

    fn open(&mut self) -> Result<(), ExportError> {
        let p = self.path.clone();
        match self.format {
            OutFormat::Csv => {
                let mut f = BufWriter::new(File::create(&p).map_err(err(&p))?);
                writeln!(f, "{}", self.cols.join(",")).map_err(err(&p))?;
                self.csv = Some(f);
            }
            OutFormat::Npy => {
                std::fs::create_dir_all(&p).map_err(err(&p))?;
                for (c, name) in self.cols.iter().enumerate() {
                    let path = p.join(format!("{name}.npy"));
                    let mut f = BufWriter::new(File::create(&path).map_err(err(&path))?);
                    let float = (2..2 + self.nf).contains(&c);
                    f.write_all(&npy_header(if float { "<f8" } else { "<u8" }, 0))
                        .map_err(err(&path))?;
                    self.npy.push((path, f));
                }
            }
            OutFormat::H5 => {
                let mut b = hdf5_pure::FileBuilder::new();
                b.set_attr(
                    "columns",
                    hdf5_pure::AttrValue::VarLenString(self.cols.join(",")),
                );
                super::h5::column_datasets(&mut b, &self.cols, self.nf).map_err(h5err(&p))?;
                b.write(&p).map_err(h5err(&p))?;
                self.h5 = Some(hdf5_pure::File::open_rw(&p).map_err(h5err(&p))?);
            }
        }
        Ok(())
    }

    /// One computed command (an error is kept and returned by [`WhatIfWriter::finish`]).
    pub fn push(&mut self, r: &Replayed) {
        if self.error.is_some() {
            return;
        }
        if let Err(e) = self.put(r) {
            self.error = Some(e);
        }
    }

    fn put(&mut self, r: &Replayed) -> Result<(), ExportError> {
        self.rows += 1;
        let mut floats = Vec::with_capacity(self.nf);
        for (v, have, n) in [
            (&r.cmd[..], r.n_act, self.n_act),
            (&r.modal_y[..], r.n_modal, self.n_modal),
            (&r.modal_u[..], r.n_modal, self.n_modal),
        ] {
            floats.extend((0..n).map(|i| if i < have { v[i] } else { f64::NAN }));
        }
        let ints = [r.seq, r.t_sample_ns, r.logged_version, u64::from(r.equal)];
        let p = self.path.clone();
        match self.format {
            OutFormat::Csv => {
                let Some(f) = self.csv.as_mut() else {
                    return Ok(());
                };
                let mut line = format!("{},{}", ints[0], ints[1]);
                floats.iter().for_each(|x| line += &format!(",{x}"));
                writeln!(f, "{line},{},{}", ints[2], ints[3]).map_err(err(&p))?;
            }
            OutFormat::Npy => {
                let nf = self.nf;
                let mut put = |c: usize, b: [u8; 8]| {
                    let (path, f) = &mut self.npy[c];
                    f.write_all(&b).map_err(err(path))
                };
                put(0, ints[0].to_le_bytes())?;
                put(1, ints[1].to_le_bytes())?;
                for (i, x) in floats.iter().enumerate() {
                    put(2 + i, x.to_le_bytes())?;
                }
                put(2 + nf, ints[2].to_le_bytes())?;
                put(3 + nf, ints[3].to_le_bytes())?;
            }
            OutFormat::H5 => {
                ints.iter()
                    .zip(&mut self.ints)
                    .for_each(|(x, v)| v.push(*x));
                floats
                    .iter()
                    .zip(&mut self.floats)
                    .for_each(|(x, v)| v.push(*x));
                if self.ints[0].len() == BLOCK {
                    self.flush_h5()?;
                }
            }
        }
        Ok(())
    }

    fn flush_h5(&mut self) -> Result<(), ExportError> {
        let (p, nf) = (self.path.clone(), self.nf);
        let Some(file) = self.h5.as_ref() else {
            return Ok(());
        };
        for (c, name) in self.cols.iter().enumerate() {
            let mut d = file.dataset(name).map_err(h5err(&p))?;
            match c {
                0 | 1 => d.append(&self.ints[c]),
                c if c < 2 + nf => d.append(&self.floats[c - 2]),
                c => d.append(&self.ints[c - nf]),
            }
            .map_err(h5err(&p))?;
        }
        self.ints.iter_mut().for_each(Vec::clear);
        self.floats.iter_mut().for_each(Vec::clear);
        Ok(())
    }

    /// Flushes and closes the output; the rows written.
    pub fn finish(mut self) -> Result<u64, ExportError> {
        if let Some(e) = self.error.take() {
            return Err(e);
        }
        let p = self.path.clone();
        match self.format {
            OutFormat::Csv => self
                .csv
                .take()
                .map_or(Ok(()), |mut f| f.flush())
                .map_err(err(&p))?,
            OutFormat::Npy => {
                for (c, (path, f)) in std::mem::take(&mut self.npy).into_iter().enumerate() {
                    let mut f = f.into_inner().map_err(|e| err(&path)(e.into_error()))?;
                    let float = (2..2 + self.nf).contains(&c);
                    f.rewind().map_err(err(&path))?;
                    f.write_all(&npy_header(if float { "<f8" } else { "<u8" }, self.rows))
                        .map_err(err(&path))?;
                }
            }
            OutFormat::H5 => {
                if !self.ints[0].is_empty() {
                    self.flush_h5()?;
                }
                if let Some(f) = self.h5.take() {
                    f.close().map_err(h5err(&p))?;
                }
            }
        }
        Ok(self.rows)
    }
}
