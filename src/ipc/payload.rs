//! Shared-memory payloads. All `#[repr(C)]`, fixed capacity, `ZeroCopySend`, with an explicit
//! type name (which carries the layout version), a sequence number and CLOCK_MONOTONIC
//! timestamps, so a reader always knows what it holds and what it missed.

use crate::control::kernel::KernelState;
pub use crate::control::kernel::{MAX_CHANNELS, MAX_MODAL};
use crate::control::params::{ModalChannel, PARAMS_FORMAT, ParamSet};
use crate::rt::latency::Summary;
use iceoryx2::prelude::*;
/// Layout version written into every payload.
pub const LAYOUT_VERSION: u32 = 1;

/// One sample of the rig, published by io at every tick.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("modalrt::Sample_v1")]
#[repr(C)]
pub struct Sample {
    /// [`LAYOUT_VERSION`].
    pub layout: u32,
    /// Valid entries of `sensors`.
    pub n_sensors: u32,
    /// Valid entries of `actuators`.
    pub n_actuators: u32,
    /// Bit 0: watchdog active (outputs ramped to zero). Bit 1: the applied command was a miss
    /// (held or zeroed). Bit 2: lockstep.
    pub flags: u32,
    /// Sample index k, from 0, without gaps.
    pub seq: u64,
    /// CLOCK_MONOTONIC [ns] at the tick that sampled it.
    pub t_sample_ns: u64,
    /// CLOCK_MONOTONIC [ns] just before publishing.
    pub t_pub_ns: u64,
    /// Piezo sensor voltages.
    pub sensors: [f64; MAX_CHANNELS],
    /// Accelerometer (performance channel).
    pub acc: f64,
    /// Stack drive applied during this sample (disturbance).
    pub stack: f64,
    /// Actuator values applied during this sample.
    pub actuators: [f64; MAX_CHANNELS],
    /// Parameter version of the command applied (0: none).
    pub applied_param_version: u64,
}

impl Sample {
    /// Flag: watchdog active.
    pub const WATCHDOG: u32 = 1;
    /// Flag: the command for the previous sample missed its deadline.
    pub const MISS: u32 = 2;
    /// Flag: lockstep clock.
    pub const LOCKSTEP: u32 = 4;
    /// Flag (cRIO link): the box's watchdog or fault latch ramps or holds its outputs at zero
    /// (protocol § 6; [`Sample::WATCHDOG`] is set too).
    pub const BOX_WATCHDOG: u32 = 8;
    /// Flag (cRIO link): io sent the command answering the previous sample, but the box
    /// applied another (it arrived late; [`Sample::MISS`] is set too).
    pub const BOX_LATE: u32 = 16;
    /// Flag (cRIO link): the box reports an emergency stop; its outputs are zero.
    pub const BOX_ESTOP: u32 = 32;

    /// An all-zero sample of the current layout.
    pub fn zeroed() -> Self {
        Sample {
            layout: LAYOUT_VERSION,
            n_sensors: 0,
            n_actuators: 0,
            flags: 0,
            seq: 0,
            t_sample_ns: 0,
            t_pub_ns: 0,
            sensors: [0.0; MAX_CHANNELS],
            acc: 0.0,
            stack: 0.0,
            actuators: [0.0; MAX_CHANNELS],
            applied_param_version: 0,
        }
    }
}

