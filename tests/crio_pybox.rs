//! The cRIO protocol document tested by an implementation that used only the document:
//! `tests/pybox/box.py`, an I/O box in Python written from `docs/crio-protocol.md` alone
//! (with a plant of its own). It must pass `modalrt crio conformance` in lockstep, and a
//! lockstep `modalrt up` over it must log, bit for bit, what the box sent and what it drove.
//! Needs `python3` (standard library only); skipped with a message without it — unless
//! `CI=true`, where `.ci/run` guarantees it.

mod common;

use modalrt::crio::calibration::Calibration;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};

fn python() -> Option<()> {
    let ok = Command::new("python3")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        common::skip("the Python box tests", "no python3");
    }
    ok.then_some(())
}

/// The box on `port`, its trace in `trace`, once it says it listens.
fn start_box(port: u16, trace: &Path) -> common::Reap {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/pybox/box.py");
    let mut child = Command::new("python3")
        .arg(script)
        .args(["--listen", &format!("127.0.0.1:{port}"), "--trace"])
        .arg(trace)
        .stderr(Stdio::piped())
        .spawn()
        .expect("start python3 tests/pybox/box.py");
    let err = child.stderr.take().unwrap();
    let mut lines = BufReader::new(err).lines();
    let up = lines
        .by_ref()
        .take(20)
        .any(|l| l.is_ok_and(|l| l.contains("listening on")));
    assert!(up, "the Python box did not start");
    std::thread::spawn(move || lines.for_each(|l| eprintln!("pybox: {}", l.unwrap_or_default())));
    common::Reap(child)
}

#[test]
fn a_box_written_from_the_document_alone_passes_conformance_and_logs_bit_for_bit() {
    if python().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let port = common::free_port();
    let trace = dir.path().join("trace.csv");
    let pybox = start_box(port, &trace);
    let out = Command::new(common::bin("modalrt"))
        .args(["crio", "conformance", "--lockstep", "--address"])
        .arg(format!("127.0.0.1:{port}"))
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        text.contains("conformance: 13 passed, 0 failed, 0 skipped"),
        "{text}"
    );
    // the runtime over it: lockstep, the stack driven, 1 s
    let rig = format!("py{}", std::process::id());
    let cfg = dir.path().join("rig.toml");
    std::fs::write(
        &cfg,
        format!(
            "rig = \"{rig}\"\nbeam = \"{}\"\nrate_hz = 10000.0\n[io]\n\
             backend = {{ kind = \"crio\", address = \"127.0.0.1:{port}\", emulator = false }}\n\
             lockstep_timeout_ms = 200\n\
             disturbance = {{ kind = \"random\", rms = 1.0, f_min = 1.0, f_max = 1000.0, seed = 4 }}\n",
            Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/beam.toml").display()
        ),
    )
    .unwrap();
    let log = dir.path().join("log");
    let up = Command::new(common::bin("modalrt"))
        .arg("up")
        .arg(&cfg)
        .args(["--lockstep", "--seconds", "1", "--log-dir"])
        .arg(&log)
        .arg("--latency-dir")
        .arg(dir.path().join("lat"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&up.stderr);
    assert!(up.status.success(), "{err}");
    drop(pybox); // SIGTERM: the box writes its trace as its sessions end
    std::thread::sleep(std::time::Duration::from_millis(500));
    let reader = modalrt::log::LogReader::open(&log).unwrap();
    let v = reader.verify();
    assert_eq!(
        (v.samples, v.gap_records, v.missing_at_end),
        (10_000, 0, 0),
        "{v:?}"
    );
    // the last session in the trace is up's; its rows by seq
    let text = std::fs::read_to_string(&trace).unwrap();
    let rows: Vec<Vec<i128>> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').skip(1).map(|x| x.parse().unwrap()).collect())
        .collect();
    let last_start = rows.iter().rposition(|r| r[0] == 0).unwrap();
    let sent = &rows[last_start..];
    let c = Calibration {
        bits: 16,
        ..Calibration::ai_12bit_10v()
    };
    let mut stack_moved = false;
    for r in reader.rows() {
        let t = &sent[r.seq as usize];
        // seq, box_time, status, reply, applied_ack, 5 inputs, 5 outputs
        let ins: Vec<f64> = t[5..10].iter().map(|n| c.to_volts(*n as i16)).collect();
        let outs: Vec<f64> = t[10..15].iter().map(|n| c.to_volts(*n as i16)).collect();
        let logged_in: Vec<f64> = r.sensors.iter().chain([&r.acc]).copied().collect();
        assert_eq!(logged_in, ins, "inputs at {}", r.seq);
        let logged_out: Vec<f64> = r.act.iter().chain([&r.stack]).copied().collect();
        assert_eq!(logged_out, outs, "what the box drove at {}", r.seq);
        stack_moved |= r.stack != 0.0;
    }
    assert!(stack_moved, "the stack was driven");
}
