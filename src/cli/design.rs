//! `modalrt design …` and `modalrt ppf …`

use clap::{Args, ValueEnum};
use modalrt::design::ppf::{Ppf, labview_order};
use modalrt::design::shapes::ShapeMethod;
use modalrt::design::{DesignOptions, DesignOutput, default_channels, design, parse_ppf};
use modalrt::frf::{self, Frd};
use serde_json::json;
use std::f64::consts::PI;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum MethodArg {
    /// Closed form: top eigenvector of Re(GᴴG) (default).
    Svd,
    /// The thesis's sphere-coordinate 1-norm search (seeded multi-start Nelder–Mead).
    Thesis,
}

/// Blend vectors and PPF from an FRD alone; writes the loop's parameter set.
#[derive(Debug, Args)]
pub struct DesignArgs {
    /// FRD file (.csv, .uff or .unv).
    #[arg(long)]
    frd: PathBuf,
    /// Actuator inputs, 1-based (default: every input but the disturbance).
    #[arg(long, value_delimiter = ',')]
    actuators: Vec<usize>,
    /// Sensor outputs, 1-based (default: every output but the performance channel).
    #[arg(long, value_delimiter = ',')]
    sensors: Vec<usize>,
    /// Resonances [Hz] (default: the first min(n_sensors, n_actuators) peaks of the FRD).
    #[arg(long, value_delimiter = ',')]
    modes_hz: Vec<f64>,
    /// Target mode, 1-based into the mode list; repeat for parallel modal controllers.
    #[arg(long, required = true)]
    target: Vec<usize>,
    /// Modes to isolate, 1-based (default: every other listed mode).
    #[arg(long, value_delimiter = ',')]
    isolate: Vec<usize>,
    /// Mode-shape method.
    #[arg(long, value_enum, default_value_t = MethodArg::Svd)]
    method: MethodArg,
    /// Seed of the thesis method's search.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// No null space: θ* + SVD only (the thesis's IsModeDecoupled = false).
    #[arg(long)]
    no_decouple: bool,
    /// `auto` (κ = 0.5: ζ_f = √κ, ω_f = ω_i/√(1−κ), g = κ/G_m(0)), `auto:kappa=K`, or
    /// `g=G,zeta=Z,wf=auto|HZ` (`kappa=K` instead of `g=` gives g = K/G_m(0)).
    #[arg(long, default_value = "auto")]
    ppf: String,
    /// Loop rate [Hz].
    #[arg(long, default_value_t = 10_000.0)]
    fs: f64,
    /// Prewarp Tustin at ω_f.
    #[arg(long)]
    prewarp: bool,
    /// Disturbance input of the performance channel, by name.
    #[arg(long, default_value = "stack")]
    perf_input: String,
    /// Performance output, by name.
    #[arg(long, default_value = "acc")]
    perf_output: String,
    /// Per-actuator saturation written into the parameter set [V].
    #[arg(long, default_value_t = 10.0)]
    actuator_limit: f64,
    /// Parameter-set version (must increase from one published set to the next): a number, or
    /// `next` — one above the highest the running loop of `--rig` has seen.
    #[arg(long, default_value = "1", value_name = "N|next")]
    param_version: String,
    /// The rig file the set is for: checked against its channels, rate and `[loop.limits]`
    /// (refused if its loop would refuse it). Without, the loop's default limits give a
    /// warning naming the setting that would accept the set, and the set is written.
    #[arg(long, value_name = "R.toml")]
    rig: Option<PathBuf>,
    /// Parameter-set file to write.
    #[arg(long, short, default_value = "params.toml")]
    out: PathBuf,
    /// Also write each modal loop's gain L(jω) (the others open, u = K y) as an FRD: one
    /// output `L`, one input per target (`mode3`, …) — for python-control, MATLAB's `frd`.
    #[arg(long, value_name = "F.csv")]
    loop_frd: Option<PathBuf>,
    /// Bode plot (SVG): blended channel vs performance channel, predicted open vs closed loop.
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Print one JSON object instead of the report.
    #[arg(long)]
    json: bool,
    /// Warn when the coherence (lowest over the actuator → sensor entries) at a listed mode is
    /// below this.
    #[arg(long, default_value_t = 0.9, value_parser = modalrt::runtime::shared::args::non_negative)]
    min_coherence: f64,
}

/// The lowest actuator → sensor coherence at each listed mode (none without coherence).
fn mode_coherence(frd: &Frd, opts: &DesignOptions, modes_hz: &[f64]) -> Vec<(usize, f64, f64)> {
    modalrt::design::mode_coherence(frd, &opts.sensors, &opts.actuators, modes_hz)
}

