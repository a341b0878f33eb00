//! Data-based modal design (thesis ch. 3.4 and 4): from a measured MIMO FRD alone, blend vectors
//! T_u, T_y per target mode and a PPF filter for each, with a closed-loop prediction, packed
//! into a [`ParamSet`] for the loop.
//!
//! Pipeline per target i: resonances ω_k (given or detected) → input/output shapes b_k, c_k at
//! the grid point nearest ω_k ([`shapes`]) → null spaces N_u = 𝒩([b_kᵀ]), N_y = 𝒩([c_kᵀ]) of the
//! modes to isolate ([`nullspace`]) → θ* and SVD ([`blend`]) → sign so that the blended static
//! gain is positive → PPF ([`ppf`]) → static stability test → prediction ([`predict`]).

pub mod blend;
pub mod margins;
pub mod nullspace;
pub mod optim;
#[cfg(feature = "runtime")]
pub mod plot;
pub mod ppf;
mod ppf_spec;
pub use ppf_spec::parse_ppf;
pub mod predict;
pub mod shapes;
pub mod whatif;

use crate::control::params::{ModalChannel, PARAMS_FORMAT, ParamSet};
use crate::frf::peaks::{PeakOptions, find_peaks};
use crate::frf::{Frd, FrdError};
use crate::linalg::NotConverged;
use blend::{Blend, blended};
use nalgebra::{DMatrix, DVector};
use nullspace::NullSpaceError;
use num_complex::Complex64;
use ppf::{Ppf, PpfError, labview_order};
use predict::{LoopPlant, ModalLoop, PeakChange, Prediction};
use serde::Serialize;
use shapes::ShapeMethod;

/// How the PPF gain is given.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Gain {
    /// g itself (modal actuator V per modal sensor V).
    Absolute(f64),
    /// The static loop gain κ = g · G_m(0) on the blended FRD.
    Kappa(f64),
}

/// How each target's PPF is chosen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PpfSpec {
    /// [`Ppf::tune`] with static loop gain κ (default κ = [`DEFAULT_KAPPA`]).
    Auto {
        /// Static loop gain.
        kappa: f64,
    },
    /// Given parameters; `wf_hz = None` puts ω_f on the target resonance (as the thesis did).
    Manual {
        /// Gain.
        gain: Gain,
        /// ζ_f.
        zeta: f64,
        /// ω_f/2π, or the target's frequency.
        wf_hz: Option<f64>,
    },
}

/// Default static loop gain of `--ppf auto`.
pub const DEFAULT_KAPPA: f64 = 0.5;

/// Design settings. Channel indices are 0-based into the FRD's inputs/outputs; mode indices
/// are 0-based into the mode list.
#[derive(Debug, Clone, PartialEq)]
pub struct DesignOptions {
    /// FRD inputs used as actuators.
    pub actuators: Vec<usize>,
    /// FRD outputs used as sensors.
    pub sensors: Vec<usize>,
    /// Resonances [Hz]; `None` detects them (the first min(n_y, n_u) peaks of G_yu).
    pub modes_hz: Option<Vec<f64>>,
    /// Target modes (one modal channel each).
    pub targets: Vec<usize>,
    /// Modes to isolate from every target; `None`: all other listed modes.
    pub isolate: Option<Vec<usize>>,
    /// Shape method.
    pub method: ShapeMethod,
    /// Isolate by null spaces (`false`: the thesis's `IsModeDecoupled = false`, θ* + SVD only).
    pub decouple: bool,
    /// PPF choice.
    pub ppf: PpfSpec,
    /// Loop rate [Hz].
    pub fs: f64,
    /// Prewarp Tustin at ω_f.
    pub prewarp: bool,
    /// Performance channel (disturbance input, performance output) for the prediction.
    pub perf: Option<(usize, usize)>,
    /// Per-actuator saturation written into the parameter set [V].
    pub actuator_limit_v: f64,
    /// Parameter-set version.
    pub version: u64,
    /// Relative rank tolerance of the null spaces.
    pub rank_tol: f64,
    /// Loop delay in samples used by the prediction (the runtime has 1).
    pub loop_delay: u32,
}

