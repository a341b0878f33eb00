//! Deterministic, seeded multi-start Nelder–Mead (derivative-free; fine for the non-smooth
//! entrywise 1-norm cost of the thesis's mode-shape search).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Uniform};

/// Settings of the search.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NelderMead {
    /// Independent starts, drawn uniformly in the box.
    pub starts: usize,
    /// Seed of the starting points.
    pub seed: u64,
    /// Initial simplex edge.
    pub step: f64,
    /// Iteration cap per start.
    pub max_iter: usize,
    /// Stop when the simplex's cost spread falls below this (absolute).
    pub ftol: f64,
}

impl Default for NelderMead {
    fn default() -> Self {
        NelderMead {
            starts: 24,
            seed: 1,
            step: 0.4,
            max_iter: 4000,
            ftol: 1e-15,
        }
    }
}

/// Minimises `f` over ℝⁿ starting from points in `[lo, hi]ⁿ`; returns (x*, f(x*)).
pub fn minimise(
    f: &dyn Fn(&[f64]) -> f64,
    n: usize,
    lo: f64,
    hi: f64,
    nm: &NelderMead,
) -> (Vec<f64>, f64) {
    if n == 0 {
        return (Vec::new(), f(&[]));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(nm.seed);
    let dist = Uniform::new(lo, hi).expect("lo < hi");
    let mut best = (vec![0.0; n], f64::INFINITY);
    for _ in 0..nm.starts.max(1) {
        let x0: Vec<f64> = (0..n).map(|_| dist.sample(&mut rng)).collect();
        let (x, fx) = local(f, &x0, nm);
        // a restart from the optimum escapes a collapsed simplex
        let (x, fx2) = local(
            f,
            &x,
            &NelderMead {
                step: nm.step * 0.1,
                ..*nm
            },
        );
        let fx = fx.min(fx2);
        if fx < best.1 {
            best = (x, fx);
        }
    }
    best
}

fn local(f: &dyn Fn(&[f64]) -> f64, x0: &[f64], nm: &NelderMead) -> (Vec<f64>, f64) {
    let n = x0.len();
    let mut simplex: Vec<Vec<f64>> = vec![x0.to_vec()];
    for i in 0..n {
        let mut x = x0.to_vec();
        x[i] += nm.step;
        simplex.push(x);
    }
    let mut fv: Vec<f64> = simplex.iter().map(|x| f(x)).collect();
    for _ in 0..nm.max_iter {
        let mut order: Vec<usize> = (0..=n).collect();
        order.sort_by(|&a, &b| fv[a].total_cmp(&fv[b]));
        simplex = order.iter().map(|&i| simplex[i].clone()).collect();
        fv = order.iter().map(|&i| fv[i]).collect();
        if (fv[n] - fv[0]).abs() <= nm.ftol.max(1e-14 * fv[0].abs()) {
            break;
        }
        let centroid: Vec<f64> = (0..n)
            .map(|d| simplex[..n].iter().map(|x| x[d]).sum::<f64>() / n as f64)
            .collect();
        let along = |t: f64| -> Vec<f64> {
            (0..n)
                .map(|d| centroid[d] + t * (simplex[n][d] - centroid[d]))
                .collect()
        };
        let xr = along(-1.0);
        let fr = f(&xr);
        if fr < fv[0] {
            let xe = along(-2.0);
            let fe = f(&xe);
            if fe < fr {
                simplex[n] = xe;
                fv[n] = fe;
            } else {
                simplex[n] = xr;
                fv[n] = fr;
            }
        } else if fr < fv[n - 1] {
            simplex[n] = xr;
            fv[n] = fr;
        } else {
            let (xc, fc) = if fr < fv[n] {
                let x = along(-0.5);
                let v = f(&x);
                (x, v)
            } else {
                let x = along(0.5);
                let v = f(&x);
                (x, v)
            };
            if fc < fv[n].min(fr) {
                simplex[n] = xc;
                fv[n] = fc;
            } else {
                for i in 1..=n {
                    for d in 0..n {
                        simplex[i][d] = simplex[0][d] + 0.5 * (simplex[i][d] - simplex[0][d]);
                    }
                    fv[i] = f(&simplex[i]);
                }
            }
        }
    }
    let i = (0..=n)
        .min_by(|&a, &b| fv[a].total_cmp(&fv[b]))
        .unwrap_or(0);
    (simplex[i].clone(), fv[i])
}
