//! What the CLI asks the designer (JSON in [`DesignerRequest`](crate::ipc::DesignerRequest)
//! bodies) and how identify/apply arguments are resolved against the `[designer]` defaults.

use crate::rig::{DesignerConfig, IdentSignal};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// A request.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "snake_case")]
pub enum Request {
    /// Identify the rig through the running loop; writes an FRD.
    Identify(IdentifyArgs),
    /// Design from an FRD, publish, verify.
    Apply(ApplyArgs),
    /// What the designer is doing and has done.
    Status,
    /// Restore the set before the newest one.
    Rollback,
}

/// Identification settings; unset ones come from `[designer]`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IdentifyArgs {
    /// Total excitation time [s].
    pub seconds: Option<f64>,
    /// Amplitude per actuator [V].
    pub amplitude_v: Option<f64>,
    /// Signal.
    pub signal: Option<IdentSignal>,
}

/// Apply settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ApplyArgs {
    /// FRD file; none: the designer's last identified FRD.
    pub frd: Option<PathBuf>,
    /// Target modes, 1-based.
    pub targets: Vec<usize>,
    /// PPF choice (see [`parse_ppf`](crate::design::parse_ppf)).
    pub ppf: String,
    /// Verify from live data after the switch (and roll back if worse than predicted).
    pub verify: bool,
    /// Refuse an FRD whose coherence at a listed mode (its actuator → sensor entries weighted
    /// by |G|²) is below this.
    pub min_coherence: f64,
    /// Design even below `min_coherence` (the report still says so).
    pub allow_low_coherence: bool,
}

impl Default for ApplyArgs {
    fn default() -> Self {
        ApplyArgs {
            frd: None,
            targets: vec![3],
            ppf: "auto".into(),
            verify: true,
            min_coherence: 0.3,
            allow_low_coherence: false,
        }
    }
}

/// Identification settings with every value fixed and checked.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Identify {
    /// Total excitation time [s] (split over the segments).
    pub seconds: f64,
    /// Amplitude per actuator [V].
    pub amplitude_v: f64,
    /// Signal.
    pub signal: IdentSignal,
}

impl IdentifyArgs {
    /// Fills in the defaults and checks the ranges (as `[designer]` does) and that the
    /// record is long enough to estimate `na` actuators (and the stack) at rate `fs`.
    pub fn resolve(
        &self,
        d: &DesignerConfig,
        max_v: f64,
        na: usize,
        fs: f64,
    ) -> Result<Identify, String> {
        let mut c = d.clone();
        c.identify_seconds = self.seconds.unwrap_or(d.identify_seconds);
        c.amplitude_v = self.amplitude_v.unwrap_or(d.amplitude_v);
        c.signal = self.signal.unwrap_or(d.signal);
        c.validate(f64::MAX, max_v)
            .map_err(|e| e.replace("designer.identify_seconds", "seconds"))
            .map_err(|e| e.replace("designer.", ""))?;
        let spec = Identify {
            seconds: c.identify_seconds,
            amplitude_v: c.amplitude_v,
            signal: c.signal,
        };
        long_enough(&spec, d, na, fs)?;
        Ok(spec)
    }
}

/// Welch segments of `seg` samples with half overlap in `n` samples.
fn welch_segments(n: usize, seg: usize) -> usize {
    if n < seg {
        0
    } else {
        (n - seg) / (seg / 2).max(1) + 1
    }
}

/// Refuses, before anything runs, a record too short for the estimate: random excitation
/// needs twice as many Welch segments as references (every actuator and the stack) for
/// S_rr to be well conditioned; a sweep or multisine, two segments in each actuator's piece.
fn long_enough(spec: &Identify, d: &DesignerConfig, na: usize, fs: f64) -> Result<(), String> {
    let pieces = super::identify::segments(spec.signal, na);
    let per_piece = (spec.seconds * fs / pieces as f64).round() as usize;
    let usable = per_piece.saturating_sub((d.settle_s * fs).round() as usize);
    let have = welch_segments(usable, d.nperseg);
    let (want, per) = match spec.signal {
        IdentSignal::Random => (2 * (na + 1), 1),
        _ => (2, pieces),
    };
    if have >= want {
        return Ok(());
    }
    let need_samples = d.nperseg + (want - 1) * (d.nperseg / 2);
    let need_s = (need_samples as f64 / fs + d.settle_s) * per as f64;
    Err(format!(
        "seconds {} is too short: it gives {have} Welch segments of {} samples{} where {want} are needed; give seconds ≥ {:.1}",
        spec.seconds,
        d.nperseg,
        if per > 1 {
            format!(" per actuator ({per} actuators in turn)")
        } else {
            format!(" for {} references", na + 1)
        },
        (need_s * 10.0).ceil() / 10.0
    ))
}

