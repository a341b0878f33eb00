//! SIGINT/SIGTERM as a flag the cycle polls (no handler code runs in the cycle).

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

/// A flag set on SIGINT or SIGTERM. Installs the handlers, then unblocks both signals in the
/// calling thread (the supervisor starts its children with them blocked, so one sent during
/// start-up is delivered here, now). Call it from the main thread before spawning threads.
pub fn termination_flag() -> Arc<AtomicBool> {
    let flag = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        // registration only fails for forbidden signals, which these are not
        let _ = signal_hook::flag::register(sig, Arc::clone(&flag));
    }
    unblock_termination();
    flag
}

fn unblock_termination() {
    // SAFETY: sigset operations on a local set; pthread_sigmask on the calling thread.
    unsafe {
        let mut set: libc::sigset_t = std::mem::zeroed();
        libc::sigemptyset(&mut set);
        libc::sigaddset(&mut set, libc::SIGINT);
        libc::sigaddset(&mut set, libc::SIGTERM);
        libc::pthread_sigmask(libc::SIG_UNBLOCK, &set, std::ptr::null_mut());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn is_blocked(sig: i32) -> bool {
        // SAFETY: reads the calling thread's mask into a local set.
        unsafe {
            let mut now: libc::sigset_t = std::mem::zeroed();
            libc::pthread_sigmask(libc::SIG_BLOCK, std::ptr::null(), &mut now);
            libc::sigismember(&now, sig) == 1
        }
    }

    #[test]
    fn the_flag_unblocks_what_the_supervisor_blocked() {
        std::thread::spawn(|| {
            // SAFETY: blocks two signals in this test thread only.
            unsafe {
                let mut set: libc::sigset_t = std::mem::zeroed();
                libc::sigemptyset(&mut set);
                libc::sigaddset(&mut set, libc::SIGTERM);
                libc::sigaddset(&mut set, libc::SIGINT);
                libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut());
            }
            assert!(is_blocked(libc::SIGTERM) && is_blocked(libc::SIGINT));
            let _flag = termination_flag();
            assert!(!is_blocked(libc::SIGTERM) && !is_blocked(libc::SIGINT));
        })
        .join()
        .unwrap();
    }
}
