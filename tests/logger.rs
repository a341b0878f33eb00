//! The lossless logger: every sample of a 60 s lockstep run, an exact gap after a SIGKILL and
//! restart, a starved logger holding lockstep io instead of losing samples, damaged chunks
//! detected with the rest readable, exact CSV export, H1 from a log.

mod common;

use common::bin;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ipc;
use modalrt::ipc::services::LOCKSTEP_LAG;
use modalrt::ipc::{Endpoints, Sample};
use modalrt::log::format::{CHUNK_HEADER_LEN, FILE_HEADER_LEN};
use modalrt::log::reader::Item;
use modalrt::log::writer::RunInfo;
use modalrt::log::{LogFiles, LogReader, LogWriter, Rotation, Row, export};
use modalrt::model::config::DEFAULT_BEAM_TOML;
use modalrt::model::{BeamConfig, ModalModel, Simulator};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

fn rig(tag: &str, extra: &str) -> (tempfile::TempDir, String, PathBuf) {
    let r = common::TestRig::new("l", tag, &format!("[io]\n{extra}"));
    (r.dir, r.name, r.config)
}

fn verify_json(dir: &Path) -> serde_json::Value {
    let out = Command::new(bin("modalrt"))
        .args(["log", "verify"])
        .arg(dir)
        .arg("--json")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn a_60_s_lockstep_run_logs_every_sample_and_gives_the_frd() {
    // random stack disturbance from io and, independent of it, a random excitation the loop adds
    // to actuator 1: identification through the loop, both columns at once (MIMO H1)
    let (dir, _, cfg) = rig(
        "full",
        // every row has its command unless a lockstep wait times out: 2 s for a loaded machine
        "disturbance = { kind = \"random\", rms = 0.5, f_min = 1.0, f_max = 1000.0, seed = 11 }\n\
         lockstep_timeout_ms = 2000\n\
         [loop]\nexcitation = { actuator = 1, signal = { kind = \"random\", rms = 0.5, f_min = 1.0, f_max = 1000.0, seed = 12 } }",
    );
    let logdir = dir.path().join("log");
    let out = Command::new(bin("modalrt"))
        .arg("up")
        .arg(&cfg)
        .args(["--lockstep", "--seconds", "60", "--log-dir"])
        .arg(&logdir)
        .arg("--latency-dir")
        .arg(dir.path().join("lat"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v = verify_json(&logdir);
    assert_eq!(v["samples"], 600_000, "{v}");
    assert_eq!(v["first_seq"], 0);
    assert_eq!(v["last_seq"], 599_999);
    assert_eq!(v["gaps"].as_array().unwrap().len(), 0);
    assert_eq!(v["unaccounted"].as_array().unwrap().len(), 0);
    assert_eq!(v["crc_errors"], 0);
    assert_eq!(
        v["rows_without_command"], 0,
        "every sample joined with its command"
    );
    // H1 stack → acc from the log against the simulator's exact discrete FRD
    let frd = dir.path().join("h.csv");
    let o = Command::new(bin("modalrt"))
        .args(["log", "frd"])
        .arg(&logdir)
        .args([
            "--inputs",
            "stack,act1",
            "--outputs",
            "sensor1,acc",
            "--nperseg",
            "16384",
            "--f-min",
            "20",
            "--f-max",
            "900",
            "--out",
        ])
        .arg(&frd)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let est = modalrt::frf::read(&frd).unwrap();
    let beam = BeamConfig::from_toml_str(DEFAULT_BEAM_TOML, "beam").unwrap();
    let model = ModalModel::from_config(&beam).unwrap();
    let sim = Simulator::new(&model, &beam.sim).unwrap();
    let mut good = 0;
    let mut total = 0;
    for k in 0..est.len() {
        let f = est.freqs_hz()[k];
        let h = sim.frequency_response(f);
        // (estimate output, model output) × (estimate input, model input)
        for (o, row) in [(0usize, 0usize), (1, 4)] {
            for (i, col) in [(0usize, 4usize), (1, 0)] {
                if est.coherence(k, o, i).unwrap() > 0.99 {
                    total += 1;
                    let rel = (est.get(k, o, i) - h[(row, col)]).norm() / h[(row, col)].norm();
                    if rel < 0.05 {
                        good += 1;
                    }
                }
            }
        }
    }
    eprintln!("log frd: {good} of {total} high-coherence bins within 5 % of the exact FRD");
    assert!(
        total > 2000 && good as f64 >= 0.98 * total as f64,
        "{good} of {total} high-coherence bins within 5 %"
    );
    // the README's line, no band given: the band the stack excites (1 … 1000 Hz), not Nyquist
    let h2 = dir.path().join("h2.csv");
    let o = Command::new(bin("modalrt"))
        .args(["log", "frd"])
        .arg(&logdir)
        .args(["--inputs", "stack", "--outputs", "sensor1,acc", "--out"])
        .arg(&h2)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        o.status.success() && err.contains("where the inputs are excited"),
        "{err}"
    );
    let f = modalrt::frf::read(&h2).unwrap().freqs_hz().to_vec();
    let (lo, hi) = (f[0], f[f.len() - 1]);
    assert!(
        lo <= 1.3 && (990.0..=1010.0).contains(&hi),
        "band {lo} … {hi} Hz"
    );
    // log plot: every sample drawn (one piece, no gap), a PNG; another extension refused first
    let png = dir.path().join("p.png");
    let o = Command::new(bin("modalrt"))
        .args(["log", "plot"])
        .arg(&logdir)
        .args(["--channels", "stack,acc", "--out"])
        .arg(&png)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        o.status.success() && err.contains("600000 samples in 1 piece;"),
        "{err}"
    );
    assert_eq!(&std::fs::read(&png).unwrap()[..4], b"\x89PNG");
    let o = Command::new(bin("modalrt"))
        .args(["log", "plot"])
        .arg(&logdir)
        .args(["--out", "p.pdf"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        o.status.code() == Some(1) && err.contains(".svg or .png"),
        "{err}"
    );
}

fn spawn(name: &str, cfg: &Path, extra: &[&str]) -> Child {
    Command::new(bin(name))
        .arg(cfg)
        .args(extra)
        .stderr(Stdio::null())
        .spawn()
        .unwrap()
}

#[test]
fn a_sigkilled_logger_restarts_with_exactly_one_gap_of_the_right_length() {
    let (dir, _, cfg) = rig(
        "kill",
        "disturbance = { kind = \"random\", rms = 0.2, f_min = 1.0, f_max = 1000.0, seed = 3 }",
    );
    let logdir = dir.path().join("log");
    let rec = dir.path().join("io.csv");
    let ld = logdir.to_str().unwrap();
    // one run across the restart, as `modalrt up` keeps it
    let run = "0123456789abcdef0123456789abcdef";
    let mut logger = spawn("modalrt-logger", &cfg, &["--log-dir", ld, "--run-id", run]);
    std::thread::sleep(Duration::from_millis(400));
    let lp = common::Reap(spawn("modalrt-loop", &cfg, &["--lockstep"]));
    let io = common::Reap(spawn(
        "modalrt-io",
        &cfg,
        &[
            "--lockstep",
            "--seconds",
            "1000",
            "--record",
            rec.to_str().unwrap(),
        ],
    ));
    std::thread::sleep(Duration::from_millis(700));
    logger.kill().unwrap(); // SIGKILL
    logger.wait().unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let logger2 = common::Reap(spawn(
        "modalrt-logger",
        &cfg,
        &["--log-dir", ld, "--run-id", run],
    ));
    std::thread::sleep(Duration::from_millis(700));
    assert!(io.stop(), "io stops cleanly");
    std::thread::sleep(Duration::from_millis(300));
    assert!(logger2.stop(), "the restarted logger stops cleanly");
    assert!(lp.stop(), "the loop stops cleanly");
    let published = std::fs::read_to_string(&rec).unwrap().lines().count() as u64 - 1;
    let log = LogReader::open(&logdir).unwrap();
    let v = log.verify();
    assert_eq!(v.files, 2, "the restart appends a new file");
    assert_eq!(
        v.crc_errors, 0,
        "the killed file reads up to its last complete chunk"
    );
    assert!(v.unaccounted.is_empty(), "{:?}", v.unaccounted);
    assert_eq!(v.gaps.len(), 1, "exactly one gap: {:?}", v.gaps);
    let (gfirst, glen) = v.gaps[0];
    assert_eq!(v.first_seq, Some(0));
    assert_eq!(
        v.last_seq,
        Some(published - 1),
        "the log reaches io's last sample"
    );
    assert_eq!(
        v.samples + glen,
        published,
        "gap = samples io published while the logger was down"
    );
    // how long the gap is depends on how fast lockstep ran meanwhile (87 samples in one CI
    // run with the other tests beside it); that it is exact is asserted above
    assert!(gfirst > 0 && glen > 0, "gap {gfirst} + {glen}");
    // the gap record sits exactly between the two runs' rows
    let pos = log
        .items
        .iter()
        .position(|i| matches!(i, Item::Gap { .. }))
        .unwrap();
    let before = log.items[..pos].iter().rev().find_map(|i| {
        if let Item::Rows(r) = i {
            r.last().map(|r| r.seq)
        } else {
            None
        }
    });
    assert_eq!(before, Some(gfirst - 1));
}

/// The newest sample seq on `sub` (or `seen`, if nothing arrived).
fn newest(sub: &Subscriber<ipc::Service, Sample, ()>, seen: u64) -> u64 {
    let mut n = seen;
    while let Ok(Some(s)) = sub.receive() {
        n = n.max(s.seq);
    }
    n
}

#[test]
fn a_starved_logger_holds_lockstep_io_instead_of_losing_samples() {
    let (dir, name, cfg) = rig("pace", "");
    let logdir = dir.path().join("log");
    let rec = dir.path().join("io.csv");
    let ld = logdir.to_str().unwrap();
    let logger = common::Reap(spawn("modalrt-logger", &cfg, &["--log-dir", ld]));
    std::thread::sleep(Duration::from_millis(400));
    let lp = common::Reap(spawn("modalrt-loop", &cfg, &["--lockstep"]));
    let r = rec.to_str().unwrap();
    let mut io = spawn(
        "modalrt-io",
        &cfg,
        &["--lockstep", "--seconds", "30", "--record", r],
    );
    // the test watches the stream itself (its own buffer may overflow: only the newest counts)
    let ep = Endpoints::new(&name, &format!("pace-watch-{}", std::process::id())).unwrap();
    let sub = Endpoints::subscriber(&ep.samples().unwrap(), 64).unwrap();
    let mut seen = 0;
    assert!(
        common::wait_for(60.0, || {
            seen = newest(&sub, seen);
            (seen >= 5000).then_some(())
        })
        .is_some(),
        "the rig runs"
    );
    let pid = logger.0.id() as i32;
    let before = newest(&sub, seen);
    // SAFETY: kill(2) on our own child: the logger is not scheduled for 1.4 s (< SILENT_NS)
    unsafe { libc::kill(pid, libc::SIGSTOP) };
    let end = std::time::Instant::now() + Duration::from_millis(1400);
    let mut during = before;
    while std::time::Instant::now() < end {
        during = newest(&sub, during);
        std::thread::sleep(Duration::from_millis(5));
    }
    // SAFETY: as above
    unsafe { libc::kill(pid, libc::SIGCONT) };
    assert!(io.wait().unwrap().success(), "io ran its 30 s");
    std::thread::sleep(Duration::from_millis(300));
    assert!(logger.stop(), "the logger stops cleanly");
    assert!(lp.stop(), "the loop stops cleanly");
    // while the logger was stopped io went on only up to the lag (plus what it published
    // between our look and the signal): without the hold, 1.4 s of lockstep is > 16 384
    let ahead = during - before;
    assert!(
        ahead <= LOCKSTEP_LAG + 2048,
        "io published {ahead} samples while the logger was stopped"
    );
    let published = std::fs::read_to_string(&rec).unwrap().lines().count() as u64 - 1;
    assert_eq!(published, 300_000);
    let v = verify_json(&logdir);
    assert_eq!(v["samples"], 300_000, "{v}");
    assert_eq!(v["gaps"].as_array().unwrap().len(), 0, "{v}");
    assert_eq!(v["rows_without_command"], 0, "{v}");
}

fn rows(n: u64, start: u64) -> Vec<Row> {
    (start..start + n)
        .map(|k| {
            let x = k as f64;
            Row {
                seq: k,
                t_sample_ns: 1_000_000_000 + 100_000 * k,
                flags: (k % 3) as u32,
                has_command: k % 7 != 0,
                param_version: k / 100,
                t_cmd_rx_ns: 7 * k,
                t_cmd_tx_ns: 7 * k + 3,
                act: vec![0.1 * x, -0.0, 1e-300 * x, f64::MIN_POSITIVE / 3.0],
                stack: (x * 0.37).sin() / 3.0,
                sensors: vec![
                    1.0 / 3.0 + x,
                    std::f64::consts::PI * x,
                    -2.5e-17,
                    123_456_789.123_456_79,
                ],
                acc: x.sqrt() * 1e10,
                modal_y: if k < 50 { vec![] } else { vec![x * 1.1, -x] },
                modal_u: if k < 50 {
                    vec![]
                } else {
                    vec![0.2 / (x + 1.0), x * 1e-5]
                },
                commands: true,
                // the loop counts the commands it sent (every 7th sample unanswered)
                loop_cycle: (k - k / 7).saturating_sub(1),
                cmd: vec![x / 7.0, -x, 0.0, 1e-310],
                exc: vec![0.0, (x * 0.1).cos(), 0.0, -0.0],
                kernel: None,
            }
        })
        .collect()
}

#[test]
fn a_corrupted_chunk_is_detected_and_the_rest_still_reads() {
    let dir = tempfile::tempdir().unwrap();
    let (mut w, last) =
        LogWriter::open(dir.path(), RunInfo::new("x", 1e4), Rotation::default()).unwrap();
    assert_eq!(last, None);
    let all = rows(300, 100); // one layout: three chunks of 100 rows
    for c in all.chunks(100) {
        w.write_rows(c).unwrap();
    }
    w.write_event(399, "end").unwrap();
    w.close().unwrap();
    let file = w.current_path();
    let clean = LogReader::open(dir.path()).unwrap();
    assert_eq!(clean.verify().samples, 300);
    let mut bytes = std::fs::read(&file).unwrap();
    let (hdr, ch, row_len) = (FILE_HEADER_LEN, CHUNK_HEADER_LEN, all[0].layout().row_len());
    // flip one bit in a row of the second chunk (rows 200…299)
    let second = hdr + (ch + 100 * row_len) + ch + 40 * row_len + 70;
    bytes[second] ^= 0x10;
    std::fs::write(&file, &bytes).unwrap();
    let v = LogReader::open(dir.path()).unwrap().verify();
    assert_eq!(v.crc_errors, 1);
    assert_eq!(v.samples, 200, "chunks one and three still read");
    assert_eq!(
        v.unaccounted,
        vec![(200, 100)],
        "the lost rows are accounted for"
    );
    assert_eq!(v.events, 1, "and so does what follows");
    // a damaged chunk header: resynchronise on the next chunk
    let mut bytes = std::fs::read(&file).unwrap();
    bytes[second] ^= 0x10;
    bytes[hdr + 1] = b'X';
    std::fs::write(&file, &bytes).unwrap();
    let v = LogReader::open(dir.path()).unwrap().verify();
    assert!(
        v.crc_errors == 1 && v.samples == 200 && v.first_seq == Some(200),
        "{v:?}"
    );
    // a truncated tail (a writer killed mid-chunk) is reported, not fatal
    bytes[hdr + 1] = b'H';
    bytes.truncate(bytes.len() - 5);
    std::fs::write(&file, &bytes).unwrap();
    let v = LogReader::open(dir.path()).unwrap().verify();
    assert_eq!((v.samples, v.crc_errors, v.events), (300, 0, 0));
    assert!(v.truncated_bytes > 0);
    // not a log at all
    std::fs::write(&file, b"hello").unwrap();
    assert!(
        LogReader::open(dir.path())
            .unwrap_err()
            .to_string()
            .contains("not a modalrt log")
    );
}

#[test]
fn csv_export_round_trips_every_value_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let (mut w, _) = LogWriter::open(
        &dir.path().join("log"),
        RunInfo::new("x", 1e4),
        Rotation {
            max_bytes: 4096,
            max_secs: 1e9,
        },
    )
    .unwrap();
    let all = rows(500, 1000);
    for c in all.chunks(37) {
        w.write_rows(c).unwrap();
    }
    w.write_gap(1500, 10).unwrap();
    w.close().unwrap();
    let log = LogFiles::open(&dir.path().join("log")).unwrap();
    let v = log.verify().unwrap();
    assert!(v.files > 5, "rotation by size: {} files", v.files);
    assert_eq!((v.samples, v.gaps.clone()), (500, vec![(1500, 10)]));
    let csv = dir.path().join("x.csv");
    assert_eq!(export::csv(&log, &csv, &mut |_, _| {}).unwrap(), 500);
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(&header[..4], &["seq", "t_sample_ns", "act1", "act2"]);
    assert!(header.contains(&"modal_u2") && header.contains(&"t_cmd_tx_ns"));
    for (line, r) in lines.zip(&all) {
        let f: Vec<&str> = line.split(',').collect();
        assert_eq!(f[0].parse::<u64>().unwrap(), r.seq);
        assert_eq!(f[1].parse::<u64>().unwrap(), r.t_sample_ns);
        let vals: Vec<f64> = r
            .act
            .iter()
            .chain([&r.stack])
            .chain(&r.sensors)
            .chain([&r.acc])
            .copied()
            .collect();
        for (i, want) in vals.iter().enumerate() {
            let got: f64 = f[2 + i].parse().unwrap();
            assert_eq!(
                got.to_bits(),
                want.to_bits(),
                "row {} column {}",
                r.seq,
                header[2 + i]
            );
        }
        let base = 2 + vals.len();
        for i in 0..2 {
            let got: f64 = f[base + i].parse().unwrap();
            match r.modal_y.get(i) {
                Some(want) => assert_eq!(got.to_bits(), want.to_bits()),
                None => assert!(got.is_nan(), "no modal channel yet: NaN"),
            }
        }
        assert_eq!(f[f.len() - 2], if r.has_command { "1" } else { "0" });
        assert_eq!(f[f.len() - 1].parse::<u64>().unwrap(), r.loop_cycle);
        let cmd = header.iter().position(|h| *h == "cmd1").unwrap();
        for i in 0..4 {
            let (got, want) = (f[cmd + i].parse::<f64>().unwrap(), r.cmd[i]);
            assert_eq!(got.to_bits(), want.to_bits(), "row {} cmd{}", r.seq, i + 1);
            let got = f[cmd + 4 + i].parse::<f64>().unwrap();
            assert_eq!(
                got.to_bits(),
                r.exc[i].to_bits(),
                "row {} exc{}",
                r.seq,
                i + 1
            );
        }
    }
    // .npy: raw little-endian doubles behind a NumPy v1 header
    let npy = dir.path().join("npy");
    export::npy(&log, &npy, &mut |_, _| {}).unwrap();
    let b = std::fs::read(npy.join("sensor2.npy")).unwrap();
    assert_eq!(&b[..8], b"\x93NUMPY\x01\x00");
    let hl = u16::from_le_bytes([b[8], b[9]]) as usize;
    assert_eq!((10 + hl) % 64, 0);
    assert!(
        std::str::from_utf8(&b[10..10 + hl])
            .unwrap()
            .contains("'descr': '<f8'")
    );
    let first = f64::from_le_bytes(b[10 + hl..18 + hl].try_into().unwrap());
    assert_eq!(first.to_bits(), all[0].sensors[1].to_bits());
    assert_eq!(b.len(), 10 + hl + 8 * 500);
}

#[test]
fn seq_going_backwards_repeating_or_past_u64_max_is_reported() {
    let dir = tempfile::tempdir().unwrap();
    let (mut w, _) =
        LogWriter::open(dir.path(), RunInfo::new("x", 1e4), Rotation::default()).unwrap();
    w.write_rows(&rows(100, 0)).unwrap();
    w.write_rows(&rows(100, 50)).unwrap(); // 50 … 99 again
    let mut last = rows(1, 0);
    last[0].seq = u64::MAX;
    w.write_rows(&last).unwrap();
    w.write_rows(&rows(1, 7)).unwrap(); // nothing can follow u64::MAX
    w.close().unwrap();
    let v = LogReader::open(dir.path()).unwrap().verify();
    assert_eq!(v.out_of_order[..2], [(50, 100), (51, 100)]);
    assert_eq!(
        v.out_of_order.len(),
        51,
        "50 repeated rows and the one after u64::MAX"
    );
    assert_eq!(v.out_of_order[50], (7, u64::MAX));
    assert_eq!(v.last_seq, Some(u64::MAX));
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_modalrt"))
        .args(["log", "verify"])
        .arg(dir.path())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("seq goes backwards or repeats (51 places"),
        "{err}"
    );
}

