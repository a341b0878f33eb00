//! A running SISO spectrum estimate for live displays: Welch averaging of one input x and one
//! output y as samples arrive, segments of `nperseg` overlapping by half, never across a break
//! (a lost stretch, or samples the caller excludes). It gives the H1 estimate of the FRF
//! x → y with its ordinary coherence and the PSD of y, scaled as [`super::psd`] scales it (a
//! white signal of variance σ² has density 2σ²/fs).

use super::estimate::{Window, window};
use num_complex::Complex64;
use realfft::{RealFftPlanner, RealToComplex};
use std::sync::Arc;

/// Longest segment accepted (2²⁰ samples: 105 s at 10 kHz).
pub const MAX_NPERSEG: usize = 1 << 20;

/// The running sums of a live estimate.
pub struct LiveFrf {
    fs: f64,
    win: Vec<f64>,
    energy: f64,
    fft: Arc<dyn RealToComplex<f64>>,
    x: Vec<f64>,
    y: Vec<f64>,
    sxx: Vec<f64>,
    syy: Vec<f64>,
    sxy: Vec<Complex64>,
    segments: usize,
}

/// One estimate, bins 0 … `fmax`.
#[derive(Debug, Clone, PartialEq)]
pub struct LiveEstimate {
    /// Frequencies [Hz], in steps of fs/nperseg.
    pub freqs: Vec<f64>,
    /// H1 = S_xy / S_xx (NaN where the input had no power: below 10⁻⁹ of its peak, −90 dB).
    pub h: Vec<Complex64>,
    /// |S_xy|² / (S_xx S_yy), in [0, 1].
    pub coherence: Vec<f64>,
    /// One-sided PSD of y [unit²/Hz].
    pub psd_y: Vec<f64>,
    /// Segments averaged.
    pub segments: usize,
}

impl LiveFrf {
    /// An empty estimate at `fs` [Hz] with segments of `nperseg` samples (even, 16 …
    /// [`MAX_NPERSEG`]).
    pub fn new(fs: f64, nperseg: usize, w: Window) -> Result<LiveFrf, String> {
        if !(fs.is_finite() && fs > 0.0) {
            return Err(format!("sample rate {fs} Hz must be finite and positive"));
        }
        if !(16..=MAX_NPERSEG).contains(&nperseg) || !nperseg.is_multiple_of(2) {
            return Err(format!(
                "segment of {nperseg} samples: it must be even, in 16 … {MAX_NPERSEG}"
            ));
        }
        let win = window(w, nperseg);
        let bins = nperseg / 2 + 1;
        Ok(LiveFrf {
            fs,
            energy: win.iter().map(|v| v * v).sum(),
            win,
            fft: RealFftPlanner::<f64>::new().plan_fft_forward(nperseg),
            x: Vec::with_capacity(nperseg),
            y: Vec::with_capacity(nperseg),
            sxx: vec![0.0; bins],
            syy: vec![0.0; bins],
            sxy: vec![Complex64::default(); bins],
            segments: 0,
        })
    }

    /// Segment length [samples].
    pub fn nperseg(&self) -> usize {
        self.win.len()
    }

    /// One sample pair; a non-finite one is a break.
    pub fn push(&mut self, x: f64, y: f64) {
        if !(x.is_finite() && y.is_finite()) {
            return self.interrupt();
        }
        self.x.push(x);
        self.y.push(y);
        if self.x.len() == self.win.len() {
            self.segment();
            let hop = self.win.len() / 2;
            self.x.drain(..hop);
            self.y.drain(..hop);
        }
    }

    /// A break: the samples since the last full segment are dropped, none spans it.
    pub fn interrupt(&mut self) {
        self.x.clear();
        self.y.clear();
    }

    /// Forgets everything (a new estimate from here on).
    pub fn reset(&mut self) {
        self.interrupt();
        self.sxx.fill(0.0);
        self.syy.fill(0.0);
        self.sxy.fill(Complex64::default());
        self.segments = 0;
    }

    /// Segments averaged so far.
    pub fn segments(&self) -> usize {
        self.segments
    }

    fn spectrum(&self, s: &[f64]) -> Vec<Complex64> {
        let mean = s.iter().sum::<f64>() / s.len() as f64;
        let mut buf: Vec<f64> = s
            .iter()
            .zip(&self.win)
            .map(|(v, w)| (v - mean) * w)
            .collect();
        let mut out = self.fft.make_output_vec();
        // lengths are the plan's own: process cannot fail
        let _ = self.fft.process(&mut buf, &mut out);
        out
    }

    fn segment(&mut self) {
        let (fx, fy) = (self.spectrum(&self.x), self.spectrum(&self.y));
        for (k, (a, b)) in fx.iter().zip(&fy).enumerate() {
            self.sxx[k] += a.norm_sqr();
            self.syy[k] += b.norm_sqr();
            self.sxy[k] += a.conj() * b;
        }
        self.segments += 1;
    }

