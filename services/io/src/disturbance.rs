//! The stack drive, sample by sample (precomputed where it needs an FFT).

use modalrt::frf::excite::{LogSweep, band_limited_random};
use modalrt::rig::Disturbance;

/// A disturbance generator; `next` allocates nothing.
pub struct Generator {
    kind: Disturbance,
    table: Vec<f64>,
    fs: f64,
    k: u64,
}

impl Generator {
    /// Prepares the generator (random: 2²⁰ samples of band-limited noise, repeated).
    pub fn new(kind: Disturbance, fs: f64) -> Self {
        let table = match kind {
            Disturbance::Random {
                rms,
                f_min,
                f_max,
                seed,
            } => band_limited_random(f_min, f_max.min(fs / 2.0), 1 << 20, fs, rms, seed),
            _ => Vec::new(),
        };
        Generator {
            kind,
            table,
            fs,
            k: 0,
        }
    }

    /// The drive for the next sample.
    #[inline]
    pub fn next(&mut self) -> f64 {
        let k = self.k;
        self.k += 1;
        match self.kind {
            Disturbance::None => 0.0,
            Disturbance::Random { .. } => self.table[(k as usize) % self.table.len()],
            Disturbance::Sweep {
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
            Disturbance::Impulse {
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
