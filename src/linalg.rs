//! Bounded decompositions: nalgebra's `svd()`, `symmetric_eigen()` and `complex_eigenvalues()`
//! iterate until convergence with no limit, and on matrices scaled near the ends of the f64
//! range (1e-160, 1e300) they never converge. Every iterative solver of modalrt goes through
//! these, which stop after [`MAX_ITER`] iterations with a [`NotConverged`] naming the solver.

use nalgebra::{DMatrix, DVector, Dyn, SVD, SymmetricEigen};
use num_complex::Complex64;

/// Iterations any decomposition may take (the matrices here are at most 64 × 64; converging
/// ones need tens).
pub const MAX_ITER: usize = 10_000;

/// A decomposition did not converge.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error(
    "{0} did not converge in {MAX_ITER} iterations (values out of the usable range, near 1e±150?)"
)]
pub struct NotConverged(pub &'static str);

/// Full or partial SVD of a real or complex matrix.
pub fn svd<T>(m: DMatrix<T>, u: bool, v: bool) -> Result<SVD<T, Dyn, Dyn>, NotConverged>
where
    T: nalgebra::ComplexField<RealField = f64>,
{
    finite(&m, "SVD")?;
    m.try_svd(u, v, f64::EPSILON, MAX_ITER)
        .ok_or(NotConverged("SVD"))
}

/// The largest singular value.
pub fn sigma_max<T>(m: DMatrix<T>) -> Result<f64, NotConverged>
where
    T: nalgebra::ComplexField<RealField = f64>,
{
    Ok(svd(m, false, false)?.singular_values.max())
}

/// Eigen-decomposition of a real symmetric matrix.
pub fn symmetric_eigen(m: DMatrix<f64>) -> Result<SymmetricEigen<f64, Dyn>, NotConverged> {
    finite(&m, "symmetric eigen-decomposition")?;
    m.try_symmetric_eigen(f64::EPSILON, MAX_ITER)
        .ok_or(NotConverged("symmetric eigen-decomposition"))
}

/// The eigenvalues of a real square matrix (by its Schur form).
pub fn complex_eigenvalues(m: DMatrix<f64>) -> Result<DVector<Complex64>, NotConverged> {
    finite(&m, "eigenvalue search")?;
    let s = m
        .try_schur(f64::EPSILON, MAX_ITER)
        .ok_or(NotConverged("eigenvalue search"))?;
    Ok(s.complex_eigenvalues())
}

/// NaN or ±Inf never enters a decomposition (nalgebra panics or loops on them).
fn finite<T>(m: &DMatrix<T>, what: &'static str) -> Result<(), NotConverged>
where
    T: nalgebra::ComplexField<RealField = f64>,
{
    if m.iter().all(|x| x.clone().is_finite()) {
        Ok(())
    } else {
        Err(NotConverged(what))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn results_match_and_extremes_end_with_an_error_not_a_hang() {
        let m = DMatrix::from_row_slice(2, 2, &[3.0, 0.0, 0.0, -4.0]);
        assert!((sigma_max(m.clone()).unwrap() - 4.0).abs() < 1e-12);
        let e = complex_eigenvalues(m).unwrap();
        assert!(e.iter().any(|c| (c.re + 4.0).abs() < 1e-12));
        let bad = DMatrix::from_row_slice(2, 2, &[f64::NAN, 0.0, 0.0, 1.0]);
        assert_eq!(sigma_max(bad.clone()), Err(NotConverged("SVD")));
        assert!(symmetric_eigen(bad.clone()).is_err() && complex_eigenvalues(bad).is_err());
        // nalgebra's own svd() never returns on this one
        let tiny = DMatrix::from_fn(3, 3, |i, j| 1e-160 * (1.0 + (i * 3 + j) as f64).sin());
        let _ = sigma_max(tiny); // returns, converged or not
    }
}