fn one_based(v: &[usize], what: &str) -> Result<Vec<usize>, String> {
    v.iter()
        .map(|&i| {
            i.checked_sub(1)
                .ok_or_else(|| format!("{what} indices are 1-based; got 0"))
        })
        .collect()
}

/// Whether the loop would take the set: the rig's limits (refused), or the defaults (a
/// warning per limit, naming the setting).
fn check_for_loop(
    p: &modalrt::control::params::ParamSet,
    rig: Option<&modalrt::rig::RigConfig>,
    fs: f64,
) -> Result<(), String> {
    use modalrt::control::params::ParamLimits;
    if let Some(r) = rig {
        let ch = r.channels();
        return p
            .validate(ch.actuators, ch.sensors, r.rate_hz, &r.control.limits, None)
            .map_err(|e| format!("the designed set would be refused by rig '{}': {e}", r.rig));
    }
    let defaults = ParamLimits::default();
    let Err(e) = p.validate(p.n_actuators, p.n_sensors, fs, &defaults, None) else {
        return Ok(());
    };
    p.validate(p.n_actuators, p.n_sensors, fs, &ParamLimits::widest(), None)
        .map_err(|e| format!("the designed set would be refused by any loop: {e}"))?;
    for (key, limit, need) in defaults.exceeded_by(p) {
        modalrt::say!(
            "warning: {e}: a loop with the default [loop.limits] {key} = {limit} refuses this set; set {key} ≥ {need} in the rig file to accept it (check with --rig R.toml)"
        );
    }
    Ok(())
}

pub fn run_design(a: DesignArgs) -> Result<(), Box<dyn std::error::Error>> {
    let frd = frf::read(&a.frd)?;
    let rig = a
        .rig
        .as_ref()
        .map(|p| modalrt::rig::RigConfig::load(p))
        .transpose()?;
    let opts = design_options(&a, &frd, rig.as_ref())?;
    let d = design(&frd, &opts)?;
    let coherence = mode_coherence(&frd, &opts, &d.modes_hz);
    for &(k, f, c) in coherence.iter().filter(|m| m.2 < a.min_coherence) {
        modalrt::say!(
            "warning: {}: coherence {c:.3} at mode {k} ({f:.2} Hz) is below {}: the FRD there is noisy, the design may not hold",
            a.frd.display(),
            a.min_coherence
        );
    }
    check_for_loop(&d.params, rig.as_ref(), a.fs)?;
    let text = d
        .params
        .to_toml()
        .map_err(|e| format!("cannot write {}: {e}", a.out.display()))?;
    std::fs::write(&a.out, text).map_err(|e| format!("cannot write {}: {e}", a.out.display()))?;
    if let Some(p) = &a.plot {
        plot(&d, p)?;
    }
    if let Some(p) = &a.loop_frd {
        write_loop_frd(&d, p)?;
    }
    report(&a, &d, &coherence)
}

/// The design's options from the command line, the FRD's default channels and the rig (for
/// `--param-version next`).
fn design_options(
    a: &DesignArgs,
    frd: &frf::Frd,
    rig: Option<&modalrt::rig::RigConfig>,
) -> Result<DesignOptions, Box<dyn std::error::Error>> {
    let version = match (a.param_version.as_str(), rig) {
        ("next", None) => {
            return Err(
                "--param-version next needs --rig R.toml (the rig whose loop is asked)".into(),
            );
        }
        (v, Some(r)) => super::runtime::version_arg(v, &r.rig)?,
        (v, None) => super::runtime::version_arg(v, "")?,
    };
    let defaults = default_channels(frd, &a.perf_input, &a.perf_output);
    let pick = |given: &[usize], default: Vec<usize>, what| {
        if given.is_empty() {
            Ok(default)
        } else {
            one_based(given, what)
        }
    };
    Ok(DesignOptions {
        actuators: pick(&a.actuators, defaults.actuators, "actuator")?,
        sensors: pick(&a.sensors, defaults.sensors, "sensor")?,
        modes_hz: (!a.modes_hz.is_empty()).then(|| a.modes_hz.clone()),
        targets: one_based(&a.target, "target")?,
        isolate: (!a.isolate.is_empty())
            .then(|| one_based(&a.isolate, "isolate"))
            .transpose()?,
        method: match a.method {
            MethodArg::Svd => ShapeMethod::Svd,
            MethodArg::Thesis => ShapeMethod::Thesis { seed: a.seed },
        },
        decouple: !a.no_decouple,
        ppf: parse_ppf(&a.ppf)?,
        fs: a.fs,
        prewarp: a.prewarp,
        perf: defaults.perf,
        actuator_limit_v: a.actuator_limit,
        version,
        ..Default::default()
    })
}

