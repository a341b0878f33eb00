//! The lab console in a real browser: headless Chromium (Debian's `chromium`) driven over the
//! DevTools protocol against a real-time rig with a designer and a logger. The page loads
//! without console errors and every panel receives data; its strip-chart values are the log's
//! for the same seq (every `--decimate`th sample, exactly); the console held (SIGSTOP) for
//! 2.5 s shows a gap at the seqs it lost, never a line across it; an action without the token
//! is refused (the loop's version unchanged), a read-only console has no action buttons and
//! refuses one posted by hand, a cross-origin post is refused; identify then apply (mode 3)
//! pressed on the page switch the loop, the page's predicted-vs-measured table is
//! `designer status --json`'s, and the page's live FRF shows mode 3 down ≥ 15 dB, modes 1, 2
//! and 4 within 1 dB of the open-loop reference. Screenshots of every panel are written to
//! `target/console-screenshots/`. Real time, about 2 minutes; it asserts values, never
//! timing. Skipped without chromium (failed under CI=true: `.ci/run` installs it).

mod common;

use common::cdp::{Browser, Page};
use common::{LOCKSTEP_DESIGNER as DESIGNER, Reap, bin, rig_pid, wait_for};
use modalrt::log::LogReader;
use serde_json::Value;
use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

const DECIMATE: u64 = 20;

/// `modalrt console` of `rig` on a free port; the URL it printed.
fn console(rig: &str, extra: &[&str]) -> (Reap, String) {
    let port = common::free_port();
    let mut child = Command::new(bin("modalrt"))
        .args([
            "console",
            "--rig",
            rig,
            "--listen",
            &format!("127.0.0.1:{port}"),
        ])
        .args(["--decimate", &DECIMATE.to_string()])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let mut line = String::new();
    let mut out = BufReader::new(child.stdout.take().unwrap());
    out.read_line(&mut line).unwrap();
    // the rest of what it says, drained
    std::thread::spawn(move || std::io::copy(&mut out, &mut std::io::sink()));
    let url = line
        .split_whitespace()
        .find(|w| w.starts_with("http://"))
        .unwrap_or_else(|| panic!("no URL in {line:?}"))
        .to_string();
    (Reap(child), url)
}

/// A raw HTTP POST (what a script could send by hand); the status code and body.
fn post(url: &str, path: &str, headers: &[(&str, &str)], body: &str) -> (u16, String) {
    let host = url.trim_start_matches("http://").split('/').next().unwrap();
    let mut s = std::net::TcpStream::connect(host).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    let mut req = format!(
        "POST {path} HTTP/1.1\r\nHost: {host}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n",
        body.len()
    );
    for (k, v) in headers {
        req += &format!("{k}: {v}\r\n");
    }
    req += "\r\n";
    s.write_all(req.as_bytes()).unwrap();
    s.write_all(body.as_bytes()).unwrap();
    let mut out = String::new();
    let _ = s.read_to_string(&mut out);
    let code = out
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    (code, out)
}

