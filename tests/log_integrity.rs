//! Logs that cannot lie (issue 12): a log directory belongs to one run; a second run refuses
//! it or takes a new one; rotation at a small size loses nothing in lockstep; crafted chunk
//! headers are read with work linear in the file size; sizes claimed by a file are bounded
//! before anything is allocated; exports of mixed layouts stay aligned; gaps of any length
//! are recorded whole.

mod common;

use common::bin;
use modalrt::log::format::{self, CHUNK_HEADER_LEN, CHUNK_MAGIC, Layout};
use modalrt::log::reader::LogReadError;
use modalrt::log::writer::{LogOpenError, RunInfo, UsedDir, resolve_dir};
use modalrt::log::{LogFiles, LogWriter, Rotation, Row, RunId, export};
use std::path::Path;
use std::process::Command;

fn row(seq: u64, n_act: usize) -> Row {
    Row {
        seq,
        t_sample_ns: seq * 100_000,
        flags: 0,
        has_command: true,
        param_version: 1,
        t_cmd_rx_ns: 0,
        t_cmd_tx_ns: 0,
        act: (0..n_act).map(|i| (seq * 10 + i as u64) as f64).collect(),
        stack: 0.5,
        sensors: vec![1.0, 2.0, 3.0, 4.0],
        acc: -1.0,
        modal_y: vec![],
        modal_u: vec![],
        commands: true,
        loop_cycle: seq,
        cmd: vec![0.25; n_act],
        exc: vec![0.0; n_act],
        kernel: None,
    }
}

fn write_run(dir: &Path, run: &RunInfo, seqs: std::ops::Range<u64>) {
    let (mut w, _) = LogWriter::open(dir, run.clone(), Rotation::default()).unwrap();
    let rows: Vec<Row> = seqs.map(|s| row(s, 4)).collect();
    w.write_rows(&rows).unwrap();
    w.close().unwrap();
}

#[test]
fn a_log_directory_belongs_to_one_run() {
    let t = tempfile::tempdir().unwrap();
    let dir = t.path().join("log");
    let (a, b) = (RunInfo::new("a", 1e4), RunInfo::new("b", 1e4));
    write_run(&dir, &a, 0..100);
    // the same run appends (a restarted logger) …
    write_run(&dir, &a, 100..200);
    let v = LogFiles::open(&dir).unwrap().verify().unwrap();
    assert_eq!((v.files, v.samples, v.unaccounted.len()), (2, 200, 0));
    assert_eq!(v.run_id, Some(a.run_id.to_string()));
    assert_eq!(v.fs_hz, Some(1e4));
    // … another run is refused, naming the run it found
    let err = LogWriter::open(&dir, b.clone(), Rotation::default())
        .err()
        .unwrap();
    assert!(
        matches!(err, LogOpenError::InUse { run, .. } if run == a.run_id),
        "{err}"
    );
    assert!(err.to_string().contains(&a.run_id.to_string()));
    // or, asked for, logs into <dir>.2 — and a restart of that run finds <dir>.2 again
    let d2 = resolve_dir(&dir, b.run_id, UsedDir::New).unwrap();
    assert_eq!(d2, t.path().join("log.2"));
    write_run(&d2, &b, 0..10);
    assert_eq!(resolve_dir(&dir, b.run_id, UsedDir::New).unwrap(), d2);
    let c = RunId::new();
    assert_eq!(
        resolve_dir(&dir, c, UsedDir::New).unwrap(),
        t.path().join("log.3")
    );
    // a file of another run slipped into the directory: the reader refuses to splice
    let stray = LogFiles::open(&d2).unwrap().files[0].0.clone();
    let mut bytes = std::fs::read(&stray).unwrap();
    // renumber it as file 2 of the directory (index at byte 80, header CRC after it)
    bytes[80..84].copy_from_slice(&2u32.to_le_bytes());
    let crc = crc32fast::hash(&bytes[..84]);
    bytes[84..88].copy_from_slice(&crc.to_le_bytes());
    std::fs::write(dir.join("log-00002.mrtlog"), &bytes).unwrap();
    let err = LogFiles::open(&dir).unwrap_err();
    assert!(matches!(err, LogReadError::MixedRuns { .. }), "{err}");
    let out = Command::new(bin("modalrt"))
        .args(["log", "verify"])
        .arg(&dir)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1));
    assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
    assert!(
        stderr.contains("log-00002.mrtlog") && stderr.contains("one run"),
        "{stderr}"
    );
    // a file whose header names another index than its name
    std::fs::rename(dir.join("log-00002.mrtlog"), dir.join("log-00007.mrtlog")).unwrap();
    assert!(matches!(
        LogFiles::open(&dir).unwrap_err(),
        LogReadError::Misnumbered { index: 2, .. }
    ));
}

