//! Discrete-time simulator of the modal model: exact zero-order hold per mode, seeded sensor
//! noise, ADC quantisation and an optional output delay. [`Simulator::step`] allocates nothing.
//!
//! Sample k: the output is read from the state at t_k (plus the accelerometer's feedthrough of
//! the input held from t_k), then the state advances over one period with u_k held (ZOH). A
//! sine input therefore sees the continuous G(jω) times the hold's e^{−jωT/2}·sinc(ωT/2) (to
//! within aliasing), and exactly [`Simulator::frequency_response`].

use super::config::BeamConfig;
use super::modal::{ModalModel, ModelError};
use nalgebra::DMatrix;
use num_complex::Complex64;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// Simulator settings (the `[sim]` table of a rig file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// Sample rate [Hz].
    pub rate_hz: f64,
    /// Seed of the sensor noise.
    pub seed: u64,
    /// Standard deviation of the noise added to each piezo sensor output [V].
    pub sensor_noise_std: f64,
    /// Standard deviation of the noise added to the accelerometer output [its unit].
    pub acc_noise_std: f64,
    /// ADC resolution in bits; 0 disables quantisation and clipping.
    pub adc_bits: u32,
    /// ADC full scale: outputs are clipped to ±range.
    pub adc_range: f64,
    /// Pure output delay in samples (I/O latency of the rig).
    pub delay_samples: usize,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            rate_hz: 10_000.0,
            seed: 1,
            sensor_noise_std: 0.0,
            acc_noise_std: 0.0,
            adc_bits: 0,
            adc_range: 10.0,
            delay_samples: 0,
        }
    }
}

impl SimConfig {
    /// A noise-free, unquantised, undelayed configuration at `rate_hz`.
    pub fn ideal(rate_hz: f64) -> Self {
        SimConfig {
            rate_hz,
            ..Default::default()
        }
    }

    /// Checks the values.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0) {
            return Err(format!("sim.rate_hz must be > 0, got {}", self.rate_hz));
        }
        if !(self.sensor_noise_std >= 0.0 && self.acc_noise_std >= 0.0) {
            return Err("sim noise standard deviations must be ≥ 0".into());
        }
        if self.adc_bits > 32 {
            return Err("sim.adc_bits must be ≤ 32".into());
        }
        if self.adc_bits > 0 && !(self.adc_range.is_finite() && self.adc_range > 0.0) {
            return Err("sim.adc_range must be > 0".into());
        }
        if self.delay_samples > 10_000 {
            return Err("sim.delay_samples must be ≤ 10000".into());
        }
        Ok(())
    }
}

/// Exact ZOH of one mode: x = [η, η̇], x⁺ = Φ x + Γ f.
#[derive(Debug, Clone, Copy)]
struct ModeZoh {
    phi: [[f64; 2]; 2],
    gamma: [f64; 2],
}

fn zoh(omega: f64, zeta: f64, t: f64) -> ModeZoh {
    let sigma = zeta * omega;
    let wd = omega * (1.0 - zeta * zeta).sqrt();
    let e = (-sigma * t).exp();
    let (s, c) = (wd * t).sin_cos();
    let p12 = e * s / wd;
    let p11 = e * (c + sigma / wd * s);
    let p22 = e * (c - sigma / wd * s);
    let p21 = -omega * omega * p12;
    // Γ = A⁻¹ (Φ − I) [0; 1]
    let g1 = (-2.0 * zeta * omega * p12 - (p22 - 1.0)) / (omega * omega);
    ModeZoh {
        phi: [[p11, p12], [p21, p22]],
        gamma: [g1, p12],
    }
}

/// What [`Simulator::advance`] prepares for the next [`Simulator::measure`].
#[derive(Debug, Clone)]
struct Prepared {
    /// Whether `from_state` is the current state's (not after a reset).
    ready: bool,
    /// Whether `noise` holds the next sample's draws (not after a reset or reseed).
    drawn: bool,
    from_state: Vec<f64>,
    noise: Vec<f64>,
}

/// The discrete-time rig. Inputs: actuators then stack; outputs: sensors then accelerometer.
#[derive(Debug, Clone)]
pub struct Simulator {
    n_in: usize,
    n_out: usize,
    n_modes: usize,
    rate_hz: f64,
    modes: Vec<ModeZoh>,
    /// n_modes × n_in, row-major: modal force coefficients.
    b: Vec<f64>,
    /// n_out × n_modes, row-major: output from η and from η̇.
    p: Vec<f64>,
    v: Vec<f64>,
    /// n_out × n_in, row-major: feedthrough (accelerometer).
    d: Vec<f64>,
    noise_std: Vec<f64>,
    adc_lsb: f64,
    adc_range: f64,
    seed: u64,
    rng: ChaCha8Rng,
    state: Vec<[f64; 2]>,
    force: Vec<f64>,
    /// The input of the last [`Simulator::measure`], held over the period.
    held: Vec<f64>,
    /// The next sample's output from the state alone (Σ pᵢ x₁ᵢ + vᵢ x₂ᵢ per output) and its noise
    /// draws, made by [`Simulator::advance`] so that `measure` — on the real-time path, before
    /// the sample is published — only adds the feedthrough and quantises.
    next: Prepared,
    delay: usize,
    delay_line: Vec<f64>,
    delay_pos: usize,
    k: u64,
    clipped: u64,
}

