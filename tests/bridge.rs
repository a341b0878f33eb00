//! The Zenoh bridge across a real network hop: the rig runs in its own network namespace
//! (behind a veth pair) **and** its own mount namespace, with a private /dev/shm and
//! /tmp/iceoryx2 — a second iceoryx2 root, so nothing can reach it through shared memory. Every
//! client runs on the host side and talks to it only through `modalrt-bridge`:
//! remote status against the rig's own, a signed parameter set switching the loop at its
//! sample exactly, an unsigned one refused (the loop's version unchanged), remote loggers over a
//! clean link and over 1 % loss (every sample accounted for, every row bit-equal to the rig's
//! own log), the Python subscriber bit-equal too, and the bridge killed -9 mid-run (restarted,
//! the loop never stops, a remote reader sees one gap).
//!
//! Needs root, iproute2, util-linux (nsenter) and nftables; otherwise skipped (failed under
//! CI=true). Real time, about 45 s; it asserts accounting and values, never timing.

mod common;

use common::LOCKSTEP_DESIGNER as DESIGNER;
use common::{Reap, bin, wait_for};
use modalrt::log::LogReader;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

/// The two tests that run a real-time rig take turns: two rigs at 10 kHz, their bridges and
/// clients on 2 vCPUs starve Zenoh's TX task on a loaded host (a CI run lost blocks so).
static ONE_RIG: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn one_rig() -> std::sync::MutexGuard<'static, ()> {
    ONE_RIG.lock().unwrap_or_else(|e| e.into_inner())
}

