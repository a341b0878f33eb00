//! `modalrt`: the command-line front end of the modalrt toolkit.

mod cli;

use std::process::ExitCode;

fn main() -> ExitCode {
    // a closed pipe (`modalrt frd peaks F | head -1`) ends the command quietly, as it does
    // `cat` and `grep`: restore the default SIGPIPE action that Rust's runtime ignores
    // SAFETY: signal(2) with a valid signal and the default disposition, before any thread.
    unsafe { libc::signal(libc::SIGPIPE, libc::SIG_DFL) };
    let args: cli::Cli = modalrt::runtime::shared::args::parse();
    match cli::run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            modalrt::say!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
