//! The 10 kHz kernel: blend → biquad → distribute, saturation, enable ramp, excitation, and the
//! swap that keeps the state of unchanged channels.

use modalrt::control::params::{ModalChannel, PARAMS_FORMAT, ParamSet};
use modalrt::control::{Biquad, Kernel, Prepared};

/// No excitation.
const NONE: [f64; 8] = [0.0; 8];

fn channel(name: &str, tu: [f64; 4], ty: [f64; 4], b: [f64; 3]) -> ModalChannel {
    let n = |v: [f64; 4]| {
        let s = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        v.iter().map(|x| x / s).collect::<Vec<_>>()
    };
    ModalChannel {
        name: name.into(),
        target_hz: 100.0,
        tu: n(tu),
        ty: n(ty),
        b,
        a: [1.0, -1.5, 0.7],
    }
}

fn set(version: u64, chans: Vec<ModalChannel>, limit: f64) -> Prepared {
    let p = ParamSet {
        format: PARAMS_FORMAT,
        version,
        rate_hz: 10_000.0,
        n_actuators: 4,
        n_sensors: 4,
        actuators: vec![],
        sensors: vec![],
        actuator_limit_v: limit,
        channels: chans,
        report: None,
    };
    Prepared::from_params(&p, 4, 4, 10_000.0, &Default::default(), None, 0).unwrap()
}

#[test]
fn kernel_computes_the_blended_law_exactly() {
    let c1 = channel(
        "a",
        [1.0, 2.0, -1.0, 0.5],
        [0.3, -0.2, 1.0, 0.4],
        [0.1, 0.2, 0.05],
    );
    let c2 = channel(
        "b",
        [-1.0, 0.0, 1.0, 1.0],
        [1.0, 1.0, 0.0, -1.0],
        [0.3, -0.1, 0.0],
    );
    let mut k = Kernel::new(set(1, vec![c1.clone(), c2.clone()], 10.0), 0);
    k.set_enabled(true);
    let (mut f1, mut f2) = (Biquad::new(c1.b, c1.a), Biquad::new(c2.b, c2.a));
    let (mut u, mut my, mut mu) = ([0.0; 8], [0.0; 8], [0.0; 8]);
    for n in 0..200 {
        let mut y = [0.0; 8];
        for (s, v) in y.iter_mut().take(4).enumerate() {
            *v = ((n * (s + 1)) as f64 * 0.37).sin();
        }
        k.step(&y, &NONE, &mut u, &mut my, &mut mu);
        let ym = |c: &ModalChannel| c.ty.iter().zip(&y).map(|(t, v)| t * v).sum::<f64>();
        let (y1, y2) = (ym(&c1), ym(&c2));
        let (u1, u2) = (f1.process(y1), f2.process(y2));
        assert_eq!((my[0], my[1], mu[0], mu[1]), (y1, y2, u1, u2));
        for a in 0..4 {
            assert!((u[a] - (c1.tu[a] * u1 + c2.tu[a] * u2)).abs() < 1e-15);
        }
        assert!(u[4..].iter().all(|v| *v == 0.0));
    }
}

