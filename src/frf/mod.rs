//! FRD toolkit: the [`Frd`] type, its file formats ([`csv_io`], [`uff58`]), excitation signals
//! ([`excite`]), H1 estimation with Welch averaging ([`estimate`]), identification through a
//! closed loop from its excitation ([`closed_loop`]) and resonance detection ([`peaks`]).

pub mod closed_loop;
pub mod csv_io;
pub mod estimate;
pub mod excite;
pub mod frd;
pub mod identify;
pub mod live;
pub mod peaks;
#[cfg(feature = "runtime")]
pub mod plot;
pub mod psd;
pub mod timedata;
pub mod uff58;

pub use crate::model::modal::Channel;
pub use frd::{Frd, FrdError};

use std::path::Path;

/// Why an FRD file could not be read. Every variant names the file; parse errors name the line.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The file could not be opened or read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// File path.
        path: String,
        /// Underlying error.
        source: std::io::Error,
    },
    /// The contents are malformed.
    #[error("{path}{}: {message}", if *line > 0 { format!(":{line}") } else { String::new() })]
    Parse {
        /// File path.
        path: String,
        /// 1-based line number (0 when the problem concerns the whole file).
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// The extension is neither `.csv` nor `.uff`/`.unv`.
    #[error("{path}: unknown FRD format (use .csv, .uff or .unv)")]
    UnknownFormat {
        /// File path.
        path: String,
    },
}

/// Why an FRD file could not be written.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    /// The file could not be written.
    #[error("cannot write {path}: {source}")]
    Io {
        /// File path.
        path: String,
        /// Underlying error.
        source: std::io::Error,
    },
    /// The extension is neither `.csv` nor `.uff`/`.unv`.
    #[error("{path}: unknown FRD format (use .csv, .uff or .unv)")]
    UnknownFormat {
        /// File path.
        path: String,
    },
}

enum Format {
    Csv,
    Uff,
}

fn format_of(path: &Path) -> Option<Format> {
    match path
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase())
        .as_deref()
    {
        Some("csv") => Some(Format::Csv),
        Some("uff") | Some("unv") => Some(Format::Uff),
        _ => None,
    }
}

/// The largest FRD file read [bytes] (a 10 × 10 FRD of 65 536 lines with coherence is ≈ 100 MB).
pub const MAX_FRD_BYTES: u64 = 512 << 20;

/// Reads an FRD, choosing the format from the extension (`.csv`, `.uff`, `.unv`); at most
/// [`MAX_FRD_BYTES`].
pub fn read(path: &Path) -> Result<Frd, ReadError> {
    let name = path.display().to_string();
    let fmt = format_of(path).ok_or(ReadError::UnknownFormat { path: name.clone() })?;
    let io = |source| ReadError::Io {
        path: name.clone(),
        source,
    };
    let bytes = {
        use std::io::Read;
        let mut buf = Vec::new();
        let f = std::fs::File::open(path).map_err(io)?;
        f.take(MAX_FRD_BYTES + 1)
            .read_to_end(&mut buf)
            .map_err(io)?;
        if buf.len() as u64 > MAX_FRD_BYTES {
            let e = std::io::Error::other(format!("more than {MAX_FRD_BYTES} bytes"));
            return Err(io(e));
        }
        buf
    };
    match fmt {
        Format::Csv => {
            let text = String::from_utf8(bytes)
                .map_err(|_| io(std::io::Error::other("not UTF-8 text")))?;
            csv_io::parse(&text, &name)
        }
        Format::Uff => uff58::parse_bytes(&bytes, &name),
    }
}

/// Writes an FRD, choosing the format from the extension.
pub fn write(frd: &Frd, path: &Path) -> Result<(), WriteError> {
    let name = path.display().to_string();
    let text = match format_of(path).ok_or(WriteError::UnknownFormat { path: name.clone() })? {
        Format::Csv => csv_io::to_string(frd),
        Format::Uff => uff58::to_string(frd),
    };
    std::fs::write(path, text).map_err(|source| WriteError::Io { path: name, source })
}
