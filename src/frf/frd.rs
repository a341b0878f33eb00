//! Frequency response data: a complex n_y × n_u matrix per frequency, with channel names and
//! units, and optionally the coherence of every entry.

use crate::model::modal::{Channel, ModalModel};
use crate::model::sim::Simulator;
use nalgebra::DMatrix;
use num_complex::Complex64;

/// Why an FRD could not be constructed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrdError {
    /// The data length does not match frequencies × outputs × inputs.
    #[error(
        "FRD data has {got} values, expected {expected} ({nf} frequencies × {ny} outputs × {nu} inputs)"
    )]
    Size {
        /// Values given.
        got: usize,
        /// Values expected.
        expected: usize,
        /// Frequencies.
        nf: usize,
        /// Outputs.
        ny: usize,
        /// Inputs.
        nu: usize,
    },
    /// No frequencies or no channels.
    #[error("FRD must have at least one frequency, one output and one input")]
    Empty,
    /// Frequencies are not finite, non-negative and strictly increasing.
    #[error("frequency #{index} ({value} Hz) is not finite, ≥ 0 and strictly increasing")]
    Frequencies {
        /// 0-based index.
        index: usize,
        /// Offending value.
        value: f64,
    },
    /// A response value is NaN or infinite.
    #[error("FRD value at frequency #{freq_index}, output {output}, input {input} is not finite")]
    NonFinite {
        /// 0-based frequency index.
        freq_index: usize,
        /// 1-based output.
        output: usize,
        /// 1-based input.
        input: usize,
    },
    /// A response value outside the usable range (|re|, |im| 0 or in [1e-100, 1e100]): the
    /// decompositions of design and peak search lose precision or stall beyond it.
    #[error(
        "FRD value {value:e} at frequency #{freq_index}, output {output}, input {input} is out of range (|re|, |im| must be 0 or in [{MIN_ABS:e}, {MAX_ABS:e}]; rescale the units)"
    )]
    Range {
        /// The offending component.
        value: f64,
        /// 0-based frequency index.
        freq_index: usize,
        /// 1-based output.
        output: usize,
        /// 1-based input.
        input: usize,
    },
    /// A coherence outside [0, 1] (or not a number).
    #[error(
        "coherence {value} at frequency #{freq_index}, output {output}, input {input} is not in [0, 1]"
    )]
    Coherence {
        /// The value.
        value: f64,
        /// 0-based frequency index.
        freq_index: usize,
        /// 1-based output.
        output: usize,
        /// 1-based input.
        input: usize,
    },
    /// A channel index is out of range.
    #[error("channel index {index} out of range (have {count})")]
    Channel {
        /// 0-based index requested.
        index: usize,
        /// Channels available.
        count: usize,
    },
}

/// Smallest non-zero |re| or |im| of an FRD value.
pub const MIN_ABS: f64 = 1e-100;
/// Largest |re| or |im| of an FRD value.
pub const MAX_ABS: f64 = 1e100;

/// Whether a component is 0 or within [`MIN_ABS`, `MAX_ABS`].
fn in_range(x: f64) -> bool {
    x == 0.0 || (MIN_ABS..=MAX_ABS).contains(&x.abs())
}

/// Frequency response data.
#[derive(Debug, Clone, PartialEq)]
pub struct Frd {
    freqs_hz: Vec<f64>,
    outputs: Vec<Channel>,
    inputs: Vec<Channel>,
    /// Row-major per frequency: `k·ny·nu + i·nu + j`.
    data: Vec<Complex64>,
    coherence: Option<Vec<f64>>,
}

impl Frd {
    /// Builds an FRD from flat data laid out `[k][output][input]`, validating everything.
    pub fn new(
        freqs_hz: Vec<f64>,
        outputs: Vec<Channel>,
        inputs: Vec<Channel>,
        data: Vec<Complex64>,
    ) -> Result<Self, FrdError> {
        let (nf, ny, nu) = (freqs_hz.len(), outputs.len(), inputs.len());
        if nf == 0 || ny == 0 || nu == 0 {
            return Err(FrdError::Empty);
        }
        if data.len() != nf * ny * nu {
            return Err(FrdError::Size {
                got: data.len(),
                expected: nf * ny * nu,
                nf,
                ny,
                nu,
            });
        }
        for (k, f) in freqs_hz.iter().enumerate() {
            let ok = f.is_finite() && *f >= 0.0 && (k == 0 || *f > freqs_hz[k - 1]);
            if !ok {
                return Err(FrdError::Frequencies {
                    index: k,
                    value: *f,
                });
            }
        }
        if let Some(p) = data
            .iter()
            .position(|c| !(c.re.is_finite() && c.im.is_finite()))
        {
            return Err(FrdError::NonFinite {
                freq_index: p / (ny * nu),
                output: (p / nu) % ny + 1,
                input: p % nu + 1,
            });
        }
        if let Some(p) = data
            .iter()
            .position(|c| !(in_range(c.re) && in_range(c.im)))
        {
            let c = data[p];
            return Err(FrdError::Range {
                value: if in_range(c.re) { c.im } else { c.re },
                freq_index: p / (ny * nu),
                output: (p / nu) % ny + 1,
                input: p % nu + 1,
            });
        }
        Ok(Frd {
            freqs_hz,
            outputs,
            inputs,
            data,
            coherence: None,
        })
    }

