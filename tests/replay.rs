//! `modalrt log replay` on lockstep runs: the audit finds every command bit-equal across two
//! parameter-set switches and a `kill -9` of the loop (the restart where the log's restart
//! event says), and exactly the one sample whose logged command had a bit flipped; a what-if
//! with the set the run used gives the logged commands bit for bit, one with another set what
//! an independent implementation of the documented control law computes.

mod common;

use common::{Reap, TestRig, await_seq, bin, kill9, rig_pid, wait_for};
use modalrt::control::ParamSet;
use modalrt::log::format::{self, CHUNK_HEADER_LEN, FILE_HEADER_LEN};
use modalrt::log::replay::{self, Mode, Replayed};
use modalrt::log::{LogFiles, LogReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const RIG: &str = "[io]
disturbance = { kind = \"random\", rms = 0.2, f_min = 1.0, f_max = 1000.0, seed = 7 }
lockstep_timeout_ms = 2000
";

fn modalrt(args: &[&str]) -> Output {
    Command::new(bin("modalrt")).args(args).output().unwrap()
}

fn ok(o: Output) -> String {
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Sets version 1 (mode 3), 2 (mode 2) and 3 (modes 1 and 3: two channels, another layout).
fn sets(r: &TestRig) -> [PathBuf; 3] {
    let p1 = common::mode3_params(r.path());
    let frd = r.path().join("model.csv");
    let f = |n: &str| r.path().join(n);
    let design = |targets: &[&str], out: &Path, version: u64| {
        let mut a = vec!["design", "--frd", frd.to_str().unwrap()];
        targets.iter().for_each(|t| a.extend(["--target", t]));
        a.extend(["--out", out.to_str().unwrap()]);
        ok(modalrt(&a));
        let mut p = ParamSet::load(out).unwrap();
        p.version = version;
        std::fs::write(out, p.to_toml().unwrap()).unwrap();
    };
    design(&["2"], &f("p2.toml"), 2);
    design(&["1", "3"], &f("p3.toml"), 3);
    [p1, f("p2.toml"), f("p3.toml")]
}

fn publish(r: &TestRig, p: &Path, at: u64) {
    let at = at.to_string();
    ok(modalrt(&[
        "params",
        "publish",
        p.to_str().unwrap(),
        "--rig",
        &r.name,
        "--activate-at",
        &at,
        "--past-ok",
        "--timeout",
        "60",
    ]));
}

/// The loop's active version and last answered sample, from its status.
fn loop_status(rig: &str) -> (u64, u64) {
    use modalrt::ipc::Status;
    let name = format!("replay-{}-{rig}", std::process::id());
    let mut r = modalrt::runtime::shared::status::StatusReader::new(rig, &name).unwrap();
    wait_for(30.0, || {
        r.poll(|_| {}).ok()?;
        r.board
            .get(Status::LOOP)
            .map(|s| (s.active_version, s.last_seq))
    })
    .expect("the loop's status")
}

/// Waits until the loop runs version `v` (≤ 60 s); the sample it was at.
fn await_version(rig: &str, v: u64) -> u64 {
    wait_for(60.0, || Some(loop_status(rig)).filter(|s| s.0 == v))
        .expect("the loop switches")
        .1
}

/// A lockstep run: v1 from the start, v2 published, the loop killed (-9) 20 000 samples after
/// it switched and restarted by `up`, then v3 for 30 000 samples.
fn run(r: &TestRig, p: &[PathBuf; 3]) -> PathBuf {
    let log = r.path().join("log");
    let up = r.up_lockstep(&[
        "--seconds",
        "100000",
        "--params",
        p[0].to_str().unwrap(),
        "--log-dir",
        log.to_str().unwrap(),
    ]);
    publish(r, &p[1], 30_000);
    let at = await_version(&r.name, 2);
    await_seq(&r.name, at + 20_000);
    let first = rig_pid(&r.name, "modalrt-loop").expect("the loop runs");
    kill9(first);
    wait_for(30.0, || {
        rig_pid(&r.name, "modalrt-loop").filter(|p| *p != first)
    })
    .expect("up restarts the loop");
    publish(r, &p[2], 0);
    let at = await_version(&r.name, 3);
    await_seq(&r.name, at + 30_000);
    let (status, err) = common::stop_with_stderr(up);
    assert!(status.success(), "{err}");
    log
}

fn audit(log: &Path) -> replay::Report {
    let files = LogFiles::open(log).unwrap();
    replay::replay(&files, Mode::Audit, (0, u64::MAX), &mut |_| {}).unwrap()
}

#[test]
fn the_audit_of_a_lockstep_run_with_two_switches_and_a_loop_restart_is_bit_equal() {
    let r = TestRig::new("rp", "audit", RIG);
    let p = sets(&r);
    let log = run(&r, &p);
    let rep = audit(&log);
    eprintln!("{rep:#?}");
    assert!(rep.all_equal(), "{:?}", rep.differences);
    assert_eq!(rep.unreplayable, 0, "{:?}", rep.unreplayable_spans);
    assert_eq!(rep.replayed + rep.without_command, rep.rows);
    assert!(
        rep.replayed > 70_000,
        "{} of {} rows replayed",
        rep.replayed,
        rep.rows
    );
    let versions: Vec<u64> = rep.versions.iter().map(|v| v.0).collect();
    assert_eq!(versions, [1, 2, 3], "both switches replayed");
    // the loop started twice: at sample 0 and where up restarted it, as the log's event says
    assert_eq!(rep.loop_starts.len(), 2, "{:?}", rep.loop_starts);
    let restart = rep.loop_starts[1];
    assert!(rep.versions[1].1 + 19_000 < restart && restart < rep.versions[2].1);
    let rows = LogReader::open(&log).unwrap();
    let first_command = rows.rows().find(|x| x.has_command).unwrap();
    assert_eq!(
        (rep.loop_starts[0], first_command.loop_cycle),
        (first_command.seq, 0)
    );
    let (at, text) = rep
        .events
        .iter()
        .find(|e| e.1.starts_with("up: 1 restarts"))
        .expect("the log's restart event");
    assert!(
        at.abs_diff(restart) < 20_000,
        "restart event at {at} ({text}), loop start at {restart}"
    );
    // the restarted loop ran version 2 (its active file); its cycle count started again (at 0,
    // or a few more when it first answered samples its predecessor had answered already)
    let first = rows.rows().find(|x| x.seq == restart).unwrap();
    assert!(first.loop_cycle < 100, "cycle {}", first.loop_cycle);
    assert_eq!(first.param_version, 2);

    // the CLI says the same, and exits 0
    let j: serde_json::Value = serde_json::from_str(&ok(modalrt(&[
        "log",
        "replay",
        log.to_str().unwrap(),
        "--json",
    ])))
    .unwrap();
    assert_eq!(j["report"]["bit_equal"], rep.bit_equal);
    assert_eq!(j["report"]["differing"], 0);

    // nothing in the range: nothing audited, exit 1
    let o = modalrt(&["log", "replay", log.to_str().unwrap(), "--from", "1000"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("nothing replayed"));
    flipped_bit_is_found(&log, r.path());
    what_if_same_set(&log, &p[0], rep.versions[1].1);
    what_if_other_set(&log, &p[1], (rep.versions[1].1, restart), r.path());
}

/// A copy of the log with one bit of one logged command flipped (its chunk's CRC recomputed):
/// the audit finds exactly that sample, and the CLI exits 1 naming it.
fn flipped_bit_is_found(log: &Path, dir: &Path) {
    const X: u64 = 17_777;
    let copy = dir.join("flipped");
    std::fs::create_dir_all(&copy).unwrap();
    let mut done = false;
    for e in std::fs::read_dir(log).unwrap() {
        let p = e.unwrap().path();
        let mut b = std::fs::read(&p).unwrap();
        done |= flip(&mut b, X);
        std::fs::write(copy.join(p.file_name().unwrap()), b).unwrap();
    }
    assert!(done, "sample {X} found in the log");
    let rep = audit(&copy);
    assert_eq!(rep.differing, 1, "{:?}", rep.differences);
    let d = &rep.differences[0];
    assert_eq!((d.seq, d.signal, d.channel), (X, "cmd", 2));
    assert_eq!(d.logged.to_bits() ^ d.replayed.to_bits(), 1, "one bit");
    let o = modalrt(&["log", "replay", copy.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("1 of") && err.contains(&format!("sample {X}")),
        "{err}"
    );
}

/// Flips the lowest bit of cmd2 of row `x` in a log file's bytes; whether it was there.
fn flip(b: &mut [u8], x: u64) -> bool {
    let mut pos = FILE_HEADER_LEN;
    while pos + CHUNK_HEADER_LEN <= b.len() {
        let h = format::ChunkHeader::decode(&b[pos..]).expect("an intact log");
        let start = pos + CHUNK_HEADER_LEN;
        let mut l = h.layout;
        l.commands = true;
        if h.kind == format::KIND_SAMPLES
            && (h.first_seq..h.first_seq + h.count as u64).contains(&x)
        {
            let row = start + (x - h.first_seq) as usize * l.row_len();
            // cmd2: after the fixed part, the signals and loop_cycle
            let at = row + 48 + 8 * (l.n_act + l.n_sens + 2 + 2 * l.n_modal) + 8 + 8;
            b[at] ^= 1;
            let crc = crc32fast::hash(&b[start..start + h.payload_len]);
            b[pos + 28..pos + 32].copy_from_slice(&crc.to_le_bytes());
            return true;
        }
        pos = start + h.payload_len;
    }
    false
}

/// What-if with the set the run used, up to its switch: the logged commands, bit for bit.
fn what_if_same_set(log: &Path, p1: &Path, switch: u64) {
    let set = ParamSet::load(p1).unwrap();
    let files = LogFiles::open(log).unwrap();
    let mode = Mode::WhatIf(Box::new(set));
    let rep = replay::replay(&files, mode, (0, switch - 1), &mut |_| {}).unwrap();
    assert_eq!(rep.replayed, switch, "every sample before the switch");
    assert_eq!(
        (rep.bit_equal, rep.differing),
        (switch, 0),
        "{:?}",
        rep.differences
    );
}

/// What-if with version 2's set from the start to the loop's restart, checked against the
/// control law computed here: y_i = T_yᵀ y, TDF-II biquad, the enable ramp (10 ms: 100
/// cycles), U = Σ T_u u_i · enable + excitation, saturated; the CLI's CSV has the same values.
fn what_if_other_set(log: &Path, p2: &Path, (switch, restart): (u64, u64), dir: &Path) {
    let set = ParamSet::load(p2).unwrap();
    let files = LogFiles::open(log).unwrap();
    let mut got: Vec<Replayed> = Vec::new();
    let mode = Mode::WhatIf(Box::new(set.clone()));
    replay::replay(&files, mode, (0, restart - 1), &mut |r| got.push(*r)).unwrap();
    let rows: Vec<_> = LogReader::open(log)
        .unwrap()
        .rows()
        .take_while(|r| r.seq < restart)
        .cloned()
        .collect();
    assert_eq!(got.len(), rows.iter().filter(|r| r.has_command).count());
    let c = &set.channels[0];
    let (mut s1, mut s2, mut enable) = (0.0f64, 0.0f64, 0.0f64);
    let mut differ = 0;
    for (row, g) in rows.iter().filter(|r| r.has_command).zip(&got) {
        assert_eq!(row.seq, g.seq);
        enable = (enable + 1.0 / 100.0).min(1.0);
        let ym = (0..4)
            .filter(|&s| c.ty[s] != 0.0)
            .fold(0.0, |a, s| a + c.ty[s] * row.sensors[s]);
        let um = c.b[0] * ym + s1;
        s1 = c.b[1] * ym - c.a[1] * um + s2;
        s2 = c.b[2] * ym - c.a[2] * um;
        for a in 0..4 {
            let u = (0.0 + c.tu[a] * (um * enable) + row.exc[a])
                .clamp(-set.actuator_limit_v, set.actuator_limit_v);
            assert_eq!(
                u.to_bits(),
                g.cmd[a].to_bits(),
                "sample {} actuator {}",
                row.seq,
                a + 1
            );
        }
        assert_eq!(
            (g.modal_y[0].to_bits(), g.modal_u[0].to_bits()),
            (ym.to_bits(), um.to_bits())
        );
        differ += usize::from(!g.equal);
    }
    // before the switch to version 2 the run's commands were version 1's: every one differs
    let before = got
        .iter()
        .take_while(|g| g.seq < switch)
        .collect::<Vec<_>>();
    assert!(before.len() > 20_000 && before.iter().all(|g| !g.equal));
    assert!(differ >= before.len(), "{differ} of {} differ", got.len());
    // the CLI writes the same commands
    let csv = dir.join("whatif.csv");
    let to = format!("{}", (restart - 1) as f64 / 1e4);
    ok(modalrt(&[
        "log",
        "replay",
        log.to_str().unwrap(),
        "--params",
        p2.to_str().unwrap(),
        "--to",
        &to,
        "--out",
        csv.to_str().unwrap(),
    ]));
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next().unwrap(),
        "seq,t_sample_ns,cmd1,cmd2,cmd3,cmd4,modal_y1,modal_u1,logged_version,equal_to_logged"
    );
    let mut n = 0;
    for (line, g) in lines.zip(&got) {
        let f: Vec<&str> = line.split(',').collect();
        assert_eq!(f[0].parse::<u64>().unwrap(), g.seq);
        for a in 0..4 {
            let x: f64 = f[2 + a].parse().unwrap();
            assert_eq!(x.to_bits(), g.cmd[a].to_bits());
        }
        n += 1;
    }
    assert_eq!(n, got.len());
    // … as HDF5 and as .npy
    let (h5, npy) = (dir.join("whatif.h5"), dir.join("whatif_npy"));
    for out in [&h5, &npy] {
        let args = [
            "log",
            "replay",
            log.to_str().unwrap(),
            "--params",
            p2.to_str().unwrap(),
        ];
        ok(modalrt(
            &[&args[..], &["--to", &to, "--out", out.to_str().unwrap()]].concat(),
        ));
    }
    let f = hdf5_pure::File::open(&h5).unwrap();
    let cmd3 = f.dataset("cmd3").unwrap().read_f64().unwrap();
    let b = std::fs::read(npy.join("cmd3.npy")).unwrap();
    let hl = u16::from_le_bytes([b[8], b[9]]) as usize;
    let header = std::str::from_utf8(&b[10..10 + hl]).unwrap();
    assert!(header.contains(&format!("{},)", got.len())), "{header}");
    let npy3: Vec<f64> = b[10 + hl..]
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
        .collect();
    assert_eq!((cmd3.len(), npy3.len()), (got.len(), got.len()));
    for (k, g) in got.iter().enumerate() {
        let want = g.cmd[2].to_bits();
        assert_eq!((cmd3[k].to_bits(), npy3[k].to_bits()), (want, want));
    }
}

/// The audit of a lockstep run whose designer identified through the loop (its excitation in
/// the commands) and applied a set, under `tests/designer.rs`'s settings.
#[test]
fn the_audit_covers_the_designers_excitation_and_its_switch() {
    let r = TestRig::new("rp", "designer", common::LOCKSTEP_DESIGNER);
    let log = r.path().join("log");
    let up = r.up_lockstep(&["--seconds", "100000", "--log-dir", log.to_str().unwrap()]);
    wait_for(30.0, || rig_pid(&r.name, "modalrt-designer")).expect("the designer starts");
    let d = |args: &[&str]| {
        let mut a = vec!["designer"];
        a.extend(args);
        a.extend(["--rig", &r.name]);
        ok(modalrt(&a))
    };
    let frd = r.path().join("id.csv");
    d(&["identify", "--out", frd.to_str().unwrap()]);
    d(&["apply", "--target", "3"]);
    assert!(Reap::stop(up), "up stops cleanly");
    let rep = audit(&log);
    assert!(rep.all_equal(), "{:?}", rep.differences);
    assert_eq!(rep.unreplayable, 0, "{:?}", rep.unreplayable_spans);
    let rows = LogReader::open(&log).unwrap();
    let excited = rows
        .rows()
        .filter(|r| r.exc.iter().any(|e| *e != 0.0))
        .count();
    assert!(
        excited > 100_000,
        "{excited} rows carry the designer's excitation"
    );
    let versions: Vec<u64> = rep.versions.iter().map(|v| v.0).collect();
    assert_eq!(versions, [0, 1], "open loop, then the applied set");
}

/// What-if's closed loop: an open-loop lockstep run, the mode-3 set re-simulated on the rig's
/// beam model driven by the logged stack, and predicted from the model's FRD. The
/// re-simulation with the log's own set (none) is the measurement (the same simulator, seed
/// and stack); the mode-3 set damps mode 3 by more than 20 dB and leaves modes 1, 2, 4 within
/// 0.5 dB, as the FRD predicts (mode 3 within 3 dB of it).
#[test]
fn a_what_if_closed_loop_is_re_simulated_on_the_model_and_agrees_with_the_frd() {
    let r = TestRig::new("rp", "whatif", RIG);
    let p1 = common::mode3_params(r.path());
    let log = r.path().join("log");
    let mut up = r.up_lockstep(&["--seconds", "30", "--log-dir", log.to_str().unwrap()]);
    let mut err = String::new();
    if let Some(e) = up.0.stderr.as_mut() {
        let _ = std::io::Read::read_to_string(e, &mut err);
    }
    assert!(up.0.wait().unwrap().success(), "{err}");
    let json = |extra: &[&str]| -> serde_json::Value {
        let mut a = vec![
            "log",
            "replay",
            log.to_str().unwrap(),
            "--json",
            "--params",
            p1.to_str().unwrap(),
        ];
        a.extend(extra);
        serde_json::from_str(&ok(modalrt(&a))).unwrap()
    };
    let sim = json(&["--model", r.config.to_str().unwrap()]);
    let frd = json(&["--frd", r.path().join("model.csv").to_str().unwrap()]);
    let modes = |j: &serde_json::Value| j["closed_loop"]["modes"].as_array().unwrap().clone();
    let (ms, mf) = (modes(&sim), modes(&frd));
    assert!(ms.len() >= 4 && mf.len() >= 4, "{sim} {frd}");
    let f = |m: &serde_json::Value, k: &str| m[k].as_f64().unwrap();
    for m in &ms {
        assert!(
            (f(m, "logged_set_db") - f(m, "measured_db")).abs() < 0.05,
            "the model is the rig: {m}"
        );
        assert!(
            (f(m, "open_db") - f(m, "logged_set_db")).abs() < 1e-9,
            "the log ran open loop: {m}"
        );
    }
    for k in 0..4 {
        let (s, p) = (f(&ms[k], "change_db"), f(&mf[k], "change_db"));
        if k == 2 {
            assert!(
                s < -20.0 && (s - p).abs() < 3.0,
                "mode 3: re-simulated {s:.2} dB, predicted {p:.2} dB"
            );
        } else {
            assert!(
                s.abs() < 0.5 && p.abs() < 0.5,
                "mode {}: {s:.2} / {p:.2} dB",
                k + 1
            );
        }
    }
}
