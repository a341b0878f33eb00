//! `modalrt designer identify | apply | status | rollback`: thin calls to a rig's running
//! designer (`[designer]` in the rig file, started by `modalrt up`).

use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use modalrt::rig::IdentSignal;
use modalrt::runtime::bridge::remote::RemoteDesigner;
use modalrt::runtime::process::designer::client::{DesignerClient, Progress};
use modalrt::runtime::process::designer::verify::{ModeResult, Verdict};
use serde_json::{Value, json};
use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Which rig, and where.
#[derive(Debug, Clone, Args)]
pub struct RigArg {
    /// Rig name (services modalrt/<rig>/…).
    #[arg(long, default_value = "sim")]
    pub rig: String,
    #[command(flatten)]
    pub remote: super::remote::RemoteArgs,
}

/// The designer's commands.
#[derive(Debug, Subcommand)]
pub enum DesignerCmd {
    /// Identify the rig through the running loop (controllers stay on); writes the FRD.
    Identify(DesignerIdentifyArgs),
    /// Design from an FRD (default: the last identified), switch on, verify from live data;
    /// rolled back by the designer if worse than predicted (exit 1).
    Apply(DesignerApplyArgs),
    /// What the designer is doing and what it published.
    Status(DesignerStatusArgs),
    /// Restore the set before the newest one (open loop if there is none).
    Rollback(DesignerRollbackArgs),
}

/// The options of `Identify`.
#[derive(Debug, clap::Args)]
pub struct DesignerIdentifyArgs {
    #[command(flatten)]
    pub rig: RigArg,
    /// Total excitation time [s] (default: the rig file's designer.identify_seconds; the
    /// designer refuses one too short for the estimate and names the minimum).
    #[arg(long, value_parser = modalrt::runtime::shared::args::positive)]
    pub seconds: Option<f64>,
    /// Excitation per actuator [V]: RMS (random, multisine) or peak (sweep).
    #[arg(long, value_parser = modalrt::runtime::shared::args::positive)]
    pub amplitude: Option<f64>,
    /// random: every actuator at once, uncorrelated; sweep, multisine: one at a time.
    #[arg(long)]
    pub signal: Option<IdentSignal>,
    /// FRD file to write (.csv, .uff).
    #[arg(long, short)]
    pub out: PathBuf,
    /// Also draw the FRD (each actuator → its sensor, stack → acc; coherence under it)
    /// as .svg or .png.
    #[arg(long)]
    pub plot: Option<PathBuf>,
}

/// The options of `Apply`.
#[derive(Debug, clap::Args)]
pub struct DesignerApplyArgs {
    #[command(flatten)]
    pub rig: RigArg,
    /// FRD file (default: the designer's last identification).
    #[arg(long)]
    pub frd: Option<PathBuf>,
    /// Target mode, 1-based; repeat for several modal controllers.
    #[arg(long, required = true)]
    pub target: Vec<usize>,
    /// PPF: `auto`, `auto:kappa=K`, or `g=G,zeta=Z,wf=auto|HZ`.
    #[arg(long, default_value = "auto")]
    pub ppf: String,
    /// Switch on without verifying.
    #[arg(long)]
    pub no_verify: bool,
    /// Draw stack → acc open and as the new set closes it (predicted on the FRD), each
    /// mode marked with its predicted and measured change, as .svg or .png.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Refuse an FRD whose coherence at a listed mode (its actuator → sensor entries
    /// weighted by |G|²) is below this (a good identification through this rig's loop has
    /// 0.5 at mode 1, where 0.61 Hz bins leak, and 0.7–0.9 at modes 2–3).
    #[arg(long, default_value_t = 0.3, value_parser = modalrt::runtime::shared::args::non_negative)]
    pub min_coherence: f64,
    /// Design even when the coherence is below --min-coherence.
    #[arg(long)]
    pub ignore_coherence: bool,
    /// One JSON object instead of the report.
    #[arg(long)]
    pub json: bool,
}