/// The design report: JSON, or the table with the coherence at the modes.
fn report(
    a: &DesignArgs,
    d: &modalrt::design::DesignOutput,
    coherence: &[(usize, f64, f64)],
) -> Result<(), Box<dyn std::error::Error>> {
    if a.json {
        let mut j = report_json(d);
        j["coherence"] = json!(
            coherence
                .iter()
                .map(|(k, f, c)| json!({"mode": k, "hz": f, "min_coherence": c}))
                .collect::<Vec<_>>()
        );
        println!("{}", serde_json::to_string_pretty(&j)?);
        return Ok(());
    }
    print_report(d);
    if !coherence.is_empty() {
        let c: Vec<String> = coherence
            .iter()
            .map(|(k, _, c)| format!("{k}: {c:.3}"))
            .collect();
        println!(
            "\ncoherence at the modes (lowest actuator → sensor entry): {}",
            c.join(", ")
        );
    }
    modalrt::say!("wrote {}", a.out.display());
    if let Some(p) = &a.plot {
        modalrt::say!("wrote {}", p.display());
    }
    Ok(())
}

fn report_json(d: &DesignOutput) -> serde_json::Value {
    let designs: Vec<_> = d
        .targets
        .iter()
        .zip(&d.margins)
        .map(|(t, m)| {
            let iso: serde_json::Map<String, serde_json::Value> =
                t.isolation_db.iter().map(|(k, v)| (k.to_string(), json!(v))).collect();
            let ratio: serde_json::Map<String, serde_json::Value> =
                t.peak_ratio_db.iter().map(|(k, v)| (k.to_string(), json!(v))).collect();
            json!({
                "target": t.target,
                "target_hz": t.target_hz,
                "isolated": t.isolated,
                "tu": t.tu,
                "ty": t.ty,
                "efficiency": t.efficiency,
                "theta_rad": t.theta_rad,
                "isolation_db": iso,
                "peak_ratio_db": ratio,
                "blended_dc_gain": t.blended_dc_gain,
                "ppf": {
                    "g": t.ppf.g, "zeta": t.ppf.zeta, "wf_hz": t.ppf.wf / (2.0 * PI), "kappa": t.kappa,
                    "b": t.c_b, "a": t.c_a,
                    "feedback_b": t.k_b,
                    "labview_num": t.labview_num, "labview_den": t.labview_den,
                },
                "margins": m,
            })
        })
        .collect();
    json!({
        "modes_hz": d.modes_hz,
        "static_loop_gain": d.static_loop_gain,
        "min_return_difference": d.prediction.as_ref().map(|p| p.min_return_difference),
        "designs": designs,
        "predicted_peak_change_db": d.peak_changes,
    })
}

/// One line of a loop's margins.
fn margins_line(m: &modalrt::design::margins::Margins) -> String {
    let at = |v: Option<f64>, f: Option<f64>, unit: &str| match (v, f) {
        (Some(v), Some(f)) => format!("{v:.1} {unit} at {f:.2} Hz"),
        _ => "none (no crossing)".into(),
    };
    format!(
        "  loop gain L (others open): gain margin {}, phase margin {}, modulus margin {:.3} at {:.2} Hz (sensitivity peak {:.1} dB)",
        at(m.gain_margin_db, m.phase_crossover_hz, "dB"),
        at(m.phase_margin_deg, m.gain_crossover_hz, "°"),
        m.modulus_margin,
        m.modulus_margin_hz,
        m.sensitivity_peak_db
    )
}