fn run(prog: &str, args: &[&str]) -> Result<String, String> {
    let out = Command::new(prog)
        .args(args)
        .output()
        .map_err(|e| format!("{prog}: {e}"))?;
    if out.status.success() {
        Ok(String::from_utf8_lossy(&out.stdout).into_owned())
    } else {
        Err(format!(
            "{prog} {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

/// The rig's host: a network namespace behind a veth pair, 10.214.(pid % 250).(4·tag + 1) on
/// this side, + 2 in it (one per test: `tag`). Removed when dropped.
struct FarHost {
    ns: String,
    host_if: String,
    addr: String,
}

impl FarHost {
    fn new(tag: u32) -> Result<FarHost, String> {
        let id = std::process::id();
        let (net, host) = (format!("10.214.{}", id % 250), 4 * tag + 1);
        let far = FarHost {
            ns: format!("mrtz{id}{tag}"),
            host_if: format!("mrtza{id}{tag}"),
            addr: format!("{net}.{}", host + 1),
        };
        let peer = format!("mrtzb{id}{tag}");
        run("ip", &["netns", "add", &far.ns])?;
        run(
            "ip",
            &[
                "link",
                "add",
                &far.host_if,
                "type",
                "veth",
                "peer",
                "name",
                &peer,
            ],
        )?;
        run("ip", &["link", "set", &peer, "netns", &far.ns])?;
        run(
            "ip",
            &[
                "addr",
                "add",
                &format!("{net}.{host}/30"),
                "dev",
                &far.host_if,
            ],
        )?;
        run("ip", &["link", "set", &far.host_if, "up"])?;
        far.exec(&[
            "ip",
            "addr",
            "add",
            &format!("{}/30", far.addr),
            "dev",
            &peer,
        ])?;
        far.exec(&["ip", "link", "set", &peer, "up"])?;
        far.exec(&["ip", "link", "set", "lo", "up"])?;
        Ok(far)
    }

    fn exec(&self, args: &[&str]) -> Result<String, String> {
        let mut a = vec!["netns", "exec", &self.ns];
        a.extend_from_slice(args);
        run("ip", &a)
    }

    /// Drops `permille` ‰ of the TCP segments into the far host (nftables, counted).
    fn lossy(&self, permille: u32) -> Result<(), String> {
        let rules = format!(
            "table inet loss {{\n  counter dropped {{}}\n  chain in {{ type filter hook input priority 0; meta l4proto tcp numgen random mod 1000 < {permille} counter name dropped drop; }}\n}}\n"
        );
        let file = std::env::temp_dir().join(format!("mrt-bridge-{}.nft", std::process::id()));
        std::fs::write(&file, rules).map_err(|e| e.to_string())?;
        let r = self.exec(&["nft", "-f", file.to_str().unwrap()]);
        let _ = std::fs::remove_file(&file);
        r.map(|_| ())
    }

    fn dropped(&self) -> u64 {
        let t = self
            .exec(&["nft", "list", "counter", "inet", "loss", "dropped"])
            .unwrap_or_default();
        let w: Vec<&str> = t.split_whitespace().collect();
        w.iter()
            .position(|x| *x == "packets")
            .and_then(|i| w.get(i + 1))
            .and_then(|n| n.parse().ok())
            .unwrap_or(0)
    }

    fn endpoint(&self) -> String {
        format!("tcp/{}:7447", self.addr)
    }
}

impl Drop for FarHost {
    fn drop(&mut self) {
        let _ = run("ip", &["netns", "del", &self.ns]);
        let _ = run("ip", &["link", "del", &self.host_if]);
    }
}

/// The rig file: the simulated rig named `rig` (`extra` appended: no designer unless it says
/// so), its bridge on the far address, writes signed by `alice`.
fn rig_file(dir: &Path, far: &FarHost, rig: &str, extra: &str) -> PathBuf {
    let beam = dir.join("beam.toml");
    std::fs::copy(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/beam.toml"),
        &beam,
    )
    .unwrap();
    let creds = dir.join("bridge.creds");
    std::fs::write(&creds, "alice:correct-horse-battery-staple\n").unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&creds, std::fs::Permissions::from_mode(0o600)).unwrap();
    let text = format!(
        "rig = \"{rig}\"\nbeam = \"{}\"\nrate_hz = 10000.0\n{extra}\n[bridge]\nlisten = [\"{}\"]\ncredentials = \"{}\"\n",
        beam.display(),
        far.endpoint(),
        creds.display()
    );
    let p = dir.join("rig.toml");
    std::fs::write(&p, text).unwrap();
    p
}

/// `modalrt up` inside the far host's network namespace and a mount namespace of its own, with
/// a private /dev/shm and /tmp/iceoryx2: another iceoryx2 root.
fn start_far_rig(far: &FarHost, config: &Path, args: &[&str]) -> Reap {
    let script = "mount -t tmpfs -o size=512m mrtshm /dev/shm && mkdir -p /tmp/iceoryx2 && mount -t tmpfs mrtiox /tmp/iceoryx2 && exec \"$@\"";
    Reap(
        Command::new("ip")
            .args(["netns", "exec", &far.ns, "sh", "-c", script, "sh"])
            .arg(bin("modalrt"))
            .arg("up")
            .arg(config)
            .args(args)
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    )
}

fn modalrt(args: &[&str]) -> Output {
    Command::new(bin("modalrt")).args(args).output().unwrap()
}

/// The rig's status as a client on this host sees it through the bridge.
fn remote_status(ep: &str) -> Vec<serde_json::Value> {
    let out = modalrt(&["status", "--rig", "far", "--remote", ep, "--json"]);
    if !out.status.success() {
        return Vec::new();
    }
    serde_json::from_slice(&out.stdout).unwrap_or_default()
}

fn source<'a>(st: &'a [serde_json::Value], name: &str) -> Option<&'a serde_json::Value> {
    st.iter().find(|s| s["source"] == name)
}

/// `modalrt log record` from this host for `seconds`.
fn remote_logger(ep: &str, dir: &Path, seconds: &str) -> std::process::Child {
    Command::new(bin("modalrt"))
        .args([
            "log",
            "record",
            "--rig",
            "far",
            "--remote",
            ep,
            "--seconds",
            seconds,
        ])
        .arg("--log-dir")
        .arg(dir)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Every row of `remote` equal to the rig's own row of the same seq — or, where its command
/// never came (its block was with a bridge that was killed), its sample part equal and no
/// command claimed — and its seqs accounted for: rows + gap samples = the span it covers.
/// Its gap records and its rows without a command.
fn check_remote_log(remote: &Path, rig: &LogReader) -> (Vec<(u64, u64)>, u64) {
    let r = LogReader::open(remote).unwrap();
    let v = r.verify();
    let (first, last) = (v.first_seq.unwrap(), v.last_seq.unwrap());
    assert_eq!(
        v.samples + v.gap_samples,
        last - first + 1,
        "{}: every sample a row or a gap",
        remote.display()
    );
    assert_eq!((v.crc_errors, v.unaccounted_samples), (0, 0));
    let base = rig.rows().next().unwrap().seq;
    let rows: Vec<_> = rig.rows().collect();
    let mut without = 0;
    for row in r.rows() {
        let own = rows[(row.seq - base) as usize];
        if row.has_command {
            assert_eq!(
                own, row,
                "seq {}: the remote row is the rig's, bit for bit",
                row.seq
            );
            continue;
        }
        without += 1;
        let sample = |x: &modalrt::log::Row| {
            (
                x.seq,
                x.t_sample_ns,
                x.flags,
                x.act.clone(),
                x.stack,
                x.sensors.clone(),
                x.acc,
            )
        };
        assert_eq!(sample(own), sample(row), "seq {}: the sample part", row.seq);
        assert_eq!(
            (row.param_version, row.t_cmd_rx_ns),
            (0, 0),
            "no command, none claimed"
        );
    }
    (v.gaps, without)
}

#[test]
fn a_rig_behind_a_network_hop_is_watched_logged_and_switched_through_its_bridge() {
    let _turn = one_rig();
    // SAFETY: geteuid has no preconditions
    if unsafe { libc::geteuid() } != 0 {
        common::skip("bridge", "network and mount namespaces need root");
        return;
    }
    let far = match FarHost::new(0) {
        Ok(f) => f,
        Err(e) => return common::skip("bridge", &format!("cannot build the hop ({e})")),
    };
    let dir = tempfile::tempdir().unwrap();
    let config = rig_file(dir.path(), &far, "far", "");
    let rig_log = dir.path().join("rig-log");
    let params = common::mode3_params(dir.path());
    let log_arg = rig_log.to_str().unwrap();
    let up = start_far_rig(&far, &config, &["--seconds", "50", "--log-dir", log_arg]);
    let ep = far.endpoint();
    let running = wait_for(30.0, || {
        let st = remote_status(&ep);
        source(&st, "io")
            .filter(|io| io["last_seq"].as_u64() > Some(5000))
            .map(|_| ())
    });
    assert!(
        running.is_some(),
        "the far rig never showed through its bridge"
    );
    // nothing of the rig is in this host's shared memory: the bridge is the only way in
    let local = modalrt(&["status", "--rig", "far"]);
    assert!(
        !local.status.success(),
        "the far rig must not be visible here"
    );

    // remote status is the rig's own (read inside its namespaces)
    let own = Command::new("nsenter")
        .args(["-t", &up.0.id().to_string(), "-m", "-n"])
        .arg(bin("modalrt"))
        .args(["status", "--rig", "far", "--json"])
        .output()
        .unwrap();
    let own: Vec<serde_json::Value> = serde_json::from_slice(&own.stdout).expect("own status");
    let remote = remote_status(&ep);
    let names = |v: &[serde_json::Value]| -> Vec<String> {
        v.iter().map(|s| s["source"].to_string()).collect()
    };
    assert_eq!(names(&own), names(&remote), "the same processes");
    for s in ["io", "loop"] {
        let (a, b) = (source(&own, s).unwrap(), source(&remote, s).unwrap());
        assert_eq!(a["active_version"], b["active_version"], "{s}");
        let (x, y) = (
            a["last_seq"].as_u64().unwrap(),
            b["last_seq"].as_u64().unwrap(),
        );
        assert!(
            x.abs_diff(y) < 20_000,
            "{s}: {x} vs {y}, within 2 s of each other"
        );
    }

    // a remote logger and the Python subscriber over the clean link
    let clean = dir.path().join("remote-clean");
    let logger = remote_logger(&ep, &clean, "4");
    let py = python_subscriber(&ep, dir.path());

    // an unsigned (wrongly signed) set is refused; the loop's version does not change
    let p = params.to_str().unwrap();
    let mallory = dir.path().join("mallory.creds");
    std::fs::write(&mallory, "alice:not-alices-secret-at-all\n").unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&mallory, std::fs::Permissions::from_mode(0o600)).unwrap();
    let m = mallory.to_str().unwrap();
    let refused = modalrt(&[
        "params",
        "publish",
        p,
        "--rig",
        "far",
        "--remote",
        &ep,
        "--credentials",
        m,
    ]);
    let err = String::from_utf8_lossy(&refused.stderr);
    assert_eq!(refused.status.code(), Some(1), "{err}");
    assert!(err.contains("bad signature from 'alice'"), "{err}");
    let st = remote_status(&ep);
    assert_eq!(
        source(&st, "bridge").unwrap()["misses"],
        1,
        "the refusal counted"
    );
    assert_eq!(source(&st, "loop").unwrap()["active_version"], 0);
    assert_eq!(
        source(&st, "loop").unwrap()["last_seen_version"],
        0,
        "it never reached the loop"
    );

    // a signed set switches the loop at sample S exactly
    let now = source(&st, "io").unwrap()["last_seq"].as_u64().unwrap();
    let at = now + 30_000;
    let creds = dir.path().join("bridge.creds");
    let c = creds.to_str().unwrap();
    let ok = modalrt(&[
        "params",
        "publish",
        p,
        "--rig",
        "far",
        "--remote",
        &ep,
        "--credentials",
        c,
        "--activate-at",
        &at.to_string(),
    ]);
    let said = String::from_utf8_lossy(&ok.stdout);
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    assert!(
        said.contains(&format!("activates at sample {at}")),
        "{said}"
    );

    let out = logger.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let py = py.wait_with_output().unwrap();
    assert!(
        py.status.success(),
        "python: {}",
        String::from_utf8_lossy(&py.stderr)
    );

    // 1 % of the TCP segments into the far host dropped: TCP resends, the bridge drops what
    // does not go out in time; the remote log accounts for every sample either way
    far.lossy(10).unwrap();
    let lossy = dir.path().join("remote-lossy");
    let out = remote_logger(&ep, &lossy, "4").wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(far.dropped() > 0, "the loss rule dropped nothing");
    far.exec(&["nft", "delete", "table", "inet", "loss"])
        .unwrap();

    // the bridge killed -9 under a third remote logger: restarted, the loop never stops
    let killed = dir.path().join("remote-killed");
    let loop_pid = common::rig_pid("far", "modalrt-loop").expect("the far loop's pid");
    let logger = remote_logger(&ep, &killed, "6");
    std::thread::sleep(std::time::Duration::from_secs(2));
    let bridge = common::rig_pid("far", "modalrt-bridge").expect("the bridge's pid");
    // SAFETY: kill(2) on a process of this test's rig
    unsafe { libc::kill(bridge as i32, libc::SIGKILL) };
    let out = logger.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        common::rig_pid("far", "modalrt-loop"),
        Some(loop_pid),
        "the loop ran on"
    );
    let st = remote_status(&ep);
    let up_st = source(&st, "up").expect("the supervisor on status");
    assert_eq!(up_st["restarts"], 1, "one restart: the bridge's");

    let (status, err) = common::stop_with_stderr(up);
    assert!(status.success(), "{err}");
    let rig = LogReader::open(&rig_log).unwrap();
    let v = rig.verify();
    assert_eq!(
        (v.gap_samples, v.unaccounted_samples),
        (0, 0),
        "the rig's own log is whole"
    );
    // the loop switched at `at` exactly: every command before it version 0, from it on 1
    for r in rig.rows().filter(|r| r.has_command) {
        assert_eq!(
            r.param_version,
            u64::from(r.seq >= at),
            "seq {} (switch at {at})",
            r.seq
        );
    }
    let (gaps, without) = check_remote_log(&clean, &rig);
    assert_eq!(
        (gaps.len(), without),
        (0, 0),
        "a clean link loses nothing: gaps {gaps:?}"
    );
    check_remote_log(&lossy, &rig);
    let (gaps, without) = check_remote_log(&killed, &rig);
    assert_eq!(gaps.len(), 1, "one gap for the bridge's restart: {gaps:?}");
    // at most the commands of the blocks the killed bridge held (≤ 1 s of them)
    assert!(without <= 10_000, "{without} rows without their command");
    check_python(&py.stdout, &rig);
}