/// The options of `Status`.
#[derive(Debug, clap::Args)]
pub struct DesignerStatusArgs {
    #[command(flatten)]
    pub rig: RigArg,
    /// JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// The options of `Rollback`.
#[derive(Debug, clap::Args)]
pub struct DesignerRollbackArgs {
    #[command(flatten)]
    pub rig: RigArg,
}

/// Follows the designer's progress replies: a bar on a terminal (the phase and what it waits
/// for as its message), one line per phase when stderr is a pipe or a file.
pub struct Follow {
    bar: ProgressBar,
    tty: bool,
    t0: Instant,
    last: String,
    started: bool,
}

impl Follow {
    /// A follower; `first` is shown until the first progress reply.
    pub fn new(first: &str) -> Self {
        let tty = std::io::stderr().is_terminal();
        let bar = ProgressBar::new(1);
        if let Ok(s) =
            ProgressStyle::with_template("{spinner} {msg:48} [{bar:30}] {percent:>3}% ({eta} left)")
        {
            bar.set_style(s.progress_chars("=> "));
        }
        bar.set_message(first.to_string());
        bar.enable_steady_tick(Duration::from_millis(200));
        let f = Follow {
            bar,
            tty,
            t0: Instant::now(),
            last: String::new(),
            started: false,
        };
        f.line(first);
        f
    }

    fn line(&self, what: &str) {
        if !self.tty {
            modalrt::say!("[{:5.0} s] {what}", self.t0.elapsed().as_secs_f64());
        }
    }

    /// Starts a new step (a new request): the bar from zero.
    pub fn step(&mut self, what: &str) {
        self.bar.reset();
        self.started = false;
        self.bar.set_message(what.to_string());
        self.last = what.to_string();
    }

    /// Updates from a progress reply.
    pub fn on(&mut self, p: &Progress) {
        self.bar.set_length(p.total.max(1));
        if !self.started && p.done > 0 {
            self.started = true;
            self.bar.reset_eta(); // the rate from here on, not from the wait before
        }
        self.bar.set_position(p.done);
        let phase = p.body["phase"].as_str().unwrap_or("working");
        let msg = match p.body["detail"]["stage"].as_str() {
            Some(stage) => format!("{phase}: {stage}"),
            None => phase.to_string(),
        };
        if msg != self.last {
            self.line(&msg);
            self.bar.set_message(msg.clone());
            self.last = msg;
        }
    }

    /// Removes the bar.
    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

/// Sends one request with a progress bar; the designer's result.
pub fn call(rig: &RigArg, req: Value) -> Result<Value, Box<dyn std::error::Error>> {
    let mut c = match rig.remote.connect(&rig.rig)? {
        Some(r) => {
            let creds = rig.remote.signing()?;
            let link = RemoteDesigner::new(r, creds, rig.remote.user.clone())?;
            DesignerClient::over(&rig.rig, Box::new(link))
        }
        None => DesignerClient::new(&rig.rig)?,
    };
    let what = format!("sending '{}'", req["op"].as_str().unwrap_or("?"));
    let mut f = Follow::new(&what);
    let r = c.call(&req, |p| f.on(p));
    f.finish();
    Ok(r?)
}

pub fn run(cmd: DesignerCmd) -> Result<(), Box<dyn std::error::Error>> {
    modalrt::runtime::shared::service::init_tracing();
    match cmd {
        DesignerCmd::Identify(a) => identify(a),
        DesignerCmd::Apply(a) => apply(a),
        DesignerCmd::Status(a) => status(a),
        DesignerCmd::Rollback(a) => rollback(a),
    }
}

fn identify(a: DesignerIdentifyArgs) -> Result<(), Box<dyn std::error::Error>> {
    let DesignerIdentifyArgs {
        rig,
        seconds,
        amplitude,
        signal,
        out,
        plot,
    } = a;
    if let Some(p) = &plot {
        modalrt::figure::check_path(p)?;
    }
    let req = json!({"op": "identify", "seconds": seconds, "amplitude_v": amplitude,
                     "signal": signal});
    let r = call(&rig, req)?;
    let src = PathBuf::from(r["frd"].as_str().ok_or("the designer sent no FRD path")?);
    let src = designer_file(&rig, &src)?;
    let frd = modalrt::frf::read(src.path())?;
    modalrt::frf::write(&frd, &out)?;
    if let Some(p) = &plot {
        plot_identified(&frd, p)?;
    }
    modalrt::say!(
        "wrote {} ({} bins, {} × {}; {:.0} % of entries with coherence > 0.9)",
        out.display(),
        frd.len(),
        frd.ny(),
        frd.nu(),
        100.0 * r["coherent_fraction"].as_f64().unwrap_or(0.0)
    );
    Ok(())
}

fn apply(a: DesignerApplyArgs) -> Result<(), Box<dyn std::error::Error>> {
    let DesignerApplyArgs {
        rig,
        frd,
        target,
        ppf,
        no_verify,
        plot,
        min_coherence,
        ignore_coherence,
        json,
    } = a;
    if let Some(p) = &plot {
        modalrt::figure::check_path(p)?;
    }
    let frd = frd.map(std::path::absolute).transpose()?;
    let req = json!({"op": "apply", "frd": frd, "targets": target, "ppf": ppf,
                     "verify": !no_verify, "min_coherence": min_coherence,
                     "allow_low_coherence": ignore_coherence});
    match call(&rig, req) {
        Ok(r) => {
            if json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                print_apply(&r);
            }
            match &plot {
                Some(p) => plot_applied(&rig, frd.as_deref(), &r, p),
                None => Ok(()),
            }
        }
        Err(e) if json => {
            println!("{}", json!({"error": e.to_string()}));
            Err(e)
        }
        Err(e) => Err(e),
    }
}

fn status(a: DesignerStatusArgs) -> Result<(), Box<dyn std::error::Error>> {
    let DesignerStatusArgs { rig, json } = a;
    let r = call(&rig, json!({"op": "status"}))?;
    if json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        print_status(&r);
    }
    Ok(())
}