impl Default for DesignOptions {
    fn default() -> Self {
        DesignOptions {
            actuators: vec![0, 1, 2, 3],
            sensors: vec![0, 1, 2, 3],
            modes_hz: None,
            targets: vec![2],
            isolate: None,
            method: ShapeMethod::Svd,
            decouple: true,
            ppf: PpfSpec::Auto {
                kappa: DEFAULT_KAPPA,
            },
            fs: 10_000.0,
            prewarp: false,
            perf: None,
            actuator_limit_v: 10.0,
            version: 1,
            rank_tol: 1e-9,
            loop_delay: 1,
        }
    }
}

/// Why a design was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DesignError {
    /// A decomposition did not converge.
    #[error(transparent)]
    NotConverged(#[from] NotConverged),
    /// A channel index does not exist in the FRD.
    #[error("{what} {index} does not exist (the FRD has {count})")]
    Channel {
        /// "actuator", "sensor", …
        what: &'static str,
        /// 1-based index given.
        index: usize,
        /// Channels available.
        count: usize,
    },
    /// FRD problem.
    #[error(transparent)]
    Frd(#[from] FrdError),
    /// No resonances given or found.
    #[error("no resonances: give the mode frequencies or check the FRD (no peak found)")]
    NoModes,
    /// A listed resonance lies outside the FRD's band.
    #[error("mode at {0} Hz lies outside the FRD's frequency range {1}–{2} Hz")]
    ModeOutOfRange(f64, f64, f64),
    /// A target or isolate index does not exist in the mode list.
    #[error("mode {index} does not exist: the list has {count} modes ({list})")]
    ModeIndex {
        /// 1-based index.
        index: usize,
        /// List length.
        count: usize,
        /// The list, for the message.
        list: String,
    },
    /// Null space problem (e.g. too many modes to isolate).
    #[error(transparent)]
    NullSpace(#[from] NullSpaceError),
    /// PPF problem.
    #[error(transparent)]
    Ppf(#[from] PpfError),
    /// The report could not be written as TOML.
    #[error("the design report has no TOML form: {0}")]
    Report(String),
    /// The static loop gain test failed.
    #[error(
        "design refused: static loop gain λ_max(G(0)K(0)) = {0:.3} ≥ 1, the positive-feedback loop would be unstable; lower the gain"
    )]
    Unstable(f64),
    /// Nothing to design.
    #[error("no target mode given")]
    NoTarget,
}

/// Everything designed for one target.
#[derive(Debug, Clone, Serialize)]
pub struct TargetDesign {
    /// 1-based mode index.
    pub target: usize,
    /// Its frequency [Hz].
    pub target_hz: f64,
    /// 1-based modes isolated.
    pub isolated: Vec<usize>,
    /// T_u.
    pub tu: Vec<f64>,
    /// T_y.
    pub ty: Vec<f64>,
    /// Dimensions of the null spaces (N_u columns, N_y columns) the blend was searched in.
    pub null_dims: (usize, usize),
    /// θ* [rad].
    pub theta_rad: f64,
    /// η = |T_yᵀ G(ω_i) T_u| / σ_max(G(ω_i)).
    pub efficiency: f64,
    /// Isolation per other listed mode [dB] (see [`isolation_db`]).
    pub isolation_db: Vec<(usize, f64)>,
    /// Plain ratio |g_m(ω_i)| / |g_m(ω_k)| [dB] per other listed mode.
    pub peak_ratio_db: Vec<(usize, f64)>,
    /// Blended static gain Re(T_yᵀ G(f_min) T_u) after the sign choice.
    pub blended_dc_gain: f64,
    /// The PPF.
    pub ppf: Ppf,
    /// κ = g · G_m(0).
    pub kappa: f64,
    /// C(z) of eq. 4.1 (negative gain).
    pub c_b: [f64; 3],
    /// C(z) denominator.
    pub c_a: [f64; 3],
    /// Feedback law K(z) = −C(z) numerator (what the loop runs).
    pub k_b: [f64; 3],
    /// LabVIEW numerator (C(z) reversed).
    pub labview_num: [f64; 3],
    /// LabVIEW denominator (reversed).
    pub labview_den: [f64; 3],
}

/// The lowest coherence over the `outputs` × `inputs` entries at each listed mode (1-based
/// mode, Hz, coherence); empty for an FRD without coherence.
pub fn mode_coherence(
    frd: &Frd,
    outputs: &[usize],
    inputs: &[usize],
    modes_hz: &[f64],
) -> Vec<(usize, f64, f64)> {
    modes_hz
        .iter()
        .enumerate()
        .filter_map(|(k, &f)| {
            frd.min_coherence_at(f, outputs, inputs)
                .map(|c| (k + 1, f, c))
        })
        .collect()
}

/// A complete design.
#[derive(Debug, Clone)]
pub struct DesignOutput {
    /// The mode list [Hz].
    pub modes_hz: Vec<f64>,
    /// Per target.
    pub targets: Vec<TargetDesign>,
    /// λ_max(G(0)K(0)) of all channels together.
    pub static_loop_gain: f64,
    /// Per target: its loop gain L (the others open) on the FRD grid.
    pub loop_gains: Vec<Vec<Complex64>>,
    /// Per target: the margins of that loop ([`margins`]).
    pub margins: Vec<margins::Margins>,
    /// The restricted FRD (sensors × actuators).
    pub g_yu: Frd,
    /// The four loop blocks, when a performance channel exists.
    pub plant: Option<LoopPlant>,
    /// Open vs closed performance channel, when a performance channel exists.
    pub prediction: Option<Prediction>,
    /// Peak change at every listed mode.
    pub peak_changes: Vec<PeakChange>,
    /// The loop's parameter set.
    pub params: ParamSet,
}

/// Isolation of mode k in a blended channel g_m = T_yᵀ G T_u, from the FRD:
/// 20 log₁₀ |g_m(ω_i)| / |g_m(ω_k) − ḡ(ω_k)|, where ḡ(ω_k) is the smooth background through
/// g_m at ω_k(1 ± δ) (linear in frequency), δ = 5 % or less to stay clear of other listed modes.
/// This measures what is left of mode k's resonance; the plain ratio |g_m(ω_i)|/|g_m(ω_k)| is
/// bounded by the target mode's own off-resonance response (≈ 1/(2ζ_i) at low frequency) however
/// well mode k is removed, and is reported separately as `peak_ratio_db`.
pub fn isolation_db(
    g_yu: &Frd,
    tu: &DVector<f64>,
    ty: &DVector<f64>,
    modes_hz: &[f64],
    i: usize,
    k: usize,
) -> f64 {
    let at = |f: f64| blended(&g_yu.at(g_yu.nearest(f)), tu, ty);
    let fk = modes_hz[k];
    let mut delta: f64 = 0.05;
    for (j, &g) in modes_hz.iter().enumerate() {
        if j != k {
            delta = delta.min(0.4 * (g - fk).abs() / fk);
        }
    }
    let (kl, k0, kr) = (
        g_yu.nearest(fk * (1.0 - delta)),
        g_yu.nearest(fk),
        g_yu.nearest(fk * (1.0 + delta)),
    );
    let f = g_yu.freqs_hz();
    let (gl, g0, gr) = (
        blended(&g_yu.at(kl), tu, ty),
        blended(&g_yu.at(k0), tu, ty),
        blended(&g_yu.at(kr), tu, ty),
    );
    let bg = if kr > kl {
        gl + (gr - gl) * ((f[k0] - f[kl]) / (f[kr] - f[kl]))
    } else {
        gl
    };
    let resid = (g0 - bg).norm();
    let peak = at(modes_hz[i]).norm();
    (20.0 * (peak / resid.max(peak * 1e-15)).log10()).min(300.0)
}

fn check_channels(idx: &[usize], count: usize, what: &'static str) -> Result<(), DesignError> {
    match idx.iter().find(|&&i| i >= count) {
        Some(&i) => Err(DesignError::Channel {
            what,
            index: i + 1,
            count,
        }),
        None => Ok(()),
    }
}

fn mode_list(g_yu: &Frd, given: &Option<Vec<f64>>) -> Result<Vec<f64>, DesignError> {
    let f = g_yu.freqs_hz();
    let (lo, hi) = (f[0], f[f.len() - 1]);
    let list = match given {
        Some(v) => v.clone(),
        None => {
            let n = g_yu.ny().min(g_yu.nu());
            find_peaks(g_yu, &PeakOptions::default())?
                .iter()
                .take(n)
                .map(|p| p.freq_hz)
                .collect()
        }
    };
    if list.is_empty() {
        return Err(DesignError::NoModes);
    }
    if let Some(&m) = list
        .iter()
        .find(|&&m| !(m.is_finite() && m >= lo && m <= hi))
    {
        return Err(DesignError::ModeOutOfRange(m, lo, hi));
    }
    Ok(list)
}

/// Largest real part of the eigenvalues of a real square matrix.
fn max_real_eig(m: &DMatrix<f64>) -> Result<f64, NotConverged> {
    Ok(crate::linalg::complex_eigenvalues(m.clone())?
        .iter()
        .map(|c| c.re)
        .fold(f64::NEG_INFINITY, f64::max))
}

/// The channels a design uses by default, by name: the performance channel is input
/// `perf_input` → output `perf_output` (when both exist); the actuators are every other input
/// and the sensors every other output (0-based indices).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DefaultChannels {
    /// FRD inputs used as actuators.
    pub actuators: Vec<usize>,
    /// FRD outputs used as sensors.
    pub sensors: Vec<usize>,
    /// (disturbance input, performance output), if both are in the FRD.
    pub perf: Option<(usize, usize)>,
}

