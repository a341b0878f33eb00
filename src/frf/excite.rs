//! Excitation signals for identification, all deterministic or seeded.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use realfft::RealFftPlanner;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Logarithmic (exponential) swept sine with raised-cosine fade in and out.
///
/// Instantaneous frequency f(t) = f₀ (f₁/f₀)^{t/T}; phase 2π f₀ T / ln(f₁/f₀) · (e^{t ln(f₁/f₀)/T} − 1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LogSweep {
    /// Start frequency [Hz] (> 0).
    pub f_start: f64,
    /// Stop frequency [Hz] (> f_start).
    pub f_stop: f64,
    /// Sweep duration T [s].
    pub duration_s: f64,
    /// Peak amplitude.
    pub amplitude: f64,
    /// Fade-in and fade-out length [s] (each).
    pub fade_s: f64,
}

impl LogSweep {
    /// Checks the parameters.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.f_start > 0.0 && self.f_stop > self.f_start && self.f_stop.is_finite()) {
            return Err("sweep needs 0 < f_start < f_stop".into());
        }
        if !(self.duration_s > 0.0 && self.duration_s.is_finite()) {
            return Err("sweep duration must be > 0".into());
        }
        if !(self.fade_s >= 0.0 && 2.0 * self.fade_s <= self.duration_s) {
            return Err("sweep fade must be ≥ 0 and at most half the duration".into());
        }
        if !self.amplitude.is_finite() {
            return Err("sweep amplitude must be finite".into());
        }
        Ok(())
    }

    /// The signal at time `t` [s]; zero outside [0, T].
    pub fn value(&self, t: f64) -> f64 {
        if !(0.0..=self.duration_s).contains(&t) {
            return 0.0;
        }
        let r = (self.f_stop / self.f_start).ln();
        let phase =
            2.0 * PI * self.f_start * self.duration_s / r * ((t * r / self.duration_s).exp() - 1.0);
        self.amplitude * self.envelope(t) * phase.sin()
    }

    /// Instantaneous frequency [Hz] at `t`.
    pub fn frequency(&self, t: f64) -> f64 {
        self.f_start * (self.f_stop / self.f_start).powf(t / self.duration_s)
    }

    fn envelope(&self, t: f64) -> f64 {
        let ramp = |x: f64| 0.5 - 0.5 * (PI * x).cos();
        if self.fade_s <= 0.0 {
            1.0
        } else if t < self.fade_s {
            ramp(t / self.fade_s)
        } else if t > self.duration_s - self.fade_s {
            ramp((self.duration_s - t) / self.fade_s)
        } else {
            1.0
        }
    }

    /// Samples of the sweep at `fs` [Hz], ⌈T·fs⌉ of them.
    pub fn generate(&self, fs: f64) -> Vec<f64> {
        let n = (self.duration_s * fs).ceil() as usize;
        (0..n).map(|k| self.value(k as f64 / fs)).collect()
    }
}

fn scale_to_rms(x: &mut [f64], rms: f64) {
    let cur = (x.iter().map(|v| v * v).sum::<f64>() / x.len().max(1) as f64).sqrt();
    if cur > 0.0 {
        x.iter_mut().for_each(|v| *v *= rms / cur);
    }
}

/// The FFT bins k with k·fs/n in [f_min, f_max] (DC excluded).
fn band_bins(f_min: f64, f_max: f64, n: usize, fs: f64) -> std::ops::RangeInclusive<usize> {
    let lo = ((f_min * n as f64 / fs).ceil() as usize).max(1);
    let hi = ((f_max * n as f64 / fs).floor() as usize).min(n / 2);
    lo..=hi
}

