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
