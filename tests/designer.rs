//! The designer process in lockstep rigs: identification through the running loop is unbiased
//! with a controller running; the whole identify → design → switch on → verify cycle damps
//! mode 3 as predicted and a rollback restores open loop; kill -9 of the designer during
//! identification, apply and verification changes nothing for the loop (the excitation lease
//! lapses, no version the designer abandoned ever runs) and every job completes after the
//! supervisor restarts it; a corrupt state directory starts afresh with one line. Every test has
//! its own rig name. Timing is never asserted.

mod common;

use common::{LOCKSTEP_DESIGNER as DESIGNER, Reap, bin, kill9, rig_pid, wait_for};
use modalrt::frf::Frd;
use modalrt::ipc::Endpoints;
use modalrt::model::config::DEFAULT_BEAM_TOML;
use modalrt::model::{BeamConfig, Simulator};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// The lease of [`DESIGNER`] in samples.
const LEASE: u64 = 10_000;

type Rig = common::TestRig;

fn rig(tag: &str) -> Rig {
    Rig::new("d", tag, DESIGNER)
}

fn state_dir(r: &Rig) -> PathBuf {
    r.path().join("run").join("designer")
}

/// `modalrt up --lockstep` until dropped; stderr into `up.err`.
fn up(r: &Rig, extra: &[&str]) -> Reap {
    let err = std::fs::File::create(r.dir.path().join("up.err")).unwrap();
    let child = Command::new(bin("modalrt"))
        .arg("up")
        .arg(&r.config)
        .args(["--lockstep", "--latency-dir"])
        .arg(r.dir.path().join("run"))
        .args(extra)
        .stderr(err)
        .spawn()
        .unwrap();
    wait_for(30.0, || rig_pid(&r.name, "modalrt-designer")).expect("the designer starts");
    Reap(child)
}

fn designer_cmd(r: &Rig, args: &[&str]) -> Command {
    let mut c = Command::new(bin("modalrt"));
    c.arg("designer").args(args).args(["--rig", &r.name]);
    c
}

fn designer(r: &Rig, args: &[&str]) -> Output {
    designer_cmd(r, args).output().unwrap()
}

fn ok_json(o: &Output) -> Value {
    assert!(
        o.status.success(),
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).unwrap()
}

/// Relative errors of the entries with coherence > 0.99 in columns `cols` within `band` [Hz],
/// sorted, and how many entries those columns have.
fn errors(g: &Frd, cols: std::ops::Range<usize>, band: (f64, f64)) -> (Vec<f64>, usize) {
    let sim =
        Simulator::from_config(&BeamConfig::from_toml_str(DEFAULT_BEAM_TOML, "beam").unwrap())
            .unwrap();
    let mut errs = Vec::new();
    for k in 0..g.len() {
        let f = g.freqs_hz()[k];
        if f < band.0 || f > band.1 {
            continue;
        }
        let ex = sim.frequency_response(f);
        for i in 0..g.ny() {
            for j in cols.clone() {
                if g.coherence(k, i, j).unwrap() > 0.99 {
                    errs.push((g.get(k, i, j) - ex[(i, j)]).norm() / ex[(i, j)].norm());
                }
            }
        }
    }
    errs.sort_by(f64::total_cmp);
    (errs, g.len() * g.ny() * cols.len())
}