fn print_report(d: &DesignOutput) {
    let modes: Vec<String> = d.modes_hz.iter().map(|m| format!("{m:.2}")).collect();
    println!("modes [Hz]: {}", modes.join(", "));
    for (i, t) in d.targets.iter().enumerate() {
        println!(
            "\ntarget mode {} ({:.2} Hz), isolating {:?}",
            t.target, t.target_hz, t.isolated
        );
        println!("  T_u = {:>8.4?}", t.tu);
        println!("  T_y = {:>8.4?}", t.ty);
        println!(
            "  efficiency η = {:.4}   θ* = {:.4} rad   blended G_m(0) = {:.4e}",
            t.efficiency, t.theta_rad, t.blended_dc_gain
        );
        for ((k, iso), (_, r)) in t.isolation_db.iter().zip(&t.peak_ratio_db) {
            println!("  mode {k}: isolation {iso:>7.1} dB   (peak ratio {r:>5.1} dB)");
        }
        println!(
            "  PPF: g = {:.4}, ζ_f = {:.4}, f_f = {:.2} Hz (κ = {:.3})",
            t.ppf.g,
            t.ppf.zeta,
            t.ppf.wf / (2.0 * PI),
            t.kappa
        );
        let e3 = |v: &[f64; 3]| format!("[{:.6e}, {:.6e}, {:.6e}]", v[0], v[1], v[2]);
        let f3 = |v: &[f64; 3]| format!("[{:.8}, {:.8}, {:.8}]", v[0], v[1], v[2]);
        println!("  C(z): b = {}  a = {}", e3(&t.c_b), f3(&t.c_a));
        println!(
            "  LabVIEW: num = {}  den = {}",
            e3(&t.labview_num),
            f3(&t.labview_den)
        );
        if let Some(m) = d.margins.get(i) {
            println!("{}", margins_line(m));
        }
    }
    println!(
        "\nstatic loop gain λ_max(G(0)K(0)) = {:.3} (< 1: stable at DC)",
        d.static_loop_gain
    );
    if let Some(p) = &d.prediction {
        println!(
            "smallest return difference min |det(I − G_yu K)| over the FRD = {:.3} (near 0: close to instability)",
            p.min_return_difference
        );
    }
    if !d.peak_changes.is_empty() {
        println!("predicted performance channel (disturbance → performance), peak per mode:");
        for p in &d.peak_changes {
            println!(
                "  mode {} ({:>7.2} Hz): open {:>7.2} dB  closed {:>7.2} dB  change {:>+7.2} dB",
                p.mode, p.freq_hz, p.open_db, p.closed_db, p.change_db
            );
        }
    }
}

fn write_loop_frd(d: &DesignOutput, path: &Path) -> Result<(), Box<dyn std::error::Error>> {
    use modalrt::frf::Channel;
    let f = d.g_yu.freqs_hz().to_vec();
    let inputs: Vec<Channel> = d
        .targets
        .iter()
        .map(|t| Channel::new(format!("mode{}", t.target), "1"))
        .collect();
    let n = inputs.len();
    let data = (0..f.len())
        .flat_map(|k| d.loop_gains.iter().map(move |l| l[k]))
        .collect();
    debug_assert_eq!(d.loop_gains.len(), n);
    let frd = Frd::new(f, vec![Channel::new("L", "1")], inputs, data)?;
    frf::write(&frd, path)?;
    Ok(())
}

fn plot(d: &DesignOutput, path: &Path) -> Result<(), Box<dyn std::error::Error>> {
    modalrt::figure::write(&modalrt::design::plot::design_figure(d), path)?;
    Ok(())
}

/// PPF coefficients: C(s) = −g ω_f²/(s² + 2ζ_f ω_f s + ω_f²) by Tustin.
#[derive(Debug, Args)]
pub struct PpfArgs {
    /// Gain g.
    #[arg(long)]
    g: f64,
    /// Damping ratio ζ_f.
    #[arg(long)]
    zeta: f64,
    /// Corner frequency f_f = ω_f/2π [Hz].
    #[arg(long)]
    wf_hz: f64,
    /// Sample rate [Hz].
    #[arg(long, default_value_t = 10_000.0)]
    fs: f64,
    /// Prewarp at ω_f.
    #[arg(long)]
    prewarp: bool,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

pub fn run_ppf(a: PpfArgs) -> Result<(), Box<dyn std::error::Error>> {
    let p = Ppf {
        g: a.g,
        zeta: a.zeta,
        wf: 2.0 * PI * a.wf_hz,
    };
    let (b, den) = p.c_of_z(a.fs, a.prewarp)?;
    let (ln, ld) = labview_order(&b, &den);
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(
                &json!({"b": b, "a": den, "labview_num": ln, "labview_den": ld})
            )?
        );
    } else {
        println!(
            "C(s) = -{} * wf^2 / (s^2 + 2*{}*wf*s + wf^2), wf = 2π·{} Hz, Tustin at {} Hz{}",
            a.g,
            a.zeta,
            a.wf_hz,
            a.fs,
            if a.prewarp { ", prewarped" } else { "" }
        );
        println!("b = [{:.10e}, {:.10e}, {:.10e}]", b[0], b[1], b[2]);
        println!("a = [{:.10}, {:.10}, {:.10}]", den[0], den[1], den[2]);
        println!(
            "LabVIEW (reversed): num = [{:.10e}, {:.10e}, {:.10e}], den = [{:.10}, {:.10}, {:.10}]",
            ln[0], ln[1], ln[2], ld[0], ld[1], ld[2]
        );
    }
    Ok(())
}
