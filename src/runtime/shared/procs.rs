//! The live processes of a rig, found by their command lines (every process `modalrt up`
//! starts carries `--rig <name>`): for tools, benchmarks and tests.

/// (program file name, pid) of every live process with `rig` among its arguments, by pid.
/// Zombies have no command line and are not listed.
pub fn rig_processes(rig: &str) -> Vec<(String, u32)> {
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Some(pid) = e.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else {
            continue;
        };
        let Ok(cmd) = std::fs::read(e.path().join("cmdline")) else {
            continue;
        };
        let args: Vec<&[u8]> = cmd.split(|b| *b == 0).collect();
        if args.contains(&rig.as_bytes()) {
            let prog = String::from_utf8_lossy(args[0]);
            out.push((prog.rsplit('/').next().unwrap_or("").to_string(), pid));
        }
    }
    out.sort_by_key(|p| p.1);
    out
}

#[cfg(test)]
mod tests {
    #[test]
    fn finds_a_process_by_an_argument() {
        let tag = format!("procs-test-{}", std::process::id());
        // `sh -c CMD NAME`: NAME is an argument of the shell (two commands: no exec of sleep)
        let mut c = std::process::Command::new("sh")
            .args(["-c", "sleep 5; true", &tag])
            .spawn()
            .unwrap();
        // until exec has replaced the forked test binary's command line
        let mut found = Vec::new();
        for _ in 0..200 {
            found = super::rig_processes(&tag);
            if !found.is_empty() {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        let early = c.try_wait().unwrap();
        let cmd = std::fs::read(format!("/proc/{}/cmdline", c.id()));
        let _ = c.kill();
        let _ = c.wait();
        assert!(early.is_none(), "sleep ended early: {early:?}");
        assert!(!found.is_empty(), "cmdline {cmd:?}");
        // (the shell's own child may show up too for a moment, forked but not yet sleep)
        assert!(found.contains(&("sh".to_string(), c.id())), "{found:?}");
    }
}
