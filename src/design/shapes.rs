//! Mode-shape directions from the FRD at a resonance (thesis ch. 3.4, step 1).
//!
//! The input shape b_k is the real unit vector whose complement 𝒩(b_k) the plant barely
//! responds to at ω_k: G(jω_k)·𝒩(b_k) ≈ 0. The output shape c_k is the same for Gᵀ.

use super::nullspace::complement;
use super::optim::{self, NelderMead};
use crate::linalg::{NotConverged, symmetric_eigen};
use nalgebra::{DMatrix, DVector};
use num_complex::Complex64;
use serde::{Deserialize, Serialize};

/// How the shapes are found.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ShapeMethod {
    /// Closed form: the top eigenvector of Re(Gᴴ G), the real unit b maximising ‖G b‖ (and so
    /// minimising ‖G 𝒩(b)‖_F). Invariant to a pure delay e^{−jωτ}, since Gᴴ G is.
    Svd,
    /// The thesis's formulation: sphere coordinates (eq. 3.10) and the entrywise 1-norm
    /// Σ|m_kl| of G·𝒩(b) (eq. 3.12), minimised by a seeded multi-start Nelder–Mead.
    Thesis {
        /// Seed of the starting points.
        seed: u64,
    },
}

/// Unit vector with its largest-magnitude entry positive (a deterministic sign).
fn normalise_sign(mut v: DVector<f64>) -> DVector<f64> {
    let n = v.norm();
    if n > 0.0 {
        v /= n;
    }
    let i = v.iamax();
    if v[i] < 0.0 {
        v = -v;
    }
    v
}

/// The unit vector of eq. 3.10 from angles φ₁…φ_{n−1}.
pub fn sphere(phi: &[f64]) -> DVector<f64> {
    let n = phi.len() + 1;
    let mut v = DVector::zeros(n);
    // last entry cos φ₁; entry n−1−m = (Π_{i<m} sin φ_i) cos φ_m …; first entry Π sin φ_i
    let mut prod = 1.0;
    for m in 0..n - 1 {
        v[n - 1 - m] = prod * phi[m].cos();
        prod *= phi[m].sin();
    }
    v[0] = prod;
    v
}

/// The thesis cost J(b) = Σ_{k,l} |(G 𝒩(b))_{kl}|.
pub fn thesis_cost(g: &DMatrix<Complex64>, b: &DVector<f64>) -> f64 {
    let n = complement(b);
    let mut j = 0.0;
    for r in 0..g.nrows() {
        for c in 0..n.ncols() {
            let mut m = Complex64::new(0.0, 0.0);
            for k in 0..g.ncols() {
                m += g[(r, k)] * n[(k, c)];
            }
            j += m.norm();
        }
    }
    j
}

/// Input shape b_k (unit, real, length n_u) of `g` = G(jω_k).
pub fn input_shape(
    g: &DMatrix<Complex64>,
    method: ShapeMethod,
) -> Result<DVector<f64>, NotConverged> {
    let nu = g.ncols();
    if nu == 1 {
        return Ok(DVector::from_element(1, 1.0));
    }
    match method {
        ShapeMethod::Svd => {
            let h = (g.adjoint() * g).map(|c| c.re);
            let h = (&h + h.transpose()) * 0.5;
            let e = symmetric_eigen(h)?;
            let i = e.eigenvalues.imax();
            Ok(normalise_sign(e.eigenvectors.column(i).into_owned()))
        }
        ShapeMethod::Thesis { seed } => {
            let nm = NelderMead {
                seed,
                ..Default::default()
            };
            let cost = |phi: &[f64]| thesis_cost(g, &sphere(phi));
            let pi = std::f64::consts::PI;
            let (phi, _) = optim::minimise(&cost, nu - 1, -pi, pi, &nm);
            Ok(normalise_sign(sphere(&phi)))
        }
    }
}

/// Output shape c_k (unit, real, length n_y): the input shape of Gᵀ. For the thesis method this
/// is the intended cost Σ|rows 2…n of T_out·G| (the MATLAB `norm(M(2:end),2)` indexed the
/// matrix linearly, a bug).
pub fn output_shape(
    g: &DMatrix<Complex64>,
    method: ShapeMethod,
) -> Result<DVector<f64>, NotConverged> {
    input_shape(&g.transpose(), method)
}
