//! One-sided power spectral density by Welch's method (Hann window, mean removed per segment),
//! over a record that may have breaks: no segment spans one. Scaled as a density: a white
//! signal of variance σ² has PSD 2σ²/fs, and the PSD integrates to the signal's variance.

use realfft::RealFftPlanner;

/// A one-sided PSD.
#[derive(Debug, Clone, PartialEq)]
pub struct Psd {
    /// Frequencies [Hz], 0 … fs/2 in steps of fs/nperseg.
    pub freqs: Vec<f64>,
    /// Density [unit²/Hz].
    pub density: Vec<f64>,
    /// Segments averaged.
    pub segments: usize,
}

/// The PSD of the pieces of `pieces` (each contiguous) at `fs`, segments of `nperseg`
/// overlapping by half; `None` when no piece holds a segment or the options are unusable.
pub fn welch_psd(pieces: &[&[f64]], fs: f64, nperseg: usize) -> Option<Psd> {
    if !(fs.is_finite() && fs > 0.0 && (4..=1 << 22).contains(&nperseg)) {
        return None;
    }
    let seg = nperseg;
    let win: Vec<f64> = (0..seg)
        .map(|t| 0.5 - 0.5 * (2.0 * std::f64::consts::PI * t as f64 / seg as f64).cos())
        .collect();
    let energy: f64 = win.iter().map(|w| w * w).sum();
    let fft = RealFftPlanner::<f64>::new().plan_fft_forward(seg);
    let (mut buf, mut out) = (fft.make_input_vec(), fft.make_output_vec());
    let mut acc = vec![0.0; seg / 2 + 1];
    let mut segments = 0;
    for x in pieces {
        let mut start = 0;
        while start + seg <= x.len() {
            let s = &x[start..start + seg];
            let mean = s.iter().sum::<f64>() / seg as f64;
            for ((b, v), w) in buf.iter_mut().zip(s).zip(&win) {
                *b = (v - mean) * w;
            }
            fft.process(&mut buf, &mut out).ok()?;
            for (a, o) in acc.iter_mut().zip(&out) {
                *a += o.norm_sqr();
            }
            segments += 1;
            start += seg / 2;
        }
    }
    if segments == 0 {
        return None;
    }
    let last = acc.len() - 1;
    let density = acc
        .iter()
        .enumerate()
        .map(|(k, a)| {
            // one-sided: every bin but DC and Nyquist holds the negative frequency's power too
            let one_sided = if k == 0 || (k == last && seg.is_multiple_of(2)) {
                1.0
            } else {
                2.0
            };
            one_sided * a / (segments as f64 * fs * energy)
        })
        .collect();
    Some(Psd {
        freqs: (0..=last).map(|k| k as f64 * fs / seg as f64).collect(),
        density,
        segments,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};

    #[test]
    fn white_noise_has_density_two_sigma_squared_over_fs() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let sigma = 0.3;
        let x: Vec<f64> = (0..200_000)
            .map(|_| {
                let n: f64 = StandardNormal.sample(&mut rng);
                sigma * n
            })
            .collect();
        let p = welch_psd(&[&x], 1000.0, 1024).unwrap();
        let mid = &p.density[10..500];
        let mean = mid.iter().sum::<f64>() / mid.len() as f64;
        let want = 2.0 * sigma * sigma / 1000.0;
        assert!((mean / want - 1.0).abs() < 0.02, "{mean} vs {want}");
        assert_eq!(p.segments, 2 * (200_000 / 1024) - 1);
    }

    #[test]
    fn a_sine_integrates_to_its_mean_square_and_peaks_at_its_frequency() {
        let (fs, a, f) = (1000.0, 2.0, 125.0);
        let x: Vec<f64> = (0..65_536)
            .map(|t| a * (2.0 * std::f64::consts::PI * f * t as f64 / fs).sin())
            .collect();
        let p = welch_psd(&[&x[..30_000], &x[30_000..]], fs, 512).unwrap();
        let df = fs / 512.0;
        let power: f64 = p.density.iter().sum::<f64>() * df;
        assert!((power / (a * a / 2.0) - 1.0).abs() < 1e-3, "{power}");
        let k = (0..p.density.len())
            .max_by(|&i, &j| p.density[i].total_cmp(&p.density[j]))
            .unwrap();
        assert_eq!(p.freqs[k], f);
    }

    #[test]
    fn pieces_shorter_than_a_segment_give_none() {
        let x = vec![1.0; 100];
        assert!(welch_psd(&[&x, &x], 1000.0, 128).is_none());
        assert!(welch_psd(&[&x], f64::NAN, 64).is_none());
        assert!(welch_psd(&[&x], 1000.0, 2).is_none());
    }
}
