"""The bridge's wire format (docs/bridge.md), decoded with numpy alone.

A block is a 72-byte little-endian header followed by ``count`` records, each a payload struct
exactly as in shared memory (the ctypes classes of :mod:`modalrt.payload`, checked against
``layout.json``). :func:`decode` checks every length before it slices: a hostile or truncated
message is a :class:`WireError`, never a wrong array.
"""

import numpy as np

from . import payload

MAGIC = b"MRTB"
WIRE_VERSION = 1
HEADER_BYTES = 72
MAX_RECORDS = 1000

HEADER = np.dtype([
    ("magic", "S4"), ("version", "<u2"), ("stream", "<u2"), ("record_size", "<u4"),
    ("count", "<u4"), ("block_seq", "<u8"), ("session", "<u8"), ("missed", "<u8"),
    ("type_name", "S32"),
])
"""The header as a numpy dtype (72 bytes)."""

STREAMS = {1: payload.Sample, 2: payload.Command, 3: payload.Status, 4: payload.ParamsMsg}
"""Stream numbers and their payloads (5, designer replies, is not decoded here)."""

KEYS = {"samples": 1, "commands": 2, "status": 3, "params": 4}
"""The last part of each stream's key, ``modalrt/<rig>/<name>``."""


class WireError(ValueError):
    """Bytes that are not a block of the expected stream."""


def decode(data, stream=None):
    """``(header, records)`` of one block: ``header`` a dict, ``records`` a numpy structured
    array of the stream's payload (a copy: it outlives ``data``). ``stream``: the number it
    must be (None: any of :data:`STREAMS`)."""
    data = bytes(data)
    if len(data) < HEADER_BYTES:
        raise WireError(f"{len(data)} bytes: a block has a {HEADER_BYTES}-byte header")
    h = np.frombuffer(data, HEADER, count=1)[0]
    if h["magic"] != MAGIC:
        raise WireError("no block magic")
    if int(h["version"]) != WIRE_VERSION:
        raise WireError(f"wire version {int(h['version'])}, this package reads {WIRE_VERSION}")
    s = int(h["stream"])
    if s not in STREAMS or (stream is not None and s != stream):
        raise WireError(f"stream {s} where {stream or 'one of ' + str(sorted(STREAMS))} was due")
    ctype = STREAMS[s]
    dtype = np.dtype(ctype)
    name = h["type_name"].split(b"\0")[0].decode("ascii", "replace")
    if int(h["record_size"]) != dtype.itemsize or name != ctype.TYPE_NAME:
        raise WireError(f"records {name} of {int(h['record_size'])} bytes; "
                        f"{ctype.TYPE_NAME} of {dtype.itemsize} expected")
    n = int(h["count"])
    if not 1 <= n <= MAX_RECORDS or len(data) != HEADER_BYTES + n * dtype.itemsize:
        raise WireError(f"{n} records in {len(data)} bytes")
    header = {k: (h[k].item() if k not in ("magic", "type_name") else None) for k in HEADER.names}
    header.update(magic=MAGIC.decode(), type_name=name)
    return header, np.frombuffer(data, dtype, count=n, offset=HEADER_BYTES).copy()


def session(endpoint, user=None, password=None):
    """A Zenoh client session to a bridge at ``endpoint`` (``tcp/<host>:<port>``): no
    scouting; Zenoh user/password when the bridge authenticates reads."""
    import zenoh

    if not (isinstance(endpoint, str) and endpoint.startswith("tcp/") and ":" in endpoint[4:]):
        raise ValueError(f"remote '{endpoint}': tcp/<host>:<port>")
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", f'["{endpoint}"]')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    # no message longer than a block can be (1000 commands): a peer cannot make us hold more
    c.insert_json5("transport/link/rx/max_message_size", str(1 << 20))
    if user is not None:
        c.insert_json5("transport/auth/usrpwd/user", f'"{user}"')
        c.insert_json5("transport/auth/usrpwd/password", f'"{password}"')
    return zenoh.open(c)
