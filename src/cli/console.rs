//! `modalrt console`: the lab console in a browser (thin: the console is
//! `modalrt::runtime::console`).

use modalrt::frf::estimate::Window;
use modalrt::runtime::console::{ConsoleArgs, Remote, view::ViewConfig};
use std::net::SocketAddr;

/// The options of `console`.
#[derive(Debug, clap::Args)]
pub struct ConsoleCmd {
    /// Rig name (services modalrt/<rig>/…).
    #[arg(long, default_value = "sim")]
    pub rig: String,
    /// Address to serve the page on. Anything but loopback makes the console reachable from
    /// other machines: their reads need no token, their actions do.
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub listen: SocketAddr,
    /// No action buttons; every action (publish, identify, apply, rollback) is refused.
    #[arg(long)]
    pub read_only: bool,
    /// Strip charts keep every Nth sample (by seq: the values are the samples', exactly);
    /// 1 sends all 10 kHz to every page.
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(1..=10_000))]
    pub decimate: u64,
    /// Spectra: Welch segment [samples] (32768 = 3.3 s, 0.31 Hz bins: the sim's multisine
    /// period). Even, 256 … 1048576.
    #[arg(long, default_value_t = 32_768, value_parser = clap::value_parser!(u64).range(256..=1_048_576))]
    pub nperseg: u64,
    /// Spectra window: hann, or rectangular (exact for a periodic disturbance whose period
    /// is --nperseg).
    #[arg(long, default_value = "hann", value_parser = ["hann", "rectangular"])]
    pub window: String,
    /// Spectra: seconds to wait after a parameter switch or the end of the designer's
    /// excitation before averaging again (the structure's transient: the beam's mode 1,
    /// 8.9 Hz, decays by e in ≈ 3.5 s).
    #[arg(long, default_value_t = 8.0, value_parser = modalrt::runtime::shared::args::non_negative)]
    pub settle_s: f64,
    #[command(flatten)]
    pub remote: super::remote::RemoteArgs,
}

pub fn run(c: ConsoleCmd) -> Result<(), Box<dyn std::error::Error>> {
    modalrt::runtime::shared::service::init_tracing();
    if c.settle_s > 600.0 {
        return Err(format!("--settle-s {} must be at most 600", c.settle_s).into());
    }
    if c.nperseg % 2 == 1 {
        return Err(format!("--nperseg {} must be even", c.nperseg).into());
    }
    let remote = match &c.remote.remote {
        None => None,
        Some(e) => Some(Remote {
            endpoint: e.clone(),
            login: c.remote.login()?,
            signing: match c.remote.credentials()? {
                Some(_) => Some((c.remote.signing()?, c.remote.user.clone())),
                None => None,
            },
        }),
    };
    let args = ConsoleArgs {
        rig: c.rig.clone(),
        listen: c.listen,
        remote,
        read_only: c.read_only,
        view: ViewConfig {
            decimate: c.decimate,
            keep_s: 30.0,
            nperseg: c.nperseg as usize,
            window: if c.window == "rectangular" {
                Window::Rectangular
            } else {
                Window::Hann
            },
            settle: (c.settle_s * modalrt::runtime::console::view::FS) as u64,
        },
    };
    let stop = modalrt::rt::signals::termination_flag();
    let rig = c.rig;
    modalrt::runtime::console::run(args, stop, |url| {
        use std::io::Write;
        // a closed stdout (a reader that took the URL and went) must not end the console
        let mut out = std::io::stdout();
        let _ = writeln!(out, "console of rig '{rig}': {url}");
        if !c.read_only {
            let _ = writeln!(
                out,
                "(the token in the URL is what actions need; keep it to yourself)"
            );
        }
        let _ = out.flush();
    })?;
    Ok(())
}
