//! The payloads' memory layout as data — iceoryx2 type name, size, alignment and every field's
//! offset, element type and count — computed by the compiler (`size_of`, `align_of`,
//! `offset_of!`), for readers in other languages. The Python package's ctypes types are checked
//! against it when `modalrt` is imported; its copy, `python/modalrt/layout.json`, is kept equal
//! to [`json`] by `tests/python.rs` (`MODALRT_BLESS=1` rewrites it), so the two can never drift.

use super::payload::{
    Command, Excite, LinkCounters, ParamsChannel, ParamsMsg, Sample, StageStats, Status,
};
use iceoryx2::prelude::ZeroCopySend;
use std::mem::{align_of, offset_of, size_of};

/// One field of a payload.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct FieldLayout {
    /// Field name, as in the Rust struct.
    pub name: &'static str,
    /// Byte offset from the start of the payload.
    pub offset: usize,
    /// Element type: `u8`, `u32`, `u64`, `f64` or another payload's iceoryx2 type name.
    pub elem: &'static str,
    /// Elements (1 for a scalar, the length for an array).
    pub count: usize,
}

/// One payload type.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct TypeLayout {
    /// The iceoryx2 type name (which a subscriber must match).
    pub type_name: &'static str,
    /// `size_of` [bytes].
    pub size: usize,
    /// `align_of` [bytes].
    pub align: usize,
    /// Fields in declaration (= offset) order.
    pub fields: Vec<FieldLayout>,
}

/// An element type a payload field is made of.
trait Elem {
    fn name() -> &'static str;
}

macro_rules! scalar {
    ($($t:ty),*) => {$(
        impl Elem for $t {
            fn name() -> &'static str { stringify!($t) }
        }
    )*};
}
scalar!(u8, u32, u64, f64);

macro_rules! nested {
    ($($t:ty),*) => {$(
        impl Elem for $t {
            // SAFETY: `type_name` is `unsafe` only because implementing it wrongly breaks
            // iceoryx2's type check; calling it is harmless
            fn name() -> &'static str { unsafe { <$t as ZeroCopySend>::type_name() } }
        }
    )*};
}
nested!(StageStats, LinkCounters, ParamsChannel);

/// A field's type is `E` or an array of `E`: checked by the compiler, so the layout cannot
/// name a wrong element type.
trait MadeOf<E> {
    const COUNT: usize;
}

impl<E: Elem> MadeOf<E> for E {
    const COUNT: usize = 1;
}

impl<E: Elem, const N: usize> MadeOf<E> for [E; N] {
    const COUNT: usize = N;
}

/// The element count of the field `get` returns, whose elements are `E`.
fn count<T, F: MadeOf<E>, E>(_get: fn(&T) -> &F) -> usize {
    F::COUNT
}

macro_rules! layout {
    ($t:ty { $($f:ident : $e:ty),* $(,)? }) => {
        TypeLayout {
            // SAFETY: as in `nested!`
            type_name: unsafe { <$t as ZeroCopySend>::type_name() },
            size: size_of::<$t>(),
            align: align_of::<$t>(),
            fields: vec![$(FieldLayout {
                name: stringify!($f),
                offset: offset_of!($t, $f),
                elem: <$e as Elem>::name(),
                count: count::<$t, _, $e>(|s: &$t| &s.$f),
            }),*],
        }
    };
}

