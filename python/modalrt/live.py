"""Live samples of a running rig, read zero-copy from its iceoryx2 services.

``subscribe(rig)`` opens ``modalrt/<rig>/samples`` (or ``…/commands``) — it never creates a
service, so a rig that is not running is an error, not a silent wait — and yields
:class:`Block` s of numpy arrays. iceoryx2 drops the oldest samples when a reader falls behind
(the rig's services use safe overflow, 16 384 samples of buffer); every sample carries its seq,
so each block lists the samples it missed as gaps: nothing is lost silently.

``subscribe(rig, remote="tcp/<host>:<port>")`` reads the same blocks from another machine,
through the rig's Zenoh bridge (docs/bridge.md; ``eclipse-zenoh``): a block the network lost
is a gap of its samples, found from the seqs as here.
"""

import ctypes
import os
import time

import numpy as np

from . import payload

SERVICES = {"samples": payload.Sample, "commands": payload.Command}
"""The services a subscriber may open, with their payloads."""


class RigNotRunning(Exception):
    """The rig's service does not exist (or speaks another layout)."""


class Block:
    """Consecutive received samples: ``block["sensor1"]`` etc. as numpy arrays (the log's
    column names), ``seq``, and ``gaps`` [(first seq, length)] missed since the previous block
    (or within this one). ``restarted``: seq went backwards before this block (a new run of
    io), so the gaps count from there."""

    def __init__(self, kind, rows, gaps, restarted):
        """``rows``: the receive buffer's payloads; the columns are copied out of it."""
        self.kind, self.gaps, self.restarted = kind, gaps, restarted
        self.columns = _columns(kind, rows)

    @property
    def seq(self):
        """Sample seq of each row."""
        return self.columns["seq"]

    @property
    def missed(self):
        """Samples missed (the gaps' total)."""
        return sum(n for _, n in self.gaps)

    def __getitem__(self, name):
        return self.columns[name]

    def __len__(self):
        return len(self.columns["seq"])

    def __repr__(self):
        s = self.seq
        return f"<modalrt.live.Block {self.kind} seq {s[0]}…{s[-1]}, {self.missed} missed>"


def _columns(kind, rows):
    """Named columns of a structured array of payloads, channels cut to those in use."""
    out = {"seq": rows["seq"].copy()}
    if kind == "samples":
        ns = min(int(rows["n_sensors"][0]), payload.MAX_CHANNELS)
        na = min(int(rows["n_actuators"][0]), payload.MAX_CHANNELS)
        out.update({f"sensor{i + 1}": rows["sensors"][:, i].copy() for i in range(ns)})
        out.update({f"act{i + 1}": rows["actuators"][:, i].copy() for i in range(na)})
        names = ("acc", "stack", "t_sample_ns", "t_pub_ns", "flags", "applied_param_version")
    else:
        na = min(int(rows["n_actuators"][0]), payload.MAX_CHANNELS)
        nm = min(int(rows["n_modal"][0]), payload.MAX_MODAL)
        out.update({f"act{i + 1}": rows["actuators"][:, i].copy() for i in range(na)})
        out.update({f"excitation{i + 1}": rows["excitation"][:, i].copy() for i in range(na)})
        for m in ("modal_y", "modal_u"):
            out.update({f"{m}{i + 1}": rows[m][:, i].copy() for i in range(nm)})
        names = ("param_version", "excitation_id", "t_rx_ns", "t_tx_ns")
    out.update({n: rows[n].copy() for n in names})
    return out


def _connect(rig, service, wait_s):
    """A node and a subscriber on the rig's service (opened, never created; the opening
    retried for ``wait_s`` seconds)."""
    import iceoryx2 as iox2

    iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
    node = (iox2.NodeBuilder.new()
            .name(iox2.NodeName.new(f"modalrt-py-{os.getpid()}"))
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
            .create(iox2.ServiceType.Ipc))
    name = f"modalrt/{rig}/{service}"
    end = time.monotonic() + wait_s
    while True:
        try:
            builder = node.service_builder(iox2.ServiceName.new(name))
            factory = builder.publish_subscribe(SERVICES[service]).open()
            break
        except iox2.PublishSubscribeOpenError as e:
            if time.monotonic() >= end:
                raise RigNotRunning(
                    f"rig '{rig}': cannot open {name} ({e!r}): is `modalrt up` running on it, "
                    "with the same modalrt version as this package?") from None
            time.sleep(0.05)
    try:
        return node, factory.subscriber_builder().create()
    except iox2.SubscriberCreateError as e:
        raise RuntimeError(f"rig '{rig}': cannot subscribe to {name} ({e!r}): each stream "
                           "takes 8 subscribers (samples, commands) and the rig's own processes use up "
                           "to 4: loop, logger, designer, bridge") from None


