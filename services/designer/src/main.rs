//! `modalrt-designer`: identifies a rig through its running loop, designs, switches on and
//! verifies — a thin main over [`modalrt::runtime::process::designer`]. `modalrt up` starts it when the
//! rig file has a `[designer]` table; `modalrt designer …` talks to it.

use clap::Parser;
use modalrt::runtime::process::designer::{self, DesignerOptions};
use modalrt::runtime::shared::args;
use modalrt::runtime::{Service, exit_code};
use std::path::PathBuf;
use std::process::ExitCode;

/// The designer process of a modalrt rig: killable at any moment; a restarted one goes on
/// from its state directory while the loop keeps its active set.
#[derive(Debug, Parser)]
#[command(name = "modalrt-designer", version, about)]
struct Args {
    /// Rig runtime configuration (e.g. configs/sim.toml), with a [designer] table.
    config: PathBuf,
    /// Override the rig name.
    #[arg(long)]
    rig: Option<String>,
    /// State directory (default: the config's designer.state_dir, else
    /// modalrt-run/<rig>/designer).
    #[arg(long)]
    state_dir: Option<PathBuf>,
}

fn run(a: Args) -> Result<(), Box<dyn std::error::Error>> {
    let svc = Service::start("modalrt-designer", &a.config, a.rig.as_deref())?;
    let state_dir = a
        .state_dir
        .or_else(|| svc.cfg.designer.as_ref().and_then(|d| d.state_dir.clone()))
        .unwrap_or_else(|| {
            PathBuf::from("modalrt-run")
                .join(&svc.cfg.rig)
                .join("designer")
        });
    designer::run(&svc, &DesignerOptions { state_dir })?;
    Ok(())
}

fn main() -> ExitCode {
    exit_code("modalrt-designer", run(args::parse()))
}
