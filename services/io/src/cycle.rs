//! The io cycle (RT thread) and its status thread.

use crate::Args;
use crate::backend::{Backend, SimBackend};
use crate::record::Recorder;
use iceoryx2::port::update_connections::UpdateConnections;
use modalrt::frf::excite::SignalStream;
use modalrt::ipc::payload::StageStats;
use modalrt::ipc::{Command, Endpoints, MAX_CHANNELS, Sample, Status, cleanup_dead_nodes};
use modalrt::rig::{MissPolicy, RigConfig};
use modalrt::rt::clock::{poll_until, wait_until};
use modalrt::rt::latency::{self, Collector, CycleTimes};
use modalrt::rt::{now_ns, setup, signals};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// Stage names of io, in probe order.
pub const STAGES: [&str; 4] = ["tick_jitter", "e2e", "cmd_transport", "io_compute"];

/// Counters the RT thread shares with the status thread.
#[derive(Default)]
struct Live {
    cycles: AtomicU64,
    misses: AtomicU64,
    last_seq: AtomicU64,
    flags: AtomicU64,
    applied_version: AtomicU64,
    late: AtomicU64,
    done: AtomicBool,
}

fn ms(x: u64) -> u64 {
    x * 1_000_000
}

/// Runs io until the stop flag, the sample budget, or an error.
pub fn run(cfg: &RigConfig, args: &Args) -> Result<(), String> {
    let stop = signals::termination_flag();
    let beam = cfg.beam_config().map_err(|e| e.to_string())?;
    let mut backend = SimBackend::new(&beam)?;
    let (na, ns) = (backend.n_actuators(), backend.n_sensors());
    if na > MAX_CHANNELS || ns > MAX_CHANNELS {
        return Err(format!(
            "the rig has {na} actuators / {ns} sensors; payloads carry at most {MAX_CHANNELS}"
        ));
    }
    let _ = cleanup_dead_nodes();
    let ep = Endpoints::new(&cfg.rig, "modalrt-io").map_err(|e| e.to_string())?;
    let samples = ep.samples().map_err(|e| e.to_string())?;
    let commands = ep.commands().map_err(|e| e.to_string())?;
    let publisher = Endpoints::publisher(&samples).map_err(|e| e.to_string())?;
    let cmd_sub = Endpoints::subscriber(&commands, 64).map_err(|e| e.to_string())?;

    let rate = cfg.rate_hz;
    let period = (1e9 / rate).round() as u64;
    let budget = args.seconds.map(|s| (s * rate).round() as u64);
    let mut recorder = args
        .record
        .as_ref()
        .map(|_| Recorder::new(budget.unwrap_or(600 * rate as u64) as usize));
    let mut dist = SignalStream::new(cfg.io.disturbance, rate);

    let live = Arc::new(Live::default());
    let (mut probe, mut collector) = latency::channel("io", &STAGES, 1 << 16);
    collector.deadlines[1] = period;
    let status_thread = {
        let live = Arc::clone(&live);
        let rig = cfg.rig.clone();
        let hz = cfg.status_hz;
        let lockstep = args.lockstep;
        let dir = args.latency_dir.clone();
        std::thread::Builder::new()
            .name("io-status".into())
            .spawn(move || status_loop(&rig, hz, lockstep, &live, &mut collector, dir.as_deref()))
            .map_err(|e| e.to_string())?
    };

    for w in setup::apply(&cfg.io.rt) {
        eprintln!("modalrt-io: warning: {w}");
    }

    let mut u = [0.0f64; MAX_CHANNELS];
    let mut u_hold = [0.0f64; MAX_CHANNELS];
    let mut y = [0.0f64; MAX_CHANNELS];
    let mut consecutive = 0u32;
    let mut watchdog = false;
    let mut ramp = 1.0f64;
    let ramp_step = 1.0 / cfg.io.watchdog_ramp_samples.max(1) as f64;
    let mut applied_version = 0u64;
    let mut got_first_command = false;
    let mut prev = Sample::zeroed();
    // the command answering the previous sample, with its io arrival time
    let mut answer: Option<(Command, u64)> = None;
    let t0 = now_ns() + ms(2);
    let mut k: u64 = 0;
    let mut result = Ok(());

    while !stop.load(Ordering::Relaxed) && budget.is_none_or(|b| k < b) {
        let expect = k.wrapping_sub(1);
        let poll = |answer: &mut Option<(Command, u64)>| {
            while let Ok(Some(c)) = cmd_sub.receive() {
                if k > 0 && c.seq == expect && answer.is_none() {
                    *answer = Some((*c, now_ns()));
                } else {
                    live.late.fetch_add(1, Ordering::Relaxed);
                }
            }
        };
        let deadline = t0 + k * period;
        let t_tick = if args.lockstep {
            if k > 0 {
                let mut last_update = now_ns();
                let timeout = if got_first_command {
                    ms(cfg.io.lockstep_timeout_ms)
                } else {
                    u64::MAX
                };
                poll_until(
                    || {
                        poll(&mut answer);
                        if now_ns() - last_update > ms(5) {
                            // a late subscriber gets the history sample
                            let _ = publisher.update_connections();
                            last_update = now_ns();
                        }
                        answer.is_some() || stop.load(Ordering::Relaxed)
                    },
                    timeout,
                    2000,
                    50,
                );
                if stop.load(Ordering::Relaxed) {
                    break;
                }
            }
            now_ns()
        } else {
            wait_until(deadline, cfg.io.wait, || poll(&mut answer))
        };

        // the output for this tick
        let mut flags = if args.lockstep { Sample::LOCKSTEP } else { 0 };
        let mut e2e = 0;
        let mut transport = 0;
        match answer.take() {
            Some((c, t_rx)) => {
                got_first_command = true;
                consecutive = 0;
                if watchdog {
                    eprintln!("modalrt-io: commands resumed at sample {k}; watchdog released");
                }
                watchdog = false;
                ramp = 1.0;
                u = [0.0; MAX_CHANNELS];
                u[..na].copy_from_slice(&c.actuators[..na]);
                u_hold = u;
                applied_version = c.param_version;
                e2e = t_rx.saturating_sub(prev.t_sample_ns);
                transport = t_rx.saturating_sub(c.t_tx_ns);
            }
            None if got_first_command => {
                flags |= Sample::MISS;
                live.misses.fetch_add(1, Ordering::Relaxed);
                consecutive = consecutive.saturating_add(1);
                if matches!(cfg.io.miss_policy, MissPolicy::Zero) {
                    u_hold = [0.0; MAX_CHANNELS];
                }
                if consecutive >= cfg.io.watchdog_misses && !watchdog {
                    watchdog = true;
                    eprintln!(
                        "modalrt-io: watchdog: {consecutive} consecutive misses at sample {k}; ramping actuators to zero"
                    );
                }
                if watchdog {
                    ramp = (ramp - ramp_step).max(0.0);
                }
                for a in 0..na {
                    u[a] = u_hold[a] * if watchdog { ramp } else { 1.0 };
                }
            }
            None => {}
        }
        if watchdog {
            flags |= Sample::WATCHDOG;
        }
        let stack = dist.sample();
        let t_c0 = now_ns();
        let acc = backend.exchange(&u[..na], stack, &mut y[..ns]);
        let t_pub = now_ns();
        let sample = Sample {
            n_sensors: ns as u32,
            n_actuators: na as u32,
            flags,
            seq: k,
            t_sample_ns: t_tick,
            t_pub_ns: t_pub,
            sensors: y,
            acc,
            stack,
            actuators: u,
            applied_param_version: applied_version,
            ..Sample::zeroed()
        };
        match publisher.loan_uninit() {
            Ok(s) => {
                if let Err(e) = s.write_payload(sample).send() {
                    result = Err(format!("publishing sample {k}: {e:?}"));
                    break;
                }
            }
            Err(e) => {
                result = Err(format!("loaning sample {k}: {e:?}"));
                break;
            }
        }
        backend.settle();
        if let Some(r) = recorder.as_mut() {
            r.push(&sample);
        }
        let jitter = if args.lockstep {
            0
        } else {
            t_tick.saturating_sub(deadline).max(1)
        };
        probe.push(CycleTimes {
            values: [jitter, e2e, transport, (t_pub - t_c0).max(1)],
        });
        prev = sample;
        live.cycles.store(k + 1, Ordering::Relaxed);
        live.last_seq.store(k, Ordering::Relaxed);
        live.flags.store(
            if watchdog { Status::WATCHDOG as u64 } else { 0 },
            Ordering::Relaxed,
        );
        live.applied_version
            .store(applied_version, Ordering::Relaxed);
        k += 1;
    }
    live.done.store(true, Ordering::Relaxed);
    let _ = status_thread.join();
    if let (Some(r), Some(path)) = (&recorder, &args.record) {
        r.write(path, na, ns)
            .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
        if r.overflow > 0 {
            eprintln!(
                "modalrt-io: warning: --record kept the first samples only; {} not recorded",
                r.overflow
            );
        }
    }
    eprintln!(
        "modalrt-io: {} samples, {} misses, {} late commands, {} latency records dropped",
        k,
        live.misses.load(Ordering::Relaxed),
        live.late.load(Ordering::Relaxed),
        probe.dropped
    );
    result
}