impl Simulator {
    /// Simulator of the rig described by `cfg` (its `[sim]` table included).
    pub fn from_config(cfg: &BeamConfig) -> Result<Self, ModelError> {
        let model = ModalModel::from_config(cfg)?;
        Self::new(&model, &cfg.sim)
    }

    /// Simulator of a modal model. Piezo sensor outputs get `sensor_noise_std`, outputs whose
    /// row reads acceleration get `acc_noise_std`.
    pub fn new(model: &ModalModel, cfg: &SimConfig) -> Result<Self, ModelError> {
        cfg.validate().map_err(ModelError::Invalid)?;
        let t = 1.0 / cfg.rate_hz;
        let (n_in, n_out, n_modes) = (model.n_inputs(), model.n_outputs(), model.n_modes());
        let modes = (0..n_modes)
            .map(|i| zoh(model.omega[i], model.zeta[i], t))
            .collect();
        let mut b = Vec::with_capacity(n_modes * n_in);
        for i in 0..n_modes {
            for u in 0..n_in {
                b.push(model.b[(i, u)]);
            }
        }
        let mut p = Vec::with_capacity(n_out * n_modes);
        let mut v = Vec::with_capacity(n_out * n_modes);
        for o in 0..n_out {
            for i in 0..n_modes {
                let (w, z) = (model.omega[i], model.zeta[i]);
                let ca = model.c_acc[(o, i)];
                p.push(model.c_pos[(o, i)] - ca * w * w);
                v.push(-ca * 2.0 * z * w);
            }
        }
        let dm: DMatrix<f64> = &model.c_acc * &model.b;
        let mut d = Vec::with_capacity(n_out * n_in);
        for o in 0..n_out {
            for u in 0..n_in {
                d.push(dm[(o, u)]);
            }
        }
        let noise_std = (0..n_out)
            .map(|o| {
                if model.c_acc.row(o).iter().any(|x| *x != 0.0) {
                    cfg.acc_noise_std
                } else {
                    cfg.sensor_noise_std
                }
            })
            .collect();
        let adc_lsb = if cfg.adc_bits > 0 {
            2.0 * cfg.adc_range / 2f64.powi(cfg.adc_bits as i32)
        } else {
            0.0
        };
        Ok(Simulator {
            n_in,
            n_out,
            n_modes,
            rate_hz: cfg.rate_hz,
            modes,
            b,
            p,
            v,
            d,
            noise_std,
            adc_lsb,
            adc_range: cfg.adc_range,
            seed: cfg.seed,
            rng: ChaCha8Rng::seed_from_u64(cfg.seed),
            state: vec![[0.0; 2]; n_modes],
            force: vec![0.0; n_modes],
            held: vec![0.0; n_in],
            next: Prepared {
                ready: false,
                drawn: false,
                from_state: vec![0.0; n_out],
                noise: vec![0.0; n_out],
            },
            delay: cfg.delay_samples,
            delay_line: vec![0.0; cfg.delay_samples * n_out],
            delay_pos: 0,
            k: 0,
            clipped: 0,
        })
    }

    /// Number of inputs (actuators + stack).
    pub fn n_inputs(&self) -> usize {
        self.n_in
    }

    /// Number of outputs (sensors + accelerometer).
    pub fn n_outputs(&self) -> usize {
        self.n_out
    }

    /// Sample rate [Hz].
    pub fn rate_hz(&self) -> f64 {
        self.rate_hz
    }

    /// Samples stepped since construction or the last reset.
    pub fn samples(&self) -> u64 {
        self.k
    }

    /// Back to rest, with the noise generator re-seeded.
    pub fn reset(&mut self) {
        self.state.iter_mut().for_each(|x| *x = [0.0; 2]);
        self.delay_line.iter_mut().for_each(|x| *x = 0.0);
        self.delay_pos = 0;
        self.rng = ChaCha8Rng::seed_from_u64(self.seed);
        (self.next.ready, self.next.drawn) = (false, false);
        self.k = 0;
        self.clipped = 0;
    }

    /// Output samples clipped at the ADC range since construction or the last reset.
    pub fn clipped(&self) -> u64 {
        self.clipped
    }

    /// Seed of the noise generator.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Re-seeds the noise generator (for independent repeats).
    pub fn reseed(&mut self, seed: u64) {
        self.seed = seed;
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.next.drawn = false;
    }

    /// One sample: applies `u` (held for one period) and writes the measured outputs into `y`.
    /// The same as [`Simulator::measure`] followed by [`Simulator::advance`].
    ///
    /// # Panics
    /// If `u` or `y` has the wrong length (a programming error, checked in debug and release).
    #[inline]
    pub fn step(&mut self, u: &[f64], y: &mut [f64]) {
        self.measure(u, y);
        self.advance();
    }

