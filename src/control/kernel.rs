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

/// Everything [`Kernel::step`] reads besides the set's coefficients and its inputs: with the
/// same [`Prepared`] set, a kernel [`Kernel::resume`]d from a state taken with
/// [`Kernel::state`] computes bit for bit what the original computes from there on. The loop
/// sends the state each cycle starts from with the command; the log keeps it where the
/// replay needs it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KernelState {
    /// The enable factor in [0, 1].
    pub enable: f64,
    /// What the enable factor ramps to (0 or 1).
    pub target: f64,
    /// The enable factor's change per cycle.
    pub ramp_step: f64,
    /// Channels switched off by a non-finite output (bit i: channel i).
    pub disabled: u32,
    /// Each channel's filter state (s₁, s₂).
    pub filters: [[f64; 2]; MAX_MODAL],
}

impl KernelState {
    /// A state whose every number is finite and in range (a state from a file or a peer is
    /// checked before a kernel resumes from it).
    pub fn is_valid(&self) -> bool {
        let unit = |x: f64| (0.0..=1.0).contains(&x);
        unit(self.enable)
            && unit(self.target)
            && self.ramp_step > 0.0
            && self.ramp_step <= 1.0
            && self.disabled >> MAX_MODAL == 0
            && self.filters.iter().flatten().all(|x| x.is_finite())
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

    /// A kernel running `p` from `state` (see [`KernelState`]); channels beyond `p`'s are
    /// ignored. The non-finite count starts at zero.
    pub fn resume(p: Prepared, state: &KernelState) -> Self {
        let mut k = Kernel::new(p, 1);
        (k.enable, k.target, k.ramp_step) = (state.enable, state.target, state.ramp_step);
        for (i, ch) in k.active.channels[..k.active.n_channels]
            .iter_mut()
            .enumerate()
        {
            ch.filter.set_state(state.filters[i]);
            k.disabled[i] = state.disabled & (1 << i) != 0;
        }
        k
    }

    /// The state the next [`Kernel::step`] starts from.
    #[inline]
    pub fn state(&self) -> KernelState {
        let mut filters = [[0.0; 2]; MAX_MODAL];
        for (f, ch) in filters.iter_mut().zip(&self.active.channels) {
            *f = ch.filter.state();
        }
        KernelState {
            enable: self.enable,
            target: self.target,
            ramp_step: self.ramp_step,
            disabled: self.disabled_mask(),
            filters,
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::params::{ModalChannel, ParamLimits, ParamSet};

    fn set() -> Prepared {
        let ch = |name: &str, tu: [f64; 2], b: [f64; 3]| ModalChannel {
            name: name.into(),
            target_hz: 100.0,
            tu: tu.to_vec(),
            ty: vec![0.6, 0.8],
            b,
            a: [1.0, -1.9, 0.95],
        };
        let p = ParamSet {
            format: 1,
            version: 3,
            rate_hz: 10_000.0,
            n_actuators: 2,
            n_sensors: 2,
            actuators: vec![],
            sensors: vec![],
            actuator_limit_v: 0.5,
            channels: vec![
                ch("a", [1.0, 0.0], [1e-3, 2e-3, 1e-3]),
                ch("b", [0.0, 1.0], [2e-3, 0.0, -2e-3]),
            ],
            report: None,
        };
        Prepared::from_params(&p, 2, 2, 10_000.0, &ParamLimits::widest(), None, 0).unwrap()
    }

    fn run(k: &mut Kernel, from: u64, n: u64) -> Vec<[f64; MAX_CHANNELS]> {
        (from..from + n)
            .map(|i| {
                let t = i as f64;
                let mut y = [0.0; MAX_CHANNELS];
                y[..2].copy_from_slice(&[(t * 0.37).sin() * 40.0, (t * 0.11).cos() * 120.0]);
                let mut exc = [0.0; MAX_CHANNELS];
                exc[1] = if i % 7 == 0 { 0.2 } else { 0.0 };
                let (mut u, mut my, mut mu) =
                    ([0.0; MAX_CHANNELS], [0.0; MAX_MODAL], [0.0; MAX_MODAL]);
                k.step(&y, &exc, &mut u, &mut my, &mut mu);
                u
            })
            .collect()
    }

    #[test]
    fn a_kernel_resumed_from_a_state_mid_ramp_computes_the_same_bits() {
        let mut a = Kernel::new(set(), 50);
        a.set_enabled(true);
        run(&mut a, 0, 20); // mid-ramp: enable 0.4
        let st = a.state();
        assert_eq!(
            st.enable.to_bits(),
            (0..20)
                .fold(0.0f64, |e, _| (e + 0.02f64).min(1.0))
                .to_bits()
        );
        assert!(st.is_valid() && st.filters[0] != [0.0; 2] && st.filters[2] == [0.0; 2]);
        let mut b = Kernel::resume(set(), &st);
        let (ua, ub) = (run(&mut a, 20, 500), run(&mut b, 20, 500));
        assert!(
            ua.iter()
                .zip(&ub)
                .all(|(x, y)| x.map(f64::to_bits) == y.map(f64::to_bits))
        );
        assert!(
            ua.iter().any(|u| u[0].abs() == 0.5),
            "saturation reached and reproduced"
        );
        let mut off = st;
        off.disabled = 0b10;
        let mut c = Kernel::resume(set(), &off);
        let uc = run(&mut c, 20, 14);
        // channel b drives actuator 2 only: off, actuator 2 carries the excitation alone
        for (i, u) in (20..).zip(&uc) {
            assert_eq!(u[1], if i % 7 == 0 { 0.2 } else { 0.0 }, "cycle {i}");
            assert_eq!(u[0].to_bits(), ua[(i - 20) as usize][0].to_bits());
        }
        assert_eq!(c.state().disabled, 0b10, "a switched-off channel stays off");
        let bad = KernelState {
            enable: f64::NAN,
            ..st
        };
        assert!(!bad.is_valid());
        assert!(
            !KernelState {
                ramp_step: 0.0,
                ..st
            }
            .is_valid()
        );
    }
}