    /// Builds an FRD by evaluating `g(f)` (an n_y × n_u matrix) at every frequency.
    pub fn from_fn(
        freqs_hz: Vec<f64>,
        outputs: Vec<Channel>,
        inputs: Vec<Channel>,
        mut g: impl FnMut(f64) -> DMatrix<Complex64>,
    ) -> Result<Self, FrdError> {
        let (ny, nu) = (outputs.len(), inputs.len());
        let mut data = Vec::with_capacity(freqs_hz.len() * ny * nu);
        for &f in &freqs_hz {
            let m = g(f);
            if m.nrows() != ny || m.ncols() != nu {
                return Err(FrdError::Size {
                    got: m.len(),
                    expected: ny * nu,
                    nf: 1,
                    ny,
                    nu,
                });
            }
            for i in 0..ny {
                for j in 0..nu {
                    data.push(m[(i, j)]);
                }
            }
        }
        Self::new(freqs_hz, outputs, inputs, data)
    }

    /// The exact continuous-time FRD of a modal model.
    pub fn from_model(model: &ModalModel, freqs_hz: Vec<f64>) -> Result<Self, FrdError> {
        Self::from_fn(freqs_hz, model.outputs.clone(), model.inputs.clone(), |f| {
            model.transfer(f)
        })
    }

    /// The exact discrete-time FRD of a simulator (ZOH, delay included), with the model's
    /// channel names.
    pub fn from_simulator(
        sim: &Simulator,
        model: &ModalModel,
        freqs_hz: Vec<f64>,
    ) -> Result<Self, FrdError> {
        Self::from_fn(freqs_hz, model.outputs.clone(), model.inputs.clone(), |f| {
            sim.frequency_response(f)
        })
    }

    /// Attaches a coherence value (0…1) per entry, laid out like the data.
    pub fn with_coherence(mut self, coherence: Vec<f64>) -> Result<Self, FrdError> {
        if coherence.len() != self.data.len() {
            return Err(FrdError::Size {
                got: coherence.len(),
                expected: self.data.len(),
                nf: self.len(),
                ny: self.ny(),
                nu: self.nu(),
            });
        }
        if let Some(p) = coherence.iter().position(|c| !(0.0..=1.0).contains(c)) {
            let (ny, nu) = (self.ny(), self.nu());
            return Err(FrdError::Coherence {
                value: coherence[p],
                freq_index: p / (ny * nu),
                output: (p / nu) % ny + 1,
                input: p % nu + 1,
            });
        }
        self.coherence = Some(coherence);
        Ok(self)
    }

    /// Frequencies [Hz], strictly increasing.
    pub fn freqs_hz(&self) -> &[f64] {
        &self.freqs_hz
    }

    /// Number of frequencies.
    pub fn len(&self) -> usize {
        self.freqs_hz.len()
    }

    /// Always false: an FRD has at least one frequency.
    pub fn is_empty(&self) -> bool {
        self.freqs_hz.is_empty()
    }

    /// Number of outputs.
    pub fn ny(&self) -> usize {
        self.outputs.len()
    }

    /// Number of inputs.
    pub fn nu(&self) -> usize {
        self.inputs.len()
    }

    /// Output channels.
    pub fn outputs(&self) -> &[Channel] {
        &self.outputs
    }

    /// Input channels.
    pub fn inputs(&self) -> &[Channel] {
        &self.inputs
    }

    /// G_ij at frequency index k (0-based everything).
    pub fn get(&self, k: usize, i: usize, j: usize) -> Complex64 {
        self.data[(k * self.ny() + i) * self.nu() + j]
    }

    /// Coherence of entry (i, j) at frequency index k, if estimated.
    pub fn coherence(&self, k: usize, i: usize, j: usize) -> Option<f64> {
        self.coherence
            .as_ref()
            .map(|c| c[(k * self.ny() + i) * self.nu() + j])
    }

    /// The coherence over the (output, input) pairs (0-based) at the bin nearest `f_hz`,
    /// weighted by |G|² (Σ|G_ij|² γ_ij / Σ|G_ij|²): the entries that carry the response count,
    /// an entry near a node of the mode shape hardly; `None` without coherence.
    pub fn weighted_coherence_at(
        &self,
        f_hz: f64,
        outputs: &[usize],
        inputs: &[usize],
    ) -> Option<f64> {
        let k = self.nearest(f_hz);
        let (mut num, mut den) = (0.0, 0.0);
        for &i in outputs.iter().filter(|&&i| i < self.ny()) {
            for &j in inputs.iter().filter(|&&j| j < self.nu()) {
                let w = self.get(k, i, j).norm_sqr();
                num += w * self.coherence(k, i, j)?;
                den += w;
            }
        }
        (den > 0.0).then_some(num / den)
    }

