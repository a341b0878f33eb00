//! `modalrt frd …`

use super::ConfigArg;
use clap::{Args, Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use modalrt::frf::estimate::{self, Signal, WelchOptions, Window};
use modalrt::frf::excite::LogSweep;
use modalrt::frf::identify::{self, SweepPlan};
use modalrt::frf::peaks::{self, Peak, PeakOptions, RESOLVED_BINS};
use modalrt::frf::{self as frf, Channel, Frd, frd::checked_grid, timedata};
use modalrt::model::{ModalModel, Simulator};
use std::path::PathBuf;

#[derive(Debug, Subcommand)]
pub enum FrdCmd {
    /// The model's exact FRD (outputs: sensors then accelerometer; inputs: actuators then stack).
    Model(ModelArgs),
    /// The thesis identification on the simulator: swept sine on each input in turn, H1.
    Simulate(SimulateArgs),
    /// H1 estimate (Welch) from a time-data CSV whose header names the columns.
    Estimate(EstimateArgs),
    /// Resonance peaks of an FRD file, with half-power damping.
    Peaks(PeaksArgs),
    /// Bode plot (SVG) of an FRD file: magnitude and phase per channel, coherence underneath.
    Plot(PlotArgs),
}

/// `modalrt frd model`.
#[derive(Debug, Args)]
pub struct ModelArgs {
    #[command(flatten)]
    pub config: ConfigArg,
    /// Output file (.csv, .uff or .unv).
    #[arg(long, short)]
    pub out: PathBuf,
    /// Lowest frequency [Hz].
    #[arg(long, default_value_t = 1.0)]
    pub f_min: f64,
    /// Highest frequency [Hz].
    #[arg(long, default_value_t = 1000.0)]
    pub f_max: f64,
    /// Frequency step [Hz].
    #[arg(long, default_value_t = 0.05)]
    pub df: f64,
    /// The simulator's exact discrete-time FRD (zero-order hold, I/O delay) instead of G(jω).
    #[arg(long)]
    pub discrete: bool,
}

/// `modalrt frd simulate`.
#[derive(Debug, Args)]
pub struct SimulateArgs {
    #[command(flatten)]
    pub config: ConfigArg,
    /// Output file (.csv, .uff or .unv).
    #[arg(long, short)]
    pub out: PathBuf,
    /// Sweep start and lowest FRD frequency [Hz].
    #[arg(long, default_value_t = 1.0)]
    pub f_min: f64,
    /// Sweep stop and highest FRD frequency [Hz].
    #[arg(long, default_value_t = 1000.0)]
    pub f_max: f64,
    /// Sweep duration [s].
    #[arg(long, default_value_t = 20.0)]
    pub duration: f64,
    /// Quiet ring-down after each sweep [s]; the FRD resolution is 1/(duration + tail).
    #[arg(long, default_value_t = 2.0)]
    pub tail: f64,
    /// Sweep amplitude [V at the DAC].
    #[arg(long, default_value_t = 1.0)]
    pub amplitude: f64,
    /// Sweeps per input, averaged by H1.
    #[arg(long, default_value_t = 2)]
    pub repeats: usize,
    /// Noise seed (default: the rig file's sim.seed).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Inputs to excite, by name (default: all actuators and the stack).
    #[arg(long, value_delimiter = ',')]
    pub inputs: Vec<String>,
    /// Print the peaks as JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// `modalrt frd estimate`.
#[derive(Debug, Args)]
pub struct EstimateArgs {
    /// Time-data CSV.
    #[arg(long)]
    pub data: PathBuf,
    /// Sample rate [Hz].
    #[arg(long, default_value_t = 10_000.0)]
    pub fs: f64,
    /// Input columns (several: MIMO H1 with simultaneous excitation).
    #[arg(long, value_delimiter = ',', required = true)]
    pub inputs: Vec<String>,
    /// Output columns.
    #[arg(long, value_delimiter = ',', required = true)]
    pub outputs: Vec<String>,
    /// Welch segment length [samples].
    #[arg(long, default_value_t = 16384)]
    pub nperseg: usize,
    /// Segment overlap fraction.
    #[arg(long, default_value_t = 0.5)]
    pub overlap: f64,
    /// Segment window.
    #[arg(long, value_enum, default_value_t = WindowArg::Hann)]
    pub window: WindowArg,
    #[command(flatten)]
    pub band: Band,
    /// Output file (.csv with coherence columns, or .uff).
    #[arg(long, short)]
    pub out: PathBuf,
}

/// `modalrt frd peaks`.
#[derive(Debug, Args)]
pub struct PeaksArgs {
    /// FRD file (.csv, .uff or .unv).
    pub file: PathBuf,
    #[command(flatten)]
    pub band: Band,
    /// Minimum peak prominence [dB].
    #[arg(long, default_value_t = 6.0)]
    pub min_prominence: f64,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// `modalrt frd plot`.
#[derive(Debug, Args)]
pub struct PlotArgs {
    /// FRD file (.csv, .uff or .unv).
    pub file: PathBuf,
    /// SVG to write.
    #[arg(long, short)]
    pub out: PathBuf,
    /// Outputs to plot, by name or 1-based index (default: all).
    #[arg(long, value_delimiter = ',')]
    pub outputs: Vec<String>,
    /// Inputs to plot, by name or 1-based index (default: all).
    #[arg(long, value_delimiter = ',')]
    pub inputs: Vec<String>,
}

/// The 0-based indices of `wanted` (names or 1-based numbers) among `chs` (all when empty).
fn pick(wanted: &[String], chs: &[Channel], what: &str) -> Result<Vec<usize>, String> {
    if wanted.is_empty() {
        return Ok((0..chs.len()).collect());
    }
    wanted
        .iter()
        .map(|w| {
            let by_name = chs.iter().position(|c| c.name == *w);
            let by_number = w
                .parse::<usize>()
                .ok()
                .filter(|n| (1..=chs.len()).contains(n));
            by_name.or(by_number.map(|n| n - 1)).ok_or_else(|| {
                let have: Vec<&str> = chs.iter().map(|c| c.name.as_str()).collect();
                format!("no {what} '{w}' (have {})", have.join(", "))
            })
        })
        .collect()
}

#[derive(Debug, Clone, Args)]
pub struct Band {
    /// Lowest frequency kept [Hz].
    #[arg(long, default_value_t = 0.0)]
    f_min: f64,
    /// Highest frequency kept [Hz].
    #[arg(long, default_value_t = f64::INFINITY)]
    f_max: f64,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum WindowArg {
    /// Periodic Hann.
    Hann,
    /// Rectangular (periodic excitation, one period per segment).
    Rect,
}

fn print_peaks(peaks: &[Peak], json: bool) -> Result<(), Box<dyn std::error::Error>> {
    if json {
        let v = serde_json::json!({ "peaks": peaks });
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    println!(
        "{:>4} {:>10} {:>9} {:>10}",
        "peak", "f [Hz]", "zeta", "prom [dB]"
    );
    let coarse = |p: &Peak| p.bandwidth_bins.is_some_and(|b| b < RESOLVED_BINS);
    for (i, p) in peaks.iter().enumerate() {
        let mark = if coarse(p) { "*" } else { "" };
        let z = p.zeta.map_or("-".to_string(), |z| format!("{z:.4}{mark}"));
        println!(
            "{:>4} {:>10.3} {:>9} {:>10.1}",
            i + 1,
            p.freq_hz,
            z,
            p.prominence_db
        );
    }
    if peaks.iter().any(coarse) {
        println!(
            "* the half-power band spans fewer than {RESOLVED_BINS} grid steps: the grid is too coarse for ζ, which is at most this (a finer grid: longer records, a larger --nperseg)"
        );
    }
    Ok(())
}

pub fn run(cmd: FrdCmd) -> Result<(), Box<dyn std::error::Error>> {
    match cmd {
        FrdCmd::Model(a) => model(a),
        FrdCmd::Simulate(a) => simulate(a),
        FrdCmd::Estimate(a) => estimate(a),
        FrdCmd::Peaks(a) => peaks(a),
        FrdCmd::Plot(a) => plot(a),
    }
}

fn model(a: ModelArgs) -> Result<(), Box<dyn std::error::Error>> {
    let ModelArgs {
        config,
        out,
        f_min,
        f_max,
        df,
        discrete,
    } = a;
    let cfg = config.load()?;
    let model = ModalModel::from_config(&cfg)?;
    let freqs = checked_grid(f_min, f_max, df)?;
    let frd = if discrete {
        let sim = Simulator::new(&model, &cfg.sim)?;
        Frd::from_simulator(&sim, &model, freqs)?
    } else {
        Frd::from_model(&model, freqs)?
    };
    frf::write(&frd, &out)?;
    modalrt::say!(
        "wrote {} ({} frequencies, {} outputs × {} inputs)",
        out.display(),
        frd.len(),
        frd.ny(),
        frd.nu()
    );
    Ok(())
}

/// The model's inputs named in `inputs` (all when empty), as column indices.
fn input_columns(model: &ModalModel, inputs: &[String]) -> Result<Vec<usize>, String> {
    if inputs.is_empty() {
        return Ok((0..model.n_inputs()).collect());
    }
    let have = || {
        model
            .inputs
            .iter()
            .map(|c| c.name.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    };
    inputs
        .iter()
        .map(|n| {
            model
                .inputs
                .iter()
                .position(|c| &c.name == n)
                .ok_or_else(|| format!("unknown input '{n}' (have {})", have()))
        })
        .collect()
}

/// The progress bar of `inputs` sweeps, `total` samples in all.
fn sweep_bar(total: u64, inputs: usize) -> Result<ProgressBar, Box<dyn std::error::Error>> {
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template(
            "{msg} [{bar:40}] {percent:>3}% {pos}/{len} samples ({eta} left)",
        )?
        .progress_chars("=> "),
    );
    bar.set_message(format!("sweeping {inputs} inputs"));
    Ok(bar)
}

fn simulate(a: SimulateArgs) -> Result<(), Box<dyn std::error::Error>> {
    let SimulateArgs {
        config,
        out,
        f_min,
        f_max,
        duration,
        tail,
        amplitude,
        repeats,
        seed,
        inputs,
        json,
    } = a;
    let mut cfg = config.load()?;
    if let Some(s) = seed {
        cfg.sim.seed = s;
    }
    let model = ModalModel::from_config(&cfg)?;
    let mut sim = Simulator::new(&model, &cfg.sim)?;
    let cols = input_columns(&model, &inputs)?;
    let plan = SweepPlan {
        sweep: LogSweep {
            f_start: f_min,
            f_stop: f_max,
            duration_s: duration,
            amplitude,
            fade_s: (0.025 * duration).min(0.5),
        },
        tail_s: tail,
        repeats,
        band: (f_min, f_max),
    };
    let total = plan.total_samples(sim.rate_hz(), cols.len());
    let bar = sweep_bar(total, cols.len())?;
    let id = identify::identify(&mut sim, &model, &cols, &plan, &mut |n| bar.set_position(n))?;
    bar.finish_and_clear();
    if id.clipped_samples > 0 {
        modalrt::say!(
            "warning: {} output samples clipped at the ADC range (±{} V): lower --amplitude",
            id.clipped_samples,
            cfg.sim.adc_range
        );
    }
    let frd = id.frd;
    frf::write(&frd, &out)?;
    modalrt::say!(
        "wrote {} ({} frequencies, df = {:.4} Hz, {} outputs × {} inputs, {} sweeps each)",
        out.display(),
        frd.len(),
        frd.freqs_hz()
            .get(1)
            .zip(frd.freqs_hz().first())
            .map_or(0.0, |(a, b)| a - b),
        frd.ny(),
        frd.nu(),
        repeats
    );
    let p = peaks::find_peaks(
        &frd,
        &PeakOptions {
            f_min,
            f_max,
            ..Default::default()
        },
    )?;
    print_peaks(&p, json)
}

fn estimate(a: EstimateArgs) -> Result<(), Box<dyn std::error::Error>> {
    let EstimateArgs {
        data,
        fs,
        inputs,
        outputs,
        nperseg,
        overlap,
        window,
        band,
        out,
    } = a;
    let td = timedata::read(&data)?;
    let get = |n: &String| {
        td.column(n).ok_or_else(|| {
            format!(
                "{}: no column '{n}' (have {})",
                data.display(),
                td.names.join(", ")
            )
        })
    };
    let in_ch: Vec<Channel> = inputs.iter().map(|n| Channel::new(n.clone(), "")).collect();
    let out_ch: Vec<Channel> = outputs
        .iter()
        .map(|n| Channel::new(n.clone(), ""))
        .collect();
    let ins = inputs
        .iter()
        .zip(&in_ch)
        .map(|(n, c)| {
            get(n).map(|d| Signal {
                channel: c,
                data: d,
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let outs = outputs
        .iter()
        .zip(&out_ch)
        .map(|(n, c)| {
            get(n).map(|d| Signal {
                channel: c,
                data: d,
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let opts = WelchOptions {
        nperseg,
        overlap,
        window: match window {
            WindowArg::Hann => Window::Hann,
            WindowArg::Rect => Window::Rectangular,
        },
        detrend: true,
    };
    let frd = estimate::h1(fs, &ins, &outs, &opts, (band.f_min, band.f_max))
        .map_err(|e| format!("{}: {e}", data.display()))?;
    frf::write(&frd, &out)?;
    modalrt::say!(
        "wrote {} ({} frequencies, {} outputs × {} inputs, with coherence)",
        out.display(),
        frd.len(),
        frd.ny(),
        frd.nu()
    );
    Ok(())
}

fn peaks(a: PeaksArgs) -> Result<(), Box<dyn std::error::Error>> {
    let PeaksArgs {
        file,
        band,
        min_prominence,
        json,
    } = a;
    let frd = frf::read(&file)?;
    let p = peaks::find_peaks(
        &frd,
        &PeakOptions {
            min_prominence_db: min_prominence,
            f_min: band.f_min,
            f_max: band.f_max,
        },
    )
    .map_err(|e| format!("{}: {e}", file.display()))?;
    print_peaks(&p, json)
}

fn plot(a: PlotArgs) -> Result<(), Box<dyn std::error::Error>> {
    let PlotArgs {
        file,
        out,
        outputs,
        inputs,
    } = a;
    let frd = frf::read(&file)?;
    let named = |e: String| format!("{}: {e}", file.display());
    let o = pick(&outputs, frd.outputs(), "output").map_err(named)?;
    let i = pick(&inputs, frd.inputs(), "input").map_err(named)?;
    let pairs: Vec<(usize, usize)> = o
        .iter()
        .flat_map(|&a| i.iter().map(move |&b| (a, b)))
        .collect();
    frf::plot::frd_plot(&out, &frd, &pairs, &[]).map_err(|e| format!("{}: {e}", out.display()))?;
    modalrt::say!(
        "wrote {} ({} channel pairs{})",
        out.display(),
        pairs.len(),
        if frd.has_coherence() {
            ", with coherence"
        } else {
            ""
        }
    );
    Ok(())
}