#[test]
fn saturation_ramp_and_excitation() {
    let c = channel(
        "a",
        [1.0, 0.0, 0.0, 0.0],
        [1.0, 0.0, 0.0, 0.0],
        [1.0, 0.0, 0.0],
    );
    let mut k = Kernel::new(set(1, vec![c.clone()], 10.0), 4);
    let (mut u, mut my, mut mu) = ([0.0; 8], [0.0; 8], [0.0; 8]);
    let y = [0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    k.step(&y, &NONE, &mut u, &mut my, &mut mu);
    assert_eq!(u[0], 0.0, "disabled: no output");
    k.set_enabled(true);
    let mut outs = Vec::new();
    for _ in 0..6 {
        k.step(&y, &NONE, &mut u, &mut my, &mut mu);
        outs.push(u[0] / mu[0]);
    }
    assert_eq!(
        outs,
        vec![0.25, 0.5, 0.75, 1.0, 1.0, 1.0],
        "ramped over 4 cycles"
    );
    let mut k = Kernel::new(set(1, vec![c], 0.5), 0);
    k.set_enabled(true);
    let big = [10.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    k.step(&big, &NONE, &mut u, &mut my, &mut mu);
    assert_eq!(u[0], 0.5, "saturated at the set's limit");
    let mut exc = NONE;
    exc[2] = 0.3;
    k.step(&[0.0; 8], &exc, &mut u, &mut my, &mut mu);
    assert_eq!(u[2], 0.3, "added after the controllers");
    exc[2] = -2.0;
    k.step(&[0.0; 8], &exc, &mut u, &mut my, &mut mu);
    assert_eq!(u[2], -0.5, "the excitation is saturated too");
    exc[5] = 1.0; // beyond the set's actuators: never reaches an output
    k.step(&[0.0; 8], &exc, &mut u, &mut my, &mut mu);
    assert_eq!(u[5], 0.0);
}

#[test]
fn swap_keeps_the_state_of_unchanged_channels_only() {
    let a = channel(
        "a",
        [1.0, 1.0, 0.0, 0.0],
        [1.0, 0.0, 0.0, 0.0],
        [0.5, 0.2, 0.1],
    );
    let b = channel(
        "b",
        [0.0, 0.0, 1.0, 1.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.4, 0.1, 0.0],
    );
    let mut k = Kernel::new(set(1, vec![a.clone(), b.clone()], 10.0), 0);
    k.set_enabled(true);
    let (mut u, mut my, mut mu) = ([0.0; 8], [0.0; 8], [0.0; 8]);
    let y = [1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    for _ in 0..10 {
        k.step(&y, &NONE, &mut u, &mut my, &mut mu);
    }
    let state_a = k.active().channels[0].filter.state();
    assert!(state_a != [0.0, 0.0]);
    // b changes its coefficients, a stays: a keeps its state, b restarts from zero
    let mut b2 = b.clone();
    b2.b = [0.2, 0.0, 0.0];
    k.swap(&set(2, vec![b2, a.clone()], 10.0));
    assert_eq!(k.active().version, 2);
    assert_eq!(
        k.active().channels[1].filter.state(),
        state_a,
        "unchanged channel carried over"
    );
    assert_eq!(
        k.active().channels[0].filter.state(),
        [0.0, 0.0],
        "changed channel reset"
    );
    // the open loop outputs zero
    k.swap(&Prepared::open_loop(4, 4, 10.0));
    k.step(&y, &NONE, &mut u, &mut my, &mut mu);
    assert!(u.iter().all(|v| *v == 0.0));
}

#[test]
fn a_non_finite_value_never_reaches_an_actuator_and_switches_its_channel_off() {
    let c1 = channel(
        "a",
        [1.0, 0.0, 0.0, 0.0],
        [1.0, 0.0, 0.0, 0.0],
        [0.1, 0.2, 0.05],
    );
    let c2 = channel(
        "b",
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.3, -0.1, 0.0],
    );
    let mut k = Kernel::new(set(1, vec![c1, c2.clone()], 10.0), 0);
    k.set_enabled(true);
    let (mut u, mut my, mut mu) = ([0.0; 8], [0.0; 8], [0.0; 8]);
    // sensor 1 reads NaN once: channel a goes off, b goes on
    let mut y = [0.0; 8];
    y[0] = f64::NAN;
    y[1] = 1.0;
    k.step(&y, &NONE, &mut u, &mut my, &mut mu);
    assert!(u.iter().all(|v| v.is_finite()), "{u:?}");
    assert_eq!((u[0], k.nonfinite(), k.disabled_mask()), (0.0, 1, 0b01));
    let mut fb = Biquad::new(c2.b, c2.a);
    assert_eq!(u[1], fb.process(1.0));
    // a good sample later: a stays off (its state was NaN), b runs on
    y[0] = 1.0;
    k.step(&y, &NONE, &mut u, &mut my, &mut mu);
    assert_eq!(
        (u[0], u[1], k.disabled_mask()),
        (0.0, fb.process(1.0), 0b01)
    );
    // a non-finite excitation is dropped too, counted
    let mut exc = NONE;
    exc[2] = f64::INFINITY;
    k.step(&y, &exc, &mut u, &mut my, &mut mu);
    assert_eq!((u[2], k.nonfinite()), (0.0, 2));
    // the next set switches every channel back on
    k.swap(&set(
        2,
        vec![channel(
            "a",
            [1.0, 0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0, 0.0],
            [0.1, 0.2, 0.05],
        )],
        10.0,
    ));
    assert_eq!(k.disabled_mask(), 0);
}