/// The loop's answer to one sample.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("modalrt::Command_v4")]
#[repr(C)]
pub struct Command {
    /// [`LAYOUT_VERSION`].
    pub layout: u32,
    /// Valid entries of `actuators`.
    pub n_actuators: u32,
    /// Valid entries of `modal_y` / `modal_u`.
    pub n_modal: u32,
    /// Reserved.
    pub flags: u32,
    /// The sample seq this command answers.
    pub seq: u64,
    /// CLOCK_MONOTONIC [ns] when the loop received the sample.
    pub t_rx_ns: u64,
    /// CLOCK_MONOTONIC [ns] just before publishing.
    pub t_tx_ns: u64,
    /// Actuator commands [V], saturated.
    pub actuators: [f64; MAX_CHANNELS],
    /// Modal sensor signals y_i = T_y,iᵀ y.
    pub modal_y: [f64; MAX_MODAL],
    /// Modal controller outputs u_i.
    pub modal_u: [f64; MAX_MODAL],
    /// Active parameter-set version (0: open loop, no set).
    pub param_version: u64,
    /// The excitation added after the controllers, before saturation [V] (the reference r of
    /// identification through the loop).
    pub excitation: [f64; MAX_CHANNELS],
    /// The excitation request it belongs to (0: none running).
    pub excitation_id: u64,
    /// CLOCK_MONOTONIC [ns] when the kernel had computed it (the loop's share of the latency
    /// budget, [`crate::rt::budget`]).
    pub t_kernel_ns: u64,
    /// Commands this loop process sent before this one (0: its first; a restarted loop
    /// counts from 0 again).
    pub cycle: u64,
    /// The state the kernel computed this command from ([`crate::control::kernel::KernelState`]):
    /// its enable factor, …
    pub kernel_enable: f64,
    /// … the factor's target, …
    pub kernel_target: f64,
    /// … its change per cycle, …
    pub kernel_ramp_step: f64,
    /// … the channels switched off (bit i: channel i), …
    pub kernel_disabled: u64,
    /// … and each channel's filter state (s₁, s₂ of channel i at 2i, 2i + 1).
    pub kernel_filters: [f64; 2 * MAX_MODAL],
    /// The active set's per-actuator saturation [V] (the open loop's too).
    pub kernel_limit_v: f64,
}

impl Command {
    /// An all-zero command of the current layout.
    pub fn zeroed() -> Self {
        Command {
            layout: LAYOUT_VERSION,
            n_actuators: 0,
            n_modal: 0,
            flags: 0,
            seq: 0,
            t_rx_ns: 0,
            t_tx_ns: 0,
            actuators: [0.0; MAX_CHANNELS],
            modal_y: [0.0; MAX_MODAL],
            modal_u: [0.0; MAX_MODAL],
            param_version: 0,
            excitation: [0.0; MAX_CHANNELS],
            excitation_id: 0,
            t_kernel_ns: 0,
            cycle: 0,
            kernel_enable: 0.0,
            kernel_target: 0.0,
            kernel_ramp_step: 0.0,
            kernel_disabled: 0,
            kernel_filters: [0.0; 2 * MAX_MODAL],
            kernel_limit_v: 0.0,
        }
    }

    /// Stores the kernel state this command was computed from.
    #[inline]
    pub fn set_kernel_state(&mut self, s: &KernelState) {
        (self.kernel_enable, self.kernel_target) = (s.enable, s.target);
        self.kernel_ramp_step = s.ramp_step;
        self.kernel_disabled = u64::from(s.disabled);
        for (o, f) in self.kernel_filters.chunks_exact_mut(2).zip(&s.filters) {
            o.copy_from_slice(f);
        }
    }

    /// The kernel state this command was computed from.
    pub fn kernel_state(&self) -> KernelState {
        let mut filters = [[0.0; 2]; MAX_MODAL];
        for (f, o) in filters.iter_mut().zip(self.kernel_filters.chunks_exact(2)) {
            f.copy_from_slice(o);
        }
        KernelState {
            enable: self.kernel_enable,
            target: self.kernel_target,
            ramp_step: self.kernel_ramp_step,
            disabled: self.kernel_disabled as u32,
            filters,
        }
    }
}

/// One modal channel of a [`ParamsMsg`].
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("modalrt::ParamsChannel_v2")]
#[repr(C)]
pub struct ParamsChannel {
    /// Name, UTF-8, zero padded.
    pub name: [u8; 32],
    /// Entries of `tu` in use.
    pub tu_len: u32,
    /// Entries of `ty` in use.
    pub ty_len: u32,
    /// Target resonance [Hz].
    pub target_hz: f64,
    /// T_u.
    pub tu: [f64; MAX_CHANNELS],
    /// T_y.
    pub ty: [f64; MAX_CHANNELS],
    /// Biquad numerator.
    pub b: [f64; 3],
    /// Biquad denominator.
    pub a: [f64; 3],
}

/// Bytes of a parameter set's text a [`ParamsMsg`] carries (the TOML with its names and
/// report: a designed set is 2–4 KiB).
pub const PARAMS_TEXT_BYTES: usize = 16_384;

