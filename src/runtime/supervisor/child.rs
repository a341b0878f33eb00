//! One supervised child process: spawned with `PR_SET_PDEATHSIG` (it gets SIGTERM if `up`
//! dies, even by SIGKILL), stopped with SIGTERM and, after a grace period, SIGKILL, and
//! always reaped.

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
        let mut cmd = Command::new(&self.program);
        cmd.args(&self.args);
        // SAFETY: getpid is async-signal-safe; called before the fork.
        let parent = unsafe { libc::getpid() };
        // SAFETY: only async-signal-safe calls (prctl, getppid) run between fork and exec.
        unsafe {
            cmd.pre_exec(move || {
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
        cmd.spawn()
    }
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
