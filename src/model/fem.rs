//! Euler–Bernoulli beam FEM: Hermite cubic elements with consistent mass, clamped at x = 0.
//!
//! Degrees of freedom per node are (w, θ) = (deflection, slope). The clamped node's two DOFs
//! are removed, so free DOF `2 (n − 1) + 0` is the deflection of node `n` and `… + 1` its slope.

use super::mesh::Mesh;
use nalgebra::{DMatrix, Matrix4};

/// Global stiffness and mass matrices of the free DOFs.
#[derive(Debug, Clone)]
pub struct Assembled {
    /// Stiffness K.
    pub k: DMatrix<f64>,
    /// Consistent mass M (with lumped point masses added).
    pub m: DMatrix<f64>,
}

/// Element stiffness matrix for length `l` and bending stiffness `ei`.
pub fn element_stiffness(l: f64, ei: f64) -> Matrix4<f64> {
    let c = ei / l.powi(3);
    let l2 = l * l;
    Matrix4::new(
        12.0,
        6.0 * l,
        -12.0,
        6.0 * l,
        6.0 * l,
        4.0 * l2,
        -6.0 * l,
        2.0 * l2,
        -12.0,
        -6.0 * l,
        12.0,
        -6.0 * l,
        6.0 * l,
        2.0 * l2,
        -6.0 * l,
        4.0 * l2,
    ) * c
}

/// Element consistent mass matrix for length `l` and mass per length `rho_a`.
pub fn element_mass(l: f64, rho_a: f64) -> Matrix4<f64> {
    let c = rho_a * l / 420.0;
    let l2 = l * l;
    Matrix4::new(
        156.0,
        22.0 * l,
        54.0,
        -13.0 * l,
        22.0 * l,
        4.0 * l2,
        13.0 * l,
        -3.0 * l2,
        54.0,
        13.0 * l,
        156.0,
        -22.0 * l,
        -13.0 * l,
        -3.0 * l2,
        -22.0 * l,
        4.0 * l2,
    ) * c
}

/// Free-DOF index of the deflection of node `node` (node 0 is clamped and has none).
pub fn w_dof(node: usize) -> Option<usize> {
    node.checked_sub(1).map(|n| 2 * n)
}

/// Free-DOF index of the slope of node `node`.
pub fn theta_dof(node: usize) -> Option<usize> {
    node.checked_sub(1).map(|n| 2 * n + 1)
}

/// Assembles K and M; `point_masses` are (node, kg) pairs added to the deflection DOFs.
pub fn assemble(mesh: &Mesh, point_masses: &[(usize, f64)]) -> Assembled {
    let n = 2 * (mesh.nodes.len() - 1);
    let mut k = DMatrix::zeros(n, n);
    let mut m = DMatrix::zeros(n, n);
    for (e, el) in mesh.elements.iter().enumerate() {
        let ke = element_stiffness(el.length, el.ei);
        let me = element_mass(el.length, el.rho_a);
        // local DOF a maps to global dof of node e (a < 2) or node e+1 (a >= 2)
        let map = |a: usize| -> Option<usize> {
            let node = e + a / 2;
            if a.is_multiple_of(2) {
                w_dof(node)
            } else {
                theta_dof(node)
            }
        };
        for a in 0..4 {
            let Some(ga) = map(a) else { continue };
            for b in 0..4 {
                let Some(gb) = map(b) else { continue };
                k[(ga, gb)] += ke[(a, b)];
                m[(ga, gb)] += me[(a, b)];
            }
        }
    }
    for &(node, mass) in point_masses {
        if let Some(d) = w_dof(node) {
            m[(d, d)] += mass;
        }
    }
    Assembled { k, m }
}
