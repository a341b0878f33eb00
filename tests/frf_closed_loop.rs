//! Identification through a running loop: with a PPF damping mode 3 and sensor noise fed back,
//! G = S_yr S_ur⁻¹ from the loop's excitation r recovers the plant's exact FRD, while the
//! open-loop H1 from the actuator signals is biased near the controlled mode.

use modalrt::control::{Biquad, ParamSet};
use modalrt::design::{DesignOptions, design};
use modalrt::frf::closed_loop::{self, ReferenceRun};
use modalrt::frf::estimate::{self, Signal, WelchOptions, Window};
use modalrt::frf::{Channel, Frd, frd::grid};
use modalrt::model::{BeamConfig, ModalModel, SimConfig, Simulator};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

const FS: f64 = 10_000.0;

struct Rig {
    model: ModalModel,
    sim: Simulator,
    params: ParamSet,
}

/// The thesis rig and a PPF on mode 3 designed from its exact FRD.
fn rig() -> Rig {
    let model = ModalModel::from_config(&BeamConfig::thesis_rig()).unwrap();
    let sim = Simulator::new(&model, &SimConfig::ideal(FS)).unwrap();
    let frd = Frd::from_simulator(&sim, &model, grid(1.0, 1000.0, 0.05)).unwrap();
    let opts = DesignOptions {
        modes_hz: Some(model.frequencies_hz()[..4].to_vec()),
        targets: vec![2],
        perf: Some((4, 4)),
        ..Default::default()
    };
    let params = design(&frd, &opts).unwrap().params;
    Rig { model, sim, params }
}

/// A record of the closed loop: the references, every actuator, every output (4 sensors, acc).
struct Record {
    r: Vec<Vec<f64>>,
    u: Vec<Vec<f64>>,
    y: Vec<Vec<f64>>,
}

/// Runs the loop as the runtime does (sample k measured, command applied from k + 1), with
/// `noise_v` rms added to every measured sensor (the controller sees it) and the references
/// `r[j]` added to actuator j after the controllers.
fn run(rig: &mut Rig, r: Vec<Vec<f64>>, noise_v: f64, seed: u64) -> Record {
    rig.sim.reset();
    let n = r[0].len();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let noise = Normal::new(0.0, noise_v).unwrap();
    let mut filters: Vec<Biquad> = rig.params.channels.iter().map(|c| c.biquad()).collect();
    let (mut u, mut y) = (vec![0.0; 5], vec![0.0; 5]);
    let mut rec = Record {
        r: Vec::new(),
        u: (0..4).map(|_| Vec::with_capacity(n)).collect(),
        y: (0..5).map(|_| Vec::with_capacity(n)).collect(),
    };
    let mut cmd = [0.0; 4];
    for k in 0..n {
        for a in 0..4 {
            u[a] = cmd[a] + r.get(a).map_or(0.0, |x| x[k]);
            rec.u[a].push(u[a]);
        }
        rig.sim.step(&u, &mut y);
        for v in y.iter_mut() {
            *v += noise.sample(&mut rng);
        }
        for (o, v) in rec.y.iter_mut().zip(&y) {
            o.push(*v);
        }
        cmd = [0.0; 4];
        for (c, bq) in rig.params.channels.iter().zip(filters.iter_mut()) {
            let ym: f64 = c.ty.iter().zip(&y[..4]).map(|(t, v)| t * v).sum();
            let um = bq.process(ym);
            for a in 0..4 {
                cmd[a] += c.tu[a] * um;
            }
        }
    }
    rec.r = r;
    rec
}

/// White noise repeating with period `p`: periodic excitation, so that whole periods of the
/// steady state are leakage-free under a rectangular window.
fn periodic_white(n: usize, p: usize, rms: f64, seed: u64) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let d = Normal::new(0.0, rms).unwrap();
    let one: Vec<f64> = (0..p).map(|_| d.sample(&mut rng)).collect();
    (0..n).map(|k| one[k % p]).collect()
}

fn channels(prefix: &str, n: usize) -> Vec<Channel> {
    (0..n)
        .map(|i| Channel {
            name: format!("{prefix}{}", i + 1),
            unit: "V".into(),
        })
        .collect()
}

fn signals<'a>(ch: &'a [Channel], data: &'a [Vec<f64>]) -> Vec<Signal<'a>> {
    ch.iter()
        .zip(data)
        .map(|(c, d)| Signal {
            channel: c,
            data: d,
        })
        .collect()
}

/// Samples per period (0.61 Hz resolution), periods dropped for the transient (mode 1 decays
/// with τ ≈ 1.5 s open loop), periods kept.
const P: usize = 16_384;
const SETTLE: usize = 14;

fn opts() -> WelchOptions {
    WelchOptions {
        nperseg: P,
        overlap: 0.0,
        window: Window::Rectangular,
        detrend: false,
    }
}

/// One run per actuator, each exciting its actuator with periodic white noise of `rms`, the
/// loop running with `noise_v` of sensor noise; `keep` steady-state periods of each.
fn runs(rig: &mut Rig, rms: f64, noise_v: f64, keep: usize) -> Vec<Record> {
    let n = (SETTLE + keep) * P;
    (0..4)
        .map(|j| {
            let mut r = vec![vec![0.0; n]; 4];
            r[j] = periodic_white(n, P, rms, 10 + j as u64);
            let mut rec = run(rig, r, noise_v, 100 + j as u64);
            for v in rec.r.iter_mut().chain(&mut rec.u).chain(&mut rec.y) {
                v.drain(..SETTLE * P);
            }
            rec
        })
        .collect()
}