/// See [`DefaultChannels`].
pub fn default_channels(frd: &Frd, perf_input: &str, perf_output: &str) -> DefaultChannels {
    let w = frd.inputs().iter().position(|c| c.name == perf_input);
    let z = frd.outputs().iter().position(|c| c.name == perf_output);
    DefaultChannels {
        actuators: (0..frd.nu()).filter(|&j| Some(j) != w).collect(),
        sensors: (0..frd.ny()).filter(|&i| Some(i) != z).collect(),
        perf: w.zip(z),
    }
}

/// Runs the whole design.
pub fn design(frd: &Frd, opts: &DesignOptions) -> Result<DesignOutput, DesignError> {
    let (g_yu, modes) = check_request(frd, opts)?;
    let (ny, nu) = (g_yu.ny(), g_yu.nu());
    let low = g_yu.at(0);
    let mut targets = Vec::new();
    let mut channels = Vec::new();
    let mut loop_channels = Vec::new();
    let mut k0 = DMatrix::<f64>::zeros(nu, ny);
    for &i in &opts.targets {
        let (t, k) = design_target(&g_yu, &modes, i, opts)?;
        let (tu, ty) = (
            DVector::from_column_slice(&t.tu),
            DVector::from_column_slice(&t.ty),
        );
        k0 += &tu * ty.transpose() * k.dc_gain();
        channels.push(ModalChannel {
            name: format!("mode{}", i + 1),
            target_hz: modes[i],
            tu: t.tu.clone(),
            ty: t.ty.clone(),
            b: k.b,
            a: k.a,
        });
        loop_channels.push((tu, ty, k));
        targets.push(t);
    }
    let g0 = low.map(|c| c.re);
    let static_loop_gain = max_real_eig(&(&g0 * &k0))?;
    if !(static_loop_gain < 1.0) {
        return Err(DesignError::Unstable(static_loop_gain));
    }
    let lp = ModalLoop {
        channels: loop_channels,
        fs: opts.fs,
        delay_samples: opts.loop_delay,
    };
    let loop_gains: Vec<Vec<Complex64>> = (0..lp.channels.len())
        .map(|i| margins::loop_gain(&g_yu, &lp, i))
        .collect();
    let loop_margins: Vec<margins::Margins> = loop_gains
        .iter()
        .map(|l| margins::margins(g_yu.freqs_hz(), l))
        .collect();
    let (plant, prediction, peak_changes) = predict_perf(frd, opts, &g_yu, &lp, &modes)?;
    let report = Report::new(
        static_loop_gain,
        &modes,
        &targets,
        &loop_margins,
        &peak_changes,
    );
    let params = ParamSet {
        format: PARAMS_FORMAT,
        version: opts.version,
        rate_hz: opts.fs,
        n_actuators: nu,
        n_sensors: ny,
        actuators: g_yu.inputs().iter().map(|c| c.name.clone()).collect(),
        sensors: g_yu.outputs().iter().map(|c| c.name.clone()).collect(),
        actuator_limit_v: opts.actuator_limit_v,
        channels,
        report: Some(
            toml::Table::try_from(report).map_err(|e| DesignError::Report(e.to_string()))?,
        ),
    };
    Ok(DesignOutput {
        modes_hz: modes,
        targets,
        static_loop_gain,
        loop_gains,
        margins: loop_margins,
        g_yu,
        plant,
        prediction,
        peak_changes,
        params,
    })
}

