//! Identification through a closed loop: the plant G from the excitation r that the loop adds
//! after its controllers, not from the actuator signal u.
//!
//! With a controller K running, u = K y + r and y = G u + v (v: sensor noise). The open-loop
//! H1 from u, S_yu S_uu⁻¹, is biased: u carries K v, correlated with the noise in y. The
//! excitation is uncorrelated with v, so with T_y = S_yr S_rr⁻¹ and T_u = S_ur S_rr⁻¹ (the
//! H1 estimates from r to y and to u), G = T_y T_u⁻¹ = S_yr S_ur⁻¹ is unbiased (the indirect,
//! or "joint input–output", method). It needs as many independent references as actuators:
//! one run per actuator, each exciting that actuator (stacked column by column), or one run
//! with every actuator excited by mutually uncorrelated signals.
//!
//! Coherence of entry (i, j): that of output i with reference j (the run, or the signal,
//! exciting actuator j), the main path of that entry.

use super::estimate::{self, EstimateError, Signal, SingleInputRun, WelchOptions};
use super::{Channel, Frd};
use nalgebra::DMatrix;
use num_complex::Complex64;

/// One run through the loop: the reference the loop added, what reached every actuator, and
/// every output.
#[derive(Debug, Clone)]
pub struct ReferenceRun<'a> {
    /// The excitation r (as the loop added it).
    pub reference: Signal<'a>,
    /// Every actuator's signal u (controllers + excitation), same channels in every run.
    pub actuators: Vec<Signal<'a>>,
    /// Every output y, same channels in every run.
    pub outputs: Vec<Signal<'a>>,
}

