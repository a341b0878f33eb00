"""The shared-memory payloads of a rig as ctypes structures.

Each class carries the iceoryx2 type name of its Rust twin (``modalrt::ipc::payload``), so that
iceoryx2 lets a Python subscriber open the rig's services. At import every class is compared,
field by field (offset, element type, count), size and alignment, with ``layout.json`` — the
file the Rust code writes from the compiled types (``modalrt::ipc::layout``) — and a
difference is an ``ImportError`` naming it: the two can never drift silently.
"""

import ctypes
import json
import os

MAX_CHANNELS = 8
"""Fixed capacity of the sensor/actuator arrays (``control::kernel::MAX_CHANNELS``)."""
PARAMS_TEXT_BYTES = 16384
MAX_MODAL = 8
"""Fixed capacity of the modal arrays (``control::kernel::MAX_MODAL``)."""
MAX_STAGES = 4
"""Latency stages a status carries."""

_u8, _u32, _u64, _f64 = ctypes.c_uint8, ctypes.c_uint32, ctypes.c_uint64, ctypes.c_double


class _Payload(ctypes.Structure):
    """A payload: its iceoryx2 type name is ``TYPE_NAME``."""

    TYPE_NAME = ""

    @classmethod
    def type_name(cls):
        """The iceoryx2 type name (iceoryx2's Python binding asks for it)."""
        return cls.TYPE_NAME


class StageStats(_Payload):
    """Per-stage latency percentiles [ns]."""

    TYPE_NAME = "modalrt::StageStats_v1"
    _fields_ = [(n, _u64) for n in ("count", "p50_ns", "p99_ns", "p999_ns", "max_ns")]


class LinkCounters(_Payload):
    """io's hardware-link counters (all zero for the simulator)."""

    TYPE_NAME = "modalrt::LinkCounters_v2"
    _fields_ = [
        (n, _u64)
        for n in (
            "sessions", "accepted", "lost", "outage", "stale", "duplicate",
            "malformed", "bad_crc", "wrong_session", "foreign", "jumped", "faults",
            "last_fault_code", "last_fault_seq", "late_at_box", "failed_attempts",
        )
    ]


class Sample(_Payload):
    """One sample of the rig, published by io at every tick (``…/samples``)."""

    TYPE_NAME = "modalrt::Sample_v1"
    _fields_ = [
        ("layout", _u32), ("n_sensors", _u32), ("n_actuators", _u32), ("flags", _u32),
        ("seq", _u64), ("t_sample_ns", _u64), ("t_pub_ns", _u64),
        ("sensors", _f64 * MAX_CHANNELS), ("acc", _f64), ("stack", _f64),
        ("actuators", _f64 * MAX_CHANNELS), ("applied_param_version", _u64),
    ]


class Command(_Payload):
    """The loop's answer to one sample (``…/commands``)."""

    TYPE_NAME = "modalrt::Command_v4"
    _fields_ = [
        ("layout", _u32), ("n_actuators", _u32), ("n_modal", _u32), ("flags", _u32),
        ("seq", _u64), ("t_rx_ns", _u64), ("t_tx_ns", _u64),
        ("actuators", _f64 * MAX_CHANNELS), ("modal_y", _f64 * MAX_MODAL),
        ("modal_u", _f64 * MAX_MODAL), ("param_version", _u64),
        ("excitation", _f64 * MAX_CHANNELS), ("excitation_id", _u64), ("t_kernel_ns", _u64),
        ("cycle", _u64), ("kernel_enable", _f64), ("kernel_target", _f64),
        ("kernel_ramp_step", _f64), ("kernel_disabled", _u64),
        ("kernel_filters", _f64 * (2 * MAX_MODAL)), ("kernel_limit_v", _f64),
    ]


class Status(_Payload):
    """Health of one process at ~10 Hz (``…/status``)."""

    TYPE_NAME = "modalrt::Status_v4"
    _fields_ = [
        ("layout", _u32), ("source", _u32), ("flags", _u32), ("n_stages", _u32),
        ("seq", _u64), ("t_ns", _u64), ("cycles", _u64), ("misses", _u64),
        ("last_seq", _u64), ("active_version", _u64), ("last_seen_version", _u64),
        ("rejected_version", _u64), ("gaps", _u64), ("restarts", _u64),
        ("stage_names", _u8 * 64), ("stages", StageStats * MAX_STAGES),
        ("message", _u8 * 160), ("link", LinkCounters),
    ]


