//! H1 estimation, excitation signals, simulated identification and peak detection.

use modalrt::frf::estimate::{self, EstimateError, Signal, WelchOptions, Window};
use modalrt::frf::excite::{LogSweep, band_limited_random, schroeder_multisine};
use modalrt::frf::identify::{self, SweepPlan};
use modalrt::frf::peaks::{PeakOptions, find_peaks};
use modalrt::frf::{Channel, Frd, frd::grid};
use modalrt::model::{BeamConfig, ModalModel, SimConfig, Simulator};
use num_complex::Complex64;
use std::f64::consts::PI;

fn ch(n: &str) -> Channel {
    Channel::new(n, "")
}

#[test]
fn mimo_h1_recovers_a_known_2x2_fir_system() {
    let n = 200_000;
    let fs = 1000.0;
    let u1 = band_limited_random(0.0, 500.0, n, fs, 1.0, 11);
    let u2 = band_limited_random(0.0, 500.0, n, fs, 1.0, 12);
    let at = |x: &[f64], k: usize, d: usize| if k >= d { x[k - d] } else { 0.0 };
    // y1 = 0.5 u1 + 0.25 u2[k-1]; y2 = -u1[k-2] + 2 u2 + 0.3 u2[k-1]
    let y1: Vec<f64> = (0..n).map(|k| 0.5 * u1[k] + 0.25 * at(&u2, k, 1)).collect();
    let y2: Vec<f64> = (0..n)
        .map(|k| -at(&u1, k, 2) + 2.0 * u2[k] + 0.3 * at(&u2, k, 1))
        .collect();
    let (c1, c2, c3, c4) = (ch("u1"), ch("u2"), ch("y1"), ch("y2"));
    let ins = [
        Signal {
            channel: &c1,
            data: &u1,
        },
        Signal {
            channel: &c2,
            data: &u2,
        },
    ];
    let outs = [
        Signal {
            channel: &c3,
            data: &y1,
        },
        Signal {
            channel: &c4,
            data: &y2,
        },
    ];
    let opts = WelchOptions {
        nperseg: 1024,
        ..Default::default()
    };
    let frd = estimate::h1(fs, &ins, &outs, &opts, (1.0, 450.0)).unwrap();
    let mut worst: f64 = 0.0;
    for k in 0..frd.len() {
        let z = Complex64::from_polar(1.0, -2.0 * PI * frd.freqs_hz()[k] / fs);
        let want = [
            [Complex64::new(0.5, 0.0), 0.25 * z],
            [-z * z, 2.0 + 0.3 * z],
        ];
        for i in 0..2 {
            for j in 0..2 {
                worst = worst.max((frd.get(k, i, j) - want[i][j]).norm());
            }
            // noise-free and linear: multiple coherence 1
            assert!(frd.coherence(k, i, 0).unwrap() > 0.999);
        }
    }
    assert!(worst < 0.01, "worst abs error {worst}");
}

#[test]
fn coherence_matches_signal_to_noise_theory() {
    let n = 400_000;
    let u = band_limited_random(0.0, 5000.0, n, 10_000.0, 1.0, 3);
    let noise = band_limited_random(0.0, 5000.0, n, 10_000.0, 1.0, 4);
    let y: Vec<f64> = u
        .iter()
        .zip(&noise)
        .map(|(a, b)| 2.0 * a + 2.0 * b)
        .collect();
    let (cu, cy) = (ch("u"), ch("y"));
    let frd = estimate::h1(
        10_000.0,
        &[Signal {
            channel: &cu,
            data: &u,
        }],
        &[Signal {
            channel: &cy,
            data: &y,
        }],
        &WelchOptions {
            nperseg: 2048,
            ..Default::default()
        },
        (10.0, 4000.0),
    )
    .unwrap();
    let mean_coh: f64 = (0..frd.len())
        .map(|k| frd.coherence(k, 0, 0).unwrap())
        .sum::<f64>()
        / frd.len() as f64;
    // γ² = S/(S+N) = 0.5 for equal powers; H1 stays unbiased (noise on the output only)
    assert!((mean_coh - 0.5).abs() < 0.02, "mean coherence {mean_coh}");
    let mean_h: f64 = (0..frd.len()).map(|k| frd.get(k, 0, 0).re).sum::<f64>() / frd.len() as f64;
    assert!((mean_h - 2.0).abs() < 0.02, "mean H1 {mean_h}");
}

fn rel_err_per_freq(est: &Frd, exact: &Frd) -> Vec<f64> {
    (0..est.len())
        .map(|k| {
            let (a, b) = (est.at(k), exact.at(k));
            (a - &b).norm() / b.norm()
        })
        .collect()
}