/// A Python remote subscriber: two blocks of 1000 samples, each sample's seq and the bits of
/// sensor1, acc and act1, as JSON lines.
fn python_subscriber(ep: &str, dir: &Path) -> std::process::Child {
    let script = dir.join("sub.py");
    std::fs::write(
        &script,
        "import json, sys\nimport modalrt.live as live\n\
         it = live.subscribe('far', block=1000, timeout_s=10, remote=sys.argv[1])\n\
         for _, b in zip(range(2), it):\n\
         \x20   print(json.dumps({'seq': b.seq.tolist(), 'missed': b.missed,\n\
         \x20       'sensor1': b['sensor1'].view('u8').tolist(), 'acc': b['acc'].view('u8').tolist(),\n\
         \x20       'act1': b['act1'].view('u8').tolist()}))\n",
    )
    .unwrap();
    Command::new("python3")
        .arg(&script)
        .arg(ep)
        .env(
            "PYTHONPATH",
            Path::new(env!("CARGO_MANIFEST_DIR")).join("python"),
        )
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn check_python(stdout: &[u8], rig: &LogReader) {
    let text = String::from_utf8_lossy(stdout);
    let base = rig.rows().next().unwrap().seq;
    let rows: Vec<_> = rig.rows().collect();
    let mut n = 0;
    for line in text.lines() {
        let b: serde_json::Value = serde_json::from_str(line).unwrap();
        assert_eq!(b["missed"], 0);
        for (i, seq) in b["seq"].as_array().unwrap().iter().enumerate() {
            let row = rows[(seq.as_u64().unwrap() - base) as usize];
            let bits = |k: &str| b[k][i].as_u64().unwrap();
            assert_eq!(row.sensors[0].to_bits(), bits("sensor1"), "seq {seq}");
            assert_eq!(row.acc.to_bits(), bits("acc"), "seq {seq}");
            assert_eq!(row.act[0].to_bits(), bits("act1"), "seq {seq}");
            n += 1;
        }
    }
    assert_eq!(n, 2000, "two blocks of 1000 from Python: {text}");
}

/// A signed write made from docs/bridge.md § 5 alone (Python's struct, hmac and hashlib) is
/// taken by the bridge's verifier; the same bytes with one bit flipped, or sent again, are not.
#[test]
fn a_write_signed_from_the_document_alone_is_verified() {
    use modalrt::runtime::bridge::auth::{Credentials, Refused, Verifier};
    let script = r#"
import hashlib, hmac, struct, sys, time
record = bytes(range(256)) * 16 + bytes(16)          # 4112 bytes: a designer request's size
nonce = time.time_ns()
head = struct.pack("<4sHHIIQ32s", b"MRTW", 1, 6, len(record), 0, nonce, b"bob")
assert len(head) == 56
body = head + record
sys.stdout.write((body + hmac.new(b"0123456789abcdef", body, hashlib.sha256).digest()).hex())
"#;
    let out = match Command::new("python3").args(["-c", script]).output() {
        Ok(o) if o.status.success() => o,
        other => {
            return common::skip("bridge signed write", &format!("no python3 ({other:?})"));
        }
    };
    let hex = String::from_utf8(out.stdout).unwrap();
    let bytes: Vec<u8> = (0..hex.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&hex[i..i + 2], 16).unwrap())
        .collect();
    let creds = Credentials::parse("alice:correct-horse-battery\nbob:0123456789abcdef\n").unwrap();
    let mut v = Verifier::new(Some(creds));
    let now = modalrt::runtime::bridge::service::wall_ns();
    let ok = v
        .verify(&bytes, 4112, now)
        .expect("the document's envelope verifies");
    assert_eq!(
        (ok.user.as_str(), ok.stream, ok.record.len()),
        ("bob", 6, 4112)
    );
    assert_eq!(ok.record[255], 255);
    assert_eq!(
        v.verify(&bytes, 4112, now),
        Err(Refused::Replay("bob".into()))
    );
    let mut flipped = bytes.clone();
    flipped[100] ^= 0x10;
    assert_eq!(
        Verifier::new(Credentials::parse("bob:0123456789abcdef").ok()).verify(&flipped, 4112, now),
        Err(Refused::BadSignature("bob".into()))
    );
}

