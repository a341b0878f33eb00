//! Rig description read from TOML (`configs/beam.toml` is the thesis rig).

use serde::{Deserialize, Serialize};
use std::path::Path;

/// The bare aluminium beam (SI units).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BeamSection {
    /// Free length from the clamp to the tip [m].
    pub length: f64,
    /// Width [m].
    pub width: f64,
    /// Thickness [m].
    pub thickness: f64,
    /// Young's modulus [Pa].
    pub youngs_modulus: f64,
    /// Density [kg/m³].
    pub density: f64,
}

/// Finite-element mesh settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MeshConfig {
    /// Target number of elements; nodes are also placed on every patch edge, the stack and the
    /// accelerometer, so the actual count can be slightly higher.
    pub elements: usize,
}

/// Which modes to keep and how they are damped.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModesConfig {
    /// Number of modes kept in the modal model (≥ 1; the default rig keeps 10 so that modes
    /// above the four isolable ones exist and spillover is real).
    pub count: usize,
    /// Modal damping ratio per mode, first mode first.
    #[serde(default)]
    pub damping: Vec<f64>,
    /// Damping ratio of every mode beyond the `damping` list.
    pub default_damping: f64,
}

/// Piezo material and electronics shared by every patch (actuator and sensor of a pair are
/// identical layers on opposite faces).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PiezoConfig {
    /// Piezoelectric charge constant d31 [m/V] (negative for PZT).
    pub d31: f64,
    /// Young's modulus of the piezo layer [Pa].
    pub youngs_modulus: f64,
    /// Density of the piezo layer [kg/m³].
    pub density: f64,
    /// Thickness of one piezo layer [m].
    pub thickness: f64,
    /// Width of the piezo layer [m].
    pub width: f64,
    /// Voltage amplifier gain: patch volts per DAC volt.
    pub amplifier_gain: f64,
    /// Charge amplifier gain of the sensor patches: output volts per coulomb.
    pub sensor_gain: f64,
}

/// One collocated patch pair: actuator on one face, sensor on the other.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PatchConfig {
    /// Distance of the patch's root-side edge from the clamp [m].
    pub start: f64,
    /// Patch length along the beam [m].
    pub length: f64,
}

/// Piezo stack near the root, modelled as a transverse force.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StackConfig {
    /// Distance from the clamp where the stack pushes [m].
    pub position: f64,
    /// Force per drive volt [N/V] (stack and its amplifier).
    pub gain: f64,
}

/// Accelerometer (tip performance sensor).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AccelerometerConfig {
    /// Distance from the clamp [m].
    pub position: f64,
    /// Point mass added to the beam [kg].
    pub mass: f64,
    /// Output per unit acceleration [unit / (m/s²)].
    pub sensitivity: f64,
    /// Unit of the output, e.g. `"m/s^2"` when the sensitivity is 1.
    #[serde(default = "default_acc_unit")]
    pub unit: String,
}

fn default_acc_unit() -> String {
    "m/s^2".to_string()
}

/// Everything that defines the rig's physics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BeamConfig {
    /// The bare beam.
    pub beam: BeamSection,
    /// FEM mesh.
    pub mesh: MeshConfig,
    /// Modes kept and their damping.
    pub modes: ModesConfig,
    /// Piezo material and electronics.
    pub piezo: PiezoConfig,
    /// Collocated patch pairs, root first.
    #[serde(rename = "patch", default)]
    pub patches: Vec<PatchConfig>,
    /// Disturbance stack.
    pub stack: StackConfig,
    /// Tip accelerometer.
    pub accelerometer: AccelerometerConfig,
    /// Discrete-time simulator settings.
    #[serde(default)]
    pub sim: super::sim::SimConfig,
}

/// Why a rig configuration could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// File path.
        path: String,
        /// Underlying error.
        source: std::io::Error,
    },
    /// The file is not valid TOML for a rig.
    #[error("{path}: {message}")]
    Parse {
        /// File path.
        path: String,
        /// Parser message (with line and column).
        message: String,
    },
    /// A value is physically meaningless.
    #[error("invalid rig configuration: {0}")]
    Invalid(String),
    /// A value of a file is physically meaningless.
    #[error("{path}: {message}")]
    InvalidIn {
        /// File path.
        path: String,
        /// What is wrong.
        message: String,
    },
}

impl ConfigError {
    /// The error, naming file `origin` when it does not yet.
    pub fn in_file(self, origin: &str) -> ConfigError {
        match self {
            ConfigError::Invalid(message) => ConfigError::InvalidIn {
                path: origin.to_string(),
                message,
            },
            e => e,
        }
    }
}

/// The thesis rig, compiled in so that `modalrt` runs without any file.
pub const DEFAULT_BEAM_TOML: &str = include_str!("../../configs/beam.toml");

/// Largest TOML file read (rig, beam, parameter set, designer state) [bytes].
pub const MAX_TOML_BYTES: u64 = 1 << 20;
/// Most beam elements (a finer mesh changes no listed frequency by 1e-4 and takes minutes).
pub const MAX_ELEMENTS: usize = 1000;

/// A text file of at most `max` bytes (checked before reading; a device that never ends, such
/// as /dev/zero, is cut off at `max` + 1 bytes and refused).
pub fn read_text(path: &Path, max: u64) -> std::io::Result<String> {
    use std::io::Read;
    let f = std::fs::File::open(path)?;
    let mut buf = Vec::new();
    f.take(max + 1).read_to_end(&mut buf)?;
    if buf.len() as u64 > max {
        return Err(std::io::Error::other(format!("more than {max} bytes")));
    }
    String::from_utf8(buf).map_err(|_| std::io::Error::other("not UTF-8 text"))
}