#[test]
fn noise_free_sweep_identification_converges_to_the_exact_discrete_frd() {
    let cfg = BeamConfig::thesis_rig();
    let model = ModalModel::from_config(&cfg).unwrap();
    let mut sim = Simulator::new(&model, &SimConfig::ideal(10_000.0)).unwrap();
    let plan = SweepPlan {
        repeats: 1,
        ..Default::default()
    };
    let inputs: Vec<usize> = (0..model.n_inputs()).collect();
    let frd = identify::identify(&mut sim, &model, &inputs, &plan, &mut |_| {})
        .unwrap()
        .frd;
    assert_eq!((frd.ny(), frd.nu()), (5, 5));
    let df = frd.freqs_hz()[1] - frd.freqs_hz()[0];
    assert!((df - 1.0 / 22.0).abs() < 1e-9, "df = 1/(20 s + 2 s tail)");
    let exact = Frd::from_simulator(&sim, &model, frd.freqs_hz().to_vec()).unwrap();
    let err = rel_err_per_freq(&frd, &exact);
    let worst = err.iter().copied().fold(0.0, f64::max);
    assert!(worst < 1e-3, "worst relative matrix error {worst}");
}

#[test]
fn noisy_identification_finds_the_modes_with_high_coherence() {
    let cfg = BeamConfig::thesis_rig();
    let model = ModalModel::from_config(&cfg).unwrap();
    let mut sim = Simulator::new(&model, &cfg.sim).unwrap();
    let inputs: Vec<usize> = (0..model.n_inputs()).collect();
    let id = identify::identify(
        &mut sim,
        &model,
        &inputs,
        &SweepPlan::default(),
        &mut |_| {},
    )
    .unwrap();
    assert_eq!(
        id.clipped_samples, 0,
        "the default sweep stays inside the ADC range"
    );
    let frd = id.frd;
    let exact = Frd::from_simulator(&sim, &model, frd.freqs_hz().to_vec()).unwrap();
    let truth = model.frequencies_hz();
    let peaks = find_peaks(
        &frd,
        &PeakOptions {
            f_min: 1.0,
            f_max: 950.0,
            ..Default::default()
        },
    )
    .unwrap();
    assert!(peaks.len() >= 6, "found {} peaks", peaks.len());
    for (i, want) in truth.iter().take(6).enumerate() {
        let p = peaks
            .iter()
            .min_by(|a, b| {
                (a.freq_hz - want)
                    .abs()
                    .total_cmp(&(b.freq_hz - want).abs())
            })
            .unwrap();
        assert!(
            (p.freq_hz / want - 1.0).abs() < 0.01,
            "mode {}: {} vs {want}",
            i + 1,
            p.freq_hz
        );
        let k = p.index;
        // at a resonance the FRD is far above the noise: the strongest collocated entry has
        // coherence ≈ 1 and the whole matrix is within 2 %
        let d = (0..4)
            .max_by(|&a, &b| {
                exact
                    .get(k, a, a)
                    .norm()
                    .total_cmp(&exact.get(k, b, b).norm())
            })
            .unwrap();
        assert!(
            frd.coherence(k, d, d).unwrap() > 0.99,
            "coherence mode {} patch {d}",
            i + 1
        );
        let rel = (frd.at(k) - exact.at(k)).norm() / exact.at(k).norm();
        assert!(rel < 0.02, "mode {}: matrix error {rel}", i + 1);
    }
    // same seed ⇒ same estimate
    let mut sim2 = Simulator::new(&model, &cfg.sim).unwrap();
    let again = identify::identify(
        &mut sim2,
        &model,
        &inputs,
        &SweepPlan::default(),
        &mut |_| {},
    )
    .unwrap()
    .frd;
    assert_eq!(again, frd);
}

#[test]
fn peaks_on_the_model_frd_are_within_one_percent_with_half_power_damping() {
    let cfg = BeamConfig::thesis_rig();
    let model = ModalModel::from_config(&cfg).unwrap();
    let frd = Frd::from_model(&model, grid(1.0, 1000.0, 0.05)).unwrap();
    let peaks = find_peaks(&frd, &PeakOptions::default()).unwrap();
    let truth = model.frequencies_hz();
    assert!(peaks.len() >= 5);
    for i in 0..5 {
        let p = &peaks[i];
        assert!(
            (p.freq_hz / truth[i] - 1.0).abs() < 0.01,
            "mode {}: {} vs {}",
            i + 1,
            p.freq_hz,
            truth[i]
        );
        let z = p.zeta.expect("half-power points found");
        assert!(
            (z / model.zeta[i] - 1.0).abs() < 0.1,
            "mode {} ζ {z} vs {}",
            i + 1,
            model.zeta[i]
        );
    }
    // and the thesis frequencies within 3 %
    for (p, want) in peaks.iter().zip([8.68, 53.2, 149.0, 296.0, 485.0]) {
        assert!((p.freq_hz / want - 1.0).abs() < 0.03);
    }
    // mode 1's half-power band is 2ζf = 0.21 Hz: 4.2 steps of 0.05 Hz, resolved
    let b1 = peaks[0].bandwidth_bins.unwrap();
    assert!(
        (b1 - 2.0 * model.zeta[0] * truth[0] / 0.05).abs() < 0.5,
        "{b1}"
    );
    assert!(b1 >= modalrt::frf::peaks::RESOLVED_BINS);
}