/// Every payload a foreign reader may open, nested types first.
pub fn types() -> Vec<TypeLayout> {
    vec![
        layout!(StageStats {
            count: u64,
            p50_ns: u64,
            p99_ns: u64,
            p999_ns: u64,
            max_ns: u64
        }),
        layout!(LinkCounters {
            sessions: u64,
            accepted: u64,
            lost: u64,
            outage: u64,
            stale: u64,
            duplicate: u64,
            malformed: u64,
            bad_crc: u64,
            wrong_session: u64,
            foreign: u64,
            jumped: u64,
            faults: u64,
            last_fault_code: u64,
            last_fault_seq: u64,
            late_at_box: u64,
            failed_attempts: u64,
        }),
        layout!(Sample {
            layout: u32,
            n_sensors: u32,
            n_actuators: u32,
            flags: u32,
            seq: u64,
            t_sample_ns: u64,
            t_pub_ns: u64,
            sensors: f64,
            acc: f64,
            stack: f64,
            actuators: f64,
            applied_param_version: u64,
        }),
        layout!(Command {
            layout: u32,
            n_actuators: u32,
            n_modal: u32,
            flags: u32,
            seq: u64,
            t_rx_ns: u64,
            t_tx_ns: u64,
            actuators: f64,
            modal_y: f64,
            modal_u: f64,
            param_version: u64,
            excitation: f64,
            excitation_id: u64,
            t_kernel_ns: u64,
            cycle: u64,
            kernel_enable: f64,
            kernel_target: f64,
            kernel_ramp_step: f64,
            kernel_disabled: u64,
            kernel_filters: f64,
            kernel_limit_v: f64,
        }),
        layout!(Status {
            layout: u32,
            source: u32,
            flags: u32,
            n_stages: u32,
            seq: u64,
            t_ns: u64,
            cycles: u64,
            misses: u64,
            last_seq: u64,
            active_version: u64,
            last_seen_version: u64,
            rejected_version: u64,
            gaps: u64,
            restarts: u64,
            stage_names: u8,
            stages: StageStats,
            message: u8,
            link: LinkCounters,
        }),
        layout!(ParamsChannel {
            name: u8,
            tu_len: u32,
            ty_len: u32,
            target_hz: f64,
            tu: f64,
            ty: f64,
            b: f64,
            a: f64,
        }),
        layout!(ParamsMsg {
            layout: u32,
            format: u32,
            n_actuators: u32,
            n_sensors: u32,
            n_channels: u32,
            reserved: u32,
            version: u64,
            activate_at_seq: u64,
            t_pub_ns: u64,
            rate_hz: f64,
            actuator_limit_v: f64,
            channels: ParamsChannel,
            text_len: u32,
            reserved2: u32,
            text: u8,
        }),
        layout!(Excite {
            layout: u32,
            kind: u32,
            n_actuators: u32,
            reserved: u32,
            id: u64,
            lease_samples: u64,
            amplitude_v: f64,
            f_min_hz: f64,
            f_max_hz: f64,
            duration_s: f64,
            seed: u64,
        }),
    ]
}

/// The layout file: `{"layout_version", "types": [...]}`, pretty-printed, ending in a newline.
pub fn json() -> String {
    let doc = serde_json::json!({
        "comment": "written from the Rust types by modalrt::ipc::layout; do not edit",
        "layout_version": super::payload::LAYOUT_VERSION,
        "types": types(),
    });
    // a `Value` of strings and numbers always has its JSON form: `Display` writes it
    format!("{doc:#}\n")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn elem_size(t: &[TypeLayout], e: &str) -> usize {
        match e {
            "u8" => 1,
            "u32" => 4,
            "f64" | "u64" => 8,
            _ => t.iter().find(|x| x.type_name == e).map(|x| x.size).unwrap(),
        }
    }

    #[test]
    fn every_byte_is_a_field_or_alignment_padding() {
        let all = types();
        for t in &all {
            let mut end = 0;
            for f in &t.fields {
                let (size, align) = (elem_size(&all, f.elem), elem_size(&all, f.elem).min(8));
                assert!(f.offset >= end, "{}.{} overlaps", t.type_name, f.name);
                assert!(f.offset - end < align, "{}.{}: a hole", t.type_name, f.name);
                assert!(f.count >= 1);
                end = f.offset + size * f.count;
            }
            assert!(
                t.size >= end && t.size - end < t.align,
                "{} tail",
                t.type_name
            );
        }
    }

    #[test]
    fn the_sample_is_what_the_payload_module_declares() {
        let s = types()
            .into_iter()
            .find(|t| t.type_name == "modalrt::Sample_v1");
        let s = s.unwrap();
        let sensors = s.fields.iter().find(|f| f.name == "sensors").unwrap();
        assert_eq!(
            (sensors.offset, sensors.count),
            (40, super::super::MAX_CHANNELS)
        );
        assert_eq!(s.size, size_of::<Sample>());
        assert!(json().contains("\"modalrt::Status_v4\""));
    }
}