/// A parameter set on the wire (`…/params`, history 1).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("modalrt::Params_v3")]
#[repr(C)]
pub struct ParamsMsg {
    /// [`LAYOUT_VERSION`].
    pub layout: u32,
    /// Parameter-set file format ([`PARAMS_FORMAT`]).
    pub format: u32,
    /// Actuators addressed.
    pub n_actuators: u32,
    /// Sensors read.
    pub n_sensors: u32,
    /// Modal channels used.
    pub n_channels: u32,
    /// Reserved.
    pub reserved: u32,
    /// Parameter-set version.
    pub version: u64,
    /// Activate at the cycle answering this sample seq (0: as soon as validated).
    pub activate_at_seq: u64,
    /// Publisher's CLOCK_MONOTONIC [ns].
    pub t_pub_ns: u64,
    /// Loop rate the filters were designed for.
    pub rate_hz: f64,
    /// Per-actuator saturation [V].
    pub actuator_limit_v: f64,
    /// Modal channels.
    pub channels: [ParamsChannel; MAX_MODAL],
    /// Bytes of `text` in use.
    pub text_len: u32,
    /// Reserved.
    pub reserved2: u32,
    /// The set as published — its TOML, names and report included — for the log's copy (the
    /// loop runs the fields above; it never reads this).
    pub text: [u8; PARAMS_TEXT_BYTES],
}

/// Why a parameter set does not fit the wire format.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamsMsgError {
    /// More channels or entries than the fixed capacity.
    #[error("parameter set exceeds the wire capacity: {0}")]
    Capacity(String),
    /// The set has no TOML form (its published text).
    #[error("parameter set cannot be written as TOML: {0}")]
    Toml(#[from] toml::ser::Error),
}

fn name_bytes(s: &str) -> [u8; 32] {
    let mut b = [0u8; 32];
    let mut n = 0;
    for ch in s.chars() {
        let mut buf = [0u8; 4];
        let e = ch.encode_utf8(&mut buf).as_bytes();
        if n + e.len() > 32 {
            break;
        }
        b[n..n + e.len()].copy_from_slice(e);
        n += e.len();
    }
    b
}

fn name_str(b: &[u8; 32]) -> String {
    let end = b.iter().position(|c| *c == 0).unwrap_or(32);
    String::from_utf8_lossy(&b[..end]).into_owned()
}

impl ParamsMsg {
    /// Packs a parameter set (dimension problems beyond the capacity are refused here; all
    /// other checks are the loop's).
    pub fn from_params(p: &ParamSet, activate_at_seq: u64) -> Result<Self, ParamsMsgError> {
        if p.channels.len() > MAX_MODAL {
            return Err(ParamsMsgError::Capacity(format!(
                "{} channels > {MAX_MODAL}",
                p.channels.len()
            )));
        }
        if p.n_actuators > MAX_CHANNELS || p.n_sensors > MAX_CHANNELS {
            return Err(ParamsMsgError::Capacity(format!(
                "more than {MAX_CHANNELS} actuators or sensors"
            )));
        }
        let empty = ParamsChannel {
            name: [0; 32],
            tu_len: 0,
            ty_len: 0,
            target_hz: 0.0,
            tu: [0.0; MAX_CHANNELS],
            ty: [0.0; MAX_CHANNELS],
            b: [0.0; 3],
            a: [0.0; 3],
        };
        let mut channels = [empty; MAX_MODAL];
        for (slot, c) in channels.iter_mut().zip(&p.channels) {
            if c.tu.len() > MAX_CHANNELS || c.ty.len() > MAX_CHANNELS {
                return Err(ParamsMsgError::Capacity(format!(
                    "channel '{}' vectors too long",
                    c.name
                )));
            }
            slot.name = name_bytes(&c.name);
            slot.tu_len = c.tu.len() as u32;
            slot.ty_len = c.ty.len() as u32;
            slot.target_hz = c.target_hz;
            slot.tu[..c.tu.len()].copy_from_slice(&c.tu);
            slot.ty[..c.ty.len()].copy_from_slice(&c.ty);
            slot.b = c.b;
            slot.a = c.a;
        }
        ParamsMsg {
            layout: LAYOUT_VERSION,
            format: p.format,
            n_actuators: p.n_actuators as u32,
            n_sensors: p.n_sensors as u32,
            n_channels: p.channels.len() as u32,
            reserved: 0,
            version: p.version,
            activate_at_seq,
            t_pub_ns: 0,
            rate_hz: p.rate_hz,
            actuator_limit_v: p.actuator_limit_v,
            channels,
            text_len: 0,
            reserved2: 0,
            text: [0; PARAMS_TEXT_BYTES],
        }
        .with_text(&p.to_toml()?)
    }