#[test]
fn a_grid_too_coarse_for_the_half_power_band_is_flagged() {
    // 0.61 Hz steps (a 16384-point Welch at 10 kHz) across mode 1's 0.21 Hz band: ζ came out
    // 0.09 against the model's 0.012; the peak says its band is under one step
    let cfg = BeamConfig::thesis_rig();
    let model = ModalModel::from_config(&cfg).unwrap();
    let frd = Frd::from_model(&model, grid(0.61, 1000.0, 0.61)).unwrap();
    let peaks = find_peaks(&frd, &PeakOptions::default()).unwrap();
    let p1 = &peaks[0];
    assert!((p1.freq_hz / model.frequencies_hz()[0] - 1.0).abs() < 0.05);
    let bins = p1.bandwidth_bins.expect("crossings found");
    assert!(bins < modalrt::frf::peaks::RESOLVED_BINS, "{bins}");
    assert!(p1.zeta.unwrap() > model.zeta[0], "an upper bound");
}

#[test]
fn log_sweep_has_the_right_frequency_law_and_fades() {
    let s = LogSweep {
        f_start: 1.0,
        f_stop: 1000.0,
        duration_s: 10.0,
        amplitude: 2.0,
        fade_s: 0.5,
    };
    s.validate().unwrap();
    assert!((s.frequency(0.0) - 1.0).abs() < 1e-12);
    assert!((s.frequency(5.0) - 1000f64.sqrt()).abs() < 1e-9);
    assert!((s.frequency(10.0) - 1000.0).abs() < 1e-9);
    let x = s.generate(10_000.0);
    assert_eq!(x.len(), 100_000);
    assert!(x.iter().all(|v| v.abs() <= 2.0 + 1e-12));
    assert!(
        x[0].abs() < 1e-12 && x[99_999].abs() < 1e-3,
        "fades to zero"
    );
    // instantaneous frequency from zero crossings around t = 5 s
    let mid = &x[49_000..51_000];
    let crossings = mid.windows(2).filter(|w| w[0] < 0.0 && w[1] >= 0.0).count() as f64;
    assert!(
        (crossings / 0.2 - 31.6).abs() < 2.0,
        "≈ 31.6 Hz at mid-sweep, got {}",
        crossings / 0.2
    );
    assert!(LogSweep { f_stop: 0.5, ..s }.validate().is_err());
    assert!(LogSweep { fade_s: 6.0, ..s }.validate().is_err());
}

#[test]
fn schroeder_multisine_is_flat_in_band_with_low_crest_factor() {
    let n = 10_000;
    let x = schroeder_multisine(10.0, 1000.0, n, 10_000.0, 0.5);
    let rms = (x.iter().map(|v| v * v).sum::<f64>() / n as f64).sqrt();
    assert!((rms - 0.5).abs() < 1e-12);
    let crest = x.iter().fold(0.0f64, |m, v| m.max(v.abs())) / rms;
    assert!(
        crest < 2.0,
        "Schroeder phases keep the crest factor low, got {crest}"
    );
    // DFT: equal energy on bins 10..=1000 (1 Hz lines), none elsewhere
    let bin = |k: usize| -> f64 {
        x.iter()
            .enumerate()
            .map(|(t, v)| v * Complex64::from_polar(1.0, -2.0 * PI * (k * t) as f64 / n as f64))
            .sum::<Complex64>()
            .norm()
    };
    let (a, b, off) = (bin(10), bin(500), bin(1500));
    assert!((a / b - 1.0).abs() < 1e-9 && off < 1e-9 * a);
}

