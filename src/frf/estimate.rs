//! H1 estimation with Welch averaging.
//!
//! Per frequency bin, with Y and U the windowed segment spectra and sums over segments:
//! S_yu = Σ Y Uᴴ, S_uu = Σ U Uᴴ, S_yy = Σ |Y|² (diagonal), and H1 = S_yu S_uu⁻¹.
//! Coherence: with one input the ordinary coherence |S_yu|² / (S_uu S_yy); with several inputs
//! excited at once the multiple coherence of each output, (H1 S_uy)ᵢ / S_yy,ᵢ, stored for
//! every entry of that output's row. The rig is normally identified one actuator at a time
//! ([`h1_per_input`]), which gives ordinary coherence per entry.

use super::{Channel, Frd};
use nalgebra::DMatrix;
use num_complex::Complex64;
use realfft::RealFftPlanner;
use serde::{Deserialize, Serialize};

/// Segment window.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Window {
    /// Periodic Hann (scipy's default for Welch).
    #[default]
    Hann,
    /// No window: exact for periodic excitation with the segment = one period, or for a
    /// record that starts and ends at rest.
    Rectangular,
}

/// Welch averaging settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WelchOptions {
    /// Segment length in samples.
    pub nperseg: usize,
    /// Overlap fraction in [0, 1).
    pub overlap: f64,
    /// Window.
    pub window: Window,
    /// Remove each segment's mean before the FFT.
    pub detrend: bool,
}

impl Default for WelchOptions {
    fn default() -> Self {
        WelchOptions {
            nperseg: 16384,
            overlap: 0.5,
            window: Window::Hann,
            detrend: true,
        }
    }
}

/// One named signal.
#[derive(Debug, Clone, Copy)]
pub struct Signal<'a> {
    /// Channel name and unit.
    pub channel: &'a Channel,
    /// Samples.
    pub data: &'a [f64],
}

/// One identification run in which a single input was excited.
#[derive(Debug, Clone)]
pub struct SingleInputRun<'a> {
    /// The excited input.
    pub input: Signal<'a>,
    /// Every recorded output (same channels, same order, in every run).
    pub outputs: Vec<Signal<'a>>,
}

/// Why an estimate could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EstimateError {
    /// Bad options.
    #[error("invalid estimation options: {0}")]
    Options(String),
    /// Signals of different lengths or too short for one segment.
    #[error("signal length problem: {0}")]
    Length(String),
    /// A sample is NaN or infinite.
    #[error("signal '{channel}' has a non-finite sample at index {index}")]
    NonFinite {
        /// Channel name.
        channel: String,
        /// Sample index.
        index: usize,
    },
    /// A sample beyond [`MAX_SAMPLE_ABS`] (its spectra would overflow).
    #[error("signal '{channel}' has sample {value:e} at index {index}, beyond ±{MAX_SAMPLE_ABS:e}")]
    Range {
        /// Channel name.
        channel: String,
        /// Sample index.
        index: usize,
        /// The sample.
        value: f64,
    },
    /// The inputs carry no energy at a frequency inside the band (S_uu singular).
    #[error("inputs do not excite {freq_hz:.4} Hz (S_uu is singular there); narrow the band")]
    NoExcitation {
        /// Frequency of the first such bin.
        freq_hz: f64,
    },
    /// Runs disagree on the output channels.
    #[error("runs disagree: {0}")]
    Runs(String),
    /// The band holds no FFT bin.
    #[error("no frequency bin between {f_min} and {f_max} Hz at this resolution")]
    EmptyBand {
        /// Lower band edge.
        f_min: f64,
        /// Upper band edge.
        f_max: f64,
    },
}

/// Averaged auto and cross spectra over the bins of a band.
struct Spectra {
    freqs: Vec<f64>,
    nu: usize,
    ny: usize,
    /// per bin nu×nu, row-major
    suu: Vec<Complex64>,
    /// per bin ny×nu
    syu: Vec<Complex64>,
    /// per bin ny
    syy: Vec<f64>,
}

