//! Modal state-space model of the rig and its exact transfer matrix G(jω).
//!
//! Each kept mode i obeys η̈ᵢ + 2ζᵢωᵢ η̇ᵢ + ωᵢ² ηᵢ = bᵢᵀ u, and every output is
//! y = C_pos η + C_acc η̈ (piezo sensors are displacement-type, the accelerometer reads η̈), so
//!
//! G(s) = Σᵢ (c_pos,i + c_acc,i s²) bᵢᵀ / (s² + 2ζᵢωᵢ s + ωᵢ²).

use super::config::{BeamConfig, ConfigError};
use super::eigen::{self, EigenError};
use super::fem;
use super::mesh::Mesh;
use super::piezo;
use nalgebra::DMatrix;
use num_complex::Complex64;
use serde::{Deserialize, Serialize};

/// A named, unit-carrying I/O channel.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Channel {
    /// Name, e.g. `act1`, `sensor3`, `acc`.
    pub name: String,
    /// Unit, e.g. `V`, `m/s^2`.
    pub unit: String,
}

impl Channel {
    /// A channel with the given name and unit.
    pub fn new(name: impl Into<String>, unit: impl Into<String>) -> Self {
        Channel {
            name: name.into(),
            unit: unit.into(),
        }
    }
}

/// Why a modal model could not be built.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// Bad configuration.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// Eigen-solve failure.
    #[error("eigen-solve failed: {0}")]
    Eigen(#[from] EigenError),
    /// Inconsistent dimensions or values.
    #[error("invalid model: {0}")]
    Invalid(String),
}

/// The modal model: what the simulator, the exact FRD and the designer tests use.
#[derive(Debug, Clone)]
pub struct ModalModel {
    /// Natural frequencies ωᵢ [rad/s], ascending.
    pub omega: Vec<f64>,
    /// Damping ratios ζᵢ.
    pub zeta: Vec<f64>,
    /// Modal input matrix, n_modes × n_in (row i is bᵢᵀ).
    pub b: DMatrix<f64>,
    /// Displacement-type output matrix, n_out × n_modes.
    pub c_pos: DMatrix<f64>,
    /// Acceleration-type output matrix, n_out × n_modes.
    pub c_acc: DMatrix<f64>,
    /// Input channels (actuators, then stack).
    pub inputs: Vec<Channel>,
    /// Output channels (sensors, then accelerometer).
    pub outputs: Vec<Channel>,
}

impl ModalModel {
    /// FEM → eigen-solve → modal projection for a rig.
    pub fn from_config(cfg: &BeamConfig) -> Result<Self, ModelError> {
        cfg.validate()?;
        let mesh = Mesh::build(cfg);
        let masses = [(
            mesh.node_at(cfg.accelerometer.position),
            cfg.accelerometer.mass,
        )];
        let asm = fem::assemble(&mesh, &masses);
        let modes = eigen::solve(&asm.k, &asm.m, cfg.modes.count)?;
        let io = piezo::io_matrices(cfg, &mesh);
        let n = modes.omega.len();
        let zeta = (0..n).map(|i| cfg.damping_of(i)).collect();
        let np = cfg.patches.len();
        let mut inputs: Vec<Channel> = (1..=np)
            .map(|i| Channel::new(format!("act{i}"), "V"))
            .collect();
        inputs.push(Channel::new("stack", "V"));
        let mut outputs: Vec<Channel> = (1..=np)
            .map(|i| Channel::new(format!("sensor{i}"), "V"))
            .collect();
        outputs.push(Channel::new("acc", cfg.accelerometer.unit.clone()));
        Self::new(
            modes.omega,
            zeta,
            modes.shapes.transpose() * &io.f,
            &io.c_pos * &modes.shapes,
            &io.c_acc * &modes.shapes,
            inputs,
            outputs,
        )
    }

    /// Assembles a model from modal data, checking dimensions and values.
    pub fn new(
        omega: Vec<f64>,
        zeta: Vec<f64>,
        b: DMatrix<f64>,
        c_pos: DMatrix<f64>,
        c_acc: DMatrix<f64>,
        inputs: Vec<Channel>,
        outputs: Vec<Channel>,
    ) -> Result<Self, ModelError> {
        let n = omega.len();
        let bad = |m: String| Err(ModelError::Invalid(m));
        if zeta.len() != n || b.nrows() != n || c_pos.ncols() != n || c_acc.ncols() != n {
            return bad(format!(
                "mode counts disagree: ω {n}, ζ {}, B {}, C_pos {}, C_acc {}",
                zeta.len(),
                b.nrows(),
                c_pos.ncols(),
                c_acc.ncols()
            ));
        }
        if b.ncols() != inputs.len()
            || c_pos.nrows() != outputs.len()
            || c_acc.nrows() != outputs.len()
        {
            return bad("channel counts disagree with B or C".into());
        }
        if omega.iter().any(|w| !(w.is_finite() && *w > 0.0))
            || zeta
                .iter()
                .any(|z| !(z.is_finite() && *z >= 0.0 && *z < 1.0))
            || b.iter()
                .chain(c_pos.iter())
                .chain(c_acc.iter())
                .any(|v| !v.is_finite())
        {
            return bad("non-finite or out-of-range modal data".into());
        }
        Ok(ModalModel {
            omega,
            zeta,
            b,
            c_pos,
            c_acc,
            inputs,
            outputs,
        })
    }

    /// Number of modes kept.
    pub fn n_modes(&self) -> usize {
        self.omega.len()
    }

    /// Number of inputs.
    pub fn n_inputs(&self) -> usize {
        self.inputs.len()
    }

    /// Number of outputs.
    pub fn n_outputs(&self) -> usize {
        self.outputs.len()
    }

    /// Natural frequencies in Hz.
    pub fn frequencies_hz(&self) -> Vec<f64> {
        self.omega
            .iter()
            .map(|w| w / (2.0 * std::f64::consts::PI))
            .collect()
    }

    /// Exact G(j 2π f) of the modal model, n_out × n_in.
    pub fn transfer(&self, f_hz: f64) -> DMatrix<Complex64> {
        let s = Complex64::new(0.0, 2.0 * std::f64::consts::PI * f_hz);
        let mut g =
            DMatrix::from_element(self.n_outputs(), self.n_inputs(), Complex64::new(0.0, 0.0));
        for i in 0..self.n_modes() {
            let (w, z) = (self.omega[i], self.zeta[i]);
            let den = s * s + 2.0 * z * w * s + w * w;
            let h = Complex64::new(1.0, 0.0) / den;
            for o in 0..self.n_outputs() {
                let c = (self.c_pos[(o, i)] + self.c_acc[(o, i)] * s * s) * h;
                if c == Complex64::new(0.0, 0.0) {
                    continue;
                }
                for u in 0..self.n_inputs() {
                    g[(o, u)] += c * self.b[(i, u)];
                }
            }
        }
        g
    }

    /// Static gain G(0) (the accelerometer's is zero).
    pub fn dc_gain(&self) -> DMatrix<f64> {
        self.transfer(0.0).map(|c| c.re)
    }
}