/// The runs one after the other (whole periods each, so no segment straddles two runs).
fn concatenated(recs: &[Record]) -> Record {
    let cat = |f: &dyn Fn(&Record) -> &Vec<Vec<f64>>| -> Vec<Vec<f64>> {
        (0..f(&recs[0]).len())
            .map(|c| recs.iter().flat_map(|r| f(r)[c].iter().copied()).collect())
            .collect()
    };
    Record {
        r: cat(&|r| &r.r),
        u: cat(&|r| &r.u),
        y: cat(&|r| &r.y),
    }
}

/// ‖Ĝ − G‖ / ‖G‖ (Frobenius, the actuator columns) per bin of `est` against the exact FRD,
/// with the least coherence of the bin: (f, error, coherence).
fn errors(est: &Frd, rig: &Rig) -> Vec<(f64, f64, f64)> {
    (0..est.len())
        .map(|k| {
            let f = est.freqs_hz()[k];
            let g = rig.sim.frequency_response(f);
            let g = g.columns(0, 4);
            let err = (est.at(k) - g).norm() / g.norm();
            let coh = (0..5)
                .map(|i| est.coherence(k, i, 0).unwrap_or(0.0))
                .fold(1.0f64, f64::min);
            (f, err, coh)
        })
        .collect()
}

#[test]
fn the_plant_is_identified_unbiased_through_the_running_loop() {
    let mut rig = rig();
    let recs = runs(&mut rig, 1.0, 0.0002, 16);
    let (rc, uc, yc) = (channels("r", 1), channels("act", 4), channels("y", 5));
    let runs: Vec<ReferenceRun<'_>> = recs
        .iter()
        .enumerate()
        .map(|(j, rec)| ReferenceRun {
            reference: Signal {
                channel: &rc[0],
                data: &rec.r[j],
            },
            actuators: signals(&uc, &rec.u),
            outputs: signals(&yc, &rec.y),
        })
        .collect();
    let g = closed_loop::from_runs(FS, &runs, &opts(), (5.0, 600.0)).unwrap();
    assert_eq!((g.ny(), g.nu()), (5, 4));
    assert_eq!(g.inputs()[2].name, "act3");
    // every entry whose coherence is high, against the exact entry
    let mut errs = Vec::new();
    for k in 0..g.len() {
        let ex = rig.sim.frequency_response(g.freqs_hz()[k]);
        for i in 0..5 {
            for j in 0..4 {
                if g.coherence(k, i, j).unwrap() > 0.99 {
                    errs.push((g.get(k, i, j) - ex[(i, j)]).norm() / ex[(i, j)].norm());
                }
            }
        }
    }
    let total = g.len() * 20;
    errs.sort_by(f64::total_cmp);
    let within = errs.iter().filter(|e| **e < 0.05).count();
    let median = errs[errs.len() / 2];
    eprintln!(
        "closed-loop estimate: {} of {total} entries coherent; {within} within 5 %, median error {median:.2e}",
        errs.len()
    );
    assert!(
        errs.len() > total * 3 / 4,
        "{} of {total} coherent",
        errs.len()
    );
    assert!(
        within as f64 >= 0.98 * errs.len() as f64 && median < 0.005,
        "{within}, {median}"
    );
    // mode 3, which the loop damps, is identified like the rest
    let f3 = rig.model.frequencies_hz()[2];
    let at3 = errors(&g, &rig)
        .iter()
        .filter(|x| (x.0 - f3).abs() < 1.0)
        .map(|x| x.1)
        .fold(0.0, f64::max);
    assert!(at3 < 0.02, "around mode 3: {at3}");
}

#[test]
fn the_open_loop_estimate_is_biased_where_the_loop_acts_and_the_reference_one_is_not() {
    let mut rig = rig();
    // sensor noise comparable to what the references cause: the loop feeds it back
    let rec = concatenated(&runs(&mut rig, 1.0, 0.01, 32));
    let (rc, uc, yc) = (channels("r", 4), channels("act", 4), channels("y", 5));
    let (refs, acts, outs) = (
        signals(&rc, &rec.r),
        signals(&uc, &rec.u),
        signals(&yc, &rec.y),
    );
    let band = (140.0, 160.0);
    let cl = closed_loop::from_simultaneous(FS, &refs, &acts, &outs, &opts(), band).unwrap();
    let ol = estimate::h1(FS, &acts, &outs, &opts(), band).unwrap();
    let f3 = rig.model.frequencies_hz()[2];
    // median over the bins within 2 Hz of mode 3
    let near = |e: &[(f64, f64, f64)]| {
        let mut v: Vec<f64> = e
            .iter()
            .filter(|x| (x.0 - f3).abs() < 2.0)
            .map(|x| x.1)
            .collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (e_cl, e_ol) = (near(&errors(&cl, &rig)), near(&errors(&ol, &rig)));
    eprintln!(
        "around mode 3 ({f3:.1} Hz): open-loop H1 error {e_ol:.3}, reference estimate {e_cl:.3}"
    );
    assert!(
        e_ol > 0.2,
        "the open-loop H1 is biased by the fed-back noise: {e_ol}"
    );
    assert!(e_cl < e_ol / 4.0, "reference {e_cl} vs open-loop {e_ol}");
    assert!(e_cl < 0.05, "reference estimate around mode 3: {e_cl}");
}
