//! Piezo transducers and the other I/O of the rig, as FEM load and output vectors.
//!
//! - Actuator patch: a bending-moment pair at the patch ends, M = g_amp · E_p · d31 · w_p · z̄ · V
//!   with z̄ = (t_b + t_p)/2 the lever arm of the layer (uniform-strain model).
//! - Sensor patch: charge q = E_p · d31 · w_p · z̄ · (θ_end − θ_start), i.e. proportional to the
//!   slope difference across the patch, times the charge amplifier gain. The sensor of a pair is
//!   wired so that the collocated static gain is positive; the sensor row is therefore the
//!   actuator column transposed times `sensor_gain / amplifier_gain` (collocation).
//! - Stack: a transverse force at `stack.position`.
//! - Accelerometer: the deflection DOF at `accelerometer.position`, read as acceleration.

use super::config::BeamConfig;
use super::fem::{theta_dof, w_dof};
use super::mesh::Mesh;
use nalgebra::DMatrix;

/// Piezo electromechanical coupling E_p · d31 · w_p · z̄ [N m / V] = [C / rad].
pub fn coupling(cfg: &BeamConfig) -> f64 {
    let p = &cfg.piezo;
    p.youngs_modulus * p.d31 * p.width * 0.5 * (cfg.beam.thickness + p.thickness)
}

/// Physical input and output matrices over the free DOFs.
#[derive(Debug, Clone)]
pub struct IoMatrices {
    /// Load per input volt, n_dof × n_in (actuators, then stack).
    pub f: DMatrix<f64>,
    /// Displacement-type output rows, n_out × n_dof (sensors; zero row for the accelerometer).
    pub c_pos: DMatrix<f64>,
    /// Acceleration-type output rows, n_out × n_dof (accelerometer; zero for the sensors).
    pub c_acc: DMatrix<f64>,
}

/// Builds the input and output matrices: inputs act1…actN, stack; outputs sensor1…sensorN, acc.
pub fn io_matrices(cfg: &BeamConfig, mesh: &Mesh) -> IoMatrices {
    let ndof = 2 * (mesh.nodes.len() - 1);
    let np = cfg.patches.len();
    let mut f = DMatrix::zeros(ndof, np + 1);
    let mut c_pos = DMatrix::zeros(np + 1, ndof);
    let mut c_acc = DMatrix::zeros(np + 1, ndof);
    let kc = coupling(cfg);
    let ka = cfg.piezo.amplifier_gain * kc;
    let ks = cfg.piezo.sensor_gain * kc;
    for (p, patch) in cfg.patches.iter().enumerate() {
        let a = mesh.node_at(patch.start);
        let b = mesh.node_at(patch.start + patch.length);
        if let Some(d) = theta_dof(b) {
            f[(d, p)] += ka;
            c_pos[(p, d)] += ks;
        }
        if let Some(d) = theta_dof(a) {
            f[(d, p)] -= ka;
            c_pos[(p, d)] -= ks;
        }
    }
    if let Some(d) = w_dof(mesh.node_at(cfg.stack.position)) {
        f[(d, np)] = cfg.stack.gain;
    }
    if let Some(d) = w_dof(mesh.node_at(cfg.accelerometer.position)) {
        c_acc[(np, d)] = cfg.accelerometer.sensitivity;
    }
    IoMatrices { f, c_pos, c_acc }
}