#[test]
fn schroeder_multisine_is_the_sum_of_its_cosines_with_and_without_a_nyquist_line() {
    for (n, f_max) in [(1000, 5000.0), (999, 5000.0), (1024, 3000.0)] {
        let (fs, rms) = (10_000.0, 0.7);
        let x = schroeder_multisine(100.0, f_max, n, fs, rms);
        // the definition: Σ_k cos(2π b_k t/n + φ_k), φ_k = −π k(k−1)/K over the K band lines
        let lines: Vec<usize> = (1..=n / 2)
            .filter(|&b| (100.0..=f_max).contains(&(b as f64 * fs / n as f64)))
            .collect();
        let kk = lines.len() as f64;
        let mut want: Vec<f64> = (0..n)
            .map(|t| {
                (lines.iter().enumerate())
                    .map(|(m, &b)| {
                        let k = (m + 1) as f64;
                        (2.0 * PI * (b * t) as f64 / n as f64 - PI * k * (k - 1.0) / kk).cos()
                    })
                    .sum()
            })
            .collect();
        let r = (want.iter().map(|v| v * v).sum::<f64>() / n as f64).sqrt();
        want.iter_mut().for_each(|v| *v *= rms / r);
        let err = x
            .iter()
            .zip(&want)
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        assert!(err < 1e-12, "n = {n}: {err}");
    }
}

#[test]
fn band_limited_random_is_seeded_band_limited_and_scaled() {
    let a = band_limited_random(100.0, 200.0, 8192, 1000.0, 0.3, 7);
    let b = band_limited_random(100.0, 200.0, 8192, 1000.0, 0.3, 7);
    let c = band_limited_random(100.0, 200.0, 8192, 1000.0, 0.3, 8);
    assert_eq!(a, b);
    assert_ne!(a, c);
    let rms = (a.iter().map(|v| v * v).sum::<f64>() / a.len() as f64).sqrt();
    assert!((rms - 0.3).abs() < 1e-12);
    let n = a.len();
    let power = |k: usize| -> f64 {
        a.iter()
            .enumerate()
            .map(|(t, v)| v * Complex64::from_polar(1.0, -2.0 * PI * (k * t) as f64 / n as f64))
            .sum::<Complex64>()
            .norm_sqr()
    };
    let inband: f64 = (900..=1500).step_by(50).map(power).sum();
    let outband: f64 = [10usize, 300, 700, 2000, 3000, 4000]
        .iter()
        .map(|&k| power(k))
        .sum();
    assert!(
        outband < 1e-20 * inband,
        "out-of-band {outband} vs in-band {inband}"
    );
}

#[test]
fn estimation_errors_are_explicit() {
    let (cu, cy) = (ch("u"), ch("y"));
    let u = vec![1.0; 1000];
    let y = vec![1.0; 999];
    let opts = WelchOptions {
        nperseg: 256,
        ..Default::default()
    };
    let e = estimate::h1(
        1000.0,
        &[Signal {
            channel: &cu,
            data: &u,
        }],
        &[Signal {
            channel: &cy,
            data: &y,
        }],
        &opts,
        (1.0, 400.0),
    );
    assert!(matches!(e, Err(EstimateError::Length(_))));
    let mut bad = u.clone();
    bad[17] = f64::NAN;
    let e = estimate::h1(
        1000.0,
        &[Signal {
            channel: &cu,
            data: &bad,
        }],
        &[Signal {
            channel: &cy,
            data: &u,
        }],
        &opts,
        (1.0, 400.0),
    );
    assert_eq!(
        e.unwrap_err(),
        EstimateError::NonFinite {
            channel: "u".into(),
            index: 17
        }
    );
    let long = WelchOptions {
        nperseg: 4096,
        ..opts
    };
    assert!(matches!(
        estimate::h1(
            1000.0,
            &[Signal {
                channel: &cu,
                data: &u
            }],
            &[Signal {
                channel: &cy,
                data: &u
            }],
            &long,
            (1.0, 400.0)
        ),
        Err(EstimateError::Length(_))
    ));
    // a 50 Hz sine does not excite 200 Hz
    let s: Vec<f64> = (0..4096)
        .map(|k| (2.0 * PI * 50.0 * k as f64 / 1000.0).sin())
        .collect();
    let rect = WelchOptions {
        nperseg: 1000,
        overlap: 0.0,
        window: Window::Rectangular,
        detrend: false,
    };
    let e = estimate::h1(
        1000.0,
        &[Signal {
            channel: &cu,
            data: &s,
        }],
        &[Signal {
            channel: &cy,
            data: &s,
        }],
        &rect,
        (40.0, 400.0),
    );
    assert!(
        matches!(e, Err(EstimateError::NoExcitation { .. })),
        "{e:?}"
    );
    let e = estimate::h1(
        1000.0,
        &[Signal {
            channel: &cu,
            data: &u,
        }],
        &[Signal {
            channel: &cy,
            data: &u,
        }],
        &WelchOptions {
            overlap: 1.0,
            ..opts
        },
        (1.0, 400.0),
    );
    assert!(matches!(e, Err(EstimateError::Options(_))));
}