/// The request checked against the FRD: the channels, the modes (given or found), the
/// targets and the modes to isolate. The FRD between the chosen sensors and actuators.
fn check_request(frd: &Frd, opts: &DesignOptions) -> Result<(Frd, Vec<f64>), DesignError> {
    check_channels(&opts.actuators, frd.nu(), "actuator")?;
    check_channels(&opts.sensors, frd.ny(), "sensor")?;
    if opts.targets.is_empty() {
        return Err(DesignError::NoTarget);
    }
    let g_yu = frd.select(&opts.sensors, &opts.actuators)?;
    let modes = mode_list(&g_yu, &opts.modes_hz)?;
    for &t in opts.targets.iter().chain(opts.isolate.iter().flatten()) {
        if t >= modes.len() {
            return Err(DesignError::ModeIndex {
                index: t + 1,
                count: modes.len(),
                list: modes
                    .iter()
                    .map(|m| format!("{m:.2}"))
                    .collect::<Vec<_>>()
                    .join(", "),
            });
        }
    }
    Ok((g_yu, modes))
}

/// The null spaces of the input and output shapes of the modes to `isolate` (the whole
/// spaces without decoupling).
fn null_spaces(
    g_yu: &Frd,
    modes: &[f64],
    isolate: &[usize],
    opts: &DesignOptions,
) -> Result<(DMatrix<f64>, DMatrix<f64>), DesignError> {
    let (ny, nu) = (g_yu.ny(), g_yu.nu());
    if !opts.decouple {
        return Ok((DMatrix::identity(nu, nu), DMatrix::identity(ny, ny)));
    }
    let method_for = |k: usize| match opts.method {
        ShapeMethod::Thesis { seed } => ShapeMethod::Thesis {
            seed: seed.wrapping_add(k as u64),
        },
        m => m,
    };
    let g_at = |f: f64| g_yu.at(g_yu.nearest(f));
    let b: Vec<DVector<f64>> = isolate
        .iter()
        .map(|&k| shapes::input_shape(&g_at(modes[k]), method_for(k)))
        .collect::<Result<_, _>>()?;
    let c: Vec<DVector<f64>> = isolate
        .iter()
        .map(|&k| shapes::output_shape(&g_at(modes[k]), method_for(k)))
        .collect::<Result<_, _>>()?;
    Ok((
        nullspace::null_space(&b, nu, opts.rank_tol)?,
        nullspace::null_space(&c, ny, opts.rank_tol)?,
    ))
}