/// A TOML error as one line, `line N: key: reason` (not the parser's caret block).
pub fn toml_error(e: &toml::de::Error, text: &str) -> String {
    let msg = e.message().trim().replace('\n', " ");
    let Some(sp) = e.span() else {
        return msg;
    };
    let at = sp.start.min(text.len());
    let start = text[..at].rfind('\n').map_or(0, |i| i + 1);
    let end = text[at..].find('\n').map_or(text.len(), |i| at + i);
    let line = text[..at].matches('\n').count() + 1;
    match text[start..end].split_once('=') {
        Some((key, _)) if !key.trim().is_empty() && !key.contains('[') => {
            format!("line {line}: {}: {msg}", key.trim())
        }
        _ => format!("line {line}: {msg}"),
    }
}

impl BeamConfig {
    /// The built-in thesis rig (`configs/beam.toml`).
    pub fn thesis_rig() -> Self {
        Self::from_toml_str(DEFAULT_BEAM_TOML, "configs/beam.toml")
            .expect("built-in configs/beam.toml is valid")
    }

    /// Parses and validates a rig from TOML text; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let cfg: BeamConfig = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: origin.to_string(),
            message: toml_error(&e, text),
        })?;
        cfg.validate().map_err(|e| e.in_file(origin))?;
        Ok(cfg)
    }

    /// Reads a rig file, or the built-in rig when `path` is `None`.
    pub fn load(path: Option<&Path>) -> Result<Self, ConfigError> {
        match path {
            None => Ok(Self::thesis_rig()),
            Some(p) => {
                let text = read_text(p, MAX_TOML_BYTES).map_err(|source| ConfigError::Io {
                    path: p.display().to_string(),
                    source,
                })?;
                Self::from_toml_str(&text, &p.display().to_string())
            }
        }
    }

    /// The same beam with every patch removed and no tip mass (for analytic checks).
    pub fn uniform(&self) -> Self {
        let mut c = self.clone();
        c.patches.clear();
        c.accelerometer.mass = 0.0;
        c
    }

    /// Damping ratio of mode `i` (0-based).
    pub fn damping_of(&self, i: usize) -> f64 {
        self.modes
            .damping
            .get(i)
            .copied()
            .unwrap_or(self.modes.default_damping)
    }

    /// Checks every value for physical sense.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
        let b = &self.beam;
        for (name, v) in [
            ("beam.length", b.length),
            ("beam.width", b.width),
            ("beam.thickness", b.thickness),
            ("beam.youngs_modulus", b.youngs_modulus),
            ("beam.density", b.density),
            ("piezo.youngs_modulus", self.piezo.youngs_modulus),
            ("piezo.density", self.piezo.density),
            ("piezo.thickness", self.piezo.thickness),
            ("piezo.width", self.piezo.width),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(format!(
                    "{name} must be a positive finite number, got {}",
                    crate::num::Num(v)
                ));
            }
        }
        for (name, v) in [
            ("piezo.d31", self.piezo.d31),
            ("piezo.amplifier_gain", self.piezo.amplifier_gain),
            ("piezo.sensor_gain", self.piezo.sensor_gain),
            ("stack.gain", self.stack.gain),
            ("accelerometer.sensitivity", self.accelerometer.sensitivity),
        ] {
            if !v.is_finite() {
                return bad(format!("{name} must be finite, got {}", crate::num::Num(v)));
            }
        }
        if !(2..=MAX_ELEMENTS).contains(&self.mesh.elements) {
            return bad(format!(
                "mesh.elements = {} must be 2 … {MAX_ELEMENTS}",
                self.mesh.elements
            ));
        }
        if self.modes.count == 0 {
            return bad("modes.count must be at least 1".into());
        }
        for (i, z) in self
            .modes
            .damping
            .iter()
            .chain(std::iter::once(&self.modes.default_damping))
            .enumerate()
        {
            if !(z.is_finite() && *z >= 0.0 && *z < 1.0) {
                return bad(format!(
                    "damping ratio #{} = {} must be in [0, 1) (underdamped modes)",
                    i + 1,
                    crate::num::Num(*z)
                ));
            }
        }
        for (i, p) in self.patches.iter().enumerate() {
            if !(p.start.is_finite() && p.length.is_finite() && p.start >= 0.0 && p.length > 0.0) {
                return bad(format!("patch {} has a bad start or length", i + 1));
            }
            if p.start + p.length > b.length + 1e-12 {
                return bad(format!("patch {} runs past the tip", i + 1));
            }
        }
        let mut sorted: Vec<&PatchConfig> = self.patches.iter().collect();
        sorted.sort_by(|a, b| a.start.total_cmp(&b.start));
        for w in sorted.windows(2) {
            if w[0].start + w[0].length > w[1].start + 1e-12 {
                return bad("patches overlap".into());
            }
        }
        for (name, x) in [
            ("stack.position", self.stack.position),
            ("accelerometer.position", self.accelerometer.position),
        ] {
            if !(x.is_finite() && x > 0.0 && x <= b.length + 1e-12) {
                return bad(format!("{name} = {x} must lie on the beam (0, length]"));
            }
        }
        if !(self.accelerometer.mass.is_finite() && self.accelerometer.mass >= 0.0) {
            return bad("accelerometer.mass must be ≥ 0".into());
        }
        self.sim.validate().map_err(ConfigError::Invalid)
    }
}
