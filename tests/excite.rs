//! Identification through the running loop, the loop's side (lockstep): an excitation request
//! on `…/excite` is checked (a bad one refused with its reason), runs on the actuators after
//! the controllers with uncorrelated signals of the asked RMS while the lease is renewed, and
//! stops by itself once the requester falls silent. No timing is asserted.

mod common;

use common::{Reap, bin, rig_pid, wait_for};
use modalrt::frf::timedata;
use modalrt::ipc::{Endpoints, Excite};
use std::process::{Command, Stdio};
use std::time::Duration;

const LEASE: u64 = 10_000;

fn request(id: u64, rms: f64) -> Excite {
    let mut m = Excite::new(Excite::RANDOM, id);
    m.n_actuators = 4;
    m.lease_samples = LEASE;
    m.amplitude_v[..4].copy_from_slice(&[rms; 4]);
    (m.f_min_hz, m.f_max_hz, m.seed) = (5.0, 500.0, 11);
    m
}

#[test]
fn an_excitation_runs_while_its_lease_is_renewed_and_stops_by_itself() {
    let dir = tempfile::tempdir().unwrap();
    let beam = common::decay::noise_free_beam_toml();
    std::fs::write(dir.path().join("beam.toml"), beam).unwrap();
    let rig = format!("x{}-lease", std::process::id());
    let cfg = dir.path().join("rig.toml");
    std::fs::write(
        &cfg,
        format!(
            "rig = \"{rig}\"\nbeam = \"beam.toml\"\nrate_hz = 10000.0\n[io]\nlockstep_timeout_ms = 2000\n[loop]\nenable_ramp_ms = 0.0\n"
        ),
    )
    .unwrap();
    let rec = dir.path().join("io.csv");
    // open-ended: stopped with SIGTERM once the lease has lapsed (and on any failure, by Reap)
    let mut up = Reap(
        Command::new(bin("modalrt"))
            .arg("up")
            .arg(&cfg)
            .args(["--lockstep", "--record"])
            .arg(&rec)
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let child = &mut up.0;
    // the rig's account, line by line, as it runs
    let (tx, lines) = std::sync::mpsc::channel::<String>();
    let stderr = child.stderr.take().unwrap();
    let reader = std::thread::spawn(move || {
        use std::io::BufRead;
        for l in std::io::BufReader::new(stderr)
            .lines()
            .map_while(Result::ok)
        {
            let _ = tx.send(l);
        }
    });
    let err = std::cell::RefCell::new(String::new());
    let mut until = |what: &str, secs: f64| {
        let end = std::time::Instant::now() + Duration::from_secs_f64(secs);
        while std::time::Instant::now() < end {
            if let Ok(l) = lines.recv_timeout(Duration::from_millis(20)) {
                *err.borrow_mut() += &format!("{l}\n");
                if l.contains(what) {
                    return true;
                }
            }
        }
        false
    };
    assert!(until("io pid", 60.0), "the rig starts");
    wait_for(30.0, || rig_pid(&rig, "modalrt-loop")).expect("the loop runs");
    let ep = Endpoints::new(&rig, "test-designer").unwrap();
    let publisher = ep.excite().and_then(|f| Endpoints::publisher(&f)).unwrap();
    // sent every 50 ms until the loop says `what`: a new publisher reaches the manager's
    // subscriber only after a moment
    let send_until = |m: Excite, what: &str, until: &mut dyn FnMut(&str, f64) -> bool| {
        (0..600).any(|_| {
            publisher.send_copy(m).unwrap();
            until(what, 0.05)
        })
    };
    // refused: 50 V is beyond the rig's actuator limit
    assert!(
        send_until(request(5, 50.0), "excitation request 5", &mut until),
        "refused with its reason: {}",
        err.borrow()
    );
    // accepted and renewed for 0.3 s after it started, then the designer falls silent
    assert!(
        send_until(request(7, 0.1), "excitation 7 on actuators", &mut until),
        "started: {}",
        err.borrow()
    );
    for _ in 0..15 {
        publisher.send_copy(request(7, 0.1)).unwrap();
        std::thread::sleep(Duration::from_millis(20));
    }
    drop(publisher);
    assert!(until("excitation 7: lease lapsed", 60.0), "stops by itself");
    std::thread::sleep(Duration::from_millis(300)); // some quiet samples after it
    // SAFETY: kill(2) on our own child
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let status = wait_for(60.0, || child.try_wait().ok().flatten());
    let _ = reader.join();
    let mut err = err.into_inner();
    while let Ok(l) = lines.try_recv() {
        err += &l;
        err.push('\n');
    }
    assert!(status.is_some_and(|s| s.success()), "{err}");
    assert!(
        err.contains("amplitudes must be finite, 0 … 10 V; refused"),
        "{err}"
    );
    let td = timedata::read(&rec).unwrap();
    let acts: Vec<&[f64]> = (1..=4)
        .map(|a| td.column(&format!("act{a}")).unwrap())
        .collect();
    // open loop: the actuators carry the excitation alone
    let on: Vec<usize> = (0..td.len()).filter(|&k| acts[0][k] != 0.0).collect();
    let (first, last) = (*on.first().expect("excited"), *on.last().unwrap());
    assert_eq!(on.len(), last - first + 1, "one contiguous excitation");
    assert!(
        on.len() as u64 >= LEASE,
        "at least one lease long: {}",
        on.len()
    );
    assert!(last + 1 < td.len(), "and it stopped before the run ended");
    for (a, x) in acts.iter().enumerate() {
        assert!(
            x[last + 1..].iter().all(|v| *v == 0.0),
            "actuator {} quiet after the lease",
            a + 1
        );
        let rms = (x[first..=last].iter().map(|v| v * v).sum::<f64>() / on.len() as f64).sqrt();
        assert!(
            (rms / 0.1 - 1.0).abs() < 0.1,
            "actuator {}: rms {rms}",
            a + 1
        );
    }
    let corr = |a: &[f64], b: &[f64]| {
        let (a, b) = (&a[first..=last], &b[first..=last]);
        let ab: f64 = a.iter().zip(b).map(|(x, y)| x * y).sum();
        let aa: f64 = a.iter().map(|x| x * x).sum();
        let bb: f64 = b.iter().map(|x| x * x).sum();
        ab / (aa * bb).sqrt()
    };
    for (i, j) in [(0, 1), (0, 3), (1, 2)] {
        let c = corr(acts[i], acts[j]);
        assert!(
            c.abs() < 0.1,
            "actuators {} and {}: correlation {c}",
            i + 1,
            j + 1
        );
    }
}