/// One period of a Schroeder-phase multisine: equal amplitudes on every FFT line k·fs/n in
/// [f_min, f_max], phases φ_k = −π k(k−1)/K (low crest factor), scaled to `rms`.
/// Repeat the period for periodic excitation (leakage-free H1 with a rectangular window).
/// Built by one inverse FFT, O(n log n): the rig's 32 768-sample period with 3 276 lines
/// took a few seconds as a sum of cosines, during which io could not answer a SIGTERM.
pub fn schroeder_multisine(f_min: f64, f_max: f64, n: usize, fs: f64, rms: f64) -> Vec<f64> {
    if n == 0 {
        return Vec::new();
    }
    let bins: Vec<usize> = band_bins(f_min, f_max, n, fs).collect();
    let kk = bins.len().max(1) as f64;
    let inv = RealFftPlanner::<f64>::new().plan_fft_inverse(n);
    let mut spec = inv.make_input_vec();
    for (m, &b) in bins.iter().enumerate() {
        let k = (m + 1) as f64;
        let phi = -PI * k * (k - 1.0) / kk;
        // x[t] = Σ_b X_b e^{j2πbt/n} + conj: ½e^{jφ} gives cos(2πbt/n + φ); the Nyquist line
        // (b = n/2, n even) is real: cos(πt + φ) = cos φ · (−1)^t
        spec[b] = if 2 * b == n {
            num_complex::Complex64::new(phi.cos(), 0.0)
        } else {
            num_complex::Complex64::from_polar(0.5, phi)
        };
    }
    let mut x = vec![0.0; n];
    if inv.process(&mut spec, &mut x).is_err() {
        return vec![0.0; n];
    }
    scale_to_rms(&mut x, rms);
    x
}

