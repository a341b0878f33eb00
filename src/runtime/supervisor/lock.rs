//! One `modalrt up` per rig: a lock file `modalrt-<rig>.up.lock` in the temporary directory,
//! held with `flock` for the life of the supervisor (the kernel drops it when the process dies,
//! however it dies), holding the owner's pid for the message of a second `up`.

use std::io::{Read, Seek, Write};
use std::os::fd::AsRawFd;
use std::path::PathBuf;

/// The held lock of a rig.
#[derive(Debug)]
pub struct RigLock {
    _file: std::fs::File,
}

/// Why the rig could not be locked.
#[derive(Debug, thiserror::Error)]
pub enum LockError {
    /// Another `modalrt up` runs this rig.
    #[error("rig '{rig}' is already up (pid {pid}): stop it first, or give this run another --rig")]
    Taken {
        /// The rig.
        rig: String,
        /// The owner's pid (0 if unreadable).
        pid: u32,
    },
    /// The lock file could not be used.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
}

/// The lock file of `rig`.
pub fn lock_path(rig: &str) -> PathBuf {
    std::env::temp_dir().join(format!("modalrt-{rig}.up.lock"))
}

impl RigLock {
    /// Takes the rig's lock, or says who has it.
    pub fn take(rig: &str) -> Result<Self, LockError> {
        let path = lock_path(rig);
        let io = |source| LockError::Io {
            path: path.display().to_string(),
            source,
        };
        let mut f = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(io)?;
        // SAFETY: flock on a file descriptor this function owns.
        if unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
            let mut text = String::new();
            let _ = f.read_to_string(&mut text);
            let pid = text.trim().parse().unwrap_or(0);
            return Err(LockError::Taken {
                rig: rig.to_string(),
                pid,
            });
        }
        f.set_len(0).map_err(io)?;
        f.rewind().map_err(io)?;
        write!(f, "{}", std::process::id()).map_err(io)?;
        Ok(RigLock { _file: f })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_lock_of_a_rig_names_the_first_owner() {
        let rig = format!("locktest-{}", std::process::id());
        let first = RigLock::take(&rig).unwrap();
        // flock locks belong to the open file: a second open in this process conflicts too
        match RigLock::take(&rig) {
            Err(LockError::Taken { pid, .. }) => assert_eq!(pid, std::process::id()),
            other => panic!("{other:?}"),
        }
        drop(first);
        assert!(
            RigLock::take(&rig).is_ok(),
            "free again once the owner is gone"
        );
        let _ = std::fs::remove_file(lock_path(&rig));
    }
}
