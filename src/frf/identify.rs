//! The thesis identification procedure on the simulator: a logarithmic swept sine on each
//! input in turn (all others at zero), every output recorded, column-wise H1.
//!
//! Each run repeats one period = sweep + quiet tail; H1 uses one rectangular segment per
//! period (no detrend). A record that starts and ends at rest makes this leakage-free, so the
//! estimate converges to the simulator's exact discrete-time FRD as the noise averages out.

use super::Frd;
use super::estimate::{self, EstimateError, Signal, SingleInputRun, WelchOptions, Window};
use super::excite::LogSweep;
use crate::model::modal::ModalModel;
use crate::model::sim::Simulator;

/// How to identify.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SweepPlan {
    /// The swept sine applied to each input.
    pub sweep: LogSweep,
    /// Silence after each sweep so the response rings down [s].
    pub tail_s: f64,
    /// Periods per input (H1 averages; coherence needs ≥ 2 to mean anything).
    pub repeats: usize,
    /// Frequency band kept in the FRD [Hz].
    pub band: (f64, f64),
}

impl Default for SweepPlan {
    fn default() -> Self {
        SweepPlan {
            sweep: LogSweep {
                f_start: 1.0,
                f_stop: 1000.0,
                duration_s: 20.0,
                amplitude: 1.0,
                fade_s: 0.5,
            },
            tail_s: 2.0,
            repeats: 2,
            band: (1.0, 1000.0),
        }
    }
}

impl SweepPlan {
    /// Samples per period at `fs`.
    pub fn period_samples(&self, fs: f64) -> usize {
        ((self.sweep.duration_s + self.tail_s) * fs).round() as usize
    }

    /// Total samples simulated for `n_inputs` inputs.
    pub fn total_samples(&self, fs: f64, n_inputs: usize) -> u64 {
        (self.period_samples(fs) * self.repeats * n_inputs) as u64
    }
}

/// An identified FRD and what went on while measuring it.
#[derive(Debug, Clone, PartialEq)]
pub struct Identified {
    /// The H1 estimate with coherence.
    pub frd: Frd,
    /// Output samples clipped at the ADC range (non-zero means the amplitude was too high).
    pub clipped_samples: u64,
}

/// Identifies the columns `inputs` (0-based model inputs) of the simulator's FRD.
/// `progress` is called with the number of samples simulated so far.
pub fn identify(
    sim: &mut Simulator,
    model: &ModalModel,
    inputs: &[usize],
    plan: &SweepPlan,
    progress: &mut dyn FnMut(u64),
) -> Result<Identified, EstimateError> {
    plan.sweep.validate().map_err(EstimateError::Options)?;
    if plan.repeats == 0 || plan.tail_s.is_nan() || plan.tail_s < 0.0 {
        return Err(EstimateError::Options(
            "repeats must be ≥ 1 and tail ≥ 0".into(),
        ));
    }
    if let Some(&j) = inputs.iter().find(|&&j| j >= sim.n_inputs()) {
        return Err(EstimateError::Options(format!(
            "input {} does not exist",
            j + 1
        )));
    }
    let fs = sim.rate_hz();
    let period = plan.period_samples(fs);
    let mut excitation = plan.sweep.generate(fs);
    excitation.resize(period, 0.0);
    let n = period * plan.repeats;
    let (nu, ny) = (sim.n_inputs(), sim.n_outputs());
    let mut records: Vec<Vec<Vec<f64>>> = Vec::with_capacity(inputs.len());
    let mut u = vec![0.0; nu];
    let mut y = vec![0.0; ny];
    let base_seed = sim.seed();
    let mut done = 0u64;
    let mut clipped_samples = 0;
    for (r, &j) in inputs.iter().enumerate() {
        sim.reset();
        sim.reseed(base_seed.wrapping_add(r as u64));
        let mut outs: Vec<Vec<f64>> = (0..ny).map(|_| Vec::with_capacity(n)).collect();
        for k in 0..n {
            u[j] = excitation[k % period];
            sim.step(&u, &mut y);
            for (o, v) in outs.iter_mut().zip(&y) {
                o.push(*v);
            }
            if k % 65536 == 65535 {
                progress(done + k as u64 + 1);
            }
        }
        u[j] = 0.0;
        clipped_samples += sim.clipped();
        done += n as u64;
        progress(done);
        records.push(outs);
    }
    sim.reseed(base_seed);
    let input_signal: Vec<f64> = (0..n).map(|k| excitation[k % period]).collect();
    let runs: Vec<SingleInputRun<'_>> = inputs
        .iter()
        .zip(&records)
        .map(|(&j, outs)| SingleInputRun {
            input: Signal {
                channel: &model.inputs[j],
                data: &input_signal,
            },
            outputs: outs
                .iter()
                .zip(&model.outputs)
                .map(|(d, c)| Signal {
                    channel: c,
                    data: d,
                })
                .collect(),
        })
        .collect();
    let opts = WelchOptions {
        nperseg: period,
        overlap: 0.0,
        window: Window::Rectangular,
        detrend: false,
    };
    let frd = estimate::h1_per_input(fs, &runs, &opts, plan.band)?;
    Ok(Identified {
        frd,
        clipped_samples,
    })
}