/// G = S_yr S_ur⁻¹ from one run per actuator (run j excites actuator j), over `band` [Hz].
pub fn from_runs(
    fs: f64,
    runs: &[ReferenceRun<'_>],
    opts: &WelchOptions,
    band: (f64, f64),
) -> Result<Frd, EstimateError> {
    let first = runs
        .first()
        .ok_or_else(|| EstimateError::Runs("no runs".into()))?;
    let (ny, nu) = (first.outputs.len(), first.actuators.len());
    if runs.len() != nu {
        return Err(EstimateError::Runs(format!(
            "{} reference runs for {nu} actuators: closed-loop identification needs one per actuator",
            runs.len()
        )));
    }
    let single: Vec<SingleInputRun<'_>> = runs
        .iter()
        .map(|r| SingleInputRun {
            input: r.reference,
            outputs: r.outputs.iter().chain(&r.actuators).copied().collect(),
        })
        .collect();
    let t = estimate::h1_per_input(fs, &single, opts, band)?;
    solve(&t, ny, &first.actuators)
}

/// G = S_yr S_ur⁻¹ from one run in which every actuator j was excited by its own reference
/// `references[j]`, the references mutually uncorrelated.
pub fn from_simultaneous(
    fs: f64,
    references: &[Signal<'_>],
    actuators: &[Signal<'_>],
    outputs: &[Signal<'_>],
    opts: &WelchOptions,
    band: (f64, f64),
) -> Result<Frd, EstimateError> {
    from_pieces(fs, references, actuators, outputs, opts, band, &[])
}

/// [`from_simultaneous`] over a record with `breaks` (holes, or runs end to end, each
/// exciting some of the actuators: a reference is zero outside its runs); Welch segments
/// never span a break.
pub fn from_pieces(
    fs: f64,
    references: &[Signal<'_>],
    actuators: &[Signal<'_>],
    outputs: &[Signal<'_>],
    opts: &WelchOptions,
    band: (f64, f64),
    breaks: &[usize],
) -> Result<Frd, EstimateError> {
    if references.len() != actuators.len() {
        return Err(EstimateError::Runs(format!(
            "{} references for {} actuators",
            references.len(),
            actuators.len()
        )));
    }
    let both: Vec<Signal<'_>> = outputs.iter().chain(actuators).copied().collect();
    let t = estimate::h1_pieces(fs, references, &both, opts, band, breaks)?;
    solve(&t, outputs.len(), actuators)
}

/// Per bin: T (outputs then actuators, from the references) → G = T_y T_u⁻¹.
fn solve(t: &Frd, ny: usize, actuators: &[Signal<'_>]) -> Result<Frd, EstimateError> {
    let nu = actuators.len();
    let mut data = Vec::with_capacity(t.len() * ny * nu);
    let mut coh = Vec::with_capacity(t.len() * ny * nu);
    for (k, f) in t.freqs_hz().iter().enumerate() {
        let m = t.at(k);
        let ty = m.rows(0, ny).into_owned();
        let tu: DMatrix<Complex64> = m.rows(ny, nu).into_owned();
        let inv = tu
            .try_inverse()
            .filter(|i| i.iter().all(|c| c.re.is_finite() && c.im.is_finite()))
            .ok_or(EstimateError::NoExcitation { freq_hz: *f })?;
        let g = ty * inv;
        for i in 0..ny {
            for j in 0..nu {
                data.push(g[(i, j)]);
                coh.push(t.coherence(k, i, j).unwrap_or(0.0));
            }
        }
    }
    let outputs: Vec<Channel> = t.outputs()[..ny].to_vec();
    let inputs: Vec<Channel> = actuators.iter().map(|s| s.channel.clone()).collect();
    Frd::new(t.freqs_hz().to_vec(), outputs, inputs, data)
        .and_then(|f| f.with_coherence(coh))
        .map_err(|e| EstimateError::Options(e.to_string()))
}

/// `g` with the column of input `j` (a disturbance, such as the stack) taken from a record
/// that input drove alone: `t` is the H1 from it to every output of `g`, then to every other
/// input of `g` in order (what the loop's controllers made of it). From y = G_yu u + G_yw w,
/// G_yw = T_y − G_yu T_u (open loop: T_u = 0, G_yw = T_y); the coherence of the new entries
/// is t's. Bins of `g` where `t` has no bin at the same frequency keep their column. Such a
/// record gives the disturbance column the signal-to-noise ratio of the disturbance alone: in
/// the excited record it is a weak input beside the excitation.
pub fn with_disturbance_column(g: &Frd, j: usize, t: &Frd) -> Result<Frd, EstimateError> {
    let (ny, nu) = (g.ny(), g.nu());
    if j >= nu || t.nu() != 1 || t.ny() != ny + nu - 1 {
        return Err(EstimateError::Runs(format!(
            "a disturbance record of {} × {} does not fit column {j} of a {ny} × {nu} FRD",
            t.ny(),
            t.nu()
        )));
    }
    let mut data = Vec::with_capacity(g.len() * ny * nu);
    let mut coh = Vec::with_capacity(g.len() * ny * nu);
    for (k, &f) in g.freqs_hz().iter().enumerate() {
        let q = t.nearest(f);
        let same = (t.freqs_hz()[q] - f).abs() <= 1e-9 * f.max(1.0);
        for i in 0..ny {
            for c in 0..nu {
                let (v, h) = if c == j && same {
                    let feedback: Complex64 = (0..nu)
                        .filter(|&o| o != j)
                        .enumerate()
                        .map(|(n, o)| g.get(k, i, o) * t.get(q, ny + n, 0))
                        .sum();
                    (t.get(q, i, 0) - feedback, t.coherence(q, i, 0))
                } else {
                    (g.get(k, i, c), g.coherence(k, i, c))
                };
                data.push(v);
                coh.push(h.unwrap_or(0.0));
            }
        }
    }
    let frd = Frd::new(
        g.freqs_hz().to_vec(),
        g.outputs().to_vec(),
        g.inputs().to_vec(),
        data,
    );
    frd.and_then(|f| f.with_coherence(coh))
        .map_err(|e| EstimateError::Options(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::config::DEFAULT_BEAM_TOML;
    use crate::model::{BeamConfig, ModalModel};

    #[test]
    fn the_disturbance_column_is_recovered_exactly_through_a_feedback_loop() {
        let beam = BeamConfig::from_toml_str(DEFAULT_BEAM_TOML, "beam").unwrap();
        let model = ModalModel::from_config(&beam).unwrap();
        let exact = Frd::from_model(&model, vec![50.0, 149.0, 150.0, 300.0]).unwrap();
        let (ny, nu) = (exact.ny(), exact.nu());
        let w = nu - 1; // the stack
        // the excited estimate's stack column is wrong; the record exists on 3 of the 4 bins
        let bad = Frd::from_fn(
            exact.freqs_hz().to_vec(),
            exact.outputs().to_vec(),
            exact.inputs().to_vec(),
            |f| {
                let mut m = exact.at(exact.nearest(f));
                m.column_mut(w).fill(Complex64::new(7.0, -3.0));
                m
            },
        )
        .unwrap();
        // a loop u = K y on the actuators: T_y = (I − G_yu K)⁻¹ G_yw, T_u = K T_y
        let kk = DMatrix::from_fn(nu - 1, ny, |a, s| {
            Complex64::new(0.3 * (a as f64 - s as f64), 0.1)
        });
        let freqs = vec![50.0, 149.0, 150.0];
        let mut data = Vec::new();
        for f in &freqs {
            let m = exact.at(exact.nearest(*f));
            let gyu = m.columns(0, nu - 1).into_owned();
            let gyw = m.column(w).into_owned();
            let ty = (DMatrix::identity(ny, ny) - &gyu * &kk)
                .lu()
                .solve(&gyw)
                .unwrap();
            let tu = &kk * &ty;
            data.extend(ty.iter().chain(tu.iter()).copied());
        }
        let rows: Vec<Channel> = (0..ny + nu - 1)
            .map(|i| Channel::new(format!("o{i}"), ""))
            .collect();
        let t = Frd::new(freqs, rows, vec![Channel::new("stack", "V")], data).unwrap();
        let fixed = with_disturbance_column(&bad, w, &t).unwrap();
        for k in 0..3 {
            for i in 0..ny {
                let (a, b) = (fixed.get(k, i, w), exact.get(k, i, w));
                assert!(
                    (a - b).norm() <= 1e-9 * b.norm(),
                    "bin {k} output {i}: {a} vs {b}"
                );
                assert_eq!(fixed.get(k, i, 0), exact.get(k, i, 0), "other columns kept");
            }
        }
        assert_eq!(
            fixed.get(3, 0, w),
            Complex64::new(7.0, -3.0),
            "a bin the record lacks"
        );
        assert!(with_disturbance_column(&bad, nu, &t).is_err());
    }
}