    /// The lowest coherence over the (output, input) pairs (0-based) at the bin nearest `f_hz`;
    /// `None` without coherence.
    pub fn min_coherence_at(&self, f_hz: f64, outputs: &[usize], inputs: &[usize]) -> Option<f64> {
        let k = self.nearest(f_hz);
        let all = outputs
            .iter()
            .flat_map(|&i| inputs.iter().map(move |&j| (i, j)))
            .filter(|&(i, j)| i < self.ny() && j < self.nu());
        all.filter_map(|(i, j)| self.coherence(k, i, j))
            .reduce(f64::min)
    }

    /// Whether coherence is attached.
    pub fn has_coherence(&self) -> bool {
        self.coherence.is_some()
    }

    /// The n_y × n_u matrix at frequency index k.
    pub fn at(&self, k: usize) -> DMatrix<Complex64> {
        let (ny, nu) = (self.ny(), self.nu());
        DMatrix::from_fn(ny, nu, |i, j| self.get(k, i, j))
    }

    /// Index of the grid frequency nearest to `f_hz`.
    pub fn nearest(&self, f_hz: f64) -> usize {
        let p = self.freqs_hz.partition_point(|&f| f < f_hz);
        if p == 0 {
            0
        } else if p == self.len() {
            self.len() - 1
        } else if (self.freqs_hz[p] - f_hz).abs() < (f_hz - self.freqs_hz[p - 1]).abs() {
            p
        } else {
            p - 1
        }
    }

    /// The sub-FRD of the given outputs and inputs (0-based indices), coherence included.
    pub fn select(&self, outputs: &[usize], inputs: &[usize]) -> Result<Frd, FrdError> {
        for &i in outputs {
            if i >= self.ny() {
                return Err(FrdError::Channel {
                    index: i,
                    count: self.ny(),
                });
            }
        }
        for &j in inputs {
            if j >= self.nu() {
                return Err(FrdError::Channel {
                    index: j,
                    count: self.nu(),
                });
            }
        }
        // flat indices of the kept entries, shared by data and coherence
        let (ny, nu) = (self.ny(), self.nu());
        let idx: Vec<usize> = (0..self.len())
            .flat_map(|k| {
                outputs
                    .iter()
                    .flat_map(move |&i| inputs.iter().map(move |&j| (k * ny + i) * nu + j))
            })
            .collect();
        let data = idx.iter().map(|&p| self.data[p]).collect();
        let frd = Frd::new(
            self.freqs_hz.clone(),
            outputs.iter().map(|&i| self.outputs[i].clone()).collect(),
            inputs.iter().map(|&j| self.inputs[j].clone()).collect(),
            data,
        )?;
        match &self.coherence {
            Some(c) => frd.with_coherence(idx.iter().map(|&p| c[p]).collect()),
            None => Ok(frd),
        }
    }

    /// The same FRD multiplied by `factor(f)` at every frequency (e.g. a delay e^{−j2πfτ}).
    pub fn scaled_by(&self, mut factor: impl FnMut(f64) -> Complex64) -> Frd {
        let mut out = self.clone();
        let per = self.ny() * self.nu();
        for (k, &f) in self.freqs_hz.iter().enumerate() {
            let c = factor(f);
            out.data[k * per..(k + 1) * per]
                .iter_mut()
                .for_each(|x| *x *= c);
        }
        out
    }
}

/// Most points of a frequency grid.
pub const MAX_GRID: usize = 1_000_000;

/// [`grid`] after checking the numbers: finite, 0 ≤ f_min ≤ f_max, df > 0, at most
/// [`MAX_GRID`] points.
pub fn checked_grid(f_min: f64, f_max: f64, df: f64) -> Result<Vec<f64>, String> {
    let finite = f_min.is_finite() && f_max.is_finite() && df.is_finite();
    if !(finite && f_min >= 0.0 && f_max >= f_min && df > 0.0) {
        return Err(format!(
            "frequency grid {f_min} … {f_max} Hz in steps of {df}: need finite 0 ≤ f_min ≤ f_max and df > 0"
        ));
    }
    let n = (f_max - f_min) / df + 1.0;
    if n > MAX_GRID as f64 {
        return Err(format!(
            "frequency grid of {n:.0} points: at most {MAX_GRID} (raise --df)"
        ));
    }
    Ok(grid(f_min, f_max, df))
}

/// A uniform grid f_min, f_min + df, … ≤ f_max (f_max included within rounding).
pub fn grid(f_min: f64, f_max: f64, df: f64) -> Vec<f64> {
    if !(df > 0.0 && f_max >= f_min) {
        return Vec::new();
    }
    let n = ((f_max - f_min) / df + 1e-9).floor() as usize + 1;
    (0..n).map(|k| f_min + df * k as f64).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coherence_outside_zero_one_is_refused() {
        let one = || {
            let ch = |n: &str| vec![Channel::new(n, "")];
            Frd::new(vec![1.0], ch("y"), ch("u"), vec![Complex64::new(1.0, 0.0)]).unwrap()
        };
        for bad in [1.5, -0.1, f64::NAN] {
            let e = one().with_coherence(vec![bad]).unwrap_err().to_string();
            assert!(e.contains("is not in [0, 1]"), "{e}");
        }
        assert!(one().with_coherence(vec![1.0]).is_ok());
    }
}