/// Band-limited Gaussian random noise: white noise from a seeded generator, zeroed outside
/// [f_min, f_max] in the frequency domain, scaled to `rms`. Same seed ⇒ same signal.
pub fn band_limited_random(
    f_min: f64,
    f_max: f64,
    n: usize,
    fs: f64,
    rms: f64,
    seed: u64,
) -> Vec<f64> {
    if n == 0 {
        return Vec::new();
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut x: Vec<f64> = (0..n).map(|_| StandardNormal.sample(&mut rng)).collect();
    let mut planner = RealFftPlanner::<f64>::new();
    let fwd = planner.plan_fft_forward(n);
    let inv = planner.plan_fft_inverse(n);
    let mut spec = fwd.make_output_vec();
    if fwd.process(&mut x, &mut spec).is_err() {
        return vec![0.0; n];
    }
    let band = band_bins(f_min, f_max, n, fs);
    for (k, c) in spec.iter_mut().enumerate() {
        if !band.contains(&k) {
            *c = num_complex::Complex64::new(0.0, 0.0);
        }
    }
    if n.is_multiple_of(2) {
        spec[n / 2].im = 0.0;
    }
    let mut y = vec![0.0; n];
    if inv.process(&mut spec, &mut y).is_err() {
        return vec![0.0; n];
    }
    scale_to_rms(&mut y, rms);
    y
}

/// A signal generated sample by sample for the runtime (the stack disturbance in io, the
/// identification excitation in the loop). Seeded where random.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case", tag = "kind", deny_unknown_fields)]
pub enum StreamSpec {
    /// Zero.
    #[default]
    None,
    /// Band-limited Gaussian noise (a 2²⁰-sample table, repeated).
    Random {
        /// RMS.
        rms: f64,
        /// Band [Hz].
        f_min: f64,
        /// Band [Hz].
        f_max: f64,
        /// Seed.
        seed: u64,
    },
    /// Repeated logarithmic sweep.
    Sweep {
        /// Start [Hz].
        f_start: f64,
        /// Stop [Hz].
        f_stop: f64,
        /// Sweep length [s].
        duration_s: f64,
        /// Peak amplitude.
        amplitude: f64,
    },
    /// A Schroeder multisine of period `period_s` (lines on its frequency grid in the band),
    /// repeated: leakage-free for a Welch segment of one period.
    Multisine {
        /// RMS.
        rms: f64,
        /// Band [Hz].
        f_min: f64,
        /// Band [Hz].
        f_max: f64,
        /// Period [s].
        period_s: f64,
    },
    /// Rectangular pulses: `width` samples of `amplitude` every `period_s`.
    Impulse {
        /// Amplitude.
        amplitude: f64,
        /// Pulse period [s].
        period_s: f64,
        /// Pulse width [samples].
        width: u32,
    },
}

impl StreamSpec {
    /// Every number finite and in range for sample rate `fs` (a config file is untrusted).
    pub fn validate(&self, fs: f64) -> Result<(), String> {
        let band = |lo: f64, hi: f64| lo.is_finite() && hi.is_finite() && 0.0 <= lo && lo < hi;
        let amp = |a: f64| a.is_finite() && (0.0..=1000.0).contains(&a);
        let period = |p: f64| p.is_finite() && p * fs >= 2.0 && p <= 3600.0;
        let ok = match *self {
            StreamSpec::None => true,
            StreamSpec::Random {
                rms, f_min, f_max, ..
            } => amp(rms) && band(f_min, f_max),
            StreamSpec::Multisine {
                rms,
                f_min,
                f_max,
                period_s,
            } => {
                amp(rms)
                    && band(f_min, f_max)
                    && period(period_s)
                    && period_s * fs <= (1 << 22) as f64
            }
            StreamSpec::Sweep {
                f_start,
                f_stop,
                duration_s,
                amplitude,
            } => {
                amp(amplitude)
                    && band(f_start.min(f_stop), f_start.max(f_stop))
                    && f_start > 0.0
                    && period(duration_s)
            }
            StreamSpec::Impulse {
                amplitude,
                period_s,
                width,
            } => amp(amplitude) && period(period_s) && (width as f64) < period_s * fs,
        };
        ok.then_some(())
            .ok_or_else(|| format!("{self:?}: a value is not finite or out of range"))
    }
}

/// The running generator of a [`StreamSpec`]; [`SignalStream::sample`] allocates nothing.
#[derive(Debug, Clone)]
pub struct SignalStream {
    spec: StreamSpec,
    table: Vec<f64>,
    fs: f64,
    k: u64,
}

impl SignalStream {
    /// Prepares the stream at sample rate `fs` (the random table is computed here).
    pub fn new(spec: StreamSpec, fs: f64) -> Self {
        let table = match spec {
            StreamSpec::Random {
                rms,
                f_min,
                f_max,
                seed,
            } => band_limited_random(f_min, f_max.min(fs / 2.0), 1 << 20, fs, rms, seed),
            StreamSpec::Multisine {
                rms,
                f_min,
                f_max,
                period_s,
            } => {
                let n = (period_s * fs).round().clamp(2.0, (1u64 << 22) as f64) as usize;
                schroeder_multisine(f_min, f_max.min(fs / 2.0), n, fs, rms)
            }
            _ => Vec::new(),
        };
        SignalStream {
            spec,
            table,
            fs,
            k: 0,
        }
    }

    /// The value for the next sample.
    #[inline]
    pub fn sample(&mut self) -> f64 {
        let k = self.k;
        self.k += 1;
        match self.spec {
            StreamSpec::None => 0.0,
            StreamSpec::Random { .. } | StreamSpec::Multisine { .. } => {
                self.table[(k as usize) % self.table.len()]
            }
            StreamSpec::Sweep {
                f_start,
                f_stop,
                duration_s,
                amplitude,
            } => {
                let s = LogSweep {
                    f_start,
                    f_stop,
                    duration_s,
                    amplitude,
                    fade_s: 0.0,
                };
                let n = (duration_s * self.fs).round().max(1.0) as u64;
                s.value((k % n) as f64 / self.fs)
            }
            StreamSpec::Impulse {
                amplitude,
                period_s,
                width,
            } => {
                let n = (period_s * self.fs).round().max(1.0) as u64;
                if k % n < width as u64 { amplitude } else { 0.0 }
            }
        }
    }
}