/// The channel of target mode `i`: its blend in the null spaces of the others (θ*, SVD), the
/// sign, isolation and peak ratios, the PPF and its discrete forms; and its feedback K(z).
fn design_target(
    g_yu: &Frd,
    modes: &[f64],
    i: usize,
    opts: &DesignOptions,
) -> Result<(TargetDesign, crate::control::Biquad), DesignError> {
    let isolate: Vec<usize> = match &opts.isolate {
        Some(v) => v.iter().copied().filter(|&k| k != i).collect(),
        None => (0..modes.len()).filter(|&k| k != i).collect(),
    };
    let (n_u, n_y) = null_spaces(g_yu, modes, &isolate, opts)?;
    let g_at = |f: f64| g_yu.at(g_yu.nearest(f));
    let (low, gi) = (g_yu.at(0), g_at(modes[i]));
    let Blend {
        mut tu,
        ty,
        theta,
        sigma,
    } = blend::blend(&gi, &n_u, &n_y)?;
    // sign: positive blended static gain (lowest FRD frequency); if that is too small to
    // tell, a positive modal residue (Im g_m(ω_i) < 0 for a mode with positive static part)
    let g_low = blended(&low, &tu, &ty);
    let g_res = blended(&gi, &tu, &ty);
    let flip = if g_low.re.abs() > 1e-6 * g_res.norm() {
        g_low.re < 0.0
    } else {
        g_res.im > 0.0
    };
    if flip {
        tu = -tu;
    }
    let dc = blended(&low, &tu, &ty).re;
    let efficiency = sigma / crate::linalg::sigma_max(gi.clone())?;
    let others: Vec<usize> = (0..modes.len()).filter(|&k| k != i).collect();
    let isolation: Vec<(usize, f64)> = others
        .iter()
        .map(|&k| (k + 1, isolation_db(g_yu, &tu, &ty, modes, i, k)))
        .collect();
    let ratio: Vec<(usize, f64)> = others
        .iter()
        .map(|&k| {
            let other = blended(&g_at(modes[k]), &tu, &ty).norm();
            (k + 1, 20.0 * (g_res.norm() / other).log10())
        })
        .collect();
    let ppf = tune_ppf(opts.ppf, 2.0 * std::f64::consts::PI * modes[i], dc)?;
    let (c_b, c_a) = ppf.c_of_z(opts.fs, opts.prewarp)?;
    let k = ppf.feedback(opts.fs, opts.prewarp)?;
    let (labview_num, labview_den) = labview_order(&c_b, &c_a);
    let t = TargetDesign {
        target: i + 1,
        target_hz: modes[i],
        isolated: isolate.iter().map(|k| k + 1).collect(),
        tu: tu.iter().copied().collect(),
        ty: ty.iter().copied().collect(),
        null_dims: (n_u.ncols(), n_y.ncols()),
        theta_rad: theta,
        efficiency,
        isolation_db: isolation,
        peak_ratio_db: ratio,
        blended_dc_gain: dc,
        kappa: ppf.g * dc,
        ppf,
        c_b,
        c_a,
        k_b: k.b,
        labview_num,
        labview_den,
    };
    Ok((t, k))
}