impl ApplyArgs {
    /// Checks the targets (1 … 8, no repeats) and the PPF text.
    pub fn check(&self) -> Result<(), String> {
        if self.targets.is_empty() || self.targets.len() > 8 {
            return Err("give 1 … 8 target modes".into());
        }
        let mut t = self.targets.clone();
        t.sort_unstable();
        t.dedup();
        if t.len() != self.targets.len() || t[0] == 0 || t[t.len() - 1] > 32 {
            return Err(format!(
                "targets {:?}: 1-based, distinct, ≤ 32",
                self.targets
            ));
        }
        crate::design::parse_ppf(&self.ppf).map(|_| ())
    }
}

/// Parses a request body.
pub fn parse(text: &str) -> Result<Request, String> {
    serde_json::from_str(text).map_err(|e| format!("bad request: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_parse_resolve_and_are_checked() {
        let r = parse(r#"{"op":"identify","seconds":8,"signal":"sweep"}"#).unwrap();
        let Request::Identify(a) = r else {
            panic!("{r:?}")
        };
        let d = DesignerConfig::default();
        let id = a.resolve(&d, 10.0, 2, 1e4).unwrap();
        assert_eq!(
            (id.seconds, id.signal, id.amplitude_v),
            (8.0, IdentSignal::Sweep, 1.0)
        );
        let bad = IdentifyArgs {
            amplitude_v: Some(11.0),
            ..Default::default()
        };
        assert!(
            bad.resolve(&d, 10.0, 2, 1e4)
                .unwrap_err()
                .contains("amplitude_v = 11")
        );
        let nan = IdentifyArgs {
            seconds: Some(f64::NAN),
            ..Default::default()
        };
        assert!(
            nan.resolve(&d, 10.0, 2, 1e4)
                .unwrap_err()
                .contains("seconds")
        );
        // too short for the estimate: refused before anything runs, with the length needed
        let short = IdentifyArgs {
            seconds: Some(5.0),
            ..Default::default()
        };
        let e = short.resolve(&d, 10.0, 4, 1e4).unwrap_err();
        assert!(
            e.contains("gives 4 Welch segments of 16384 samples for 5 references where 10 are needed; give seconds ≥ 9.6"),
            "{e}"
        );
        let long = IdentifyArgs {
            seconds: Some(9.6),
            ..Default::default()
        };
        assert!(
            long.resolve(&d, 10.0, 4, 1e4).is_ok(),
            "the length it names is enough"
        );
        let sweep = IdentifyArgs {
            seconds: Some(8.0),
            signal: Some(IdentSignal::Sweep),
            ..Default::default()
        };
        let e = sweep.resolve(&d, 10.0, 4, 1e4).unwrap_err();
        assert!(e.contains("per actuator (4 actuators in turn)"), "{e}");
        assert!(
            parse(r#"{"op":"identify","secs":8}"#).is_err(),
            "unknown field"
        );
        assert!(parse(r#"{"op":"format_disk"}"#).is_err());
        assert_eq!(parse(r#"{"op":"status"}"#).unwrap(), Request::Status);
        let Request::Apply(a) = parse(r#"{"op":"apply","targets":[3]}"#).unwrap() else {
            panic!()
        };
        a.check().unwrap();
        for t in [vec![], vec![0], vec![3, 3], vec![40]] {
            let a = ApplyArgs {
                targets: t,
                ..Default::default()
            };
            assert!(a.check().is_err(), "{a:?}");
        }
        let a = ApplyArgs {
            ppf: "g=x".into(),
            ..Default::default()
        };
        assert!(a.check().unwrap_err().contains("not a number"));
    }
}
