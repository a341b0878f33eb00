//! H1 from a logged run: the named columns of the log (as the CSV export names them:
//! `act1`, `stack`, `sensor2`, `acc`, …) as inputs and outputs of the Welch estimator.

use super::{LogReader, export};
use crate::frf::estimate::{self, EstimateError, Signal, WelchOptions};
use crate::frf::{Channel, Frd};

/// Why no FRD came out of a log.
#[derive(Debug, thiserror::Error)]
pub enum LogFrdError {
    /// The log holds no samples.
    #[error("the log holds no samples")]
    Empty,
    /// A column name does not exist.
    #[error("no column '{name}' (have {have})")]
    Column {
        /// The name asked for.
        name: String,
        /// The columns there are.
        have: String,
    },
    /// The estimator refused.
    #[error(transparent)]
    Estimate(#[from] EstimateError),
}

/// The named columns of every row, in log order.
pub fn columns(log: &LogReader, names: &[String]) -> Result<Vec<Vec<f64>>, LogFrdError> {
    let layout = log.layout().ok_or(LogFrdError::Empty)?;
    let cols = layout.columns();
    let idx: Vec<usize> = names
        .iter()
        .map(|n| {
            cols.iter()
                .position(|c| c == n)
                .ok_or_else(|| LogFrdError::Column {
                    name: n.clone(),
                    have: cols.join(", "),
                })
        })
        .collect::<Result<_, _>>()?;
    let mut out: Vec<Vec<f64>> = vec![Vec::new(); names.len()];
    for r in log.rows() {
        let v = export::row_values(r, layout);
        for (o, &c) in out.iter_mut().zip(&idx) {
            o.push(v.get(c).copied().unwrap_or(f64::NAN));
        }
    }
    Ok(out)
}

fn signals<'a>(data: &'a [Vec<f64>], channels: &'a [Channel]) -> Vec<Signal<'a>> {
    data.iter()
        .zip(channels)
        .map(|(data, channel)| Signal { channel, data })
        .collect()
}

/// H1 (MIMO when several inputs) from the named columns at sample rate `fs`, kept in `band`.
pub fn h1(
    log: &LogReader,
    inputs: &[String],
    outputs: &[String],
    fs: f64,
    opts: &WelchOptions,
    band: (f64, f64),
) -> Result<Frd, LogFrdError> {
    let ind = columns(log, inputs)?;
    let outd = columns(log, outputs)?;
    let chan = |names: &[String]| -> Vec<Channel> {
        names.iter().map(|n| Channel::new(n.clone(), "V")).collect()
    };
    let (inc, outc) = (chan(inputs), chan(outputs));
    let (ins, outs) = (signals(&ind, &inc), signals(&outd, &outc));
    Ok(estimate::h1(fs, &ins, &outs, opts, band)?)
}

/// The band the named input columns excite: from the first to the last frequency where the
/// weakest input's PSD is within 60 dB of its own peak (beyond it S_uu is singular in practice).
pub fn excited_band(
    log: &LogReader,
    inputs: &[String],
    fs: f64,
    nperseg: usize,
) -> Result<(f64, f64), LogFrdError> {
    let data = columns(log, inputs)?;
    let mut band: (f64, f64) = (0.0, f64::INFINITY);
    for (x, name) in data.iter().zip(inputs) {
        let p = crate::frf::psd::welch_psd(&[x], fs, nperseg).ok_or_else(|| {
            EstimateError::Length(format!(
                "{name}: {} samples is shorter than one segment of {nperseg}",
                x.len()
            ))
        })?;
        let peak = p.density.iter().skip(1).copied().fold(0.0, f64::max);
        let above: Vec<usize> = (1..p.density.len())
            .filter(|&k| p.density[k] > peak * 1e-6)
            .collect();
        let (Some(&lo), Some(&hi)) = (above.first(), above.last()) else {
            return Err(EstimateError::Options(format!("{name} is not excited (all zero)")).into());
        };
        band = (band.0.max(p.freqs[lo]), band.1.min(p.freqs[hi]));
    }
    Ok(band)
}
