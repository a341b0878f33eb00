//! `modalrt demo`: the README's main job — the whole identify → design → switch on → verify
//! cycle on the built-in simulated rig, in real time, with progress bars, a table and a plot.

use super::designer::{Follow, print_mode_table};
use clap::Args;
use modalrt::rt::signals;
use modalrt::runtime::process::designer::verify::ModeResult;
use modalrt::runtime::tools::demo::{self, DemoOptions, DemoReport};
use std::path::PathBuf;

/// Run the whole cycle on the simulated rig: identify through the running loop, design,
/// switch on, verify, measure before/after from the log.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Design every isolable mode (1–4), not only mode 3.
    #[arg(long)]
    all: bool,
    /// Identification time [s] (default: the rig file's, 30 s).
    #[arg(long)]
    identify_seconds: Option<f64>,
    /// Directory for the rig files, log, designer state and plot.
    #[arg(long, default_value = "modalrt-demo")]
    dir: PathBuf,
}

pub fn run(a: DemoArgs) -> Result<(), Box<dyn std::error::Error>> {
    if std::env::var_os("RUST_LOG").is_none() {
        // the processes' info lines would run through the progress bars: warnings only
        // SAFETY: still single-threaded (no thread is spawned before this point).
        unsafe { std::env::set_var("RUST_LOG", "warn") };
    }
    let opts = DemoOptions {
        dir: a.dir,
        targets: if a.all { vec![1, 2, 3, 4] } else { vec![3] },
        identify_seconds: a.identify_seconds,
        lockstep: false,
    };
    modalrt::say!(
        "modalrt demo: io, loop, logger and designer on the simulated beam (real time, 10 kHz); target mode{} {:?}",
        if opts.targets.len() > 1 { "s" } else { "" },
        opts.targets
    );
    let mut f = Follow::new("starting io, loop, logger and designer");
    let mut step = String::new();
    let r = demo::run(&opts, signals::termination_flag(), &mut |s, p| {
        if s != step {
            step = s.to_string();
            f.step(s);
        }
        f.on(p);
    });
    f.finish();
    let r = r?;
    print_report(&r);
    Ok(())
}

fn print_report(r: &DemoReport) {
    println!(
        "identified {} ; switched on version {}",
        r.frd.display(),
        r.version
    );
    // the designer's prediction beside the demo's own measurement from the log
    let rows: Vec<ModeResult> = r
        .verdict
        .modes
        .iter()
        .zip(&r.log.modes)
        .map(|(m, l)| ModeResult {
            open_db: l.before_db,
            before_db: l.before_db,
            after_db: l.after_db,
            measured_db: l.after_db - l.before_db,
            ..*m
        })
        .collect();
    print_mode_table(&rows);
    println!(
        "(open: stack → acc peak before, from the log; measured: after − before, from the log)"
    );
    println!(
        "wrote {} and {} ; {:.0} s in all",
        r.plot.display(),
        r.plot.with_extension("png").display(),
        r.seconds
    );
    let a = &r.audit;
    println!(
        "the log replayed through the loop's kernel (`modalrt log replay`): {} commands, {} bit-equal, {} differing, {} not replayable",
        a.replayed, a.bit_equal, a.differing, a.unreplayable
    );
    println!("{}", r.run.line);
}
