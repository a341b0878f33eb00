//! Generalised symmetric eigenproblem K v = ω² M v via Cholesky of M and a symmetric eigen
//! solve; modes are mass-normalised (vᵀ M v = 1).

use nalgebra::{DMatrix, DVector};

/// Natural frequencies (rad/s, ascending) and mass-normalised mode shapes (columns).
#[derive(Debug, Clone)]
pub struct Modes {
    /// ω_i [rad/s], ascending.
    pub omega: Vec<f64>,
    /// Φ: one mass-normalised mode per column, over the free DOFs.
    pub shapes: DMatrix<f64>,
}

/// Why the eigen-solve failed.
#[derive(Debug, Clone, thiserror::Error)]
pub enum EigenError {
    /// The eigen-decomposition did not converge.
    #[error(transparent)]
    NotConverged(#[from] crate::linalg::NotConverged),
    /// M is not positive definite.
    #[error("mass matrix is not positive definite")]
    MassNotPositiveDefinite,
    /// K has a negative eigenvalue (the structure is unstable or the input is wrong).
    #[error("stiffness matrix has a negative eigenvalue {0}")]
    NegativeStiffness(f64),
}

/// Solves K v = λ M v and keeps the `count` lowest modes.
pub fn solve(k: &DMatrix<f64>, m: &DMatrix<f64>, count: usize) -> Result<Modes, EigenError> {
    let chol = m
        .clone()
        .cholesky()
        .ok_or(EigenError::MassNotPositiveDefinite)?;
    let l = chol.l();
    // A = L⁻¹ K L⁻ᵀ
    let linv_k = l
        .solve_lower_triangular(k)
        .ok_or(EigenError::MassNotPositiveDefinite)?;
    let a = l
        .solve_lower_triangular(&linv_k.transpose())
        .ok_or(EigenError::MassNotPositiveDefinite)?;
    let a = (&a + a.transpose()) * 0.5;
    let eig = crate::linalg::symmetric_eigen(a)?;
    let mut order: Vec<usize> = (0..eig.eigenvalues.len()).collect();
    order.sort_by(|&i, &j| eig.eigenvalues[i].total_cmp(&eig.eigenvalues[j]));
    let count = count.min(order.len());
    let lt = l.transpose();
    let mut omega = Vec::with_capacity(count);
    let mut shapes = DMatrix::zeros(k.nrows(), count);
    for (c, &i) in order.iter().take(count).enumerate() {
        let lam = eig.eigenvalues[i];
        if lam < -1e-9 * eig.eigenvalues.amax().max(1.0) {
            return Err(EigenError::NegativeStiffness(lam));
        }
        omega.push(lam.max(0.0).sqrt());
        let v: DVector<f64> = eig.eigenvectors.column(i).into_owned();
        let phi = lt
            .solve_upper_triangular(&v)
            .ok_or(EigenError::MassNotPositiveDefinite)?;
        // deterministic sign: positive deflection at the last node (the tip)
        let tip = phi[phi.len().saturating_sub(2)];
        let s = if tip < 0.0 { -1.0 } else { 1.0 };
        shapes.set_column(c, &(phi * s));
    }
    Ok(Modes { omega, shapes })
}