fn status_loop(
    rig: &str,
    hz: f64,
    lockstep: bool,
    live: &Live,
    collector: &mut Collector,
    dir: Option<&std::path::Path>,
) {
    let publisher = Endpoints::new(rig, "modalrt-io-status").and_then(|ep| {
        ep.status()
            .and_then(|f| Endpoints::publisher(&f))
            .map(|p| (ep, p))
    });
    let period = std::time::Duration::from_secs_f64(1.0 / hz);
    let mut seq = 0u64;
    loop {
        let done = live.done.load(Ordering::Relaxed);
        std::thread::sleep(if done {
            std::time::Duration::ZERO
        } else {
            period
        });
        collector.drain();
        collector.set.cycles = live.cycles.load(Ordering::Relaxed);
        collector.set.misses = live.misses.load(Ordering::Relaxed);
        if let Ok((_, p)) = &publisher {
            let mut st = Status::new(Status::IO);
            st.seq = seq;
            st.t_ns = now_ns();
            st.cycles = collector.set.cycles;
            st.misses = collector.set.misses;
            st.last_seq = live.last_seq.load(Ordering::Relaxed);
            st.active_version = live.applied_version.load(Ordering::Relaxed);
            st.flags = live.flags.load(Ordering::Relaxed) as u32
                | if lockstep { Status::LOCKSTEP } else { 0 };
            st.set_stage_names(&STAGES);
            for (i, s) in collector.set.stages.iter().enumerate().take(4) {
                st.stages[i] = StageStats::from(&s.summary());
            }
            if st.flags & Status::WATCHDOG != 0 {
                st.set_message("watchdog: commands missing, actuators ramped to zero");
            }
            let _ = p.send_copy(st);
            seq += 1;
        }
        if done {
            break;
        }
    }
    if let Some(d) = dir
        && let Err(e) = collector.set.write(d)
    {
        eprintln!(
            "modalrt-io: cannot write latency files to {}: {e}",
            d.display()
        );
    }
}
