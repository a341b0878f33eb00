//! Helpers shared by the integration tests.
#![allow(dead_code)]

pub mod cdp;
pub mod decay;

use num_complex::Complex64;

/// Steady-state complex amplitude of `y` at frequency `f` (Hz), by least squares over the
/// samples `y[start..]` (times k/fs): y ≈ Re(A e^{j2πf t}).
pub fn phasor(y: &[f64], start: usize, f: f64, fs: f64) -> Complex64 {
    // integer number of periods for an unbiased single-bin DFT
    let per = fs / f;
    let n_per = ((y.len() - start) as f64 / per).floor();
    let n = (n_per * per).round() as usize;
    let mut acc = Complex64::new(0.0, 0.0);
    for k in start..start + n {
        let t = k as f64 / fs;
        acc += y[k] * Complex64::from_polar(1.0, -2.0 * std::f64::consts::PI * f * t);
    }
    acc * (2.0 / n as f64)
}

/// Relative magnitude error and phase error in degrees of `a` against `b`.
pub fn mag_phase_err(a: Complex64, b: Complex64) -> (f64, f64) {
    let mag = (a.norm() / b.norm() - 1.0).abs();
    let ph = (a / b).arg().to_degrees().abs();
    (mag, ph)
}

/// A workspace binary next to `modalrt` (target/<profile>/), built first if needed: `cargo test`
/// builds only the binaries of the package under test, so the service binaries (other workspace
/// packages) are built here, once per test process, with the same cargo and profile.
pub fn bin(name: &str) -> std::path::PathBuf {
    static BUILD: std::sync::Once = std::sync::Once::new();
    let dir = std::path::Path::new(env!("CARGO_BIN_EXE_modalrt"))
        .parent()
        .unwrap()
        .to_path_buf();
    {
        // `modalrt up` spawns the services too, so build for every name
        BUILD.call_once(|| {
            let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
            let release = dir.file_name().is_some_and(|d| d == "release");
            let mut cmd = std::process::Command::new(cargo);
            cmd.args([
                "build",
                "-p",
                "modalrt-io",
                "-p",
                "modalrt-loop",
                "-p",
                "modalrt-logger",
                "-p",
                "modalrt-crio-emu",
                "-p",
                "modalrt-designer",
                "-p",
                "modalrt-bridge",
            ]);
            if release {
                cmd.arg("--release");
            }
            let out = cmd
                .output()
                .expect("run cargo build for the service binaries");
            assert!(
                out.status.success(),
                "building the services failed: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        });
    }
    let p = dir.join(name);
    assert!(p.is_file(), "{} missing", p.display());
    p
}

/// A child process sent SIGTERM (and waited for) when dropped, so that a failing assertion
/// does not leave spinning rig processes behind.
pub struct Reap(pub std::process::Child);

impl Reap {
    /// SIGTERM now; whether it then exited successfully.
    pub fn stop(mut self) -> bool {
        // SAFETY: kill(2) on our own child
        unsafe { libc::kill(self.0.id() as i32, libc::SIGTERM) };
        self.0.wait().map(|s| s.success()).unwrap_or(false)
    }
}

impl Drop for Reap {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            // SAFETY: kill(2) on our own child
            unsafe { libc::kill(self.0.id() as i32, libc::SIGTERM) };
            let _ = self.0.wait();
        }
    }
}

/// Waits until io's status reports sample `seq` (≤ 60 s): the rig runs, past its start-up.
pub fn await_seq(rig: &str, seq: u64) {
    use modalrt::ipc::Status;
    let name = format!("await-{}-{rig}", std::process::id());
    let mut r = modalrt::runtime::shared::status::StatusReader::new(rig, &name).unwrap();
    let reached = wait_for(60.0, || {
        r.poll(|_| {}).ok()?;
        r.board
            .get(Status::IO)
            .filter(|s| s.last_seq >= seq)
            .map(|_| ())
    });
    assert!(reached.is_some(), "{rig}: io never reached sample {seq}");
}

/// SIGTERM to a child whose stderr is piped; its exit status and everything it wrote there.
pub fn stop_with_stderr(mut child: Reap) -> (std::process::ExitStatus, String) {
    // SAFETY: kill(2) on our own child
    unsafe { libc::kill(child.0.id() as i32, libc::SIGTERM) };
    let mut err = String::new();
    if let Some(e) = child.0.stderr.as_mut() {
        let _ = std::io::Read::read_to_string(e, &mut err);
    }
    (child.0.wait().unwrap(), err)
}

/// `modalrt up CONFIG --lockstep --latency-dir DIR/run EXTRA…`, its stderr piped, reaped on drop.
pub fn up_lockstep(config: &std::path::Path, dir: &std::path::Path, extra: &[&str]) -> Reap {
    Reap(
        std::process::Command::new(bin("modalrt"))
            .arg("up")
            .arg(config)
            .args(["--lockstep", "--latency-dir"])
            .arg(dir.join("run"))
            .args(extra)
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap(),
    )
}

/// Pids of the live processes whose command line carries `rig` as an argument (the rig's
/// children carry `--rig <name>`; zombies have no command line and do not count).
pub fn rig_pids(rig: &str) -> Vec<u32> {
    modalrt::runtime::shared::procs::rig_processes(rig)
        .into_iter()
        .map(|p| p.1)
        .collect()
}

/// The pid of the rig's process `name` (e.g. `modalrt-loop`), if it runs.
pub fn rig_pid(rig: &str, name: &str) -> Option<u32> {
    modalrt::runtime::shared::procs::rig_processes(rig)
        .into_iter()
        .find(|p| p.0 == name)
        .map(|p| p.1)
}

/// A mode-3 parameter set designed on the exact FRD of the beam file in `dir` (version 1):
/// `dir/p.toml`.
pub fn mode3_params(dir: &std::path::Path) -> std::path::PathBuf {
    let path = |n: &str| dir.join(n).to_str().unwrap().to_string();
    let (frd, p, beam) = (path("model.csv"), path("p.toml"), path("beam.toml"));
    for args in [
        ["frd", "model", "--config", &beam, "--out", &frd].as_slice(),
        ["design", "--frd", &frd, "--target", "3", "--out", &p].as_slice(),
    ] {
        let o = std::process::Command::new(bin("modalrt"))
            .args(args)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    dir.join("p.toml")
}

/// Polls `f` every 20 ms until it returns `Some`, for at most `secs` seconds.
pub fn wait_for<T>(secs: f64, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let end = std::time::Instant::now() + std::time::Duration::from_secs_f64(secs);
    loop {
        if let Some(v) = f() {
            return Some(v);
        }
        if std::time::Instant::now() >= end {
            return None;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

/// SIGKILL.
pub fn kill9(pid: u32) {
    // SAFETY: kill(2) with a pid found in /proc for this test's own rig
    unsafe { libc::kill(pid as i32, libc::SIGKILL) };
}

/// The texts of the events in the log at `log`.
pub fn events(log: &std::path::Path) -> Vec<String> {
    use modalrt::log::reader::Item;
    modalrt::log::LogReader::open(log)
        .unwrap()
        .items
        .iter()
        .filter_map(|i| match i {
            Item::Event { text, .. } => Some(text.clone()),
            _ => None,
        })
        .collect()
}

/// A test that cannot run here says why, once, on stderr and in `target/test-skips.txt` (which
/// `.ci/run` prints after the suite, so a skip never looks like a pass). Under `CI=true` —
/// where `.ci/run` installed the means for every test — a skip is a failure instead.
pub fn skip(test: &str, why: &str) {
    assert!(
        std::env::var("CI").as_deref() != Ok("true"),
        "{test}: would skip under CI=true ({why}); .ci/run installs what it needs"
    );
    eprintln!("skipped {test}: {why}");
    let file = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("target/test-skips.txt");
    if let Ok(mut f) = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(file)
    {
        use std::io::Write;
        let _ = writeln!(f, "{test}: {why}");
    }
}

/// A TCP port on 127.0.0.1 that was free a moment ago.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A rig of one test: its own directory holding a beam file and a rig file whose rig is
/// named `<prefix><pid>-<tag>` (tests run in parallel; every rig name is its own).
pub struct TestRig {
    /// The directory (removed on drop).
    pub dir: tempfile::TempDir,
    /// The rig's name.
    pub name: String,
    /// The rig file.
    pub config: std::path::PathBuf,
}

impl TestRig {
    /// The built-in beam; `body` is the rig file after its first lines (`rig`, `beam`,
    /// `rate_hz = 10000.0`).
    pub fn new(prefix: &str, tag: &str, body: &str) -> TestRig {
        TestRig::with_beam(prefix, tag, modalrt::model::config::DEFAULT_BEAM_TOML, body)
    }

    /// As [`TestRig::new`] with the beam file `beam`.
    pub fn with_beam(prefix: &str, tag: &str, beam: &str, body: &str) -> TestRig {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("beam.toml"), beam).unwrap();
        let name = format!("{prefix}{}-{tag}", std::process::id());
        let config = dir.path().join("rig.toml");
        let text = format!("rig = \"{name}\"\nbeam = \"beam.toml\"\nrate_hz = 10000.0\n{body}\n");
        std::fs::write(&config, text).unwrap();
        TestRig { dir, name, config }
    }

    /// The rig's directory.
    pub fn path(&self) -> &std::path::Path {
        self.dir.path()
    }

    /// `modalrt up` of this rig in lockstep ([`up_lockstep`]).
    pub fn up_lockstep(&self, extra: &[&str]) -> Reap {
        up_lockstep(&self.config, self.dir.path(), extra)
    }
}

/// The designer's settings for lockstep tests (tests/designer.rs, tests/bridge.rs): a long
/// lease (lockstep runs ~10× real time), the stack a periodic multisine (leakage-free
/// before/after).
pub const LOCKSTEP_DESIGNER: &str = "[io]
disturbance = { kind = \"multisine\", rms = 0.2, f_min = 1.0, f_max = 1000.0, period_s = 3.2768 }

[designer]
identify_seconds = 20.0
settle_s = 1.0
quiet_s = 8.0
verify_seconds = 6.6
lease_ms = 1000.0
";