fn rollback(a: DesignerRollbackArgs) -> Result<(), Box<dyn std::error::Error>> {
    let DesignerRollbackArgs { rig } = a;
    let r = call(&rig, json!({"op": "rollback"}))?;
    println!(
        "restored {} as version {} (replacing version {})",
        r["restored"].as_str().unwrap_or("?"),
        r["version"],
        r["replaced"]
    );
    Ok(())
}

fn print_apply(r: &Value) {
    println!("published version {}", r["version"]);
    match serde_json::from_value::<Verdict>(r["verdict"].clone()) {
        Ok(v) => {
            print_modes(&v);
            let record = match r["record_miss_ratio"].as_f64() {
                Some(m) => format!(
                    "; the loop missed {:.3} % of its deadlines during the records",
                    100.0 * m
                ),
                None => String::new(),
            };
            println!("kept: measured within the margin of the prediction{record}");
        }
        Err(_) => println!("not verified (--no-verify)"),
    }
}

/// `identify --plot`: each actuator → its own sensor, and stack → acc.
fn plot_identified(frd: &modalrt::frf::Frd, path: &std::path::Path) -> Result<(), String> {
    let find = |names: &[modalrt::frf::Channel], n: &str| names.iter().position(|c| c.name == n);
    let mut pairs: Vec<(usize, usize)> = (1..=frd.nu())
        .filter_map(|i| {
            Some((
                find(frd.outputs(), &format!("sensor{i}"))?,
                find(frd.inputs(), &format!("act{i}"))?,
            ))
        })
        .collect();
    if let (Some(z), Some(w)) = (find(frd.outputs(), "acc"), find(frd.inputs(), "stack")) {
        pairs.push((z, w));
    }
    if pairs.is_empty() {
        pairs = (0..frd.ny().min(frd.nu())).map(|i| (i, i)).collect();
    }
    modalrt::frf::plot::frd_plot(path, frd, &pairs, &[])?;
    modalrt::say!("wrote {}", path.display());
    Ok(())
}

/// A file the designer wrote: here, or fetched from the rig's host through the bridge into a
/// temporary file (removed when dropped).
enum DesignerFile {
    Here(PathBuf),
    Fetched(tempfile::TempPath),
}

impl DesignerFile {
    fn path(&self) -> &std::path::Path {
        match self {
            DesignerFile::Here(p) => p,
            DesignerFile::Fetched(t) => t,
        }
    }
}