fn shots_dir() -> PathBuf {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/console-screenshots");
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn json(p: &mut Page, expr: &str) -> Value {
    p.eval(&format!("JSON.stringify({expr})"))
        .and_then(|v| serde_json::from_str(v.as_str().unwrap_or("null")).map_err(|e| e.to_string()))
        .unwrap_or_else(|e| panic!("{expr}: {e}"))
}

fn wait(p: &mut Page, expr: &str, secs: u64) -> Value {
    p.wait_until(expr, Duration::from_secs(secs))
        .unwrap_or_else(|e| panic!("{e}"))
}

fn loop_version(rig: &str) -> u64 {
    let b = modalrt::runtime::shared::status::StatusReader::collect(
        rig,
        &format!("console-test-{}", std::process::id()),
        Duration::from_millis(400),
    )
    .unwrap();
    b.get(modalrt::ipc::Status::LOOP)
        .expect("the loop on status")
        .active_version
}

/// The values a strip point carries for a log row: sensors, acc, stack, actuators, y, u.
fn row_values(r: &modalrt::log::Row) -> Vec<f64> {
    let mut v = r.sensors.clone();
    v.push(r.acc);
    v.push(r.stack);
    v.extend_from_slice(&r.act);
    for m in [&r.modal_y, &r.modal_u] {
        v.extend((0..modalrt::ipc::MAX_MODAL).map(|i| m.get(i).copied().unwrap_or(f64::NAN)));
    }
    v
}

/// Every point the page holds equals the log's row of its seq (JSON's decimal round trip:
/// within 2 ulp); none of them lies in `gap`.
fn check_points(points: &Value, log: &LogReader, gap: (u64, u64)) -> usize {
    let rows: std::collections::HashMap<u64, Vec<f64>> =
        log.rows().map(|r| (r.seq, row_values(r))).collect();
    let mut n = 0;
    for p in points.as_array().unwrap() {
        let seq = p[0].as_u64().unwrap();
        assert_eq!(seq % DECIMATE, 0, "a point at seq {seq}");
        assert!(
            !(gap.0..gap.0 + gap.1).contains(&seq),
            "a point at {seq} inside the gap {gap:?}"
        );
        let Some(want) = rows.get(&seq) else { continue };
        for (k, w) in want.iter().enumerate() {
            let got = p[k + 1].as_f64().unwrap_or(f64::NAN);
            if w.is_nan() {
                assert!(got.is_nan(), "seq {seq} value {k}: page {got}, log none");
                continue;
            }
            assert!(
                (got - w).abs() <= 2.0 * f64::EPSILON * w.abs(),
                "seq {seq} value {k}: page {got}, log {w}"
            );
        }
        n += 1;
    }
    n
}

fn screenshots(p: &mut Page, tag: &str) {
    let d = shots_dir();
    p.screenshot(&d.join(format!("{tag}-page.png"))).unwrap();
    for panel in ["strip", "spectra", "processes", "params", "designer", "log"] {
        p.screenshot_element(
            &format!("#panel-{panel}"),
            &d.join(format!("{tag}-{panel}.png")),
        )
        .unwrap();
    }
}

/// The console held 2.5 s (its iceoryx2 buffer holds 1.6 s): a gap at the seqs it lost, the
/// points jumping over it, the chart's line broken there. The gap and the points held.
fn held_console_gap(page: &mut Page, con: &Reap) -> ((u64, u64), Value) {
    // the console held 2.5 s (its iceoryx2 buffer holds 1.6 s): a gap at the seqs it lost
    let pid = con.0.id() as i32;
    // SAFETY: kill(2) on our own child
    unsafe { libc::kill(pid, libc::SIGSTOP) };
    std::thread::sleep(Duration::from_millis(2500));
    // SAFETY: as above
    unsafe { libc::kill(pid, libc::SIGCONT) };
    wait(page, "modalrt.gaps.length > 0", 20);
    std::thread::sleep(Duration::from_secs(1));
    let gaps = json(page, "modalrt.gaps");
    assert_eq!(gaps.as_array().unwrap().len(), 1, "one gap: {gaps}");
    let gap = (gaps[0][0].as_u64().unwrap(), gaps[0][1].as_u64().unwrap());
    assert!(
        (2_000..=25_000).contains(&gap.1),
        "the gap of a 2.5 s hold: {gap:?}"
    );
    let around = json(
        page,
        &format!(
            "modalrt.points.filter(p => p[0] > {} && p[0] < {}).map(p => p[0])",
            gap.0.saturating_sub(200),
            gap.0 + gap.1 + 200
        ),
    );
    let seqs: Vec<u64> = around
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .collect();
    let jump = seqs
        .windows(2)
        .find(|w| w[1] - w[0] > DECIMATE)
        .expect("the points jump over the gap");
    assert!(
        jump[0] < gap.0 && jump[1] >= gap.0 + gap.1,
        "{jump:?} around {gap:?}"
    );
    // the chart breaks its line there: two segments in view
    page.eval("modalrt.span = 20").unwrap();
    let segs = json(page, "modalrt.visibleSegments().segs.length");
    assert!(
        segs.as_u64().unwrap() >= 2,
        "the strip chart bridges the gap: {segs} segments"
    );
    let held = json(page, "modalrt.points");
    page.eval("modalrt.span = 2").unwrap();
    (gap, held)
}

/// No token, a wrong one, another origin, a read-only console: refused, the loop's version
/// unchanged.
fn refusals(browser: &Browser, url: &str, ro_url: &str, r: &common::TestRig) {
    // no token: refused, the loop's version unchanged
    let set = std::fs::read_to_string(common::mode3_params(r.path())).unwrap();
    let v0 = loop_version(&r.name);
    let mut bare = browser.open(url.split('?').next().unwrap()).unwrap();
    wait(&mut bare, "modalrt.hello", 20);
    let refused = bare
        .eval(&format!(
            "modalrt.act('publish', {{text: {}, version: 'next'}})",
            serde_json::to_string(&set).unwrap()
        ))
        .unwrap();
    assert_eq!(refused["ok"], false, "{refused}");
    assert!(
        refused["error"].as_str().unwrap().contains("token"),
        "{refused}"
    );
    std::thread::sleep(Duration::from_secs(1));
    assert_eq!(loop_version(&r.name), v0, "the loop's version changed");
    // a wrong token and another origin: refused too
    let body = serde_json::json!({"text": set, "version": "next"}).to_string();
    let (code, said) = post(url, "/api/publish", &[("X-Modalrt-Token", "0123")], &body);
    assert_eq!(code, 403, "{said}");
    let token = url.split("token=").nth(1).unwrap();
    let (code, said) = post(
        url,
        "/api/publish",
        &[
            ("X-Modalrt-Token", token),
            ("Origin", "http://evil.example"),
        ],
        &body,
    );
    assert_eq!(code, 403, "{said}");
    assert!(said.contains("cross-origin"), "{said}");
    // read-only: no action buttons; one posted by hand with the other console's token refused
    let mut ro = browser.open(ro_url).unwrap();
    wait(&mut ro, "modalrt.hello && modalrt.received.params > 0", 20);
    assert_eq!(
        json(
            &mut ro,
            "document.querySelectorAll('button#publish, button#identify, button#apply, button#designer-rollback, button#params-rollback, .act').length"
        ),
        0
    );
    let (code, said) = post(ro_url, "/api/rollback", &[("X-Modalrt-Token", token)], "{}");
    assert_eq!(code, 403, "{said}");
    assert!(said.contains("read-only"), "{said}");
    assert_eq!(loop_version(&r.name), v0, "the loop's version changed");
}

/// Identify, then apply mode 3, pressed on the page; the version the loop switched to.
fn identify_and_apply(page: &mut Page, rig: &str, v0: u64) -> u64 {
    // identify, then apply mode 3, pressed on the page
    page.eval("document.getElementById('identify').click()")
        .unwrap();
    wait(
        page,
        "modalrt.action && modalrt.action.op === 'identify' && modalrt.action.state !== 'running' && modalrt.action.state",
        180,
    );
    assert_eq!(
        json(page, "modalrt.action.state"),
        "done",
        "{}",
        json(page, "modalrt.action")
    );
    page.eval("document.getElementById('apply-targets').value = '3'; document.getElementById('apply').click()").unwrap();
    wait(
        page,
        "modalrt.action && modalrt.action.op === 'apply' && modalrt.action.state !== 'running' && modalrt.action.state",
        180,
    );
    let applied = json(page, "modalrt.action");
    assert_eq!(applied["state"], "done", "{applied}");
    let version = applied["result"]["version"].as_u64().unwrap();
    assert!(version > v0);
    wait(page, &format!("modalrt.params.active === {version}"), 20);
    assert_eq!(loop_version(rig), version);

    version
}

/// The page's predicted-vs-measured table is `designer status --json`'s.
fn designer_table_matches(page: &mut Page, rig: &str, version: u64) {
    // the page's table is the designer's
    let st = Command::new(bin("modalrt"))
        .args(["designer", "status", "--json", "--rig", rig])
        .output()
        .unwrap();
    let st: Value = serde_json::from_slice(&st.stdout).unwrap();
    wait(
        page,
        &format!(
            "modalrt.designer && modalrt.designer.status && modalrt.designer.status.published.some(p => p.version === {version} && p.measured_db.length > 0)"
        ),
        20,
    );
    let cells = json(
        page,
        "[...document.querySelectorAll('#published tbody tr')].map(tr => [...tr.cells].map(c => c.textContent))",
    );
    let dbs = |v: &Value| -> String {
        let x: Vec<String> = v
            .as_array()
            .unwrap()
            .iter()
            .map(|x| format!("{:+.1}", x.as_f64().unwrap()))
            .collect();
        if x.is_empty() {
            "–".into()
        } else {
            x.join(", ")
        }
    };
    let want: Vec<Value> = st["published"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            serde_json::json!([
                p["version"].to_string(),
                dbs(&p["predicted_db"]),
                dbs(&p["measured_db"]),
                if p["bad"] == true { "rolled back" } else { "" }
            ])
        })
        .collect();
    assert_eq!(
        cells,
        Value::Array(want),
        "the page's table vs designer status --json"
    );
}

