//! The 10 kHz kernel: for each active modal channel i, y_i = T_y,iᵀ y, u_i = K_i(z) y_i
//! (biquad, TDF-II, f64); U = Σ T_u,i u_i scaled by the enable ramp, plus the excitation per
//! actuator (identification through the loop), saturated per actuator. No allocation, lock or system call in [`Kernel::step`].
//!
//! Parameter sets are validated and turned into a fixed-size [`Prepared`] off the hot path; the
//! cycle swaps it in with [`Kernel::swap`] at a cycle boundary. Filter states of channels that did
//! not change (same name, vectors and coefficients) carry over; changed or new ones start at zero.

use super::biquad::Biquad;
use super::params::{ParamError, ParamLimits, ParamSet};

/// Actuators or sensors the kernel can address.
pub const MAX_CHANNELS: usize = 8;
/// Modal channels the kernel can run in parallel.
pub const MAX_MODAL: usize = 8;

/// One prepared modal channel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PreparedChannel {
    /// Name bytes (for carrying state over).
    pub name: [u8; 32],
    /// T_u (zero padded).
    pub tu: [f64; MAX_CHANNELS],
    /// T_y (zero padded).
    pub ty: [f64; MAX_CHANNELS],
    /// K(z) with its state.
    pub filter: Biquad,
}

/// A validated parameter set in fixed-size form: `Copy`, no heap.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prepared {
    /// Version (0: the open loop, no set).
    pub version: u64,
    /// Actuators addressed.
    pub n_actuators: usize,
    /// Sensors read.
    pub n_sensors: usize,
    /// Channels used.
    pub n_channels: usize,
    /// Channels.
    pub channels: [PreparedChannel; MAX_MODAL],
    /// Per-actuator saturation [V].
    pub limit_v: f64,
    /// Swap in on the cycle answering this sample seq (0: at once).
    pub activate_at_seq: u64,
}

const EMPTY: PreparedChannel = PreparedChannel {
    name: [0; 32],
    tu: [0.0; MAX_CHANNELS],
    ty: [0.0; MAX_CHANNELS],
    filter: Biquad::ZERO,
};

impl Prepared {
    /// The open loop: no channel, zero output.
    pub fn open_loop(n_actuators: usize, n_sensors: usize, limit_v: f64) -> Self {
        Prepared {
            version: 0,
            n_actuators: n_actuators.min(MAX_CHANNELS),
            n_sensors: n_sensors.min(MAX_CHANNELS),
            n_channels: 0,
            channels: [EMPTY; MAX_MODAL],
            limit_v,
            activate_at_seq: 0,
        }
    }

    /// Validates `p` against the rig and limits ([`ParamSet::validate`]) and prepares it.
    pub fn from_params(
        p: &ParamSet,
        n_actuators: usize,
        n_sensors: usize,
        rate_hz: f64,
        limits: &ParamLimits,
        active: Option<u64>,
        activate_at_seq: u64,
    ) -> Result<Self, ParamError> {
        p.validate(n_actuators, n_sensors, rate_hz, limits, active)?;
        if n_actuators > MAX_CHANNELS || n_sensors > MAX_CHANNELS || p.channels.len() > MAX_MODAL {
            return Err(ParamError::Limit(format!(
                "the kernel handles at most {MAX_CHANNELS} actuators/sensors and {MAX_MODAL} channels"
            )));
        }
        let mut out = Prepared::open_loop(n_actuators, n_sensors, p.actuator_limit_v);
        out.version = p.version;
        out.n_channels = p.channels.len();
        out.activate_at_seq = activate_at_seq;
        for (slot, c) in out.channels.iter_mut().zip(&p.channels) {
            let nb = c.name.as_bytes();
            let n = nb.len().min(32);
            slot.name[..n].copy_from_slice(&nb[..n]);
            slot.tu[..n_actuators].copy_from_slice(&c.tu);
            slot.ty[..n_sensors].copy_from_slice(&c.ty);
            slot.filter = c.biquad();
        }
        Ok(out)
    }
}

/// The modal controller with its enable ramp.
#[derive(Debug, Clone)]
pub struct Kernel {
    active: Prepared,
    enable: f64,
    target: f64,
    ramp_step: f64,
    disabled: [bool; MAX_MODAL],
    nonfinite: u64,
}

