//! The parameter set: the contract between the designer (which writes it) and the 10 kHz loop
//! (which validates it and swaps it in at a cycle boundary).
//!
//! The loop law per modal channel i is y_i = T_y,iᵀ y, u_i = biquad_i(y_i), U = Σ T_u,i u_i:
//! **the biquad is the feedback law itself** (u = K y, no sign added by the loop). For PPF on a
//! blended plant whose static gain the designer made positive, that biquad is the Tustin image of
//! +g ω_f² / (s² + 2ζ_f ω_f s + ω_f²) = −C(s) of the thesis's eq. 4.1.

use super::biquad::Biquad;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Current layout version of the parameter-set file.
pub const PARAMS_FORMAT: u32 = 1;

/// One modal channel: blend vectors and its SISO filter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModalChannel {
    /// Human name, e.g. `"mode3"`.
    pub name: String,
    /// Target resonance [Hz] (informational).
    pub target_hz: f64,
    /// Input blend vector T_u (unit norm, one entry per actuator).
    pub tu: Vec<f64>,
    /// Output blend vector T_y (unit norm, one entry per sensor).
    pub ty: Vec<f64>,
    /// Biquad numerator b₀, b₁, b₂ of the feedback law u_i = K(z) y_i.
    pub b: [f64; 3],
    /// Biquad denominator 1, a₁, a₂.
    pub a: [f64; 3],
}

impl ModalChannel {
    /// The channel's filter as a [`Biquad`] with zero state.
    pub fn biquad(&self) -> Biquad {
        Biquad::new(self.b, self.a)
    }
}

/// Everything the loop needs, plus the designer's report for the record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParamSet {
    /// File layout version ([`PARAMS_FORMAT`]).
    pub format: u32,
    /// Parameter-set version: must increase from one set to the next.
    pub version: u64,
    /// Loop rate the filters were discretised for [Hz].
    pub rate_hz: f64,
    /// Number of actuators the blend vectors address.
    pub n_actuators: usize,
    /// Number of sensors the blend vectors read.
    pub n_sensors: usize,
    /// Actuator names (in blend-vector order).
    #[serde(default)]
    pub actuators: Vec<String>,
    /// Sensor names (in blend-vector order).
    #[serde(default)]
    pub sensors: Vec<String>,
    /// Per-actuator output saturation [V] applied after summing the channels.
    pub actuator_limit_v: f64,
    /// The modal channels run in parallel; their actuator outputs add up.
    #[serde(default, rename = "channel")]
    pub channels: Vec<ModalChannel>,
    /// The designer's report (informational; the loop ignores it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub report: Option<toml::Table>,
}

/// Limits a parameter set is checked against (from the loop's configuration).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParamLimits {
    /// Largest accepted |static gain| of a channel's filter.
    pub max_abs_dc_gain: f64,
    /// Largest accepted per-actuator saturation [V].
    pub max_actuator_limit_v: f64,
    /// Tolerance on ‖T‖₂ = 1.
    pub unit_norm_tol: f64,
    /// Largest number of modal channels.
    pub max_channels: usize,
}

/// Largest parameter-set version (2⁵³: exact in every JSON reader).
pub const MAX_VERSION: u64 = 1 << 53;

impl ParamLimits {
    /// Every limit finite and positive (a NaN tolerance would switch its check off).
    pub fn validate(&self) -> Result<(), String> {
        let ok = |v: f64| v.is_finite() && v > 0.0;
        if !(ok(self.max_abs_dc_gain) && ok(self.max_actuator_limit_v) && ok(self.unit_norm_tol)) {
            return Err(format!(
                "limits must be finite and > 0: max_abs_dc_gain {}, max_actuator_limit_v {}, unit_norm_tol {}",
                crate::num::Num(self.max_abs_dc_gain),
                crate::num::Num(self.max_actuator_limit_v),
                crate::num::Num(self.unit_norm_tol)
            ));
        }
        if self.unit_norm_tol >= 0.5 || self.max_actuator_limit_v > 1000.0 {
            return Err("unit_norm_tol must be < 0.5 and max_actuator_limit_v ≤ 1000 V".into());
        }
        if !(1..=crate::control::kernel::MAX_MODAL).contains(&self.max_channels) {
            return Err(format!(
                "max_channels {} must be 1 … {}",
                self.max_channels,
                crate::control::kernel::MAX_MODAL
            ));
        }
        Ok(())
    }
}