#[test]
fn identification_through_the_running_loop_is_unbiased_with_a_controller_running() {
    let r = rig("ident");
    let p = common::mode3_params(r.dir.path());
    let _rig = up(&r, &["--params", p.to_str().unwrap()]);
    let out = r.dir.path().join("id.csv");
    let args = [
        "identify",
        "--seconds",
        "60",
        "--out",
        out.to_str().unwrap(),
    ];
    let o = designer(&r, &args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let g = modalrt::frf::read(&out).unwrap();
    assert_eq!(
        (g.ny(), g.nu()),
        (5, 5),
        "sensors + acc × actuators + stack"
    );
    assert_eq!(
        (g.inputs()[4].name.as_str(), g.outputs()[4].name.as_str()),
        ("stack", "acc")
    );
    let (act, total) = errors(&g, 0..4, (0.0, f64::INFINITY));
    let within = act.iter().filter(|e| **e < 0.05).count();
    let median = act[act.len() / 2];
    eprintln!(
        "actuator columns: {} of {total} entries coherent, {within} within 5 %, median {median:.2e}",
        act.len()
    );
    assert!(act.len() > total / 2, "{} of {total} coherent", act.len());
    assert!(
        within as f64 >= 0.90 * act.len() as f64,
        "{within} of {}",
        act.len()
    );
    assert!(median < 0.01, "median error {median}");
    // at the mode the loop damps, where the open-loop H1 from u is biased (by 30 %: see
    // tests/frf_closed_loop.rs), the estimate is as good as elsewhere
    let (e3, _) = errors(&g, 0..4, (148.0, 152.0));
    let median3 = e3[e3.len() / 2];
    eprintln!(
        "148–152 Hz: {} coherent entries, median {median3:.2e}",
        e3.len()
    );
    assert!(
        !e3.is_empty() && median3 < 0.04,
        "near mode 3: median error {median3}"
    );
    let (stack, _) = errors(&g, 4..5, (0.0, f64::INFINITY));
    let median = stack[stack.len() / 2];
    eprintln!(
        "stack column: {} coherent entries, median {median:.2e}",
        stack.len()
    );
    assert!(median < 0.05, "stack column median error {median}");
    // at mode 3's peak too: from the stack record, through the loop (G_yw = T_y − G_yu T_u);
    // from the excited record, where the stack is weak beside the excitation, it was 30–130 %
    let (s3, _) = errors(&g, 4..5, (148.0, 152.0));
    let worst3 = s3.last().copied().unwrap_or(f64::INFINITY);
    eprintln!(
        "stack column 148–152 Hz: {} coherent entries, worst {worst3:.2e}",
        s3.len()
    );
    assert!(
        s3.len() >= 20 && worst3 < 0.1,
        "stack column near mode 3: worst {worst3}"
    );
    let st = ok_json(&designer(&r, &["status", "--json"]));
    assert_eq!(
        st["loop_active_version"], 1,
        "the controller ran throughout: {st}"
    );
}

#[test]
fn identify_design_switch_on_verify_and_roll_back() {
    let r = rig("cycle");
    let _rig = up(&r, &[]);
    let out = r.dir.path().join("id.csv");
    let (png, svg) = (
        r.dir.path().join("id.png"),
        r.dir.path().join("applied.svg"),
    );
    let path = |p: &std::path::Path| p.to_str().unwrap().to_string();
    let o = designer(
        &r,
        &["identify", "--out", &path(&out), "--plot", &path(&png)],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    eprintln!("identify: {}", String::from_utf8_lossy(&o.stdout).trim());
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(
        &bytes[..8],
        b"\x89PNG\r\n\x1a\n",
        "identify --plot wrote a PNG"
    );
    let a = ok_json(&designer(
        &r,
        &["apply", "--target", "3", "--json", "--plot", &path(&svg)],
    ));
    assert_eq!(a["version"], 1);
    let figure = std::fs::read_to_string(&svg).unwrap();
    let m3 = &a["verdict"]["modes"][2];
    let label = format!(
        "3: {:+.1} / {:+.1} dB",
        m3["predicted_db"].as_f64().unwrap(),
        m3["measured_db"].as_f64().unwrap()
    );
    assert!(
        figure.contains("closed by version 1, predicted") && figure.contains(&label),
        "apply --plot: the prediction and mode 3's marker ({label})"
    );
    let modes = a["verdict"]["modes"].as_array().unwrap();
    assert_eq!(modes.len(), 4);
    for m in modes {
        let (pred, meas) = (
            m["predicted_db"].as_f64().unwrap(),
            m["measured_db"].as_f64().unwrap(),
        );
        eprintln!(
            "mode {}: predicted {pred:+.2} dB, measured {meas:+.2} dB",
            m["mode"]
        );
        if m["mode"] == 3 {
            assert!(meas <= -15.0, "mode 3 damped by {meas} dB");
            // within 0.7 dB in 10 runs, 4 of them under two CPU hogs (3–4.5 dB off before the
            // stack columns came from a stack record)
            assert!(
                (meas - pred).abs() <= 1.5,
                "mode 3: {meas} vs predicted {pred}; the whole reply: {a}"
            );
        } else {
            assert!(meas.abs() <= 1.0, "mode {} moved by {meas} dB", m["mode"]);
        }
    }
    let back = designer(&r, &["rollback"]);
    let text = String::from_utf8_lossy(&back.stdout);
    assert!(
        back.status.success() && text.contains("restored open loop as version 2"),
        "{text}"
    );
    let st = ok_json(&designer(&r, &["status", "--json"]));
    assert_eq!(st["loop_active_version"], 2, "{st}");
    assert_eq!(st["published"][0]["bad"], true, "{st}");
    assert_eq!(st["last_version"], 2);
}

/// Every change of (excitation id, parameter version) in the rig's commands, as (seq, id,
/// version); `newest` is the newest seq seen, `exciting` the excitation id it carried.
struct Tracker {
    stop: Arc<AtomicBool>,
    newest: Arc<AtomicU64>,
    exciting: Arc<AtomicU64>,
    handle: std::thread::JoinHandle<Vec<(u64, u64, u64)>>,
}

impl Tracker {
    fn new(rig: &str) -> Self {
        let (stop, newest, exciting) = (
            Arc::new(AtomicBool::new(false)),
            Arc::new(AtomicU64::new(0)),
            Arc::new(AtomicU64::new(0)),
        );
        let (s, n, e) = (
            Arc::clone(&stop),
            Arc::clone(&newest),
            Arc::clone(&exciting),
        );
        let rig = rig.to_string();
        let handle = std::thread::spawn(move || {
            let ep = Endpoints::new(&rig, "test-tracker").unwrap();
            let sub = Endpoints::subscriber(&ep.commands().unwrap(), 16_384).unwrap();
            let (mut out, mut last) = (Vec::new(), None);
            while !s.load(Ordering::Relaxed) {
                while let Ok(Some(c)) = sub.receive() {
                    n.store(c.seq, Ordering::Relaxed);
                    e.store(c.excitation_id, Ordering::Relaxed);
                    if last != Some((c.excitation_id, c.param_version)) {
                        last = Some((c.excitation_id, c.param_version));
                        out.push((c.seq, c.excitation_id, c.param_version));
                    }
                }
                std::thread::sleep(std::time::Duration::from_micros(200));
            }
            out
        });
        Tracker {
            stop,
            newest,
            exciting,
            handle,
        }
    }

    fn seq(&self) -> u64 {
        self.newest.load(Ordering::Relaxed)
    }

    /// The excitation id of the newest command (0: none runs).
    fn excitation(&self) -> u64 {
        self.exciting.load(Ordering::Relaxed)
    }

    fn finish(self) -> Vec<(u64, u64, u64)> {
        self.stop.store(true, Ordering::Relaxed);
        self.handle.join().unwrap()
    }
}

/// The designer's state file as TOML, if readable.
fn state(dir: &Path) -> Option<toml::Table> {
    toml::from_str(&std::fs::read_to_string(dir.join("state.toml")).ok()?).ok()
}

fn job_kind(dir: &Path) -> Option<String> {
    Some(state(dir)?.get("job")?.get("kind")?.as_str()?.to_string())
}

/// Kills the designer and waits for its successor.
fn kill_designer(r: &Rig) -> u32 {
    let old = rig_pid(&r.name, "modalrt-designer").expect("the designer runs");
    kill9(old);
    wait_for(20.0, || {
        rig_pid(&r.name, "modalrt-designer").filter(|p| *p != old)
    })
    .expect("the supervisor restarts the designer")
}

fn wait_child(c: &mut Reap, secs: f64) -> Output {
    wait_for(secs, || c.0.try_wait().unwrap()).expect("the command returns");
    let mut out = Output {
        status: c.0.wait().unwrap(),
        stdout: Vec::new(),
        stderr: Vec::new(),
    };
    use std::io::Read;
    if let Some(mut s) = c.0.stdout.take() {
        s.read_to_end(&mut out.stdout).unwrap();
    }
    if let Some(mut s) = c.0.stderr.take() {
        s.read_to_end(&mut out.stderr).unwrap();
    }
    out
}

#[test]
fn kill_9_of_the_designer_at_any_step_changes_nothing_for_the_loop_and_the_jobs_complete() {
    let r = rig("kill");
    let _rig = up(&r, &[]);
    let track = Tracker::new(&r.name);
    let dir = state_dir(&r);
    // during identification: the lease lapses, the restarted designer identifies again
    let out = r.dir.path().join("id.csv");
    let mut id = Reap(
        designer_cmd(&r, &["identify", "--out", out.to_str().unwrap()])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    wait_for(30.0, || (job_kind(&dir)? == "identify").then_some(())).expect("identifying");
    // past the stack record, into the excitation
    let started = wait_for(60.0, || (track.excitation() > 0).then(|| track.seq()))
        .expect("the excitation starts");
    wait_for(30.0, || (track.seq() > started + 50_000).then_some(())).unwrap();
    let killed_at = track.seq();
    kill_designer(&r);
    let o = wait_child(&mut id, 120.0);
    assert!(
        o.status.success(),
        "identify carried on: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(modalrt::frf::read(&out).is_ok());
    // during apply (recording the rig before the switch), then during verification
    let mut apply = Reap(
        designer_cmd(&r, &["apply", "--target", "3", "--json"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    // killed once the new set is designed and recorded, while the rig is recorded before it
    let designed = || {
        let st = state(&dir)?;
        let n = st.get("published")?.as_array()?.len();
        (job_kind(&dir)? == "apply" && n == 1).then_some(())
    };
    wait_for(60.0, designed).expect("applying");
    kill_designer(&r);
    wait_for(120.0, || (job_kind(&dir)? == "verify").then_some(())).expect("verifying");
    kill_designer(&r);
    let o = wait_child(&mut apply, 180.0);
    let a: Value = serde_json::from_slice(&o.stdout)
        .unwrap_or_else(|_| panic!("{}", String::from_utf8_lossy(&o.stderr)));
    assert!(o.status.success(), "{a}");
    assert_eq!(
        a["version"], 2,
        "version 1 was abandoned by the first kill: {a}"
    );
    let changes = track.finish();
    eprintln!("(seq, excitation id, version) changes: {changes:?}");
    // the excitation running at the kill ended within its lease: it lapsed (0), or — when
    // the host is so loaded that the lease's samples take longer than the supervisor's
    // wall-clock restart — the restarted designer's new identification replaced it (a
    // higher id); the lapse itself is tests/excite.rs's
    let before = changes
        .iter()
        .rev()
        .find(|c| c.0 <= killed_at)
        .map_or(0, |c| c.1);
    let (at, next) = changes
        .iter()
        .find(|c| c.0 > killed_at)
        .map(|c| (c.0, c.1))
        .expect("a change after the kill");
    assert!(
        next == 0 || next > before,
        "excitation {before} was followed by {next}"
    );
    assert!(
        at <= killed_at + LEASE + 5_000,
        "excitation {before} ended at {at}, killed at {killed_at}"
    );
    // the loop's set changed once, 0 → 2: no set of a killed designer ever ran
    let versions: Vec<u64> = changes.iter().map(|c| c.2).collect();
    assert!(versions.windows(2).all(|w| w[0] <= w[1]), "{versions:?}");
    assert!(!versions.contains(&1), "{versions:?}");
    assert_eq!(versions.last(), Some(&2));
    let st = state(&dir).unwrap();
    assert_eq!(st["last_version"].as_integer(), Some(2));
    assert!(st.get("job").is_none(), "no job left: {st}");
}

#[test]
fn a_corrupt_state_directory_starts_afresh_with_one_line() {
    let r = rig("corrupt");
    let dir = state_dir(&r);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("state.toml"), "format = 1\nlast_version = \"x\"\n").unwrap();
    let d = Reap(
        Command::new(bin("modalrt-designer"))
            .arg(&r.config)
            .args(["--rig", &r.name, "--state-dir"])
            .arg(&dir)
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let st = ok_json(&designer(&r, &["status", "--json"]));
    assert_eq!(
        (st["last_version"].as_u64(), st["job"].is_null()),
        (Some(0), true),
        "{st}"
    );
    assert!(dir.join("state.toml.corrupt").is_file());
    let mut d = d;
    let err = d.0.stderr.take().unwrap();
    assert!(d.stop(), "a clean stop");
    let text = std::io::read_to_string(err).unwrap();
    let lines: Vec<&str> = text.lines().filter(|l| l.contains("fresh state")).collect();
    assert_eq!(lines.len(), 1, "{text}");
    assert!(lines[0].contains("state.toml: line 2"), "{text}");
}

#[test]
fn requests_out_of_range_are_refused_and_no_designer_means_no_hang() {
    let r = rig("refuse");
    let _rig = up(&r, &[]);
    let o = designer(&r, &["identify", "--amplitude", "50", "--out", "/dev/null"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("amplitude_v = 50"), "{err}");
    let o = designer(&r, &["apply", "--target", "3", "--ppf", "g=x"]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("not a number"));
    let o = designer(&r, &["apply", "--target", "3"]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("identify first"));
    // a rig without a designer
    let o = Command::new(bin("modalrt"))
        .args(["designer", "status", "--rig", &format!("{}-none", r.name)])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("no designer on rig"), "{err}");
}

#[test]
fn a_designer_that_keeps_failing_is_given_up_on_and_io_loop_logger_run_on() {
    // its state directory is a file: every start fails; past its limit the rig runs without it
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("beam.toml"), DEFAULT_BEAM_TOML).unwrap();
    std::fs::write(dir.path().join("not-a-dir"), "x").unwrap();
    let name = format!("d{}-giveup", std::process::id());
    let config = dir.path().join("rig.toml");
    std::fs::write(
        &config,
        format!(
            "rig = \"{name}\"\nbeam = \"beam.toml\"\nrate_hz = 10000.0\n[designer]\nstate_dir = \"not-a-dir\"\n\
             [supervise]\nmax_restarts = 2\nbackoff_ms = 10\nmax_backoff_ms = 20\n"
        ),
    )
    .unwrap();
    let log = dir.path().join("log");
    let up = common::up_lockstep(
        &config,
        dir.path(),
        &["--seconds", "100000", "--log-dir", log.to_str().unwrap()],
    );
    let loop_pid = wait_for(30.0, || rig_pid(&name, "modalrt-loop")).expect("the loop runs");
    // the CLI says what happened instead of timing out
    let said = wait_for(30.0, || {
        let o = Command::new(bin("modalrt"))
            .args(["designer", "status", "--rig", &name])
            .output()
            .unwrap();
        let e = String::from_utf8_lossy(&o.stderr).into_owned();
        (!o.status.success() && e.contains("is not running")).then_some(e)
    })
    .expect("designer status says the designer was given up on");
    assert!(
        said.contains("restart limit reached; the rig runs on without it"),
        "{said}"
    );
    common::await_seq(&name, 50_000);
    assert_eq!(
        rig_pid(&name, "modalrt-loop"),
        Some(loop_pid),
        "the loop never stopped"
    );
    let (status, err) = common::stop_with_stderr(up);
    assert!(status.success(), "{err}");
    let ev = common::events(&log);
    assert!(
        ev.iter()
            .any(|e| e.starts_with("up: gave up on modalrt-designer")),
        "{ev:?}"
    );
}