    /// Carries `text` as the set's published text.
    fn with_text(mut self, text: &str) -> Result<Self, ParamsMsgError> {
        let b = text.as_bytes();
        if b.len() > PARAMS_TEXT_BYTES {
            return Err(ParamsMsgError::Capacity(format!(
                "its text is {} bytes, more than the {PARAMS_TEXT_BYTES} a message carries",
                b.len()
            )));
        }
        self.text[..b.len()].copy_from_slice(b);
        self.text_len = b.len() as u32;
        Ok(self)
    }

    /// The set's text as published, if it came with one (checked: length and UTF-8).
    pub fn text(&self) -> Option<&str> {
        let n = self.text_len as usize;
        (n > 0 && n <= PARAMS_TEXT_BYTES)
            .then(|| std::str::from_utf8(&self.text[..n]).ok())
            .flatten()
    }

    /// Unpacks into a parameter set, vectors at their sent lengths (so a wrong dimension is
    /// seen by the loop's validation).
    pub fn to_params(&self) -> ParamSet {
        ParamSet {
            format: if self.layout == LAYOUT_VERSION {
                self.format
            } else {
                0
            },
            version: self.version,
            rate_hz: self.rate_hz,
            n_actuators: self.n_actuators as usize,
            n_sensors: self.n_sensors as usize,
            actuators: Vec::new(),
            sensors: Vec::new(),
            actuator_limit_v: self.actuator_limit_v,
            channels: self.channels[..(self.n_channels as usize).min(MAX_MODAL)]
                .iter()
                .map(|c| ModalChannel {
                    name: name_str(&c.name),
                    target_hz: c.target_hz,
                    tu: c.tu[..(c.tu_len as usize).min(MAX_CHANNELS)].to_vec(),
                    ty: c.ty[..(c.ty_len as usize).min(MAX_CHANNELS)].to_vec(),
                    b: c.b,
                    a: c.a,
                })
                .collect(),
            report: None,
        }
    }
}

const _: () = assert!(PARAMS_FORMAT == 1);

/// Per-stage latency percentiles [ns].
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("modalrt::StageStats_v1")]
#[repr(C)]
pub struct StageStats {
    /// Samples recorded.
    pub count: u64,
    /// Median.
    pub p50_ns: u64,
    /// 99th percentile.
    pub p99_ns: u64,
    /// 99.9th percentile.
    pub p999_ns: u64,
    /// Maximum.
    pub max_ns: u64,
}

impl From<&Summary> for StageStats {
    fn from(s: &Summary) -> Self {
        StageStats {
            count: s.count,
            p50_ns: s.p50_ns,
            p99_ns: s.p99_ns,
            p999_ns: s.p999_ns,
            max_ns: s.max_ns,
        }
    }
}

/// Stages a status carries (io: tick jitter, end-to-end, command transport; loop: sample
/// transport, compute).
pub const MAX_STAGES: usize = 4;

/// Health of one process, published at ~10 Hz on `…/status` (non-RT consumers).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("modalrt::Status_v4")]
#[repr(C)]
pub struct Status {
    /// [`LAYOUT_VERSION`].
    pub layout: u32,
    /// 1 = io, 2 = loop, 3 = logger, 4 = designer, 5 = the supervisor (`modalrt up`).
    pub source: u32,
    /// Bit 0 ([`Status::WATCHDOG`]): io's watchdog is active. Bit 1 ([`Status::LOCKSTEP`]):
    /// lockstep clock.
    pub flags: u32,
    /// Stages filled.
    pub n_stages: u32,
    /// Status message counter.
    pub seq: u64,
    /// CLOCK_MONOTONIC [ns].
    pub t_ns: u64,
    /// Cycles run (io: samples published; loop: commands published).
    pub cycles: u64,
    /// Deadline misses (io: commands late or absent).
    pub misses: u64,
    /// Last sample seq handled.
    pub last_seq: u64,
    /// Active parameter-set version.
    pub active_version: u64,
    /// Highest parameter-set version seen (accepted or not).
    pub last_seen_version: u64,
    /// Version of the last rejected set (0: none).
    pub rejected_version: u64,
    /// Samples missed by the reader (gaps in seq).
    pub gaps: u64,
    /// io: watchdog trips so far. Supervisor: process restarts so far.
    pub restarts: u64,
    /// Stage names, comma separated, UTF-8, zero padded.
    pub stage_names: [u8; 64],
    /// Stage percentiles.
    pub stages: [StageStats; MAX_STAGES],
    /// Last rejection reason (or event), UTF-8, zero padded.
    pub message: [u8; 160],
    /// io with a hardware link (the cRIO): its counters; all zero otherwise.
    pub link: LinkCounters,
}