impl ParamLimits {
    /// The widest limits there are: only the checks that no setting relaxes remain.
    pub fn widest() -> Self {
        ParamLimits {
            max_abs_dc_gain: f64::MAX,
            max_actuator_limit_v: 1000.0,
            unit_norm_tol: 0.499,
            max_channels: crate::control::kernel::MAX_MODAL,
        }
    }

    /// The `[loop.limits]` settings under which `set` fails, with the value that fails each
    /// (its TOML key, the limit, what the set needs), for a message that names the way out.
    pub fn exceeded_by(&self, set: &ParamSet) -> Vec<(&'static str, String, String)> {
        let ok = |l: &ParamLimits| {
            set.validate(set.n_actuators, set.n_sensors, set.rate_hz, l, None)
                .is_ok()
        };
        let wide = ParamLimits::widest();
        let mut out = Vec::new();
        let mut one = |key: &'static str, mine: String, l: ParamLimits| {
            if !ok(&l) {
                out.push((key, mine, String::new()));
            }
        };
        one(
            "max_abs_dc_gain",
            self.max_abs_dc_gain.to_string(),
            ParamLimits {
                max_abs_dc_gain: self.max_abs_dc_gain,
                ..wide
            },
        );
        one(
            "max_actuator_limit_v",
            self.max_actuator_limit_v.to_string(),
            ParamLimits {
                max_actuator_limit_v: self.max_actuator_limit_v,
                ..wide
            },
        );
        one(
            "unit_norm_tol",
            self.unit_norm_tol.to_string(),
            ParamLimits {
                unit_norm_tol: self.unit_norm_tol,
                ..wide
            },
        );
        one(
            "max_channels",
            self.max_channels.to_string(),
            ParamLimits {
                max_channels: self.max_channels,
                ..wide
            },
        );
        for (key, _, need) in &mut out {
            *need = match *key {
                "max_abs_dc_gain" => set
                    .channels
                    .iter()
                    .map(|c| c.biquad().dc_gain().abs())
                    .fold(0.0, f64::max)
                    .to_string(),
                "max_actuator_limit_v" => set.actuator_limit_v.to_string(),
                "max_channels" => set.channels.len().to_string(),
                _ => "more".into(),
            };
        }
        out
    }
}

impl Default for ParamLimits {
    fn default() -> Self {
        ParamLimits {
            max_abs_dc_gain: 1.0e3,
            max_actuator_limit_v: 10.0,
            unit_norm_tol: 1e-6,
            max_channels: 8,
        }
    }
}

/// Why a parameter set is refused. The loop keeps its last good set and publishes this.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamError {
    /// File not readable.
    #[error("cannot read {path}: {message}")]
    Io {
        /// Path.
        path: String,
        /// Reason.
        message: String,
    },
    /// Not valid TOML for a parameter set.
    #[error("{path}: {message}")]
    Parse {
        /// Path.
        path: String,
        /// Parser message with line and column.
        message: String,
    },
    /// Unknown layout.
    #[error("parameter-set format {0} is not supported (expected {PARAMS_FORMAT})")]
    Format(u32),
    /// A number is NaN or infinite.
    #[error("{0} is not finite")]
    NonFinite(String),
    /// Dimensions do not match the rig or each other.
    #[error("dimension mismatch: {0}")]
    Dimensions(String),
    /// A blend vector is not unit norm.
    #[error("channel '{channel}': ‖{which}‖ = {norm} is not 1")]
    NotUnitNorm {
        /// Channel name.
        channel: String,
        /// `tu` or `ty`.
        which: &'static str,
        /// The norm found.
        norm: f64,
    },
    /// A filter has a pole on or outside the unit circle.
    #[error("channel '{0}': biquad poles are not strictly inside the unit circle")]
    UnstableFilter(String),
    /// A filter's denominator is not normalised.
    #[error("channel '{0}': a₀ must be 1")]
    NotNormalised(String),
    /// A gain or limit exceeds the configured bound.
    #[error("{0}")]
    Limit(String),
    /// The version does not increase.
    #[error("version {got} is not newer than the active version {active}")]
    Version {
        /// Offered version.
        got: u64,
        /// Active version.
        active: u64,
    },
}

