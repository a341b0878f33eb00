//! What ran out, in words: an OS error explained (a socket timeout, the file-descriptor
//! limit), and whether this process is at its descriptor limit — iceoryx2 reports the latter
//! only as an "internal failure".

/// The soft limit on open files (`ulimit -n`) and how many this process has open.
pub fn descriptors() -> Option<(u64, u64)> {
    let mut lim = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit writes the struct it is given and nothing else.
    if unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut lim) } != 0 {
        return None;
    }
    // bounded: never more entries than the limit allows plus the directory's own
    let open = std::fs::read_dir("/proc/self/fd")
        .ok()?
        .take(lim.rlim_cur.min(1 << 20) as usize + 8)
        .count() as u64;
    Some((open, lim.rlim_cur))
}

/// An OS error with what ran out named.
pub fn explain(e: &std::io::Error) -> String {
    use std::io::ErrorKind;
    match (e.kind(), e.raw_os_error()) {
        (_, Some(libc::EMFILE)) => format!(
            "out of file descriptors ({e}; ulimit -n is {})",
            descriptors().map_or("?".into(), |d| d.1.to_string())
        ),
        (_, Some(libc::ENFILE)) => format!("the system is out of file descriptors ({e})"),
        (_, Some(libc::ENOMEM)) | (ErrorKind::OutOfMemory, _) => format!("out of memory ({e})"),
        (_, Some(libc::ENOSPC)) => format!("no space left on the device ({e})"),
        (ErrorKind::WouldBlock | ErrorKind::TimedOut, _) => {
            format!("the peer sent nothing before the socket's timeout ({e})")
        }
        _ => e.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errors_say_what_ran_out() {
        let e = std::io::Error::from_raw_os_error(libc::EMFILE);
        assert!(
            explain(&e).starts_with("out of file descriptors"),
            "{}",
            explain(&e)
        );
        let e = std::io::Error::from_raw_os_error(libc::EAGAIN);
        assert!(explain(&e).contains("before the socket's timeout"));
        let (open, limit) = descriptors().unwrap();
        assert!(open >= 3 && limit >= open, "{open} of {limit}");
    }
}
