//! Null spaces by SVD with a rank tolerance, and the Householder complement of one vector.

use nalgebra::{DMatrix, DVector};

/// Why a null space could not be formed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NullSpaceError {
    /// The SVD did not converge.
    #[error(transparent)]
    NotConverged(#[from] crate::linalg::NotConverged),
    /// As many (or more) shapes as channels: nothing is left to act through.
    #[error("cannot isolate {modes} modes with {channels} channels: at most {} can be isolated (n − 1)", channels.saturating_sub(1))]
    TooManyModes {
        /// Modes asked to isolate.
        modes: usize,
        /// Channels available.
        channels: usize,
    },
    /// The shapes span the whole space.
    #[error("the mode shapes to isolate span all {0} channels; no null space is left")]
    Empty(usize),
}

/// Orthonormal basis (columns) of the vectors orthogonal to every row in `rows` (each of
/// length `n`). Singular values ≤ `rtol · σ_max` count as zero.
pub fn null_space(
    rows: &[DVector<f64>],
    n: usize,
    rtol: f64,
) -> Result<DMatrix<f64>, NullSpaceError> {
    if rows.is_empty() {
        return Ok(DMatrix::identity(n, n));
    }
    if rows.len() >= n {
        return Err(NullSpaceError::TooManyModes {
            modes: rows.len(),
            channels: n,
        });
    }
    // pad to a square matrix so that the SVD returns the full right basis
    let mut b = DMatrix::zeros(n, n);
    for (i, r) in rows.iter().enumerate() {
        b.set_row(i, &r.transpose());
    }
    let svd = crate::linalg::svd(b, false, true)?;
    let vt = svd.v_t.expect("requested V");
    let smax = svd.singular_values.max();
    let cols: Vec<DVector<f64>> = (0..n)
        .filter(|&i| svd.singular_values[i] <= rtol * smax)
        .map(|i| vt.row(i).transpose())
        .collect();
    if cols.is_empty() {
        return Err(NullSpaceError::Empty(n));
    }
    Ok(DMatrix::from_columns(&cols))
}

/// Orthonormal basis (n × (n−1)) of the complement of unit vector `b`, from the Householder
/// reflection that maps `b` to ∓e₁: deterministic and smooth in `b` (the thesis's 𝒩(b)).
pub fn complement(b: &DVector<f64>) -> DMatrix<f64> {
    let n = b.len();
    let norm = b.norm();
    let mut v = b.clone();
    let s = if b[0] >= 0.0 { 1.0 } else { -1.0 };
    v[0] += s * norm;
    let vv = v.dot(&v);
    let h = if vv > 0.0 {
        DMatrix::identity(n, n) - (&v * v.transpose()) * (2.0 / vv)
    } else {
        DMatrix::identity(n, n)
    };
    h.columns(1, n - 1).into_owned()
}
