//! Blend vectors from the FRD (thesis ch. 3.4, step 2): θ* and an SVD inside the null spaces.
//!
//! With F(θ) = Re G(jω_i) cos θ + Im G(jω_i) sin θ (Definition 2), the best unit T_u ∈ span N_u,
//! T_y ∈ span N_y satisfy |T_yᵀ G T_u| = max_θ σ_max(N_yᵀ F(θ) N_u) (eq. 3.19–3.21).

use crate::linalg::{NotConverged, sigma_max, svd};
use nalgebra::{DMatrix, DVector};
use num_complex::Complex64;

/// The blend vectors of one modal channel.
#[derive(Debug, Clone, PartialEq)]
pub struct Blend {
    /// Input blend vector T_u = N_u v₁ (unit).
    pub tu: DVector<f64>,
    /// Output blend vector T_y = N_y u₁ (unit).
    pub ty: DVector<f64>,
    /// θ* in [0, π).
    pub theta: f64,
    /// σ_max(N_yᵀ F(θ*) N_u) = |T_yᵀ G(jω_i) T_u|.
    pub sigma: f64,
}

fn f_theta(g: &DMatrix<Complex64>, theta: f64) -> DMatrix<f64> {
    let (s, c) = theta.sin_cos();
    g.map(|z| z.re * c + z.im * s)
}

fn sigma_at(
    g: &DMatrix<Complex64>,
    nu: &DMatrix<f64>,
    ny: &DMatrix<f64>,
    theta: f64,
) -> Result<f64, NotConverged> {
    sigma_max(ny.transpose() * f_theta(g, theta) * nu)
}

/// θ* by a 720-point grid over [0, π) and golden-section refinement, then the SVD.
pub fn blend(
    g: &DMatrix<Complex64>,
    nu: &DMatrix<f64>,
    ny: &DMatrix<f64>,
) -> Result<Blend, NotConverged> {
    let pi = std::f64::consts::PI;
    let n = 720;
    let h = pi / n as f64;
    let (mut best, mut best_s) = (0.0, f64::NEG_INFINITY);
    for k in 0..n {
        let t = k as f64 * h;
        let s = sigma_at(g, nu, ny, t)?;
        if s > best_s {
            best = t;
            best_s = s;
        }
    }
    // golden section on [best − h, best + h]
    let (mut a, mut b) = (best - h, best + h);
    let r = 0.5 * (5f64.sqrt() - 1.0);
    let mut x1 = b - r * (b - a);
    let mut x2 = a + r * (b - a);
    let (mut f1, mut f2) = (sigma_at(g, nu, ny, x1)?, sigma_at(g, nu, ny, x2)?);
    for _ in 0..80 {
        if f1 > f2 {
            b = x2;
            x2 = x1;
            f2 = f1;
            x1 = b - r * (b - a);
            f1 = sigma_at(g, nu, ny, x1)?;
        } else {
            a = x1;
            x1 = x2;
            f1 = f2;
            x2 = a + r * (b - a);
            f2 = sigma_at(g, nu, ny, x2)?;
        }
    }
    let theta = (0.5 * (a + b)).rem_euclid(pi);
    let m = ny.transpose() * f_theta(g, theta) * nu;
    let svd = svd(m, true, true)?;
    let i = svd.singular_values.imax();
    let u1 = svd.u.as_ref().expect("U").column(i).into_owned();
    let v1 = svd.v_t.as_ref().expect("Vᵀ").row(i).transpose();
    let tu = nu * v1;
    let ty = ny * u1;
    Ok(Blend {
        tu: &tu / tu.norm(),
        ty: &ty / ty.norm(),
        theta,
        sigma: svd.singular_values[i],
    })
}

/// The blended SISO channel T_yᵀ G T_u at one frequency.
pub fn blended(g: &DMatrix<Complex64>, tu: &DVector<f64>, ty: &DVector<f64>) -> Complex64 {
    let mut acc = Complex64::new(0.0, 0.0);
    for i in 0..g.nrows() {
        for j in 0..g.ncols() {
            acc += ty[i] * g[(i, j)] * tu[j];
        }
    }
    acc
}