/// Largest |sample| estimated from: squared and summed over a segment it stays far from
/// overflow.
pub const MAX_SAMPLE_ABS: f64 = 1e100;

fn check(sig: &[Signal<'_>]) -> Result<usize, EstimateError> {
    let n = sig.first().map(|s| s.data.len()).unwrap_or(0);
    for s in sig {
        if s.data.len() != n {
            return Err(EstimateError::Length(format!(
                "'{}' has {} samples, '{}' has {n}",
                s.channel.name,
                s.data.len(),
                sig[0].channel.name
            )));
        }
        if let Some(index) = s.data.iter().position(|v| !v.is_finite()) {
            return Err(EstimateError::NonFinite {
                channel: s.channel.name.clone(),
                index,
            });
        }
        if let Some(index) = s.data.iter().position(|v| v.abs() > MAX_SAMPLE_ABS) {
            return Err(EstimateError::Range {
                channel: s.channel.name.clone(),
                index,
                value: s.data[index],
            });
        }
    }
    Ok(n)
}

/// The sample rate, the Welch options and the channel counts, checked.
fn check_options(
    fs: f64,
    inputs: &[Signal<'_>],
    outputs: &[Signal<'_>],
    opts: &WelchOptions,
) -> Result<(), EstimateError> {
    if !(fs.is_finite() && fs > 0.0) {
        return Err(EstimateError::Options(format!(
            "sample rate {fs} must be > 0"
        )));
    }
    if opts.nperseg < 4 {
        return Err(EstimateError::Options("nperseg must be at least 4".into()));
    }
    if !(0.0..1.0).contains(&opts.overlap) {
        return Err(EstimateError::Options(format!(
            "overlap {} must be in [0, 1)",
            opts.overlap
        )));
    }
    if inputs.is_empty() || outputs.is_empty() {
        return Err(EstimateError::Options(
            "need at least one input and one output".into(),
        ));
    }
    Ok(())
}

/// The segment window, `seg` samples (periodic Hann or rectangular).
pub(crate) fn window(w: Window, seg: usize) -> Vec<f64> {
    match w {
        Window::Hann => (0..seg)
            .map(|t| 0.5 - 0.5 * (2.0 * std::f64::consts::PI * t as f64 / seg as f64).cos())
            .collect(),
        Window::Rectangular => vec![1.0; seg],
    }
}

fn spectra(
    fs: f64,
    inputs: &[Signal<'_>],
    outputs: &[Signal<'_>],
    opts: &WelchOptions,
    band: (f64, f64),
    breaks: &[usize],
) -> Result<Spectra, EstimateError> {
    check_options(fs, inputs, outputs, opts)?;
    let all: Vec<Signal<'_>> = inputs.iter().chain(outputs).copied().collect();
    let n = check(&all)?;
    let seg = opts.nperseg;
    if n < seg {
        return Err(EstimateError::Length(format!(
            "{n} samples is shorter than one segment of {seg}"
        )));
    }
    let step = ((seg as f64 * (1.0 - opts.overlap)).round() as usize).clamp(1, seg);
    let starts = segment_starts(n, seg, step, breaks);
    if starts.is_empty() {
        return Err(EstimateError::Length(format!(
            "no piece between the record's breaks holds a segment of {seg}"
        )));
    }
    let df = fs / seg as f64;
    let lo = ((band.0 / df).ceil() as usize).max(1);
    let hi = ((band.1 / df).floor() as usize).min(seg / 2);
    if lo > hi {
        return Err(EstimateError::EmptyBand {
            f_min: band.0,
            f_max: band.1,
        });
    }
    let nb = hi - lo + 1;
    let (nu, ny) = (inputs.len(), outputs.len());
    let win = window(opts.window, seg);
    let mut planner = RealFftPlanner::<f64>::new();
    let fft = planner.plan_fft_forward(seg);
    let mut buf = fft.make_input_vec();
    let mut out = fft.make_output_vec();
    let mut scratch = fft.make_scratch_vec();
    let nch = nu + ny;
    let mut segspec = vec![Complex64::new(0.0, 0.0); nch * nb];
    let mut suu = vec![Complex64::new(0.0, 0.0); nb * nu * nu];
    let mut syu = vec![Complex64::new(0.0, 0.0); nb * ny * nu];
    let mut syy = vec![0.0; nb * ny];
    for &start in &starts {
        for (c, sig) in all.iter().enumerate() {
            let x = &sig.data[start..start + seg];
            let mean = if opts.detrend {
                x.iter().sum::<f64>() / seg as f64
            } else {
                0.0
            };
            for ((b, v), w) in buf.iter_mut().zip(x).zip(&win) {
                *b = (v - mean) * w;
            }
            fft.process_with_scratch(&mut buf, &mut out, &mut scratch)
                .map_err(|e| EstimateError::Options(format!("FFT failed: {e}")))?;
            segspec[c * nb..(c + 1) * nb].copy_from_slice(&out[lo..=hi]);
        }
        for b in 0..nb {
            for j in 0..nu {
                let uj = segspec[j * nb + b];
                for l in 0..nu {
                    suu[(b * nu + j) * nu + l] += uj * segspec[l * nb + b].conj();
                }
                for i in 0..ny {
                    syu[(b * ny + i) * nu + j] += segspec[(nu + i) * nb + b] * uj.conj();
                }
            }
            for i in 0..ny {
                syy[b * ny + i] += segspec[(nu + i) * nb + b].norm_sqr();
            }
        }
    }
    Ok(Spectra {
        freqs: (lo..=hi).map(|k| k as f64 * df).collect(),
        nu,
        ny,
        suu,
        syu,
        syy,
    })
}

/// Welch segment starts over a record of `n` samples that is discontinuous at `breaks`: the
/// segment grid starts again at each piece, and no segment spans a break.
fn segment_starts(n: usize, seg: usize, step: usize, breaks: &[usize]) -> Vec<usize> {
    let mut edges: Vec<usize> = breaks
        .iter()
        .copied()
        .filter(|b| *b > 0 && *b < n)
        .collect();
    edges.sort_unstable();
    edges.dedup();
    edges.push(n);
    let mut starts = Vec::new();
    let mut from = 0;
    for end in edges {
        let mut s = from;
        while s + seg <= end {
            starts.push(s);
            s += step;
        }
        from = end;
    }
    starts
}

impl Spectra {
    /// H1 and coherence, laid out like [`Frd`] data.
    fn h1(&self) -> Result<(Vec<Complex64>, Vec<f64>), EstimateError> {
        let (nu, ny) = (self.nu, self.ny);
        let nb = self.freqs.len();
        let mut h = Vec::with_capacity(nb * ny * nu);
        let mut coh = Vec::with_capacity(nb * ny * nu);
        let peak_uu = (0..nb)
            .flat_map(|b| (0..nu).map(move |j| (b, j)))
            .map(|(b, j)| self.suu[(b * nu + j) * nu + j].re)
            .fold(0.0f64, f64::max);
        for b in 0..nb {
            let suu = DMatrix::from_fn(nu, nu, |j, l| self.suu[(b * nu + j) * nu + l]);
            let syu = DMatrix::from_fn(ny, nu, |i, j| self.syu[(b * ny + i) * nu + j]);
            let weak = (0..nu).any(|j| suu[(j, j)].re <= 1e-14 * peak_uu);
            let hb = if weak {
                None
            } else if nu == 1 {
                Some(syu.map(|x| x / suu[(0, 0)]))
            } else {
                // H Suu = Syu  ⇔  Suuᵀ Hᵀ = Syuᵀ
                suu.transpose()
                    .lu()
                    .solve(&syu.transpose())
                    .map(|ht| ht.transpose())
            };
            let hb = hb.ok_or(EstimateError::NoExcitation {
                freq_hz: self.freqs[b],
            })?;
            for i in 0..ny {
                let syy = self.syy[b * ny + i];
                let num: Complex64 = (0..nu).map(|j| hb[(i, j)] * syu[(i, j)].conj()).sum();
                let g = if syy > 0.0 {
                    (num.re / syy).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                for j in 0..nu {
                    h.push(hb[(i, j)]);
                    coh.push(g);
                }
            }
        }
        Ok((h, coh))
    }
}

/// MIMO H1 = S_yu S_uu⁻¹ from simultaneously excited inputs, over the bins in `band` [Hz].
pub fn h1(
    fs: f64,
    inputs: &[Signal<'_>],
    outputs: &[Signal<'_>],
    opts: &WelchOptions,
    band: (f64, f64),
) -> Result<Frd, EstimateError> {
    h1_pieces(fs, inputs, outputs, opts, band, &[])
}

/// [`h1`] of a record with holes: `breaks` are the sample indices where it is discontinuous
/// (a lost stretch, or separate runs end to end); segments never span one.
pub fn h1_pieces(
    fs: f64,
    inputs: &[Signal<'_>],
    outputs: &[Signal<'_>],
    opts: &WelchOptions,
    band: (f64, f64),
    breaks: &[usize],
) -> Result<Frd, EstimateError> {
    let sp = spectra(fs, inputs, outputs, opts, band, breaks)?;
    let (h, coh) = sp.h1()?;
    Frd::new(
        sp.freqs,
        outputs.iter().map(|s| s.channel.clone()).collect(),
        inputs.iter().map(|s| s.channel.clone()).collect(),
        h,
    )
    .and_then(|f| f.with_coherence(coh))
    .map_err(|e| EstimateError::Options(e.to_string()))
}

/// The full FRD from one run per input (the thesis procedure: one actuator at a time); column
/// j comes from run j, with ordinary coherence per entry.
pub fn h1_per_input(
    fs: f64,
    runs: &[SingleInputRun<'_>],
    opts: &WelchOptions,
    band: (f64, f64),
) -> Result<Frd, EstimateError> {
    let first = runs
        .first()
        .ok_or_else(|| EstimateError::Runs("no runs".into()))?;
    let ny = first.outputs.len();
    let nu = runs.len();
    let mut cols = Vec::with_capacity(nu);
    for r in runs {
        let same = r.outputs.len() == ny
            && r.outputs
                .iter()
                .zip(&first.outputs)
                .all(|(a, b)| a.channel == b.channel);
        if !same {
            return Err(EstimateError::Runs(format!(
                "run exciting '{}' records different outputs from the run exciting '{}'",
                r.input.channel.name, first.input.channel.name
            )));
        }
        let sp = spectra(
            fs,
            std::slice::from_ref(&r.input),
            &r.outputs,
            opts,
            band,
            &[],
        )?;
        cols.push((sp.freqs.clone(), sp.h1()?));
    }
    let freqs = cols[0].0.clone();
    if cols.iter().any(|c| c.0 != freqs) {
        return Err(EstimateError::Runs(
            "runs have different lengths or segment settings".into(),
        ));
    }
    let nb = freqs.len();
    let mut h = Vec::with_capacity(nb * ny * nu);
    let mut coh = Vec::with_capacity(nb * ny * nu);
    for b in 0..nb {
        for i in 0..ny {
            for (_, (hc, cc)) in &cols {
                h.push(hc[b * ny + i]);
                coh.push(cc[b * ny + i]);
            }
        }
    }
    Frd::new(
        freqs,
        first.outputs.iter().map(|s| s.channel.clone()).collect(),
        runs.iter().map(|r| r.input.channel.clone()).collect(),
        h,
    )
    .and_then(|f| f.with_coherence(coh))
    .map_err(|e| EstimateError::Options(e.to_string()))
}