/// The counters of io's hardware link (`docs/crio-protocol.md` § 5.3), as status carries them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("modalrt::LinkCounters_v2")]
#[repr(C)]
pub struct LinkCounters {
    /// Sessions opened (1 + reconnects).
    pub sessions: u64,
    /// Sample frames taken.
    pub accepted: u64,
    /// Sample frames never received (seq jumps within sessions).
    pub lost: u64,
    /// Samples the outages between sessions cost (seq skipped at each reconnect).
    pub outage: u64,
    /// Frames arriving after a newer one.
    pub stale: u64,
    /// Frames received twice.
    pub duplicate: u64,
    /// Frames refused for their bytes (size, magic, version, kind, CRC).
    pub malformed: u64,
    /// Of those, CRC mismatches.
    pub bad_crc: u64,
    /// Frames of another session.
    pub wrong_session: u64,
    /// Frames from another address than the box's.
    pub foreign: u64,
    /// Frames whose seq jumped further than the link can have lost (each a protocol error).
    pub jumped: u64,
    /// `FAULT`s the box reported.
    pub faults: u64,
    /// The last `FAULT`'s code (protocol § 3.5; 0: none).
    pub last_fault_code: u64,
    /// The io sample seq of the last `FAULT`.
    pub last_fault_seq: u64,
    /// Commands io sent in time for the box's tick that the box did not apply (late there).
    pub late_at_box: u64,
    /// Failed connection attempts in a row now (0 while a session is healthy).
    pub failed_attempts: u64,
}

impl LinkCounters {
    /// Number of counters.
    pub const FIELDS: usize = 16;

    /// The counters in declaration order.
    pub fn to_array(&self) -> [u64; Self::FIELDS] {
        [
            self.sessions,
            self.accepted,
            self.lost,
            self.outage,
            self.stale,
            self.duplicate,
            self.malformed,
            self.bad_crc,
            self.wrong_session,
            self.foreign,
            self.jumped,
            self.faults,
            self.last_fault_code,
            self.last_fault_seq,
            self.late_at_box,
            self.failed_attempts,
        ]
    }

    /// The counters from [`LinkCounters::to_array`]'s order.
    pub fn from_array(v: [u64; Self::FIELDS]) -> Self {
        let [
            sessions,
            accepted,
            lost,
            outage,
            stale,
            duplicate,
            malformed,
            bad_crc,
            wrong_session,
            foreign,
            jumped,
            faults,
            last_fault_code,
            last_fault_seq,
            late_at_box,
            failed_attempts,
        ] = v;
        LinkCounters {
            sessions,
            accepted,
            lost,
            outage,
            stale,
            duplicate,
            malformed,
            bad_crc,
            wrong_session,
            foreign,
            jumped,
            faults,
            last_fault_code,
            last_fault_seq,
            late_at_box,
            failed_attempts,
        }
    }
}

impl Status {
    /// Source id of io.
    pub const IO: u32 = 1;
    /// Source id of the loop.
    pub const LOOP: u32 = 2;
    /// Source id of the logger.
    pub const LOGGER: u32 = 3;
    /// Source id of the designer.
    pub const DESIGNER: u32 = 4;
    /// Source id of the supervisor (`modalrt up`).
    pub const SUPERVISOR: u32 = 5;
    /// Source id of the Zenoh bridge (`modalrt-bridge`).
    pub const BRIDGE: u32 = 6;
    /// Flag: watchdog active.
    pub const WATCHDOG: u32 = 1;
    /// Flag: lockstep.
    pub const LOCKSTEP: u32 = 2;
    /// Flag (supervisor): a process optional to the rig (the designer) was given up on after
    /// its restart limit; the message says which and why. The rig runs on.
    pub const GAVE_UP: u32 = 4;

    /// An empty status from `source`.
    pub fn new(source: u32) -> Self {
        Status {
            layout: LAYOUT_VERSION,
            source,
            flags: 0,
            n_stages: 0,
            seq: 0,
            t_ns: 0,
            cycles: 0,
            misses: 0,
            last_seq: 0,
            active_version: 0,
            last_seen_version: 0,
            rejected_version: 0,
            gaps: 0,
            restarts: 0,
            stage_names: [0; 64],
            stages: [StageStats::default(); MAX_STAGES],
            message: [0; 160],
            link: LinkCounters::default(),
        }
    }

