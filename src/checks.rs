//! The properties the fuzz targets in `fuzz/` check on arbitrary bytes, one function per
//! parser, kept in the library so that every crash input they find replays as a test
//! (`tests/fuzz_regressions.rs`). Each returns normally on any input it refuses and panics
//! only when a property fails; that is the point. (The cRIO frame and control checks live in
//! [`crate::crio::checks`].)

use crate::control::kernel::{Kernel, Prepared};
use crate::control::params::{ParamLimits, ParamSet};
use crate::frf::{csv_io, uff58};
use crate::log::format::{FILE_HEADER_LEN, FileHeader};
use crate::log::scan::Scan;
use crate::log::verify::Verifier;
use crate::model::config::BeamConfig;
use crate::model::modal::ModalModel;
use crate::rig::RigConfig;
use std::path::Path;

/// Beams at most this fine are also built into a model (finer ones are only validated, to keep
/// an execution short; the element limit itself is tested on its own).
pub const MODEL_ELEMENTS: usize = 24;

/// FRD CSV: a parsed FRD writes back and re-reads to the same shape and values.
pub fn frd_csv(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(frd) = csv_io::parse(text, "fuzz.csv") {
        let again = csv_io::parse(&csv_io::to_string(&frd), "again.csv").expect("re-read");
        assert_eq!(again.freqs_hz(), frd.freqs_hz());
        assert_eq!((again.ny(), again.nu()), (frd.ny(), frd.nu()));
        assert_eq!(again.at(0), frd.at(0));
    }
}

/// UFF-58: a parsed FRD writes back and re-reads to the same shape.
pub fn uff58(data: &[u8]) {
    if let Ok(frd) = uff58::parse_bytes(data, "fuzz.uff") {
        let again = uff58::parse(&uff58::to_string(&frd), "again.uff").expect("re-read");
        assert_eq!(
            (again.len(), again.ny(), again.nu()),
            (frd.len(), frd.ny(), frd.nu())
        );
    }
}

/// Beam TOML: an accepted beam of at most [`MODEL_ELEMENTS`] elements builds a model whose
/// frequencies are finite, positive and increasing.
pub fn beam_toml(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(cfg) = BeamConfig::from_toml_str(text, "fuzz.toml") else {
        return;
    };
    if cfg.mesh.elements > MODEL_ELEMENTS {
        return;
    }
    if let Ok(m) = ModalModel::from_config(&cfg) {
        let f = m.frequencies_hz();
        assert!(f.iter().all(|x| x.is_finite() && *x > 0.0), "{f:?}");
        assert!(f.windows(2).all(|w| w[0] <= w[1]), "{f:?}");
    }
}

/// Rig TOML (its `beam` key replaced by the built-in beam, so no input names a file): an
/// accepted rig has a finite positive rate and finite status rate.
pub fn rig_toml(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(mut table) = text.parse::<toml::Table>() else {
        return;
    };
    table.remove("beam");
    let Ok(text) = toml::to_string(&table) else {
        return;
    };
    if let Ok(c) = RigConfig::from_toml_str(&text, "fuzz.toml", Path::new("/nonexistent")) {
        assert!(c.rate_hz.is_finite() && c.rate_hz > 0.0);
        assert!(c.status_hz.is_finite() && c.status_hz > 0.0);
    }
}

/// Parameter sets: a set the loop accepts (4 actuators, 4 sensors, 10 kHz, default limits)
/// never puts a non-finite or over-limit value on an actuator, whatever finite sensor values
/// arrive (derived from the input's bytes).
pub fn param_set(data: &[u8]) {
    let split = data.iter().position(|&b| b == 0).unwrap_or(data.len());
    let Ok(text) = std::str::from_utf8(&data[..split]) else {
        return;
    };
    let Ok(p) = ParamSet::from_toml_str(text, "fuzz.toml") else {
        return;
    };
    let limits = ParamLimits::default();
    let Ok(prep) = Prepared::from_params(&p, 4, 4, 1e4, &limits, None, 0) else {
        return;
    };
    let mut k = Kernel::new(prep, 1);
    k.set_enabled(true);
    let tail = &data[split.min(data.len())..];
    let (mut u, mut my, mut mu) = ([0.0; 8], [0.0; 8], [0.0; 8]);
    for cycle in 0..64 {
        let mut y = [0.0; 8];
        for (i, v) in y.iter_mut().take(4).enumerate() {
            let b = tail
                .get((cycle * 4 + i) % tail.len().max(1))
                .copied()
                .unwrap_or(0);
            *v = (b as f64 - 128.0) * 0.08; // ±10 V
        }
        k.step(&y, &[0.0; 8], &mut u, &mut my, &mut mu);
        for x in u {
            assert!(x.is_finite() && x.abs() <= p.actuator_limit_v, "{u:?}");
        }
    }
}

/// Log files: the header decodes or is refused; an accepted header re-encodes to its bytes;
/// a replay of what they hold never panics and accounts for its rows; the chunks scan to the end with work linear in the size: chunk magics are at least 4 bytes
/// apart and each costs one 32-byte header check, every other byte is searched or hashed once,
/// so at most 10 bytes are examined per byte of the file.
pub fn log_file(data: &[u8]) {
    if let Ok(h) = FileHeader::decode(data) {
        assert_eq!(h.encode(), data[..FILE_HEADER_LEN], "header round trip");
    }
    let body = &data[FILE_HEADER_LEN.min(data.len())..];
    let mut scan = Scan::new(body);
    let mut v = Verifier::default();
    let mut items = 0u64;
    let mut replay =
        crate::log::replay::Replayer::new(crate::log::replay::Mode::Audit, 0, u64::MAX)
            .expect("an audit needs no set");
    while let Some(item) = scan.next_item().expect("reading memory cannot fail") {
        v.push(&item);
        replay.push(&item, &mut |_| {});
        items += 1;
    }
    // the replay of whatever the chunks hold accounts for every row it computed
    let r = replay.finish(scan.damaged, scan.truncated_bytes);
    assert_eq!(r.replayed, r.bit_equal + r.differing, "{r:?}");
    assert_eq!(
        r.replayed + r.without_command + r.unreplayable,
        r.rows,
        "{r:?}"
    );
    assert!(
        items <= body.len() as u64 / 32 + 1,
        "{items} items from {} bytes",
        body.len()
    );
    assert!(
        scan.work_bytes <= 10 * body.len() as u64 + 64,
        "{} bytes examined for {}",
        scan.work_bytes,
        body.len()
    );
}