/// From this host only, through the bridge: identify through the far rig's running loop,
/// then apply a mode-3 controller, verified on the rig: damped as the local test is.
#[test]
fn a_rig_behind_a_network_hop_is_identified_and_damped_through_its_bridge() {
    let _turn = one_rig();
    // SAFETY: geteuid has no preconditions
    if unsafe { libc::geteuid() } != 0 {
        return common::skip("bridge designer", "network and mount namespaces need root");
    }
    let far = match FarHost::new(1) {
        Ok(f) => f,
        Err(e) => return common::skip("bridge designer", &format!("cannot build the hop ({e})")),
    };
    let dir = tempfile::tempdir().unwrap();
    let config = rig_file(dir.path(), &far, "fard", DESIGNER);
    let run = dir.path().join("run");
    let _up = start_far_rig(
        &far,
        &config,
        &["--lockstep", "--latency-dir", run.to_str().unwrap()],
    );
    let ep = far.endpoint();
    let creds = dir.path().join("bridge.creds");
    let remote = [
        "--rig",
        "fard",
        "--remote",
        &ep,
        "--credentials",
        creds.to_str().unwrap(),
    ];
    let up = wait_for(30.0, || {
        let o = modalrt(&[&["designer", "status", "--json"][..], &remote].concat());
        o.status.success().then_some(())
    });
    assert!(
        up.is_some(),
        "the far designer never answered through the bridge"
    );
    let frd = dir.path().join("id.csv");
    let o = modalrt(
        &[
            &["designer", "identify", "--out", frd.to_str().unwrap()][..],
            &remote,
        ]
        .concat(),
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let g = modalrt::frf::read(&frd).expect("the FRD fetched from the rig's host");
    assert_eq!((g.ny(), g.nu()), (5, 5));
    let svg = dir.path().join("applied.svg");
    let args = [
        "designer",
        "apply",
        "--target",
        "3",
        "--json",
        "--plot",
        svg.to_str().unwrap(),
    ];
    let o = modalrt(&[&args[..], &remote].concat());
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let a: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(a["version"], 1);
    let m3 = &a["verdict"]["modes"][2];
    let (pred, meas) = (
        m3["predicted_db"].as_f64().unwrap(),
        m3["measured_db"].as_f64().unwrap(),
    );
    assert!(meas <= -15.0, "mode 3 damped by {meas} dB");
    assert!(
        (meas - pred).abs() <= 1.5,
        "mode 3: {meas} vs predicted {pred}"
    );
    let figure = std::fs::read_to_string(&svg).unwrap();
    assert!(
        figure.contains("closed by version 1, predicted"),
        "the plot from fetched files"
    );
}
