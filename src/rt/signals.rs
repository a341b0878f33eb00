//! SIGINT/SIGTERM as a flag the cycle polls (no handler code runs in the cycle).

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

/// A flag set on SIGINT or SIGTERM.
pub fn termination_flag() -> Arc<AtomicBool> {
    let flag = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        // registration only fails for forbidden signals, which these are not
        let _ = signal_hook::flag::register(sig, Arc::clone(&flag));
    }
    flag
}