/// `path` as the designer named it, readable here.
fn designer_file(
    rig: &RigArg,
    path: &std::path::Path,
) -> Result<DesignerFile, Box<dyn std::error::Error>> {
    let Some(r) = rig.remote.connect(&rig.rig)? else {
        return Ok(DesignerFile::Here(path.to_path_buf()));
    };
    let name = path
        .file_name()
        .and_then(|n| n.to_str())
        .ok_or("the designer named no file")?;
    let bytes = r.fetch_file(name)?;
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("dat");
    let tmp = tempfile::Builder::new()
        .suffix(&format!(".{ext}"))
        .tempfile()?;
    std::fs::write(tmp.path(), bytes)?;
    Ok(DesignerFile::Fetched(tmp.into_temp_path()))
}

/// `apply --plot`: the FRD the designer used and the set it published, from its state.
fn plot_applied(
    rig: &RigArg,
    frd: Option<&std::path::Path>,
    r: &Value,
    path: &std::path::Path,
) -> Result<(), Box<dyn std::error::Error>> {
    let st = call(rig, json!({"op": "status"}))?;
    let dir = PathBuf::from(
        st["state_dir"]
            .as_str()
            .ok_or("the designer sent no state_dir")?,
    );
    let frd_path = match frd {
        Some(p) => p.to_path_buf(),
        None => dir.join(st["last_frd"].as_str().ok_or("the designer has no FRD")?),
    };
    let version = r["version"].as_u64().ok_or("no version in the reply")?;
    let set_file = designer_file(rig, &dir.join(format!("set-v{version}.toml")))?;
    let set = modalrt::control::params::ParamSet::load(set_file.path())?;
    let modes: Vec<ModeResult> = serde_json::from_value::<Verdict>(r["verdict"].clone())
        .map(|v| v.modes)
        .unwrap_or_default();
    let marks: Vec<modalrt::figure::Marker> = modes
        .iter()
        .map(|m| modalrt::figure::Marker {
            x: m.freq_hz,
            label: format!(
                "{}: {:+.1} / {:+.1} dB",
                m.mode, m.predicted_db, m.measured_db
            ),
        })
        .collect();
    let frd_file = match frd {
        Some(_) => DesignerFile::Here(frd_path),
        None => designer_file(rig, &frd_path)?,
    };
    let frd = modalrt::frf::read(frd_file.path())?;
    let fig = modalrt::design::plot::applied_figure(&frd, &set, &marks)?;
    modalrt::figure::write(&fig, path)?;
    modalrt::say!(
        "wrote {} (markers: mode: predicted / measured change)",
        path.display()
    );
    Ok(())
}

/// The designer's verdict: the per-mode table and the saturation.
pub fn print_modes(v: &Verdict) {
    print_mode_table(&v.modes);
    println!("saturated samples: {:.3} %", 100.0 * v.saturated);
}

/// The per-mode table: open peak, predicted and measured change.
pub fn print_mode_table(modes: &[ModeResult]) {
    println!(
        "{:>5} {:>9} {:>10} {:>15} {:>14}",
        "mode", "f [Hz]", "open [dB]", "predicted [dB]", "measured [dB]"
    );
    for m in modes {
        println!(
            "{:>5} {:>9.2} {:>10.1} {:>+15.1} {:>+14.1}{}",
            m.mode,
            m.freq_hz,
            m.open_db,
            m.predicted_db,
            m.measured_db,
            if m.target { "  ← target" } else { "" }
        );
    }
}

fn print_status(r: &Value) {
    println!("phase: {}", r["phase"].as_str().unwrap_or("?"));
    println!(
        "state directory: {}",
        r["state_dir"].as_str().unwrap_or("?")
    );
    println!(
        "last version: {}; loop runs version {}",
        r["last_version"], r["loop_active_version"]
    );
    if let Some(f) = r["last_frd"].as_str() {
        println!("last FRD: {f}");
    }
    let db = |v: &Value| -> String {
        let x: Vec<String> = v
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(|x| x.as_f64())
            .map(|x| format!("{x:+.1} dB"))
            .collect();
        if x.is_empty() {
            "–".into()
        } else {
            x.join(", ")
        }
    };
    for p in r["published"].as_array().into_iter().flatten() {
        println!(
            "  version {:>4}: targets predicted {:<18} measured {}{}",
            p["version"],
            db(&p["predicted_db"]),
            db(&p["measured_db"]),
            if p["bad"].as_bool() == Some(true) {
                "  (rolled back)"
            } else {
                ""
            }
        );
    }
}