    /// The first half of a sample: with `u` applied from now, writes the measured outputs of
    /// this sample into `y` (state, feedthrough, noise, ADC, delay). The state moves on only with
    /// [`Simulator::advance`], so a real-time caller can publish `y` first.
    ///
    /// # Panics
    /// If `u` or `y` has the wrong length (a programming error, checked in debug and release).
    #[inline]
    pub fn measure(&mut self, u: &[f64], y: &mut [f64]) {
        assert!(
            u.len() == self.n_in && y.len() == self.n_out,
            "simulator I/O length mismatch"
        );
        if !(self.next.ready && self.next.drawn) {
            self.prepare();
        }
        (self.next.ready, self.next.drawn) = (false, false);
        self.held.copy_from_slice(u);
        let n_in = self.n_in;
        for (o, yo) in y.iter_mut().enumerate() {
            let d = &self.d[o * n_in..(o + 1) * n_in];
            let mut acc = self.next.from_state[o];
            for (dd, uu) in d.iter().zip(u) {
                acc += dd * uu;
            }
            if self.noise_std[o] > 0.0 {
                acc += self.next.noise[o];
            }
            if self.adc_lsb > 0.0 {
                let q = (acc / self.adc_lsb).round() * self.adc_lsb;
                let top = self.adc_range - self.adc_lsb;
                if q < -self.adc_range || q > top {
                    self.clipped += 1;
                }
                acc = q.clamp(-self.adc_range, top);
            }
            *yo = acc;
        }
        if self.delay > 0 {
            let slot = &mut self.delay_line
                [self.delay_pos * self.n_out..(self.delay_pos + 1) * self.n_out];
            for (s, yo) in slot.iter_mut().zip(y.iter_mut()) {
                std::mem::swap(s, yo);
            }
            self.delay_pos = (self.delay_pos + 1) % self.delay;
        }
        self.k += 1;
    }

    /// The second half of a sample: advances every mode over one period with the input given
    /// to the last [`Simulator::measure`] held (exact zero-order hold).
    #[inline]
    pub fn advance(&mut self) {
        let n_in = self.n_in;
        for (i, f) in self.force.iter_mut().enumerate() {
            let row = &self.b[i * n_in..(i + 1) * n_in];
            *f = row.iter().zip(&self.held).map(|(b, u)| b * u).sum();
        }
        for ((x, m), f) in self.state.iter_mut().zip(&self.modes).zip(&self.force) {
            let x0 = m.phi[0][0] * x[0] + m.phi[0][1] * x[1] + m.gamma[0] * f;
            let x1 = m.phi[1][0] * x[0] + m.phi[1][1] * x[1] + m.gamma[1] * f;
            *x = [x0, x1];
        }
        self.prepare();
    }

    /// The next sample's part that does not depend on its input: the state's output and,
    /// once per sample, the noise draws (in output order: the sequence `measure` drew before).
    fn prepare(&mut self) {
        let draw = !self.next.drawn;
        let n_modes = self.n_modes;
        for o in 0..self.n_out {
            let p = &self.p[o * n_modes..(o + 1) * n_modes];
            let v = &self.v[o * n_modes..(o + 1) * n_modes];
            let mut acc = 0.0;
            for i in 0..n_modes {
                acc += p[i] * self.state[i][0] + v[i] * self.state[i][1];
            }
            self.next.from_state[o] = acc;
            let sd = self.noise_std[o];
            if draw && sd > 0.0 {
                let n: f64 = StandardNormal.sample(&mut self.rng);
                self.next.noise[o] = sd * n;
            }
        }
        (self.next.ready, self.next.drawn) = (true, true);
    }

    /// Exact discrete-time frequency response of the noise-free simulator at `f_hz`,
    /// n_out × n_in: Σᵢ [pᵢ vᵢ](zI − Φᵢ)⁻¹Γᵢ bᵢᵀ + D, times z^{−delay}.
    pub fn frequency_response(&self, f_hz: f64) -> DMatrix<Complex64> {
        let z = Complex64::from_polar(1.0, 2.0 * std::f64::consts::PI * f_hz / self.rate_hz);
        let mut h = DMatrix::from_fn(self.n_out, self.n_in, |o, u| {
            Complex64::new(self.d[o * self.n_in + u], 0.0)
        });
        for (i, m) in self.modes.iter().enumerate() {
            // (zI − Φ)⁻¹ Γ for a 2×2
            let a = z - m.phi[0][0];
            let b = Complex64::new(-m.phi[0][1], 0.0);
            let c = Complex64::new(-m.phi[1][0], 0.0);
            let d = z - m.phi[1][1];
            let det = a * d - b * c;
            let x0 = (d * m.gamma[0] - b * m.gamma[1]) / det;
            let x1 = (-c * m.gamma[0] + a * m.gamma[1]) / det;
            for o in 0..self.n_out {
                let yo = x0 * self.p[o * self.n_modes + i] + x1 * self.v[o * self.n_modes + i];
                for u in 0..self.n_in {
                    h[(o, u)] += yo * self.b[i * self.n_in + u];
                }
            }
        }
        let delay = z.powi(-(self.delay as i32));
        h.map(|x| x * delay)
    }
}