/// The live FRF: mode 3 down ≥ 15 dB, modes 1, 2, 4 within 1 dB of the open-loop reference.
fn live_peaks(page: &mut Page, version: u64) {
    // the live FRF: mode 3 down ≥ 15 dB, the others within 1 dB of the open-loop reference
    wait(
        page,
        &format!(
            "modalrt.spectra.current && modalrt.spectra.current.version === {version} && modalrt.spectra.current.segments >= 5 && modalrt.peaks.length >= 4"
        ),
        90,
    );
    let peaks = json(page, "modalrt.peaks");
    println!("live peaks: {peaks}");
    for p in peaks.as_array().unwrap() {
        let (m, d) = (
            p["mode"].as_u64().unwrap(),
            p["change_db"].as_f64().unwrap(),
        );
        match m {
            3 => assert!(d <= -15.0, "mode 3 changed {d} dB"),
            1 | 2 | 4 => assert!(d.abs() <= 1.0, "mode {m} moved {d} dB"),
            _ => {}
        }
    }
}

#[test]
fn the_console_shows_the_rig_and_changes_it_only_with_its_token() {
    let Some(_) = common::cdp::chromium() else {
        return common::skip("console", "no chromium (apt-get install chromium)");
    };
    let r = common::TestRig::new("con", "page", DESIGNER);
    let log_dir = r.path().join("log");
    let up = Reap(
        Command::new(bin("modalrt"))
            .arg("up")
            .arg(&r.config)
            .arg("--log-dir")
            .arg(&log_dir)
            .args(["--latency-dir"])
            .arg(r.path().join("run"))
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    wait_for(30.0, || rig_pid(&r.name, "modalrt-designer")).expect("the designer starts");
    let t0 = std::time::Instant::now();
    let at = |what: &str| println!("{:6.1} s  {what}", t0.elapsed().as_secs_f64());
    // the sim's stack is a multisine of period 32768: rectangular segments of one period are
    // exact (a Hann window leaks the lightly damped mode 1 by 1–3 dB)
    let (con, url) = console(&r.name, &["--window", "rectangular"]);
    let (_ro, ro_url) = console(&r.name, &["--read-only"]);
    let browser = Browser::launch(&r.path().join("chromium")).unwrap();
    let mut page = browser.open(&url).unwrap();
    page.set_viewport(1400, 2200).unwrap();

    // every panel receives data; the spectra once a segment is full
    wait(
        &mut page,
        "(m => ['hello','strip','spectra','processes','params','log','designer'].every(k => m.received[k] > 0))(modalrt)",
        30,
    );
    wait(
        &mut page,
        "modalrt.spectra && modalrt.spectra.current && modalrt.points.length > 1000",
        30,
    );
    at("every panel has data");
    assert!(
        page.errors().is_empty(),
        "console errors: {:?}",
        page.errors()
    );
    let ch = json(&mut page, "modalrt.channels");
    let names: Vec<&str> = ch
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|x| x.as_str())
        .collect();
    assert_eq!(
        names[..6],
        ["sensor1", "sensor2", "sensor3", "sensor4", "acc", "stack"]
    );
    for c in ["act1", "act4", "y1", "u1"] {
        assert!(ch.as_array().unwrap().iter().any(|x| x == c), "{c} in {ch}");
    }

    let (gap, held) = held_console_gap(&mut page, &con);
    // 20 s in view: the gap shaded, the line broken there
    page.eval("modalrt.span = 20").unwrap();
    std::thread::sleep(Duration::from_millis(300));
    screenshots(&mut page, "1-running");
    page.eval("modalrt.span = 2").unwrap();
    at("the gap checked");
    let v0 = loop_version(&r.name);
    refusals(&browser, &url, &ro_url, &r);
    at("refusals checked");
    let version = identify_and_apply(&mut page, &r.name, v0);
    at("applied");
    designer_table_matches(&mut page, &r.name, version);
    live_peaks(&mut page, version);
    screenshots(&mut page, "2-damped");
    assert!(
        page.errors().is_empty(),
        "console errors: {:?}",
        page.errors()
    );

    drop(con);
    let (status, err) = common::stop_with_stderr(up);
    assert!(status.success(), "{err}");
    let log = LogReader::open(&log_dir).unwrap();
    assert_eq!(
        log.verify().unaccounted_samples,
        0,
        "the rig's own log accounts for every sample"
    );
    let n = check_points(&held, &log, gap);
    assert!(n > 1000, "{n} points compared with the log");
    // the replay of this real-time run (the designer's excitation, its switch, the console's
    // SIGSTOP): every command the loop sent recomputed bit for bit
    let files = modalrt::log::LogFiles::open(&log_dir).unwrap();
    let mode = modalrt::log::replay::Mode::Audit;
    let rep = modalrt::log::replay::replay(&files, mode, (0, u64::MAX), &mut |_| {}).unwrap();
    assert!(rep.all_equal() && rep.replayed > 100_000, "{rep:?}");
    assert_eq!(rep.unreplayable, 0, "{:?}", rep.unreplayable_spans);
    assert!(
        rep.versions.iter().any(|v| v.0 == version),
        "{:?}",
        rep.versions
    );
    println!("screenshots in {}", shots_dir().display());
}