fn rig(tag: &str) -> (tempfile::TempDir, String, std::path::PathBuf) {
    let io = "[io]\ndisturbance = { kind = \"random\", rms = 0.2, f_min = 1.0, f_max = 1000.0, seed = 5 }";
    let r = common::TestRig::new("li", tag, io);
    (r.dir, r.name, r.config)
}

fn up(cfg: &Path, run: &Path, seconds: &str, extra: &[&str]) -> std::process::Output {
    Command::new(bin("modalrt"))
        .arg("up")
        .arg(cfg)
        .args(["--lockstep", "--seconds", seconds, "--latency-dir"])
        .arg(run)
        .args(extra)
        .output()
        .unwrap()
}

#[test]
fn rotation_at_a_small_size_loses_nothing_and_a_second_up_refuses_the_directory() {
    let (t, _, cfg) = rig("rot");
    let log = t.path().join("log");
    let rec = t.path().join("io.csv");
    let l = log.to_str().unwrap();
    let extra = [
        "--log-dir",
        l,
        "--log-rotate-mb",
        "1",
        "--record",
        rec.to_str().unwrap(),
    ];
    let out = up(&cfg, &t.path().join("run"), "20", &extra);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let published = std::fs::read_to_string(&rec).unwrap().lines().count() as u64 - 1;
    let v = LogFiles::open(&log).unwrap().verify().unwrap();
    assert!(v.files >= 20, "rotated at 1 MiB: {} files", v.files);
    assert_eq!(published, 200_000);
    assert_eq!(
        (v.samples, v.gap_records, v.unaccounted.len(), v.crc_errors),
        (published, 0, 0, 0),
        "every sample, across {} rotations, and no gap",
        v.files - 1
    );
    assert!(v.missing_files.is_empty() && v.out_of_order.is_empty());
    // the same --log-dir again: refused, one line, nothing written
    let again = up(&cfg, &t.path().join("run2"), "1", &["--log-dir", l]);
    let stderr = String::from_utf8_lossy(&again.stderr);
    assert_eq!(again.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("holds the log of another run"), "{stderr}");
    assert_eq!(LogFiles::open(&log).unwrap().files.len(), v.files);
    // asked for, a new directory beside it
    let new = up(
        &cfg,
        &t.path().join("run3"),
        "1",
        &["--log-dir", l, "--on-used-log-dir", "new"],
    );
    assert!(
        new.status.success(),
        "{}",
        String::from_utf8_lossy(&new.stderr)
    );
    let v2 = LogFiles::open(&t.path().join("log.2"))
        .unwrap()
        .verify()
        .unwrap();
    assert_eq!(v2.samples, 10_000);
    assert_ne!(v2.run_id, v.run_id);
}

/// A file header and `body`.
fn crafted(dir: &Path, body: &[u8]) -> std::path::PathBuf {
    let h = format::FileHeader {
        created_ns: 0,
        run_id: RunId::new(),
        rig: "x".into(),
        fs_hz: 1e4,
        file_index: 0,
        version: format::VERSION,
    };
    let p = dir.join("log-00000.mrtlog");
    let mut b = h.encode();
    b.extend_from_slice(body);
    std::fs::write(&p, b).unwrap();
    p
}

fn header(plen: u32, first: u64, count: u32, payload_crc: u32) -> Vec<u8> {
    let mut h = CHUNK_MAGIC.to_vec();
    h.extend_from_slice(&[format::KIND_SAMPLES, 4, 4, 0]);
    h.extend_from_slice(&plen.to_le_bytes());
    h.extend_from_slice(&first.to_le_bytes());
    h.extend_from_slice(&count.to_le_bytes());
    let crc = crc32fast::hash(&h);
    h.extend_from_slice(&crc.to_le_bytes());
    h.extend_from_slice(&payload_crc.to_le_bytes());
    h
}

fn work_and_verify(p: &Path) -> (u64, modalrt::log::Verify) {
    let log = LogFiles::open(p).unwrap();
    let mut s = log.stream();
    while s.next_item().unwrap().is_some() {}
    (s.work_bytes, log.verify().unwrap())
}