impl Kernel {
    /// A kernel running `p`; the enable factor ramps 0 → 1 over `ramp_cycles` once enabled.
    pub fn new(p: Prepared, ramp_cycles: u32) -> Self {
        Kernel {
            active: p,
            disabled: [false; MAX_MODAL],
            nonfinite: 0,
            enable: 0.0,
            target: 0.0,
            ramp_step: if ramp_cycles == 0 {
                1.0
            } else {
                1.0 / ramp_cycles as f64
            },
        }
    }

    /// The active set.
    pub fn active(&self) -> &Prepared {
        &self.active
    }

    /// Switches the global enable (ramped).
    pub fn set_enabled(&mut self, on: bool) {
        self.target = if on { 1.0 } else { 0.0 };
    }

    /// Non-finite values caught so far (a channel's output, or an actuator command); each
    /// became 0, and a channel that produced one is off until the next set is swapped in.
    pub fn nonfinite(&self) -> u64 {
        self.nonfinite
    }

    /// The channels switched off by a non-finite output, as bits (channel i: bit i).
    pub fn disabled_mask(&self) -> u32 {
        (0..MAX_MODAL)
            .filter(|i| self.disabled[*i])
            .fold(0, |m, i| m | 1 << i)
    }

    /// Current enable factor in [0, 1].
    pub fn enable_factor(&self) -> f64 {
        self.enable
    }

    /// Swaps in `next` at a cycle boundary, carrying over the filter state of unchanged channels.
    #[inline]
    pub fn swap(&mut self, next: &Prepared) {
        let old = self.active;
        self.active = *next;
        self.disabled = [false; MAX_MODAL];
        for ch in self.active.channels[..self.active.n_channels].iter_mut() {
            ch.filter.reset();
            for o in &old.channels[..old.n_channels] {
                let same = o.name == ch.name
                    && o.tu == ch.tu
                    && o.ty == ch.ty
                    && o.filter.b == ch.filter.b
                    && o.filter.a == ch.filter.a;
                if same {
                    ch.filter.set_state(o.filter.state());
                }
            }
        }
    }

    /// One cycle: reads `y` (sensors), writes the actuator commands and the modal signals;
    /// `excitation` (per actuator, identification through the loop) is added after the
    /// controllers and saturated with them.
    #[inline]
    pub fn step(
        &mut self,
        y: &[f64; MAX_CHANNELS],
        excitation: &[f64; MAX_CHANNELS],
        u: &mut [f64; MAX_CHANNELS],
        modal_y: &mut [f64; MAX_MODAL],
        modal_u: &mut [f64; MAX_MODAL],
    ) {
        let p = &mut self.active;
        let (na, ns) = (p.n_actuators, p.n_sensors);
        *u = [0.0; MAX_CHANNELS];
        *modal_y = [0.0; MAX_MODAL];
        *modal_u = [0.0; MAX_MODAL];
        if self.enable < self.target {
            self.enable = (self.enable + self.ramp_step).min(self.target);
        } else if self.enable > self.target {
            self.enable = (self.enable - self.ramp_step).max(self.target);
        }
        for (i, ch) in p.channels[..p.n_channels].iter_mut().enumerate() {
            if self.disabled[i] {
                continue;
            }
            let mut ym = 0.0;
            for s in 0..ns {
                if ch.ty[s] != 0.0 {
                    ym += ch.ty[s] * y[s]; // a sensor this channel does not read cannot poison it
                }
            }
            let um = ch.filter.process(ym);
            if !um.is_finite() {
                // the last guard: a NaN or ∞ never reaches an actuator; the channel stays off
                ch.filter.reset();
                self.disabled[i] = true;
                self.nonfinite += 1;
                continue;
            }
            modal_y[i] = ym;
            modal_u[i] = um;
            let g = um * self.enable;
            for a in 0..na {
                u[a] += ch.tu[a] * g;
            }
        }
        let lim = p.limit_v;
        for (v, e) in u[..na].iter_mut().zip(excitation) {
            let x = *v + e;
            if x.is_finite() {
                *v = x.clamp(-lim, lim);
            } else {
                *v = 0.0;
                self.nonfinite += 1;
            }
        }
    }
}
