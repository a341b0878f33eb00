//! The loop's cycle thread.

use crate::Args;
use crate::manager::{Live, Manager, STAGES};
use modalrt::control::params::ParamSet;
use modalrt::control::{Kernel, Prepared};
use modalrt::frf::excite::SignalStream;
use modalrt::ipc::{Command, Endpoints, MAX_CHANNELS, MAX_MODAL, cleanup_dead_nodes};
use modalrt::rig::RigConfig;
use modalrt::rt::latency::{self, CycleTimes};
use modalrt::rt::{now_ns, setup, signals};
use std::sync::Arc;
use std::sync::atomic::Ordering;

/// Runs the loop until SIGINT/SIGTERM.
pub fn run(cfg: &RigConfig, args: &Args, initial: Option<ParamSet>) -> Result<(), String> {
    let stop = signals::termination_flag();
    let beam = cfg.beam_config().map_err(|e| e.to_string())?;
    let (na, ns) = (beam.patches.len(), beam.patches.len());
    if na > MAX_CHANNELS {
        return Err(format!(
            "{na} actuators; the kernel handles at most {MAX_CHANNELS}"
        ));
    }
    let start = match &initial {
        Some(p) => Prepared::from_params(p, na, ns, cfg.rate_hz, &cfg.control.limits, None, 0)
            .map_err(|e| format!("--params: {e}"))?,
        None => Prepared::open_loop(na, ns, cfg.control.limits.max_actuator_limit_v),
    };
    let _ = cleanup_dead_nodes();
    let ep = Endpoints::new(&cfg.rig, "modalrt-loop").map_err(|e| e.to_string())?;
    let samples = ep.samples().map_err(|e| e.to_string())?;
    let commands = ep.commands().map_err(|e| e.to_string())?;
    let sub = Endpoints::subscriber(&samples, 64).map_err(|e| e.to_string())?;
    let publisher = Endpoints::publisher(&commands).map_err(|e| e.to_string())?;

    let live = Arc::new(Live::default());
    live.active_version.store(start.version, Ordering::Relaxed);
    let (to_cycle, mut from_manager) = rtrb::RingBuffer::<Prepared>::new(4);
    let (mut activated_tx, activated) = rtrb::RingBuffer::<(u64, u64)>::new(16);
    let (mut probe, collector) = latency::channel("loop", &STAGES, 1 << 16);
    let manager = Manager {
        cfg: cfg.clone(),
        to_cycle,
        activated,
        collector,
        live: Arc::clone(&live),
        accepted: start.version,
        latency_dir: args.latency_dir.clone(),
        n_actuators: na,
        n_sensors: ns,
        lockstep: args.lockstep,
    };
    let manager = std::thread::Builder::new()
        .name("loop-manager".into())
        .spawn(move || manager.run())
        .map_err(|e| e.to_string())?;

    for w in setup::apply(&cfg.control.rt) {
        eprintln!("modalrt-loop: warning: {w}");
    }
    let ramp = (cfg.control.enable_ramp_ms * 1e-3 * cfg.rate_hz).round() as u32;
    let mut kernel = Kernel::new(start, ramp);
    kernel.set_enabled(true);
    let mut excitation = match cfg.control.excitation {
        Some(e) if e.actuator >= 1 && e.actuator <= na => {
            kernel.set_excitation_actuator(Some(e.actuator - 1));
            Some(SignalStream::new(e.signal, cfg.rate_hz))
        }
        Some(e) => {
            return Err(format!(
                "loop.excitation.actuator {} does not exist (1…{na})",
                e.actuator
            ));
        }
        None => None,
    };
    let mut pending: Option<Prepared> = None;
    let mut y = [0.0f64; MAX_CHANNELS];
    let mut u = [0.0f64; MAX_CHANNELS];
    let mut my = [0.0f64; MAX_MODAL];
    let mut mu = [0.0f64; MAX_MODAL];
    let mut last_seq: Option<u64> = None;
    let mut cycles = 0u64;
    let mut idle: u32 = 0;
    let mut result = Ok(());
    while !stop.load(Ordering::Relaxed) {
        // busy-poll; keep only the newest sample (older ones are gaps, counted)
        let mut newest = None;
        loop {
            match sub.receive() {
                Ok(Some(s)) => {
                    // an older queued sample is skipped; the seq check below counts it
                    newest = Some((*s, now_ns()));
                }
                Ok(None) => break,
                Err(e) => {
                    result = Err(format!("receiving samples: {e:?}"));
                    break;
                }
            }
        }
        if result.is_err() {
            break;
        }
        let Some((s, t_rx)) = newest else {
            idle = idle.saturating_add(1);
            if args.lockstep && idle > 20_000 {
                std::thread::yield_now();
            }
            if idle > 2_000_000 {
                std::thread::sleep(std::time::Duration::from_micros(100));
            }
            std::hint::spin_loop();
            continue;
        };
        idle = 0;
        if let Some(prev) = last_seq
            && s.seq > prev + 1
        {
            live.gaps.fetch_add(s.seq - prev - 1, Ordering::Relaxed);
        }
        last_seq = Some(s.seq);
        // cycle boundary: take a prepared set, swap when due
        if let Ok(p) = from_manager.pop() {
            pending = Some(p);
        }
        if let Some(p) = pending
            && (p.activate_at_seq == 0 || s.seq >= p.activate_at_seq)
        {
            kernel.swap(&p);
            pending = None;
            live.active_version.store(p.version, Ordering::Relaxed);
            let _ = activated_tx.push((p.version, s.seq));
        }
        y[..ns].copy_from_slice(&s.sensors[..ns]);
        let exc = excitation.as_mut().map_or(0.0, |e| e.sample());
        kernel.step(&y, exc, &mut u, &mut my, &mut mu);
        let active = kernel.active();
        let cmd = Command {
            n_actuators: na as u32,
            n_modal: active.n_channels as u32,
            seq: s.seq,
            t_rx_ns: t_rx,
            t_tx_ns: now_ns(),
            actuators: u,
            modal_y: my,
            modal_u: mu,
            param_version: active.version,
            ..Command::zeroed()
        };
        if let Err(e) = publisher.send_copy(cmd) {
            result = Err(format!("publishing command {}: {e:?}", s.seq));
            break;
        }
        probe.push(CycleTimes {
            values: [
                t_rx.saturating_sub(s.t_pub_ns).max(1),
                (cmd.t_tx_ns - t_rx).max(1),
                0,
                0,
            ],
        });
        cycles += 1;
        live.cycles.store(cycles, Ordering::Relaxed);
        live.last_seq.store(s.seq, Ordering::Relaxed);
    }
    live.done.store(true, Ordering::Relaxed);
    let _ = manager.join();
    eprintln!(
        "modalrt-loop: {cycles} cycles, {} gaps, {} latency records dropped",
        live.gaps.load(Ordering::Relaxed),
        probe.dropped
    );
    result
}