/// `GET /api/state` of a console (waiting up to 30 s: a console full of idle connections
/// takes the next one when the first of them is closed).
fn state(url: &str) -> Value {
    let host = url.trim_start_matches("http://").split('/').next().unwrap();
    let mut s = std::net::TcpStream::connect(host).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    write!(
        s,
        "GET /api/state HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut out = String::new();
    let _ = s.read_to_string(&mut out);
    out.split_once("\r\n\r\n")
        .and_then(|(_, b)| serde_json::from_str(b).ok())
        .unwrap_or(Value::Null)
}

/// With `--remote` the console reads a rig it cannot reach through shared memory (its own
/// mount namespace: another /dev/shm) through the rig's bridge: io's status, its samples (the
/// newest seq moving on) and the spectra of its stack and accelerometer.
#[test]
fn a_console_through_the_bridge_reads_a_rig_it_cannot_see() {
    // SAFETY: geteuid has no preconditions
    if unsafe { libc::geteuid() } != 0 {
        return common::skip("console remote", "a mount namespace needs root");
    }
    let port = common::free_port();
    // no designer: this test is about the reading side
    let body = format!(
        "[io]\ndisturbance = {{ kind = \"multisine\", rms = 0.2, f_min = 1.0, f_max = 1000.0, period_s = 3.2768 }}\n[bridge]\nlisten = [\"tcp/127.0.0.1:{port}\"]\n"
    );
    let r = common::TestRig::new("conr", "remote", &body);
    let script = "mount -t tmpfs -o size=512m mrtshm /dev/shm && mkdir -p /tmp/iceoryx2 && mount -t tmpfs mrtiox /tmp/iceoryx2 && exec \"$@\"";
    let up = Reap(
        Command::new("unshare")
            .args(["-m", "sh", "-c", script, "sh"])
            .arg(bin("modalrt"))
            .arg("up")
            .arg(&r.config)
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    wait_for(30.0, || rig_pid(&r.name, "modalrt-bridge")).expect("the bridge starts");
    let ep = format!("tcp/127.0.0.1:{port}");
    let (_con, url) = console(
        &r.name,
        &["--remote", &ep, "--read-only", "--settle-s", "0"],
    );
    let first = wait_for(20.0, || {
        let s = state(&url);
        let io = s["processes"]["status"]
            .as_array()?
            .iter()
            .any(|p| p["source"] == "io");
        s["processes"]["console"]["newest"].as_u64().filter(|_| io)
    })
    .expect("io's status and samples through the bridge");
    let later = wait_for(30.0, || {
        let s = state(&url);
        let n = s["processes"]["console"]["newest"].as_u64()?;
        (n > first + 20_000 && s["spectra"]["current"]["segments"].as_u64()? >= 1).then_some(s)
    })
    .expect("samples moving on and a spectrum");
    // the stack drives acc: coherent across the multisine's band
    let coh = later["spectra"]["current"]["coherence"].as_array().unwrap();
    let freqs = later["spectra"]["current"]["freqs"].as_array().unwrap();
    let band: Vec<f64> = freqs
        .iter()
        .zip(coh)
        .filter(|(f, _)| (20.0..900.0).contains(&f.as_f64().unwrap()))
        .map(|(_, c)| c.as_f64().unwrap())
        .collect();
    let mean = band.iter().sum::<f64>() / band.len() as f64;
    assert!(mean > 0.9, "stack → acc coherence {mean} in 20 … 900 Hz");
    let (status, err) = common::stop_with_stderr(up);
    assert!(status.success(), "{err}");
}

/// A WebSocket handshake by hand on `s` (not read).
fn ws_handshake(s: &mut std::net::TcpStream, host: &str) {
    write!(
        s,
        "GET /ws HTTP/1.1\r\nHost: {host}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n"
    )
    .unwrap();
}

/// What a hostile local client does to the console (no rig needed: the console of a rig that
/// is not running serves an empty page): page slots are given back whatever the handshake's
/// fate, half-open requests are closed after the idle time and never starve a normal one,
/// a version out of range and a non-action are refused, the assets check Host too, and a
/// request cannot forge a line on stderr.
#[test]
fn a_hostile_client_cannot_starve_or_fool_the_console() {
    let rig = format!("conh{}", std::process::id());
    let (_con, url) = console(&rig, &[]);
    let host = url
        .trim_start_matches("http://")
        .split('/')
        .next()
        .unwrap()
        .to_string();
    let token = url.split("token=").nth(1).unwrap().to_string();
    // 20 handshakes reset before their answer: the 16 page slots all come back
    for _ in 0..20 {
        let mut s = std::net::TcpStream::connect(&host).unwrap();
        ws_handshake(&mut s, &host);
        // SO_LINGER 0: the close is a reset
        let l = libc::linger {
            l_onoff: 1,
            l_linger: 0,
        };
        use std::os::fd::AsRawFd;
        // SAFETY: setsockopt on our own socket with a linger struct of its size
        let r = unsafe {
            libc::setsockopt(
                s.as_raw_fd(),
                libc::SOL_SOCKET,
                libc::SO_LINGER,
                (&l as *const libc::linger).cast(),
                std::mem::size_of::<libc::linger>() as libc::socklen_t,
            )
        };
        assert_eq!(r, 0);
    }
    // the server gives each slot back when it sees its connection reset (on a loaded machine
    // that takes a while: wait for it, at most 30 s)
    let page = wait_for(30.0, || {
        let mut s = std::net::TcpStream::connect(&host).ok()?;
        s.set_read_timeout(Some(Duration::from_secs(10))).ok()?;
        ws_handshake(&mut s, &host);
        let mut head = [0u8; 12];
        s.read_exact(&mut head).ok()?;
        if &head != b"HTTP/1.1 101" {
            std::thread::sleep(Duration::from_millis(200));
            return None;
        }
        Some(s)
    });
    assert!(page.is_some(), "no page after 20 reset handshakes");
    drop(page);
    // 80 requests that never finish their headers: closed after the idle time (15 s), and a
    // normal request is served then at the latest (64 connections at most)
    let half: Vec<_> = (0..80)
        .map(|_| {
            let mut s = std::net::TcpStream::connect(&host).unwrap();
            write!(s, "GET / HTTP/1.1\r\nHost: {host}\r\nX-a: ").unwrap();
            s
        })
        .collect();
    let t = std::time::Instant::now();
    assert!(
        state(&url).is_object(),
        "the console serves after half-open requests"
    );
    println!(
        "a request beside 80 half-open ones: {:.1} s",
        t.elapsed().as_secs_f64()
    );
    for mut s in half {
        s.set_read_timeout(Some(Duration::from_secs(40))).unwrap();
        let mut b = [0u8; 64];
        // closed by the console (EOF or reset), never left open
        assert!(!matches!(s.read(&mut b), Err(e) if e.kind() == std::io::ErrorKind::WouldBlock));
    }
    let r = common::TestRig::new("conh", "set", "");
    let set = std::fs::read_to_string(common::mode3_params(r.path())).unwrap();
    let body = serde_json::json!({"text": set, "version": 9_007_199_254_740_993u64}).to_string();
    let (code, said) = post(&url, "/api/publish", &[("X-Modalrt-Token", &token)], &body);
    assert_eq!(code, 400, "{said}");
    assert!(said.contains("2^53"), "{said}");
    // a request cannot write a line of its own on stderr: the op is quoted and escaped
    let (code, _) = post(&url, "/api/foo%0Aconsole:%20publish%20done", &[], "{}");
    assert_eq!(code, 400);
    let (code, said) = post(&url, "/api/status", &[], "{}");
    assert_eq!(code, 404, "{said}");
    let mut s = std::net::TcpStream::connect(&host).unwrap();
    write!(
        s,
        "GET /app.js HTTP/1.1\r\nHost: evil.example\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut out = String::new();
    let _ = s.read_to_string(&mut out);
    assert!(out.starts_with("HTTP/1.1 403"), "{out}");
}