/// The PPF of a mode at `wi` [rad/s] on a blended channel of static gain `dc`: by the κ rule,
/// or as given (a gain in κ needs a positive `dc`).
fn tune_ppf(spec: PpfSpec, wi: f64, dc: f64) -> Result<Ppf, DesignError> {
    Ok(match spec {
        PpfSpec::Auto { kappa } => Ppf::tune(kappa, wi, dc)?,
        PpfSpec::Manual { gain, zeta, wf_hz } => {
            let g = match gain {
                Gain::Absolute(g) => g,
                Gain::Kappa(k) => {
                    if !(dc > 0.0) {
                        return Err(PpfError::Invalid(format!(
                            "blended static gain {dc} is not positive"
                        ))
                        .into());
                    }
                    k / dc
                }
            };
            Ppf {
                g,
                zeta,
                wf: wf_hz.map_or(wi, |f| 2.0 * std::f64::consts::PI * f),
            }
        }
    })
}

/// With a disturbance input and a performance output: the closed loop predicted from the FRD
/// and each mode's peak change.
#[allow(clippy::type_complexity)]
fn predict_perf(
    frd: &Frd,
    opts: &DesignOptions,
    g_yu: &Frd,
    lp: &ModalLoop,
    modes: &[f64],
) -> Result<(Option<LoopPlant>, Option<Prediction>, Vec<PeakChange>), DesignError> {
    let Some((w, z)) = opts.perf else {
        return Ok((None, None, Vec::new()));
    };
    check_channels(&[w], frd.nu(), "disturbance input")?;
    check_channels(&[z], frd.ny(), "performance output")?;
    let plant = LoopPlant {
        g_yu: g_yu.clone(),
        g_yw: frd.select(&opts.sensors, &[w])?,
        g_zu: frd.select(&[z], &opts.actuators)?,
        g_zw: frd.select(&[z], &[w])?,
    };
    let pred = predict::closed_loop(&plant, lp);
    let changes = predict::peak_changes(&pred, modes);
    Ok((Some(plant), Some(pred), changes))
}