    /// The estimate over bins up to `fmax` [Hz]; `None` before the first segment.
    pub fn estimate(&self, fmax: f64) -> Option<LiveEstimate> {
        if self.segments == 0 {
            return None;
        }
        let n = self.win.len();
        let df = self.fs / n as f64;
        let last = self.sxx.len() - 1;
        let top = ((fmax / df).floor().max(0.0) as usize).min(last);
        let scale = 1.0 / (self.fs * self.energy * self.segments as f64);
        // a bin the input never reached has no estimate (NaN), not noise over noise
        let floor = 1e-9 * self.sxx.iter().copied().fold(0.0, f64::max);
        let mut e = LiveEstimate {
            freqs: Vec::with_capacity(top + 1),
            h: Vec::with_capacity(top + 1),
            coherence: Vec::with_capacity(top + 1),
            psd_y: Vec::with_capacity(top + 1),
            segments: self.segments,
        };
        for k in 0..=top {
            let (sxx, syy, sxy) = (self.sxx[k], self.syy[k], self.sxy[k]);
            let one_sided = if k == 0 || k == last { 1.0 } else { 2.0 };
            e.freqs.push(k as f64 * df);
            e.h.push(if sxx > floor && sxx > 0.0 {
                sxy / sxx
            } else {
                Complex64::new(f64::NAN, f64::NAN)
            });
            let c = sxy.norm_sqr() / (sxx * syy);
            e.coherence.push(if c.is_finite() {
                c.clamp(0.0, 1.0)
            } else {
                0.0
            });
            e.psd_y.push(one_sided * syy * scale);
        }
        Some(e)
    }
}

/// The largest |h| in `freqs` within `f0` ± `rel`·`f0` [Hz], in dB; `None` if no bin is there.
pub fn peak_db(freqs: &[f64], h: &[Complex64], f0: f64, rel: f64) -> Option<f64> {
    let (lo, hi) = (f0 * (1.0 - rel), f0 * (1.0 + rel));
    freqs
        .iter()
        .zip(h)
        .filter(|(f, _)| (lo..=hi).contains(*f))
        .map(|(_, v)| v.norm())
        .filter(|m| m.is_finite())
        .reduce(f64::max)
        .map(|m| 20.0 * m.max(1e-300).log10())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};

    fn noise(n: usize, seed: u64) -> Vec<f64> {
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..n).map(|_| StandardNormal.sample(&mut r)).collect()
    }

    #[test]
    fn a_two_tap_filter_is_estimated_with_unit_coherence() {
        // y[k] = x[k] + 0.5 x[k-1]: H(f) = 1 + 0.5 e^{-i 2π f / fs}
        let (fs, n) = (10_000.0, 1024);
        let x = noise(40 * n, 1);
        let mut live = LiveFrf::new(fs, n, Window::Hann).unwrap();
        let mut prev = 0.0;
        for &v in &x {
            live.push(v, v + 0.5 * prev);
            prev = v;
        }
        // 40 n samples, half-overlapping: 79 segments
        assert_eq!(live.segments(), 79);
        let e = live.estimate(4000.0).unwrap();
        assert_eq!(e.freqs.len(), (4000.0 / (fs / n as f64)) as usize + 1);
        for (k, (f, h)) in e.freqs.iter().zip(&e.h).enumerate().skip(1) {
            let w = 2.0 * std::f64::consts::PI * f / fs;
            let exact = Complex64::new(1.0, 0.0) + 0.5 * Complex64::from_polar(1.0, -w);
            assert!((h - exact).norm() < 0.02, "{f} Hz: {h} vs {exact}");
            assert!(
                e.coherence[k] > 0.999,
                "{f} Hz: coherence {}",
                e.coherence[k]
            );
        }
    }

    #[test]
    fn white_noise_has_the_density_of_its_variance_and_no_segment_spans_a_break() {
        let (fs, n) = (10_000.0, 512);
        let x = noise(200 * n, 2);
        let mut live = LiveFrf::new(fs, n, Window::Hann).unwrap();
        for (i, &v) in x.iter().enumerate() {
            // a break every 1.5 segments: each stretch holds two half-overlapping ones, none more
            if i % (3 * n / 2) == 0 {
                live.interrupt();
            }
            live.push(v, 2.0 * v);
        }
        assert_eq!(live.segments(), 2 * (x.len() / (3 * n / 2)));
        let e = live.estimate(fs / 2.0).unwrap();
        let interior = &e.psd_y[1..e.psd_y.len() - 1];
        let mean = interior.iter().sum::<f64>() / interior.len() as f64;
        // y = 2x, σ² = 4: density 2·4/fs
        let want = 8.0 / fs;
        assert!((mean / want - 1.0).abs() < 0.03, "{mean} vs {want}");
        live.reset();
        assert!(live.estimate(100.0).is_none());
        assert!(LiveFrf::new(fs, 15, Window::Hann).is_err());
        assert!(LiveFrf::new(f64::NAN, 64, Window::Hann).is_err());
    }

    #[test]
    fn a_peak_is_the_largest_bin_near_its_frequency() {
        let f = [10.0, 11.0, 12.0, 13.0];
        let h: Vec<_> = [1.0, 10.0, 100.0, 1.0]
            .iter()
            .map(|&m| Complex64::new(m, 0.0))
            .collect();
        assert_eq!(peak_db(&f, &h, 11.0, 0.05), Some(20.0));
        assert_eq!(peak_db(&f, &h, 11.5, 0.05), Some(40.0));
        assert_eq!(peak_db(&f, &h, 50.0, 0.05), None);
    }
}