#[test]
fn the_set_up_starts_the_loop_with_is_in_the_log_with_its_toml() {
    let (dir, _, cfg) = rig("startset", "");
    let params = common::mode3_params(dir.path());
    let log = dir.path().join("log");
    let p = params.to_str().unwrap();
    let mut up = common::up_lockstep(
        &cfg,
        dir.path(),
        &[
            "--seconds",
            "0.5",
            "--params",
            p,
            "--log-dir",
            log.to_str().unwrap(),
        ],
    );
    assert!(up.0.wait().unwrap().success());
    let events = common::events(&log);
    let toml = events
        .iter()
        .find_map(|e| modalrt::log::param_events::set_toml(e, 1))
        .unwrap_or_else(|| panic!("no event with set 1: {events:?}"));
    assert!(events[0].starts_with("parameter set version 1 loaded at start (activate at 0)\n"));
    let set = modalrt::control::params::ParamSet::from_toml_str(toml, "the event").unwrap();
    let want = modalrt::control::params::ParamSet::load(&params).unwrap();
    assert_eq!(set.to_toml().unwrap(), want.to_toml().unwrap());
    assert_eq!(set.channels[0].b, want.channels[0].b);
}

#[test]
fn a_published_set_is_in_the_log_as_published_names_and_report_included() {
    let (dir, rig_name, cfg) = rig("pubset", "");
    let params = common::mode3_params(dir.path());
    let log = dir.path().join("log");
    let up = common::up_lockstep(
        &cfg,
        dir.path(),
        &["--seconds", "100000", "--log-dir", log.to_str().unwrap()],
    );
    common::await_seq(&rig_name, 1000);
    // version 2 of the designed set, as a user would publish it
    let mut want = modalrt::control::params::ParamSet::load(&params).unwrap();
    want.version = 2;
    assert!(
        !want.actuators.is_empty() && want.report.is_some(),
        "{want:?}"
    );
    let p2 = dir.path().join("p2.toml");
    std::fs::write(&p2, want.to_toml().unwrap()).unwrap();
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_modalrt"))
        .args(["params", "publish"])
        .arg(&p2)
        .args(["--rig", &rig_name])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // the same file again under the next free version: 3
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_modalrt"))
        .args(["params", "publish"])
        .arg(&p2)
        .args(["--rig", &rig_name, "--version", "next"])
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success() && out.contains("accepted version 3"),
        "{out}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    common::await_seq(&rig_name, 20_000);
    let (status, err) = common::stop_with_stderr(up);
    assert!(status.success(), "{err}");
    let events = common::events(&log);
    let toml = events
        .iter()
        .find_map(|e| modalrt::log::param_events::set_toml(e, 2))
        .unwrap_or_else(|| panic!("no event with set 2: {events:?}"));
    let got = modalrt::control::params::ParamSet::from_toml_str(toml, "the event").unwrap();
    assert_eq!(got, want, "a lossless copy: names, channels, report");
    assert_eq!(toml, want.to_toml().unwrap());
}
