//! The design report's figure: the blended channels against the performance channel (the
//! thesis's Fig. 3.6 / 4.1), the predicted performance channel open vs closed, each modal
//! loop's gain L (Bode) and its Nyquist plot in negative-feedback form (−L around −1), the
//! modes marked everywhere.

use super::DesignOutput;
use super::predict::blended_channel;
use crate::figure::{Axis, Figure, Marker, PALETTE, Panel, Series};
use crate::frf::plot::{Curve, bode_panels};
use nalgebra::DVector;
use num_complex::Complex64;
use plotters::style::RGBColor;

const OPEN: RGBColor = RGBColor(30, 30, 200);
const CLOSED: RGBColor = RGBColor(200, 30, 30);
const GREY: RGBColor = RGBColor(120, 120, 120);

/// The modes as markers `1`, `2`, … at their frequencies.
pub fn mode_markers(modes_hz: &[f64]) -> Vec<Marker> {
    modes_hz
        .iter()
        .enumerate()
        .map(|(k, f)| Marker {
            x: *f,
            label: format!("{}", k + 1),
        })
        .collect()
}

/// The whole figure of a design.
pub fn design_figure(d: &DesignOutput) -> Figure {
    let f = d.g_yu.freqs_hz();
    let marks = mode_markers(&d.modes_hz);
    let blended: Vec<Vec<Complex64>> = d
        .targets
        .iter()
        .map(|t| {
            blended_channel(
                &d.g_yu,
                &DVector::from_column_slice(&t.tu),
                &DVector::from_column_slice(&t.ty),
            )
        })
        .collect();
    let mut first: Vec<Curve<'_>> = d
        .targets
        .iter()
        .zip(&blended)
        .enumerate()
        .map(|(n, (t, v))| Curve {
            label: format!("blended channel, mode {}", t.target),
            freqs: f,
            values: v,
            color: PALETTE[(n + 1) % PALETTE.len()],
            dashed: false,
        })
        .collect();
    let mut panels = Vec::new();
    if let Some(pred) = &d.prediction {
        first.push(Curve {
            label: "performance channel".into(),
            freqs: f,
            values: &pred.open,
            color: OPEN,
            dashed: false,
        });
        panels.extend(bode_panels(
            "Blended channels and the performance channel",
            &first,
            &marks,
        ));
        let pc = [
            Curve {
                label: "open loop".into(),
                freqs: f,
                values: &pred.open,
                color: OPEN,
                dashed: false,
            },
            Curve {
                label: "closed loop (predicted)".into(),
                freqs: f,
                values: &pred.closed,
                color: CLOSED,
                dashed: true,
            },
        ];
        panels.extend(bode_panels("Performance channel, predicted", &pc, &marks));
    } else {
        panels.extend(bode_panels("Blended channels", &first, &marks));
    }
    panels.extend(loop_panels(d, &marks));
    panels.push(nyquist_panel(d));
    Figure {
        width: 1000,
        panels,
    }
}

fn loop_panels(d: &DesignOutput, marks: &[Marker]) -> Vec<Panel> {
    let f = d.g_yu.freqs_hz();
    let curves: Vec<Curve<'_>> = d
        .targets
        .iter()
        .zip(&d.loop_gains)
        .enumerate()
        .map(|(n, (t, l))| Curve {
            label: format!("loop gain L, mode {}", t.target),
            freqs: f,
            values: l,
            color: PALETTE[(n + 1) % PALETTE.len()],
            dashed: false,
        })
        .collect();
    let mut p = bode_panels("Loop gain of each modal loop (u = K y)", &curves, marks);
    let zero = vec![(f[0].max(1e-3), 0.0), (f[f.len() - 1], 0.0)];
    p[0].series
        .push(Series::line("0 dB", GREY, 1, zero).dashed());
    p
}

fn nyquist_panel(d: &DesignOutput) -> Panel {
    let mut series: Vec<Series> = d
        .targets
        .iter()
        .zip(&d.loop_gains)
        .enumerate()
        .map(|(n, (t, l))| {
            let pts = l.iter().map(|v| (-v.re, -v.im)).collect();
            Series::line(
                &format!("−L, mode {}", t.target),
                PALETTE[(n + 1) % PALETTE.len()],
                2,
                pts,
            )
        })
        .collect();
    // the critical point −1, as a cross
    let c = 0.06;
    let black = RGBColor(0, 0, 0);
    series.push(Series::line(
        "−1",
        black,
        2,
        vec![(-1.0 - c, 0.0), (-1.0 + c, 0.0)],
    ));
    series.push(Series::line("", black, 2, vec![(-1.0, -c), (-1.0, c)]));
    let reach = d
        .loop_gains
        .iter()
        .flatten()
        .map(|v| v.norm())
        .filter(|v| v.is_finite())
        .fold(1.2f64, f64::max)
        .min(1e6);
    Panel {
        title: "Nyquist, negative-feedback form −L: stable while −1 stays outside".into(),
        height: 420,
        x: Axis {
            label: "Re".into(),
            log: false,
            range: Some((-reach * 1.1, reach * 1.1)),
        },
        y: Axis {
            label: "Im".into(),
            log: false,
            range: Some((-reach * 1.1, reach * 1.1)),
        },
        series,
        markers: Vec::new(),
    }
}

/// The performance channel (stack → acc) of `frd` open and as `set` closes it (predicted on
/// `frd`): (frequencies, open, closed); none when the FRD has no stack and acc.
pub fn predicted_perf(
    frd: &crate::frf::Frd,
    set: &crate::control::params::ParamSet,
) -> Option<(Vec<f64>, Vec<Complex64>, Vec<Complex64>)> {
    use super::predict::{LoopPlant, ModalLoop, closed_loop};
    let ch = super::default_channels(frd, "stack", "acc");
    let (w, z) = ch.perf?;
    let plant = LoopPlant {
        g_yu: frd.select(&ch.sensors, &ch.actuators).ok()?,
        g_yw: frd.select(&ch.sensors, &[w]).ok()?,
        g_zu: frd.select(&[z], &ch.actuators).ok()?,
        g_zw: frd.select(&[z], &[w]).ok()?,
    };
    let p = closed_loop(&plant, &ModalLoop::from_params(set, 1));
    Some((p.freqs_hz, p.open, p.closed))
}

/// What `designer apply` switched on: stack → acc of the identified FRD open and predicted
/// closed by `set`, each mode marked with `labels` (e.g. "3: −25.4 / −25.8 dB").
pub fn applied_figure(
    frd: &crate::frf::Frd,
    set: &crate::control::params::ParamSet,
    marks: &[Marker],
) -> Result<Figure, String> {
    let (f, open, closed) =
        predicted_perf(frd, set).ok_or("the FRD has no stack → acc channel to plot")?;
    let curves = [
        Curve {
            label: "open loop (identified)".into(),
            freqs: &f,
            values: &open,
            color: GREY,
            dashed: false,
        },
        Curve {
            label: format!("closed by version {}, predicted", set.version),
            freqs: &f,
            values: &closed,
            color: CLOSED,
            dashed: true,
        },
    ];
    Ok(Figure {
        width: 1000,
        panels: bode_panels("stack → acc: what the set does", &curves, marks),
    })
}