#[test]
fn crafted_chunk_headers_cost_work_linear_in_the_file_size() {
    let t = tempfile::tempdir().unwrap();
    let size = 8 << 20;
    // (1) magics everywhere, every header damaged
    let mut body = Vec::with_capacity(size);
    while body.len() < size {
        body.extend_from_slice(CHUNK_MAGIC);
        body.extend_from_slice(&[0xAB; CHUNK_HEADER_LEN - 4]);
    }
    // (2) intact headers claiming the largest payload, whose CRC fails, each hiding the next
    let big = format::MAX_CHUNK_PAYLOAD as u32;
    let mut b2 = Vec::with_capacity(size);
    while b2.len() < size {
        b2.extend(header(big, 0, 1, 0xDEAD_BEEF));
    }
    // (3) intact headers each claiming more than what is left of the file
    let mut b3 = Vec::with_capacity(size);
    while b3.len() < size {
        b3.extend(header(big, 0, 1, 0));
        b3.extend_from_slice(&[0u8; 100]);
    }
    for (name, b) in [("magics", body), ("hiding", b2), ("past the end", b3)] {
        let d = t.path().join(name);
        std::fs::create_dir(&d).unwrap();
        let p = crafted(&d, &b);
        let file = std::fs::metadata(&p).unwrap().len();
        let (work, v) = work_and_verify(&p);
        assert!(
            work <= 3 * file,
            "{name}: {work} bytes examined for a {file}-byte file"
        );
        assert_eq!(v.samples, 0, "{name}");
        assert!(
            v.crc_errors + v.truncated_bytes > 0,
            "{name}: the damage is reported"
        );
    }
}

#[test]
fn sizes_a_file_claims_are_bounded_before_allocation() {
    let t = tempfile::tempdir().unwrap();
    // a chunk claiming 4 GiB of payload is damage, not an allocation
    let mut b = header(u32::MAX, 0, u32::MAX, 0);
    let good = {
        let r = row(5, 4);
        let mut p = Vec::new();
        r.encode(&mut p);
        format::chunk(format::KIND_SAMPLES, r.layout(), 5, 1, &p)
    };
    b.extend_from_slice(&good);
    let p = crafted(t.path(), &b);
    let v = LogFiles::open(&p).unwrap().verify().unwrap();
    assert_eq!((v.samples, v.crc_errors, v.first_seq), (1, 1, Some(5)));
    // a device that never ends is not a log, and nothing is read past its first bytes
    match LogFiles::open(Path::new("/dev/zero")) {
        Err(LogReadError::Header { .. }) => {}
        other => panic!("/dev/zero: {other:?}"),
    }
    // a header of another format version is named
    let mut old = std::fs::read(&p).unwrap();
    old[8] = 1;
    std::fs::write(&p, &old).unwrap();
    let e = LogFiles::open(&p).unwrap_err().to_string();
    assert!(
        e.contains("format version 1") && e.contains("log-00000"),
        "{e}"
    );
}

#[test]
fn exports_of_mixed_layouts_stay_aligned_and_gaps_of_any_length_are_whole() {
    let t = tempfile::tempdir().unwrap();
    let dir = t.path().join("log");
    let (mut w, _) = LogWriter::open(&dir, RunInfo::new("m", 1e4), Rotation::default()).unwrap();
    w.write_rows(&(0..3).map(|s| row(s, 4)).collect::<Vec<_>>())
        .unwrap();
    w.write_rows(&(3..5).map(|s| row(s, 2)).collect::<Vec<_>>())
        .unwrap(); // fewer actuators
    // a gap is one record: longer than its u32 count holds is refused, not split
    assert!(w.write_gap(5, 5_000_000_000).is_err());
    w.write_gap(5, u32::MAX as u64).unwrap();
    w.close().unwrap();
    let log = LogFiles::open(&dir).unwrap();
    let v = log.verify().unwrap();
    assert_eq!((v.gap_records, v.gap_samples), (1, u32::MAX as u64));
    assert_eq!(v.last_seq, Some(4 + u32::MAX as u64));
    assert_eq!(
        v.channels,
        Some(Layout {
            n_act: 4,
            n_sens: 4,
            n_modal: 0,
            commands: true
        })
    );
    let csv = t.path().join("m.csv");
    assert_eq!(export::csv(&log, &csv, &mut |_, _| {}).unwrap(), 5);
    let text = std::fs::read_to_string(&csv).unwrap();
    let lines: Vec<Vec<&str>> = text.lines().map(|l| l.split(',').collect()).collect();
    assert!(
        lines.iter().all(|l| l.len() == lines[0].len()),
        "aligned columns"
    );
    let (a3, s1) = (
        lines[0].iter().position(|c| *c == "act3").unwrap(),
        lines[0].iter().position(|c| *c == "sensor1").unwrap(),
    );
    assert_eq!(
        (lines[1][a3], lines[3][a3], lines[4][a3]),
        ("2", "22", "NaN")
    );
    assert_eq!(lines[5][s1], "1", "the sensors stay under their names");
    let npy = t.path().join("npy");
    assert_eq!(export::npy(&log, &npy, &mut |_, _| {}).unwrap(), 5);
    for e in std::fs::read_dir(&npy).unwrap() {
        let b = std::fs::read(e.unwrap().path()).unwrap();
        let hl = u16::from_le_bytes([b[8], b[9]]) as usize;
        assert_eq!(b.len(), 10 + hl + 8 * 5, "every column has 5 values");
    }
}

