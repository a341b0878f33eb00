//! One supervised child process: spawned with `PR_SET_PDEATHSIG` (it gets SIGTERM if `up`
//! dies, even by SIGKILL), stopped with SIGTERM and, after a grace period, SIGKILL, and
//! always reaped. A child starts with SIGINT/SIGTERM blocked and unblocks them once its
//! handler is installed ([`termination_flag`](crate::rt::signals::termination_flag)), so a stop
//! that arrives during its start-up is held, not fatal: it still stops cleanly and reports.

use std::ffi::OsString;
use std::os::unix::process::CommandExt;
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus};
use std::time::{Duration, Instant};

/// How to start a process.
#[derive(Debug, Clone)]
pub struct ChildSpec {
    /// Its binary name (`modalrt-io`, …): for messages and `pgrep`.
    pub name: &'static str,
    /// The executable.
    pub program: PathBuf,
    /// Its arguments (they carry `--rig <name>`).
    pub args: Vec<OsString>,
    /// Time it gets between SIGTERM and SIGKILL.
    pub grace: Duration,
}

impl ChildSpec {
    /// Spawns it; the child is sent SIGTERM when this thread's process dies.
    pub fn spawn(&self) -> std::io::Result<Child> {
        self.command().spawn()
    }

    /// The command [`ChildSpec::spawn`] runs.
    fn command(&self) -> Command {
        let mut cmd = Command::new(&self.program);
        cmd.args(&self.args);
        // SAFETY: getpid is async-signal-safe; called before the fork.
        let parent = unsafe { libc::getpid() };
        // SAFETY: only async-signal-safe calls (sigprocmask, prctl, getppid) run between fork
        // and exec.
        unsafe {
            cmd.pre_exec(move || {
                block_termination()?;
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                if libc::getppid() != parent {
                    // the parent died before prctl took effect
                    return Err(std::io::Error::other("parent exited during spawn"));
                }
                Ok(())
            });
        }
        cmd
    }
}

/// Blocks SIGINT and SIGTERM in the calling (forked, single-threaded) process; the mask
/// survives `exec`.
///
/// # Safety
/// Only between fork and exec: it changes the whole process's mask.
unsafe fn block_termination() -> std::io::Result<()> {
    // SAFETY: sigset operations on a local set; sigprocmask is async-signal-safe.
    unsafe {
        let mut set: libc::sigset_t = std::mem::zeroed();
        libc::sigemptyset(&mut set);
        libc::sigaddset(&mut set, libc::SIGINT);
        libc::sigaddset(&mut set, libc::SIGTERM);
        if libc::sigprocmask(libc::SIG_BLOCK, &set, std::ptr::null_mut()) != 0 {
            return Err(std::io::Error::last_os_error());
        }
    }
    Ok(())
}

/// Sends SIGTERM to a running child.
pub fn terminate(child: &Child) {
    // SAFETY: kill(2) on our own, not yet reaped, child's pid.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
}

/// Waits for `child` until `deadline`, then SIGKILLs and reaps it. Never leaves a zombie.
pub fn reap_by(child: &mut Child, deadline: Instant) -> std::io::Result<ExitStatus> {
    loop {
        if let Some(s) = child.try_wait()? {
            return Ok(s);
        }
        if Instant::now() >= deadline {
            let _ = child.kill();
            return child.wait();
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// "exit status: 1", "signal 9 (SIGKILL)", …
pub fn describe(s: &ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (s.code(), s.signal()) {
        (Some(c), _) => format!("exit status {c}"),
        (None, Some(9)) => "signal 9, SIGKILL".into(),
        (None, Some(15)) => "signal 15, SIGTERM".into(),
        (None, Some(n)) => format!("signal {n}"),
        _ => s.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The `SigBlk` mask in a /proc/<pid>/status text.
    fn blocked_of(status: &[u8]) -> u64 {
        let text = String::from_utf8_lossy(status);
        let line = text.lines().find(|l| l.starts_with("SigBlk:")).unwrap();
        u64::from_str_radix(line["SigBlk:".len()..].trim(), 16).unwrap()
    }

    #[test]
    fn a_child_starts_with_sigint_and_sigterm_blocked_and_nothing_else() {
        let spec = ChildSpec {
            name: "cat",
            program: "cat".into(),
            args: vec!["/proc/self/status".into()],
            grace: Duration::from_secs(1),
        };
        let out = spec.command().output().unwrap();
        assert!(out.status.success());
        let bit = |sig: i32| 1u64 << (sig - 1);
        assert_eq!(
            blocked_of(&out.stdout),
            bit(libc::SIGINT) | bit(libc::SIGTERM)
        );
    }
}