/// The design's `[report]` in the set file: the loop's static gain, the modes, per target its
/// blend, PPF, LabVIEW coefficients, isolation and margins, and the predicted peak changes.
#[derive(Serialize)]
struct Report {
    static_loop_gain: f64,
    modes_hz: Vec<f64>,
    /// `mode<n>`: the target's table.
    #[serde(flatten)]
    targets: std::collections::BTreeMap<String, TargetReport>,
    /// `predicted_change_db_mode<n>`.
    #[serde(flatten)]
    predicted: std::collections::BTreeMap<String, f64>,
}

/// One target's table in [`Report`] (a margin only where it is finite).
#[derive(Serialize)]
struct TargetReport {
    efficiency: f64,
    theta_rad: f64,
    ppf_g: f64,
    ppf_zeta: f64,
    ppf_wf_hz: f64,
    labview_num: Vec<f64>,
    labview_den: Vec<f64>,
    /// `isolation_db_mode<k>`.
    #[serde(flatten)]
    isolation: std::collections::BTreeMap<String, f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    gain_margin_db: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    phase_margin_deg: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    modulus_margin: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    sensitivity_peak_db: Option<f64>,
}

impl Report {
    fn new(
        static_loop_gain: f64,
        modes: &[f64],
        targets: &[TargetDesign],
        margins: &[margins::Margins],
        changes: &[PeakChange],
    ) -> Report {
        let finite = |v: Option<f64>| v.filter(|v| v.is_finite());
        let target = |t: &TargetDesign, m: Option<&margins::Margins>| TargetReport {
            efficiency: t.efficiency,
            theta_rad: t.theta_rad,
            ppf_g: t.ppf.g,
            ppf_zeta: t.ppf.zeta,
            ppf_wf_hz: t.ppf.wf / (2.0 * std::f64::consts::PI),
            labview_num: t.labview_num.to_vec(),
            labview_den: t.labview_den.to_vec(),
            isolation: t
                .isolation_db
                .iter()
                .map(|(k, v)| (format!("isolation_db_mode{k}"), *v))
                .collect(),
            gain_margin_db: m.and_then(|m| finite(m.gain_margin_db)),
            phase_margin_deg: m.and_then(|m| finite(m.phase_margin_deg)),
            modulus_margin: m.and_then(|m| finite(Some(m.modulus_margin))),
            sensitivity_peak_db: m.and_then(|m| finite(Some(m.sensitivity_peak_db))),
        };
        Report {
            static_loop_gain,
            modes_hz: modes.to_vec(),
            targets: targets
                .iter()
                .zip(0..)
                .map(|(t, i)| (format!("mode{}", t.target), target(t, margins.get(i))))
                .collect(),
            predicted: changes
                .iter()
                .map(|p| (format!("predicted_change_db_mode{}", p.mode), p.change_db))
                .collect(),
        }
    }
}