#[test]
fn the_h5_export_reads_back_exactly_with_rate_names_units_gaps_events_and_versions() {
    use hdf5_pure::{AttrValue, File};
    let t = tempfile::tempdir().unwrap();
    let dir = t.path().join("log");
    let run = RunInfo::new("h5rig", 10_000.0);
    let (mut w, _) = LogWriter::open(&dir, run.clone(), Rotation::default()).unwrap();
    let mut rows: Vec<Row> = (0..70_000u64).map(|s| row(s, 4)).collect(); // > 2 chunks
    for r in rows.iter_mut().skip(40_000) {
        r.param_version = 2;
        r.sensors[1] = (r.seq as f64).sin() / 3.0;
    }
    rows[0].has_command = false; // before the first command
    w.write_rows(&rows[..50_000]).unwrap();
    w.write_gap(50_000, 7).unwrap();
    w.write_event(
        50_007,
        "parameter set version 2 published (activate at 0)\nversion = 2\n",
    )
    .unwrap();
    let rest: Vec<Row> = rows[50_000..]
        .iter()
        .cloned()
        .map(|mut r| {
            r.seq += 7;
            r
        })
        .collect();
    w.write_rows(&rest).unwrap();
    w.close().unwrap();
    let out = t.path().join("a.h5");
    assert_eq!(
        modalrt::log::h5::h5(&LogFiles::open(&dir).unwrap(), &out, &mut |_, _| {}).unwrap(),
        70_000
    );
    let f = File::open(&out).unwrap();
    let attrs = f.root().attrs().unwrap();
    assert!(matches!(attrs.get("rate_hz"), Some(AttrValue::F64(x)) if *x == 10_000.0));
    assert!(matches!(attrs.get("rig"), Some(AttrValue::VarLenString(s)) if s == "h5rig"));
    assert!(
        matches!(attrs.get("run_id"), Some(AttrValue::VarLenString(s)) if *s == run.run_id.to_string())
    );
    let s2 = f.dataset("sensor2").unwrap();
    assert!(
        matches!(s2.attrs().unwrap().get("unit"), Some(AttrValue::VarLenString(u)) if u == "V")
    );
    let got = s2.read_f64().unwrap();
    let want: Vec<f64> = rows.iter().map(|r| r.sensors[1]).collect();
    assert_eq!(got.len(), want.len());
    assert!(
        got.iter()
            .zip(&want)
            .all(|(a, b)| a.to_bits() == b.to_bits()),
        "bit-exact"
    );
    let seq = f.dataset("seq").unwrap().read_u64().unwrap();
    assert_eq!(
        (seq[49_999], seq[50_000], seq[69_999]),
        (49_999, 50_007, 70_006)
    );
    let read = |p: &str| f.dataset(p).unwrap().read_u64().unwrap();
    assert_eq!(
        (read("gaps/first"), read("gaps/length")),
        (vec![50_000], vec![7])
    );
    assert_eq!(read("events/seq"), vec![50_007]);
    let text = f.dataset("events/text").unwrap().read_string().unwrap();
    assert_eq!(
        text,
        vec!["parameter set version 2 published (activate at 0)\nversion = 2\n".to_string()]
    );
    let sets = f.dataset("params/set").unwrap().read_string().unwrap();
    assert_eq!(
        sets,
        vec!["".to_string(), "version = 2\n".to_string()],
        "v1 was never published here"
    );
    assert_eq!(read("params/version"), vec![1, 2]);
    assert_eq!(read("params/active_from_seq"), vec![1, 40_000]);
    // the reference HDF5 library (h5py) reads it too, where it is installed
    let py = "import h5py,sys; f=h5py.File(sys.argv[1]); s=f['sensor2']; \
              assert s.fletcher32 and s.compression=='gzip' and f.attrs['rate_hz']==1e4; \
              print(len(s), s[-1])";
    match Command::new("python3").args(["-c", py]).arg(&out).output() {
        Ok(o) if o.status.success() => {
            let text = String::from_utf8_lossy(&o.stdout);
            assert_eq!(text.split_whitespace().next(), Some("70000"), "{text}");
            assert_eq!(
                text.split_whitespace()
                    .nth(1)
                    .unwrap()
                    .parse::<f64>()
                    .unwrap(),
                want[69_999]
            );
        }
        Ok(o) if String::from_utf8_lossy(&o.stderr).contains("No module named 'h5py'") => {
            common::skip("h5 export read by h5py", "no h5py here");
        }
        other => panic!("h5py could not read the export: {other:?}"),
    }
}