class ParamsChannel(_Payload):
    """One modal channel of a parameter set on the wire."""

    TYPE_NAME = "modalrt::ParamsChannel_v2"
    _fields_ = [
        ("name", _u8 * 32), ("tu_len", _u32), ("ty_len", _u32), ("target_hz", _f64),
        ("tu", _f64 * MAX_CHANNELS), ("ty", _f64 * MAX_CHANNELS),
        ("b", _f64 * 3), ("a", _f64 * 3),
    ]


class ParamsMsg(_Payload):
    """A parameter set on the wire (``…/params``)."""

    TYPE_NAME = "modalrt::Params_v3"
    _fields_ = [
        ("layout", _u32), ("format", _u32), ("n_actuators", _u32), ("n_sensors", _u32),
        ("n_channels", _u32), ("reserved", _u32), ("version", _u64),
        ("activate_at_seq", _u64), ("t_pub_ns", _u64), ("rate_hz", _f64),
        ("actuator_limit_v", _f64), ("channels", ParamsChannel * MAX_MODAL),
        ("text_len", _u32), ("reserved2", _u32), ("text", _u8 * PARAMS_TEXT_BYTES),
    ]


class Excite(_Payload):
    """An excitation request with a lease (``…/excite``)."""

    TYPE_NAME = "modalrt::Excite_v1"
    _fields_ = [
        ("layout", _u32), ("kind", _u32), ("n_actuators", _u32), ("reserved", _u32),
        ("id", _u64), ("lease_samples", _u64), ("amplitude_v", _f64 * MAX_CHANNELS),
        ("f_min_hz", _f64), ("f_max_hz", _f64), ("duration_s", _f64), ("seed", _u64),
    ]


PAYLOADS = (StageStats, LinkCounters, Sample, Command, Status, ParamsChannel, ParamsMsg, Excite)
"""Every payload class, nested types first (the order of ``layout.json``)."""

_SCALARS = {_u8: "u8", _u32: "u32", _u64: "u64", _f64: "f64"}


def _elem(ctype):
    """(element name, count) of a ctypes field type."""
    count = 1
    if issubclass(ctype, ctypes.Array):
        count, ctype = ctype._length_, ctype._type_
    if ctype in _SCALARS:
        return _SCALARS[ctype], count
    return ctype.TYPE_NAME, count


def describe(cls):
    """The layout of a payload class in ``layout.json``'s form."""
    fields = []
    for name, ctype in cls._fields_:
        elem, count = _elem(ctype)
        offset = getattr(cls, name).offset
        fields.append({"name": name, "offset": offset, "elem": elem, "count": count})
    return {
        "type_name": cls.TYPE_NAME,
        "size": ctypes.sizeof(cls),
        "align": ctypes.alignment(cls),
        "fields": fields,
    }


def differences(layout):
    """Where the ctypes classes differ from a parsed layout file (empty: none)."""
    want = {t["type_name"]: t for t in layout.get("types", [])}
    out = []
    for cls in PAYLOADS:
        have = describe(cls)
        theirs = want.pop(cls.TYPE_NAME, None)
        if theirs is None:
            out.append(f"{cls.TYPE_NAME}: not in the layout file (renamed or new version?)")
            continue
        for key in ("size", "align"):
            if have[key] != theirs.get(key):
                out.append(f"{cls.TYPE_NAME}: {key} {have[key]} here, {theirs.get(key)} in Rust")
        mine = [tuple(sorted(f.items())) for f in have["fields"]]
        rust = [tuple(sorted(f.items())) for f in theirs.get("fields", [])]
        for a, b in zip(mine, rust):
            if a != b:
                out.append(f"{cls.TYPE_NAME}: field {dict(a)} here, {dict(b)} in Rust")
        if len(mine) != len(rust):
            out.append(f"{cls.TYPE_NAME}: {len(mine)} fields here, {len(rust)} in Rust")
    out.extend(f"{n}: in the layout file, not here" for n in want)
    return out


LAYOUT_FILE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "layout.json")
"""The layout file shipped with the package."""


def check(path=LAYOUT_FILE):
    """Raises ``ImportError`` naming every difference between these classes and ``path``."""
    try:
        with open(path, encoding="utf-8") as f:
            layout = json.load(f)
    except (OSError, ValueError) as e:
        raise ImportError(f"{path}: cannot read the payload layout file: {e}") from e
    diff = differences(layout)
    if diff:
        raise ImportError(f"{path}: the ctypes payloads differ from Rust's: " + "; ".join(diff))
    return layout


LAYOUT = check()
"""The checked layout file."""
