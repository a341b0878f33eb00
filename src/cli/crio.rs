//! `modalrt crio conformance`: test an I/O box against the link protocol
//! (`docs/crio-protocol.md`), from the client side.

use clap::{Args, Subcommand};
use modalrt::crio::calibration::Calibration;
use modalrt::crio::conformance::{self, Check, Expected, Outcome};
use modalrt::crio::control::channel_map;
use modalrt::rig::{BackendConfig, RigConfig};
use std::net::SocketAddr;
use std::path::PathBuf;

/// The cRIO link.
#[derive(Debug, Subcommand)]
pub enum CrioCmd {
    /// Test a box against docs/crio-protocol.md: handshake and ACCEPT fields, first frame,
    /// closed loop, newest-command rule, malformed commands, busy, watchdog, STOP, refusals.
    /// Every command drives the outputs at count 0 (the mid-range: 0 V for a symmetric range).
    /// Exit 1 if any check fails.
    Conformance(ConformanceArgs),
}

/// `modalrt crio conformance`.
#[derive(Debug, Args)]
pub struct ConformanceArgs {
    /// The box's control address (ip:port).
    #[arg(long)]
    address: SocketAddr,
    /// A rig file with a cRIO backend: its channels, converter bits and range, and rate are
    /// what the box must offer (default: the built-in thesis rig, 16-bit inputs, ±10 V,
    /// 10 kHz).
    #[arg(long, value_name = "FILE")]
    rig: Option<PathBuf>,
    /// Run the session in lockstep (the box waits for each command).
    #[arg(long)]
    lockstep: bool,
    /// Samples of the closed-loop check.
    #[arg(long, default_value_t = 2000, value_parser = clap::value_parser!(u64).range(10..=10_000_000))]
    samples: u64,
    /// JSON (one object: the checks and the counts) instead of lines.
    #[arg(long)]
    json: bool,
}

/// What the rig file (or the built-in rig) says the box must offer.
fn expected(a: &ConformanceArgs) -> Result<Expected, Box<dyn std::error::Error>> {
    let (patches, bits, range, rate) = match &a.rig {
        Some(p) => {
            let cfg = RigConfig::load(p)?;
            let BackendConfig::Crio {
                ai_bits, range_v, ..
            } = &cfg.io.backend
            else {
                return Err(format!("{}: io.backend is not a cRIO link", p.display()).into());
            };
            (cfg.channels().actuators, *ai_bits, *range_v, cfg.rate_hz)
        }
        None => (
            modalrt::model::BeamConfig::load(None)?.patches.len(),
            16,
            10.0,
            10_000.0,
        ),
    };
    let ao = Calibration {
        bits: 16,
        lo: -range,
        hi: range,
        gain: 1.0,
        zero: 0.0,
    };
    let ai = Calibration { bits, ..ao };
    Ok(Expected {
        map: channel_map(patches, &ai, &ao),
        rate_hz: rate as u32,
        lockstep: a.lockstep,
        samples: a.samples,
    })
}

fn line(c: &Check) {
    let tag = match c.outcome {
        Outcome::Pass => "pass",
        Outcome::Fail => "FAIL",
        Outcome::Skip => "skip",
    };
    println!("  {tag}  {}: {}", c.name, c.detail);
}

pub fn run(cmd: CrioCmd) -> Result<(), Box<dyn std::error::Error>> {
    let CrioCmd::Conformance(a) = cmd;
    let exp = expected(&a)?;
    if !a.json {
        println!(
            "conformance of the box at {} ({} channels, {} Hz{}):",
            a.address,
            exp.map.len(),
            exp.rate_hz,
            if a.lockstep { ", lockstep" } else { "" }
        );
    }
    let mut progress = |c: &Check| {
        if !a.json {
            line(c)
        }
    };
    let checks = conformance::run(a.address, &exp, &mut progress);
    let count = |o| checks.iter().filter(|c| c.outcome == o).count();
    let (pass, fail, skip) = (
        count(Outcome::Pass),
        count(Outcome::Fail),
        count(Outcome::Skip),
    );
    if a.json {
        let j = serde_json::json!({"address": a.address.to_string(), "lockstep": a.lockstep,
            "passed": pass, "failed": fail, "skipped": skip, "checks": checks});
        println!("{}", serde_json::to_string_pretty(&j)?);
    } else {
        println!("conformance: {pass} passed, {fail} failed, {skip} skipped");
    }
    if fail > 0 {
        return Err(format!("{fail} conformance checks failed").into());
    }
    Ok(())
}