def subscribe(rig, service="samples", block=1000, wait_s=0.0, timeout_s=5.0, remote=None,
              login=None):
    """An iterator of :class:`Block` s of ``block`` samples from the rig's ``service``
    (``"samples"`` or ``"commands"``), opened now: :class:`RigNotRunning` if the rig does not
    come up within ``wait_s`` seconds. Iterating raises :class:`TimeoutError` after
    ``timeout_s`` seconds without a sample (None: waits for ever). ``remote``: the rig's
    bridge, ``tcp/<host>:<port>``, instead of shared memory; ``login``: (user, password) for
    a bridge that authenticates reads."""
    if service not in SERVICES:
        raise ValueError(f"service '{service}': one of {', '.join(SERVICES)}")
    if not 1 <= block <= 1_000_000:
        raise ValueError(f"block {block}: 1 … 1000000 samples")
    if remote is not None:
        return _remote_blocks(rig, service, block, timeout_s, remote, login)
    node, sub = _connect(rig, service, wait_s)
    return _blocks(node, sub, service, block, timeout_s, rig)


def _blocks(node, sub, kind, block, timeout_s, rig):
    """The receive loop: copies each payload into a block buffer, tracking seq; the subscriber
    (and the node, which the generator keeps alive) go when it is closed."""
    try:
        yield from _receive(sub, kind, block, timeout_s, rig)
    finally:
        sub.delete()
        del node


def _receive(sub, kind, block, timeout_s, rig):
    """Blocks from `sub`, each sample's payload copied in, gaps found from the seq."""
    ctype = SERVICES[kind]
    size, dtype = ctypes.sizeof(ctype), np.dtype(ctype)
    buf = np.zeros(block, dtype)
    base, n, last, gaps, restarted = buf.ctypes.data, 0, None, [], False
    quiet_since = time.monotonic()
    while True:
        s = sub.receive()
        if s is None:
            if timeout_s is not None and time.monotonic() - quiet_since > timeout_s:
                raise TimeoutError(f"rig '{rig}': no {kind} for {timeout_s} s")
            time.sleep(0.0005)
            continue
        quiet_since = time.monotonic()
        seq = ctypes.c_uint64.from_address(s.payload_ptr + ctype.seq.offset).value
        if last is not None and seq <= last:
            if n:  # a new run of io: end the block here
                yield Block(kind, buf[:n], gaps, restarted)
                n, gaps = 0, []
            restarted, last = True, None
        if last is not None and seq > last + 1:
            gaps.append((last + 1, seq - last - 1))
        ctypes.memmove(base + n * size, s.payload_ptr, size)
        s.delete()
        last, n = seq, n + 1
        if n == block:
            yield Block(kind, buf, gaps, restarted)
            n, gaps, restarted = 0, [], False


def _remote_blocks(rig, kind, block, timeout_s, remote, login):
    """Blocks from the rig's bridge: each Zenoh message decoded (:func:`bridge.decode`) and
    its records cut into blocks of ``block`` as a local subscriber's, gaps from the seqs."""
    import zenoh

    from . import bridge

    user, password = login if login is not None else (None, None)
    try:
        z = bridge.session(remote, user, password)
    except zenoh.ZError as e:
        raise RigNotRunning(f"rig '{rig}': no bridge at {remote} ({e})") from None
    sub = z.declare_subscriber(f"modalrt/{rig}/{kind}", zenoh.handlers.RingChannel(1000))
    try:
        yield from _chunk(_remote_records(sub, kind, timeout_s, rig), kind, block)
    finally:
        sub.undeclare()
        z.close()


def _remote_records(sub, kind, timeout_s, rig):
    """Decoded record arrays as they arrive; a message that is not a block is skipped."""
    from . import bridge

    quiet_since = time.monotonic()
    while True:
        s = sub.try_recv()
        if s is None:
            if timeout_s is not None and time.monotonic() - quiet_since > timeout_s:
                raise TimeoutError(f"rig '{rig}': no {kind} from the bridge for {timeout_s} s")
            time.sleep(0.001)
            continue
        quiet_since = time.monotonic()
        try:
            _, recs = bridge.decode(s.payload.to_bytes(), bridge.KEYS[kind])
        except bridge.WireError:
            continue
        yield recs


def _chunk(arrays, kind, block):
    """Blocks of ``block`` rows from a stream of record arrays, gaps and restarts from seq."""
    buf = np.zeros(block, np.dtype(SERVICES[kind]))
    n, last, gaps, restarted = 0, None, [], False
    for recs in arrays:
        for r in recs:
            seq = int(r["seq"])
            if last is not None and seq <= last:
                if n:
                    yield Block(kind, buf[:n], gaps, restarted)
                    n, gaps = 0, []
                restarted, last = True, None
            if last is not None and seq > last + 1:
                gaps.append((last + 1, seq - last - 1))
            buf[n] = r
            last, n = seq, n + 1
            if n == block:
                yield Block(kind, buf, gaps, restarted)
                n, gaps, restarted = 0, [], False