impl ParamSet {
    /// Parses TOML text; `origin` names it in errors. Does not validate against a rig.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ParamError> {
        let p: ParamSet = toml::from_str(text).map_err(|e| ParamError::Parse {
            path: origin.to_string(),
            message: crate::model::config::toml_error(&e, text),
        })?;
        if p.format != PARAMS_FORMAT {
            return Err(ParamError::Format(p.format));
        }
        Ok(p)
    }

    /// Reads a parameter-set file.
    pub fn load(path: &Path) -> Result<Self, ParamError> {
        let max = crate::model::config::MAX_TOML_BYTES;
        let text = crate::model::config::read_text(path, max).map_err(|e| ParamError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Serialises to TOML (an error for a value TOML cannot hold, e.g. a non-finite number in
    /// a set that was never validated: never an empty file).
    pub fn to_toml(&self) -> Result<String, toml::ser::Error> {
        toml::to_string(self)
    }

    /// Full check against the rig's channel counts, the loop rate and the limits. `active` is
    /// the version currently running, if any (the new one must be newer).
    pub fn validate(
        &self,
        n_actuators: usize,
        n_sensors: usize,
        rate_hz: f64,
        limits: &ParamLimits,
        active: Option<u64>,
    ) -> Result<(), ParamError> {
        if self.format != PARAMS_FORMAT {
            return Err(ParamError::Format(self.format));
        }
        limits.validate().map_err(ParamError::Limit)?;
        if !(1..=MAX_VERSION).contains(&self.version) {
            return Err(ParamError::Limit(format!(
                "version {} must be 1 … {MAX_VERSION}",
                self.version
            )));
        }
        if let Some(active) = active
            && self.version <= active
        {
            return Err(ParamError::Version {
                got: self.version,
                active,
            });
        }
        if !self.rate_hz.is_finite() {
            return Err(ParamError::NonFinite("rate_hz".into()));
        }
        if (self.rate_hz - rate_hz).abs() > 1e-9 * rate_hz {
            return Err(ParamError::Dimensions(format!(
                "designed for {} Hz, the loop runs at {rate_hz} Hz",
                self.rate_hz
            )));
        }
        if self.n_actuators != n_actuators || self.n_sensors != n_sensors {
            return Err(ParamError::Dimensions(format!(
                "set is {} actuators × {} sensors, the rig has {n_actuators} × {n_sensors}",
                self.n_actuators, self.n_sensors
            )));
        }
        if !self.actuator_limit_v.is_finite() {
            return Err(ParamError::NonFinite("actuator_limit_v".into()));
        }
        if !(self.actuator_limit_v > 0.0 && self.actuator_limit_v <= limits.max_actuator_limit_v) {
            return Err(ParamError::Limit(format!(
                "actuator_limit_v {} must be in (0, {}]",
                crate::num::Num(self.actuator_limit_v),
                limits.max_actuator_limit_v
            )));
        }
        if self.channels.len() > limits.max_channels {
            return Err(ParamError::Limit(format!(
                "{} modal channels, at most {} allowed",
                self.channels.len(),
                limits.max_channels
            )));
        }
        for c in &self.channels {
            let name = &c.name;
            for (which, v) in [("tu", &c.tu), ("ty", &c.ty)] {
                if v.iter().any(|x| !x.is_finite()) {
                    return Err(ParamError::NonFinite(format!("channel '{name}' {which}")));
                }
            }
            if c.b.iter().chain(&c.a).any(|x| !x.is_finite()) {
                return Err(ParamError::NonFinite(format!("channel '{name}' biquad")));
            }
            if c.tu.len() != n_actuators || c.ty.len() != n_sensors {
                return Err(ParamError::Dimensions(format!(
                    "channel '{name}': tu has {} entries, ty {}; the rig has {n_actuators} actuators, {n_sensors} sensors",
                    c.tu.len(),
                    c.ty.len()
                )));
            }
            for (which, v) in [("tu", &c.tu), ("ty", &c.ty)] {
                let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
                if (norm - 1.0).abs() > limits.unit_norm_tol {
                    return Err(ParamError::NotUnitNorm {
                        channel: name.clone(),
                        which,
                        norm,
                    });
                }
            }
            if (c.a[0] - 1.0).abs() > 1e-12 {
                return Err(ParamError::NotNormalised(name.clone()));
            }
            let bq = c.biquad();
            if !bq.is_stable() {
                return Err(ParamError::UnstableFilter(name.clone()));
            }
            let g = bq.dc_gain();
            if !(g.is_finite() && g.abs() <= limits.max_abs_dc_gain) {
                return Err(ParamError::Limit(format!(
                    "channel '{name}': |static gain| {g} exceeds {}",
                    limits.max_abs_dc_gain
                )));
            }
        }
        Ok(())
    }
}
