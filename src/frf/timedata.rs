//! Time-domain data as CSV: one header line naming the columns, one row per sample.

use super::ReadError;
use std::path::Path;

/// Columns of a time-data CSV.
#[derive(Debug, Clone, PartialEq)]
pub struct TimeData {
    /// Column names from the header.
    pub names: Vec<String>,
    /// One vector per column.
    pub columns: Vec<Vec<f64>>,
}

impl TimeData {
    /// The samples of the column called `name`.
    pub fn column(&self, name: &str) -> Option<&[f64]> {
        self.names
            .iter()
            .position(|n| n == name)
            .map(|i| self.columns[i].as_slice())
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.columns.first().map_or(0, Vec::len)
    }

    /// Whether there are no rows.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Reads a time-data CSV; `#` lines are comments. Every field must be a finite number.
pub fn read(path: &Path) -> Result<TimeData, ReadError> {
    let name = path.display().to_string();
    let err = |line: usize, message: String| ReadError::Parse {
        path: name.clone(),
        line,
        message,
    };
    let mut rdr = csv::ReaderBuilder::new()
        .comment(Some(b'#'))
        .trim(csv::Trim::All)
        .flexible(true)
        .from_path(path)
        .map_err(|e| match e.into_kind() {
            csv::ErrorKind::Io(source) => ReadError::Io {
                path: name.clone(),
                source,
            },
            k => err(0, format!("{k:?}")),
        })?;
    let names: Vec<String> = rdr
        .headers()
        .map_err(|e| err(1, e.to_string()))?
        .iter()
        .map(str::to_string)
        .collect();
    if names.is_empty() || names.iter().any(String::is_empty) {
        return Err(err(1, "header must name every column".into()));
    }
    let mut columns = vec![Vec::new(); names.len()];
    for rec in rdr.records() {
        let rec = rec.map_err(|e| {
            let line = e.position().map_or(0, |p| p.line() as usize);
            err(line, e.to_string())
        })?;
        let line = rec.position().map_or(0, |p| p.line() as usize);
        if rec.len() != names.len() {
            return Err(err(
                line,
                format!("{} fields, header has {}", rec.len(), names.len()),
            ));
        }
        for (c, f) in rec.iter().enumerate() {
            let v: f64 = f.parse().map_err(|_| {
                err(
                    line,
                    format!("column '{}': '{f}' is not a number", names[c]),
                )
            })?;
            if !v.is_finite() {
                return Err(err(
                    line,
                    format!("column '{}': {v} is not finite", names[c]),
                ));
            }
            columns[c].push(v);
        }
    }
    if columns[0].is_empty() {
        return Err(err(0, "no data rows".into()));
    }
    Ok(TimeData { names, columns })
}