    /// Sets the message text (cut at a character boundary to fit).
    pub fn set_message(&mut self, s: &str) {
        self.message = [0; 160];
        let mut n = 0;
        for ch in s.chars() {
            let l = ch.len_utf8();
            if n + l > 160 {
                break;
            }
            ch.encode_utf8(&mut self.message[n..n + l]);
            n += l;
        }
    }

    /// The message text.
    pub fn message(&self) -> String {
        let end = self.message.iter().position(|c| *c == 0).unwrap_or(160);
        String::from_utf8_lossy(&self.message[..end]).into_owned()
    }

    /// Sets the stage names.
    pub fn set_stage_names(&mut self, names: &[&str]) {
        let joined = names.join(",");
        let b = joined.as_bytes();
        let n = b.len().min(64);
        self.stage_names = [0; 64];
        self.stage_names[..n].copy_from_slice(&b[..n]);
        self.n_stages = names.len().min(MAX_STAGES) as u32;
    }

    /// The stage names.
    pub fn stage_names(&self) -> Vec<String> {
        let end = self.stage_names.iter().position(|c| *c == 0).unwrap_or(64);
        String::from_utf8_lossy(&self.stage_names[..end])
            .split(',')
            .filter(|s| !s.is_empty())
            .map(str::to_string)
            .collect()
    }
}

/// An excitation request for identification through the running loop, designer → loop on
/// `…/excite` (history 1). The loop adds the signals after its controllers (saturated with
/// them) for at most `lease_samples` samples after it received the request; sending the same
/// `id` again renews the lease, a new `id` replaces the running excitation, and
/// [`Excite::STOP`] ends it. A designer that disappears stops renewing: the excitation ends
/// by itself.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("modalrt::Excite_v1")]
#[repr(C)]
pub struct Excite {
    /// [`LAYOUT_VERSION`].
    pub layout: u32,
    /// [`Excite::STOP`], [`Excite::RANDOM`], [`Excite::SWEEP`] or [`Excite::MULTISINE`].
    pub kind: u32,
    /// Entries of `amplitude_v` in use (the rig's actuator count).
    pub n_actuators: u32,
    /// Reserved.
    pub reserved: u32,
    /// Request id (≠ 0).
    pub id: u64,
    /// Samples the loop goes on exciting after receiving this request (1 … one second).
    pub lease_samples: u64,
    /// Per actuator: RMS (random, multisine) or peak (sweep) [V]; 0 leaves it alone.
    pub amplitude_v: [f64; MAX_CHANNELS],
    /// Band (random) or sweep range [Hz].
    pub f_min_hz: f64,
    /// Band (random) or sweep range [Hz].
    pub f_max_hz: f64,
    /// Sweep length or multisine period [s].
    pub duration_s: f64,
    /// Seed (random); actuator a draws from `seed + a`, so the signals are uncorrelated.
    pub seed: u64,
}

impl Excite {
    /// End the running excitation.
    pub const STOP: u32 = 0;
    /// Band-limited random noise per actuator, mutually uncorrelated.
    pub const RANDOM: u32 = 1;
    /// A repeated logarithmic sweep on every actuator given.
    pub const SWEEP: u32 = 2;
    /// A Schroeder multisine of period `duration_s`, repeated, on every actuator given.
    pub const MULTISINE: u32 = 3;

    /// A request of `kind` with everything else zero.
    pub fn new(kind: u32, id: u64) -> Self {
        Excite {
            layout: LAYOUT_VERSION,
            kind,
            n_actuators: 0,
            reserved: 0,
            id,
            lease_samples: 0,
            amplitude_v: [0.0; MAX_CHANNELS],
            f_min_hz: 0.0,
            f_max_hz: 0.0,
            duration_s: 0.0,
            seed: 0,
        }
    }
}

/// How far the logger has read the sample stream, logger → io on `…/logged` (no history), sent
/// after every poll. In lockstep io holds the next sample while the logger is more than
/// [`LOCKSTEP_LAG`](crate::ipc::services::LOCKSTEP_LAG) samples behind, so a logger that the
/// host starves slows the simulation instead of losing samples; in real time io never waits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("modalrt::Logged_v1")]
#[repr(C)]
pub struct Logged {
    /// The newest sample seq the logger has taken, or [`Logged::NONE`] before its first one.
    pub taken: u64,
}

impl Logged {
    /// No sample taken yet (a logger that has just started, or restarted).
    pub const NONE: u64 = u64::MAX;
}
