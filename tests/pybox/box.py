#!/usr/bin/env python3
"""pybox: an I/O box for the modalrt cRIO link, protocol version 1.

Written from docs/crio-protocol.md alone (Python 3.11, standard library only). The box owns
the tick: it samples its own plant, sends one sample frame per tick over UDP, applies the
newest valid command at each tick, runs the watchdog of § 6 (consecutive and windowed late,
ramp in counts, latch until START), honours STOP, rejects a second client as busy and
refuses a wrong version, rate or layout. In lockstep (§ 7) it produces sample k + 1 only
when the command answering k arrived, or after its announced wait.

The plant: input i (sensor1..sensor<n>, acc) reads a first-order low-pass of a fixed linear
combination of the outputs (act1..act<n>, stack), plus optional seeded Gaussian noise and a
sine disturbance; it is reset at the start of every session, so a lockstep session is
bit-reproducible.

    python3 tests/pybox/box.py --listen 127.0.0.1:47800            # 10 kHz, lockstep at any speed
    python3 tests/pybox/box.py --rate-hz 1000 --rt-prio 60         # real time that Python can hold
    modalrt crio conformance --address 127.0.0.1:47800 [--lockstep] [--rig R.toml]

A tick costs this box ~35 us of CPU plus ~15 us per command received, so 10 kHz real time is
not held on a shared host (ticks are then skipped, with status bit 0); 1 kHz is. --trace
writes what the box sent and drove, per tick, at the end of each session (kept in memory).
A one-line summary goes to stderr at the end of every session; SIGTERM/SIGINT end cleanly.
"""

import argparse
import ctypes
import gc
import math
import os
import random
import secrets
import select
import signal
import socket
import struct
import sys
import time

U64MAX = (1 << 64) - 1
U32MAX = (1 << 32) - 1
pc = time.perf_counter_ns  # CLOCK_MONOTONIC on Linux: the box's clock

# ---------------------------------------------------------------- CRC32C (§ 1), sliced 4 bytes
_P = 0x82F63B78
_T = []
for _i in range(256):
    _c = _i
    for _ in range(8):
        _c = (_c >> 1) ^ _P if _c & 1 else _c >> 1
    _T.append(_c)


def _adv(c, n):  # n zero bytes through the CRC register
    for _ in range(n):
        c = _T[c & 0xFF] ^ (c >> 8)
    return c


_A0, _A1, _B0, _B1 = ([_adv(x << s, 4) for x in range(256)] for s in (0, 8, 16, 24))
_TA = [_A0[x & 0xFF] ^ _A1[x >> 8] for x in range(65536)]  # low 16 bits of a word
_TB = [_B0[x & 0xFF] ^ _B1[x >> 8] for x in range(65536)]  # high 16 bits


def crc32c(data, c=0xFFFFFFFF):
    """CRC32C of data; c: the register after a prefix (crc32c(prefix) ^ 0xFFFFFFFF)."""
    mv = memoryview(data)
    n4 = len(mv) & ~3
    for w in mv[:n4].cast("I"):
        c ^= w
        c = _TA[c & 0xFFFF] ^ _TB[c >> 16]
    for b in mv[n4:]:
        c = _T[(c ^ b) & 0xFF] ^ (c >> 8)
    return c ^ 0xFFFFFFFF


assert crc32c(b"123456789") == 0xE3069283

# ---------------------------------------------------------------- control messages (§ 3)
HELLO, ACCEPT, REJECT, START, STOP, FAULT = 1, 2, 3, 4, 5, 6
FIXED_PAYLOAD = {HELLO: 56, REJECT: 132, START: 16, STOP: 8, FAULT: 136}
HDR = struct.Struct("<4sHHI")
HELLO_S = struct.Struct("<HHIHHHHQ32s")
ACCEPT_S = struct.Struct("<QQIHHHHHHIIQ")
ENTRY_S = struct.Struct("<16s8sBB6xdd")
REJECT_S = struct.Struct("<HH128s")
START_S = struct.Struct("<QB7x")
STOP_S = struct.Struct("<Q")
FAULT_S = struct.Struct("<QHHIQ112s")
R_VERSION, R_RATE, R_LAYOUT, R_BUSY, R_OTHER = 1, 2, 3, 4, 5
F_WD_CONSEC, F_WD_LATE = 1, 2

# ---------------------------------------------------------------- data frames (§ 5)
SAMPLE_HDR = struct.Struct("<4sBBHQQQIIQ")  # 48 bytes
CMD_HDR = struct.Struct("<4sBBHQQQQ")  # 40 bytes
ST_OVERRUN, ST_SAT, ST_WATCHDOG, ST_ESTOP, ST_LOCKSTEP = 1, 2, 4, 8, 16


def frame_len(header, n):
    return (header + 2 * n + 3) // 4 * 4 + 4


def control_msg(mtype, payload):
    body = HDR.pack(b"MRTC", 1, mtype, len(payload)) + payload
    return body + struct.pack("<I", crc32c(body))


class ProtocolError(Exception):
    pass


class ControlReader:
    """Incremental reader of control messages: feed bytes, get whole (type, payload)s."""

    def __init__(self):
        self.buf = bytearray()

    def feed(self, data):
        self.buf += data
        out = []
        while True:
            b = self.buf
            head = bytes(b[:4])
            if head != b"MRTC"[: len(head)]:
                raise ProtocolError("bad magic")
            if len(b) < 12:
                return out
            _, version, mtype, plen = HDR.unpack_from(b)
            if version != 1:
                raise ProtocolError(f"bad version {version}")
            if mtype in FIXED_PAYLOAD:
                if plen != FIXED_PAYLOAD[mtype]:
                    raise ProtocolError(f"bad length {plen} for type {mtype}")
            elif mtype == ACCEPT:  # a box's message: bounded by 64 + 64 channels
                if plen < 48 or (plen - 48) % 48 or (plen - 48) // 48 > 128:
                    raise ProtocolError(f"bad length {plen} for ACCEPT")
            else:
                raise ProtocolError(f"bad type {mtype}")
            total = 12 + plen + 4
            if len(b) < total:
                return out
            (crc,) = struct.unpack_from("<I", b, total - 4)
            if crc32c(b[: total - 4]) != crc:
                raise ProtocolError("bad CRC")
            out.append((mtype, bytes(b[12 : total - 4])))
            del b[:total]


# ---------------------------------------------------------------- channel map (§ 4)
def channel_map(n_patch, ai_bits, range_v):
    ins = [f"sensor{i + 1}" for i in range(n_patch)] + ["acc"]
    outs = [f"act{i + 1}" for i in range(n_patch)] + ["stack"]
    return [(n, "V", 0, ai_bits, -range_v, range_v) for n in ins] + [
        (n, "V", 1, 16, -range_v, range_v) for n in outs
    ]


def map_bytes(entries):
    return b"".join(ENTRY_S.pack(n.encode(), u.encode(), k, b, lo, hi) for n, u, k, b, lo, hi in entries)


def fnv1a64(data):
    h = 0xCBF29CE484222325
    for b in data:
        h = ((h ^ b) * 0x100000001B3) & U64MAX
    return h


def text(s, n):
    return s.encode()[:n]


# ---------------------------------------------------------------- the plant
class Plant:
    """y[k+1] = a y[k] + (1 - a) (M u[k] + d[k]) + noise; input counts read y[k]."""

    def __init__(self, entries, n_ai, rate, cutoff_hz, noise_v, seed, sine_v, sine_hz):
        self.ins, self.outs = entries[:n_ai], entries[n_ai:]
        n_ao = len(self.outs)
        n = n_ai - 1  # patch pairs
        self.M = []
        for i in range(n_ai):
            row = []
            for j in range(n_ao):
                if i < n:  # sensor i: its own patch, a little of its neighbours and the stack
                    w = 0.8 if j == i else (0.2 if j == n_ao - 1 else 0.1 / (1 + abs(i - j)))
                else:  # acc: everything, the stack most
                    w = 0.5 if j == n_ao - 1 else 0.05 * (j + 1)
                row.append(w)
            self.M.append(row)
        self.a = math.exp(-2 * math.pi * cutoff_hz / rate)
        self.noise, self.seed = noise_v, seed
        self.sine_v, self.sine_w = sine_v, 2 * math.pi * sine_hz / rate
        self.in_scale = [(2.0 ** b) / (hi - lo) for _, _, _, b, lo, hi in self.ins]
        self.in_mid = [(lo + hi) / 2 for _, _, _, _, lo, hi in self.ins]
        self.in_lim = [(-(1 << (b - 1)), (1 << (b - 1)) - 1) for _, _, _, b, _, _ in self.ins]
        self.out_lsb = [(hi - lo) / 2.0 ** b for _, _, _, b, lo, hi in self.outs]
        self.out_mid = [(lo + hi) / 2 for _, _, _, _, lo, hi in self.outs]
        self.reset()

    def reset(self):
        self.y = [0.0] * len(self.ins)
        self.drive = [0.0] * len(self.ins)
        self.rng = random.Random(self.seed)
        self.last_out = None

    def set_outputs(self, counts):
        if counts == self.last_out:
            return
        self.last_out = list(counts)
        u = [m + c * q for c, q, m in zip(counts, self.out_lsb, self.out_mid)]
        self.drive = [sum(w * x for w, x in zip(row, u)) for row in self.M]

    def sample(self, k):
        """Input counts at tick k, then advance the state with the outputs held at k."""
        out = []
        for v, s, m, (cmin, cmax) in zip(self.y, self.in_scale, self.in_mid, self.in_lim):
            c = math.floor((v - m) * s + 0.5)
            out.append(cmin if c < cmin else cmax if c > cmax else c)
        a, b = self.a, 1.0 - self.a
        dist = self.sine_v * math.sin(self.sine_w * k) if self.sine_v else 0.0
        if self.noise:
            g, sd = self.rng.gauss, self.noise
            self.y = [a * y + b * (d + dist) + g(0.0, sd) for y, d in zip(self.y, self.drive)]
        else:
            self.y = [a * y + b * (d + dist) for y, d in zip(self.y, self.drive)]
        return out


# ---------------------------------------------------------------- connections
class Conn:
    def __init__(self, sock, deadline):
        self.sock, self.deadline = sock, deadline
        self.reader = ControlReader()
        self.peer = sock.getpeername()[0]
        self.out = b""

    def fileno(self):
        return self.sock.fileno()


class Session:
    def __init__(self, box, conn, hello):
        self.id = secrets.randbits(64) or 1
        self.conn, self.box = conn, box
        _, flags, _, _, _, self.udp_port, _, _, name = hello
        self.client_name = name.rstrip(b"\0").decode(errors="replace")
        self.lockstep = bool(flags & 1)
        self.dest = (conn.peer, self.udp_port)
        self.state = "accepted"  # -> running -> (ended)
        self.deadline = pc() + 2_000_000_000
        self.seq = 0  # the next sample's seq
        self.applied = (-1, -1)  # (ack_seq, seq) of the command the outputs hold; -1: none
        self.held = [0] * box.n_ao
        self.outputs = [0] * box.n_ao
        self.ramp_start = None  # the seq of the ramp's tick i = 1; None: not ramping
        self.ramp_from = None  # the held counts the ramp starts from
        self.latched = False
        self.ending = None  # the reason once STOP/close/signal began the final ramp
        self.pending = None  # newest valid command since the last tick
        self.answered_last = False  # lockstep: the command answering the last sample came
        self.high_cmd = -1
        self.sent = [0] * 65536  # the real time each sample left, by seq & 0xFFFF
        self.consec = 0
        self.win = bytearray(box.W)
        self.win_sum = self.win_pos = 0
        self.trace = []
        self.c = dict(samples=0, applied=0, trips=0, missing=0, late=0, overruns=0, skipped=0,
                      foreign=0, truncated=0, bad_magic=0, bad_version=0, wrong_kind=0,
                      bad_crc=0, wrong_session=0, duplicate=0, stale=0, gap=0, future=0,
                      latched_cmds=0, clears=0)


class Box:
    def __init__(self, args):
        self.a = args
        host, _, port = args.listen.rpartition(":")
        self.host, self.port = host or "127.0.0.1", int(port)
        self.rate = args.rate_hz
        self.entries = channel_map(args.patches, args.ai_bits, args.range_v)
        self.n_ai = self.n_ao = args.patches + 1
        self.map = map_bytes(self.entries)
        self.hash = fnv1a64(self.map)
        self.K, self.P, self.R = args.watchdog_k, args.watchdog_permille, args.watchdog_ramp
        self.W = args.watchdog_window or min(65536, max(1, self.rate))
        self.period_ns = 1_000_000_000 // self.rate
        self.late_rt = args.late_after_ns or max(1, self.period_ns)
        self.late_ls = int(args.lockstep_wait_ms * 1_000_000)
        self.out_lim = [(-(1 << (b - 1)), (1 << (b - 1)) - 1) for _, _, _, b, _, _ in self.entries[self.n_ai:]]
        self.plant = Plant(self.entries, self.n_ai, self.rate, args.cutoff_hz, args.noise,
                           args.seed, args.sine_v, args.sine_hz)
        self.sample_len = frame_len(48, self.n_ai)
        self.cmd_len = frame_len(40, self.n_ao)
        self.sample_buf = bytearray(self.sample_len)
        self.sample_s = struct.Struct(f"<{self.n_ai}h")
        self.cmd_s = struct.Struct(f"<{self.n_ao}h")
        self.lsock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.lsock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.lsock.bind((self.host, self.port))
        self.lsock.listen(16)
        self.lsock.setblocking(False)
        self.usock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.usock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.usock.bind((self.host, args.udp_port))
        self.usock.setblocking(False)
        self.udp_port = self.usock.getsockname()[1]
        self.pending_conns = []  # connected, no HELLO yet
        self.closing = []  # (sock, deadline): REJECTed / ended, draining until EOF
        self.session = None
        self.stop = False
        self.trace = open(args.trace, "w") if args.trace else None
        if self.trace:
            cols = [e[0] for e in self.entries]
            self.trace.write("session,seq,box_time_ns,status,reply_ns,applied_ack,"
                             + ",".join(cols) + "\n")
        self.log(f"listening on {self.host}:{self.port} (UDP {self.udp_port}), {self.rate} Hz, "
                 f"{self.n_ai} in / {self.n_ao} out, ai {args.ai_bits} bits, +-{args.range_v} V, "
                 f"hash {self.hash:016x}, K={self.K} P={self.P} W={self.W} R={self.R}")

    def log(self, msg):
        print(f"pybox: {msg}", file=sys.stderr, flush=True)

    # ------------------------------------------------------------ control connection
    def control_fds(self):
        fds = [c.sock for c in self.pending_conns] + [s for s, _ in self.closing]
        s = self.session
        if s is not None and s.conn is not None:
            fds.append(s.conn.sock)
        if s is None or not s.ending:  # while ramping down, let the next client wait in the backlog
            fds.append(self.lsock)
        return fds

    def poll_control(self, timeout=0.0):
        try:
            r, _, _ = select.select(self.control_fds(), [], [], timeout)
        except (OSError, ValueError):
            r = []
        for sock in r:
            self.on_readable(sock)
        self.check_deadlines()

    def on_readable(self, sock):
        s = self.session
        if sock is self.lsock:
            for _ in range(16):  # all that wait, so a burst does not overflow the backlog
                try:
                    cs, _ = self.lsock.accept()
                    cs.setblocking(False)
                    cs.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                    conn = Conn(cs, pc() + 2_000_000_000)
                except OSError:
                    break
                if s is not None:
                    self.reject(conn, R_BUSY, "busy: another session is live")
                else:
                    self.pending_conns.append(conn)
            # a flood of connections must not exhaust descriptors (select's FD_SETSIZE): oldest go
            while len(self.pending_conns) > 16:
                self.pending_conns.pop(0).sock.close()
            while len(self.closing) > 32:
                self.closing.pop(0)[0].close()
            return
        for i, (cs, _) in enumerate(self.closing):
            if cs is sock:
                try:
                    if cs.recv(4096):
                        return
                except BlockingIOError:
                    return
                except OSError:
                    pass
                cs.close()
                del self.closing[i]
                return
        conn = next((c for c in self.pending_conns if c.sock is sock), None)
        if conn is None and s is not None and s.conn is not None and s.conn.sock is sock:
            conn = s.conn
        if conn is None:
            return
        try:
            data = sock.recv(4096)
            if not data:
                raise ProtocolError("connection closed")
            msgs = conn.reader.feed(data)
        except BlockingIOError:
            return
        except (OSError, ProtocolError) as e:
            self.drop(conn, str(e))
            return
        for mtype, payload in msgs:
            if conn in self.pending_conns:
                if mtype == HELLO:
                    self.pending_conns.remove(conn)
                    self.on_hello(conn, payload)
                    return
            elif s is not None and conn is s.conn:
                self.on_session_msg(s, mtype, payload)
                if s.conn is None:
                    return
            # anything else: well formed but unexpected in this state, ignored (§ 3)

    def drop(self, conn, why):
        if conn in self.pending_conns:
            self.pending_conns.remove(conn)
            self.close_gracefully(conn.sock)
            return
        s = self.session
        if s is not None and conn is s.conn:
            self.close_gracefully(conn.sock)
            s.conn = None
            if s.state == "accepted":
                self.end_session(f"control connection: {why}")
            else:
                self.begin_ending(s, f"control connection: {why}")

    def close_gracefully(self, sock):
        try:
            sock.shutdown(socket.SHUT_WR)
        except OSError:
            pass
        self.closing.append((sock, pc() + 1_000_000_000))

    def send_ctrl(self, conn, data):
        try:
            conn.sock.send(conn.out + data)  # tiny messages: a full send buffer means a dead peer
            conn.out = b""
        except BlockingIOError:
            conn.out += data
        except OSError as e:
            self.log(f"control send failed: {e}")

    def reject(self, conn, code, reason):
        self.log(f"REJECT {code} to {conn.peer}: {reason}")
        self.send_ctrl(conn, control_msg(REJECT, REJECT_S.pack(code, 0, text(reason, 128))))
        self.close_gracefully(conn.sock)

    def check_deadlines(self):
        now = pc()
        for c in [c for c in self.pending_conns if now > c.deadline]:
            self.log(f"no HELLO from {c.peer} within 2 s: closing")
            self.pending_conns.remove(c)
            self.close_gracefully(c.sock)
        for cs, d in [x for x in self.closing if now > x[1]]:
            cs.close()
            self.closing.remove((cs, d))
        s = self.session
        if s is not None and s.state == "accepted" and now > s.deadline:
            self.log("no START within 2 s of ACCEPT: closing")
            self.close_gracefully(s.conn.sock)
            s.conn = None
            self.end_session("no START")

    def on_hello(self, conn, payload):
        h = HELLO_S.unpack(payload)
        protocol, flags, rate, n_ai, n_ao, udp_port, _, layout_hash, _ = h
        if self.session is not None:
            return self.reject(conn, R_BUSY, "busy: another session is live")
        if self.a.accept_anything:  # testing aid: the client's own ACCEPT check must catch it
            pass
        elif protocol != 1:
            return self.reject(conn, R_VERSION, f"protocol {protocol} not spoken: this box speaks 1")
        elif rate != self.rate:
            return self.reject(conn, R_RATE, f"the box runs at {self.rate} Hz, not {rate} Hz")
        elif n_ai != self.n_ai or n_ao != self.n_ao:
            return self.reject(conn, R_LAYOUT, f"the box has {self.n_ai} inputs / {self.n_ao} "
                               f"outputs, the client asks for {n_ai} / {n_ao}")
        elif layout_hash != self.hash:
            return self.reject(conn, R_LAYOUT, f"layout hash {layout_hash:016x} differs from "
                               f"the box's {self.hash:016x}")
        elif udp_port == 0:
            return self.reject(conn, R_OTHER, "udp_port 0")
        s = self.session = Session(self, conn, h)
        s.crc_prefix = crc32c(struct.pack("<4sBBHQ", b"MRTS", 1, 1, self.n_ai, s.id)) ^ 0xFFFFFFFF
        late = self.late_ls if s.lockstep else self.late_rt
        payload = ACCEPT_S.pack(s.id, pc(), self.rate, self.n_ai, self.n_ao, self.udp_port,
                                self.K, self.P, self.R, self.W, late, self.hash) + self.map
        self.send_ctrl(conn, control_msg(ACCEPT, payload))
        self.log(f"ACCEPT session {s.id:016x} to '{s.client_name}' at {conn.peer}, UDP "
                 f"{udp_port}{', lockstep' if s.lockstep else ''}")

    def on_session_msg(self, s, mtype, payload):
        if mtype == START:
            sid, flags = START_S.unpack(payload)
            if sid != s.id:
                return
            if bool(flags & 1) != s.lockstep:
                self.log("START's lockstep bit differs from HELLO's: HELLO's holds")
            if s.state == "accepted":
                s.state = "running"
            elif s.latched and not s.ending:
                s.latched = False  # from the next tick on, commands reach the outputs again
                s.pending, s.answered_last = None, False
                s.consec, s.win_sum, s.win_pos = 0, 0, 0
                s.win = bytearray(self.W)
                s.c["clears"] += 1
                self.log(f"START clears the latch after seq {s.seq - 1}")
        elif mtype == STOP:
            (sid,) = STOP_S.unpack(payload)
            if sid != s.id:
                return
            if s.state == "accepted":
                self.close_gracefully(s.conn.sock)
                s.conn = None
                self.end_session("STOP before START")
            else:
                self.begin_ending(s, "STOP")

    # ------------------------------------------------------------ commands (§ 5.3)
    def drain_udp(self, s):
        us, cmd_len = self.usock, self.cmd_len
        while True:
            try:
                data, addr = us.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            now = pc()
            c = s.c
            if addr[0] != s.dest[0]:
                c["foreign"] += 1
            elif len(data) != cmd_len:
                c["truncated"] += 1
            elif data[0:4] != b"MRTK":
                c["bad_magic"] += 1
            elif data[4] != 1:
                c["bad_version"] += 1
            elif data[5] != 2 or data[6] | (data[7] << 8) != self.n_ao:
                c["wrong_kind"] += 1
            elif crc32c(memoryview(data)[:-4]) != int.from_bytes(data[-4:], "little"):
                c["bad_crc"] += 1
            else:
                _, _, _, _, session, seq, ack, _ = CMD_HDR.unpack_from(data)
                if session != s.id:
                    c["wrong_session"] += 1
                elif seq <= s.high_cmd:
                    c["duplicate" if seq == s.high_cmd else "stale"] += 1
                else:
                    if seq > s.high_cmd + 1:
                        c["gap"] += 1
                    s.high_cmd = seq
                    if ack >= s.seq:  # answers a sample not sent yet
                        c["future"] += 1
                        continue
                    if s.latched or s.ending:
                        c["latched_cmds"] += 1
                    p = s.pending
                    if p is None or (ack, seq) > (p[0], p[1]):
                        reply = now - s.sent[ack & 0xFFFF] if s.seq - ack <= 65536 else U32MAX
                        s.pending = (ack, seq, self.cmd_s.unpack_from(data, 40), reply)
                    if ack == s.seq - 1:
                        s.answered_last = True

    # ------------------------------------------------------------ the tick (§§ 5, 6)
    def tick(self, s, now, box_time, overrun=False):
        k = s.seq
        status = ST_LOCKSTEP if s.lockstep else 0
        if overrun:
            status |= ST_OVERRUN
        cand, s.pending, s.answered_last = s.pending, None, False
        reply = U32MAX
        fault = None
        if not (s.latched or s.ending):
            prev_ack = s.applied[0]
            answered = cand is not None and cand[0] > prev_ack
            late = False
            if cand is not None and (cand[0], cand[1]) > s.applied:
                ack, cseq, counts, rep = cand
                late = rep > (self.late_ls if s.lockstep else self.late_rt)
                held = []
                for v, (lo, hi) in zip(counts, self.out_lim):
                    if v < lo or v > hi:
                        status |= ST_SAT
                        v = lo if v < lo else hi
                    held.append(v)
                s.held, s.applied = held, (ack, cseq)
                reply = rep if rep < U32MAX - 1 else U32MAX - 1
                s.ramp_start = None  # a command after a cleared latch ends the ramp/zero hold
                s.c["applied"] += 1
            if k > 0:  # at seq 0 there was no sample to answer
                bad = (not answered) or late
                s.c["missing" if not answered else "late"] += bad
                s.consec = s.consec + 1 if bad else 0
                s.win_sum += bad - s.win[s.win_pos]
                s.win[s.win_pos] = bad
                s.win_pos = (s.win_pos + 1) % self.W
                if s.consec >= self.K:
                    fault = (F_WD_CONSEC, f"watchdog: {s.consec} consecutive missing or late commands")
                elif s.win_sum * 1000 > self.P * self.W:
                    fault = (F_WD_LATE, f"watchdog: {s.win_sum} of the last {self.W} ticks missing or late")
                if fault:
                    s.latched = True
                    s.c["trips"] += 1
                    if s.ramp_start is None:  # (a ramp still running after a clear goes on)
                        s.ramp_start, s.ramp_from = k, s.held
        elif s.ending and s.ramp_start is None:  # STOP / closed: the ramp starts at this tick
            s.ramp_start, s.ramp_from = k, s.held
        if s.ramp_start is not None:
            # i counts seqs, so ticks the box skipped (overrun) count too: as io rebuilds it (§ 13)
            R = self.R
            i = min(k - s.ramp_start + 1, R)
            # c * (R - i) / R truncating toward zero, in integers
            s.outputs = [(c * (R - i) // R) if c >= 0 else -((-c) * (R - i) // R) for c in s.ramp_from]
            status |= ST_WATCHDOG
        else:
            s.outputs = s.held
        self.plant.set_outputs(s.outputs)
        counts = self.plant.sample(k)
        ack = s.applied[0] if s.applied[0] >= 0 else U64MAX
        buf = self.sample_buf
        SAMPLE_HDR.pack_into(buf, 0, b"MRTS", 1, 1, self.n_ai, s.id, k, box_time, status, reply, ack)
        self.sample_s.pack_into(buf, 48, *counts)
        # bytes 0-15 (magic ... session) are the session's: start from their CRC register
        struct.pack_into("<I", buf, self.sample_len - 4, crc32c(memoryview(buf)[16:-4], s.crc_prefix))
        try:
            self.usock.sendto(buf, s.dest)
        except OSError:
            pass
        s.sent[k & 0xFFFF] = pc() if s.lockstep else now
        s.seq = k + 1
        s.c["samples"] += 1
        if self.trace:
            s.trace.append((k, box_time, status, reply, ack, counts, s.outputs))
        if fault and s.conn is not None:
            code, msg = fault
            self.send_ctrl(s.conn, control_msg(FAULT, FAULT_S.pack(s.id, code, 0, 0, k, text(msg, 112))))
            self.log(f"FAULT {code} at seq {k}: {msg}")
        if s.ending and s.ramp_start is not None and k - s.ramp_start + 1 >= self.R:
            self.end_session(s.ending)

    def begin_ending(self, s, why):
        if s.ending:
            return
        s.ending = why
        if s.lockstep or s.state != "running":  # lockstep: outputs to zero at once (§ 6)
            self.end_session(why)
        elif s.ramp_start is not None and s.seq - s.ramp_start >= self.R:  # already at zero
            self.end_session(why)

    def end_session(self, why):
        s, self.session = self.session, None
        if s is None:
            return
        if s.conn is not None:
            self.close_gracefully(s.conn.sock)
            s.conn = None
        c = s.c
        bad = {k: c[k] for k in ("foreign", "truncated", "bad_magic", "bad_version", "wrong_kind",
                                 "bad_crc", "wrong_session", "duplicate", "stale", "future") if c[k]}
        self.log(f"session {s.id:016x} ended ({why}): samples {c['samples']}, commands applied "
                 f"{c['applied']}, watchdog trips {c['trips']} (cleared {c['clears']}), missing "
                 f"{c['missing']}, late {c['late']}, overruns {c['overruns']} ({c['skipped']} ticks "
                 f"skipped), command gaps {c['gap']}, ignored while latched {c['latched_cmds']}, "
                 f"rejected frames {bad or 0}")
        if self.trace and s.trace:
            w = self.trace.write
            for k, t, st, rep, ack, ins, outs in s.trace:
                w(f"{s.id},{k},{t},{st},{rep},{ack},{','.join(map(str, ins))},{','.join(map(str, outs))}\n")
            self.trace.flush()
        s.trace = []
        gc.enable()

    # ------------------------------------------------------------ the loops
    def run(self):
        while not self.stop:
            s = self.session
            if s is not None and s.state == "running":
                gc.disable()
                self.plant.reset()
                while True:  # stale datagrams of an earlier session
                    try:
                        self.usock.recv(2048)
                    except OSError:
                        break
                (self.run_lockstep if s.lockstep else self.run_realtime)(s)
            else:
                self.poll_control(0.05)
        if self.session is not None:
            self.end_session("signal")
        for c in self.pending_conns:
            c.sock.close()
        for cs, _ in self.closing:
            cs.close()
        self.lsock.close()
        self.usock.close()

    def run_realtime(self, s):
        rate, us, spin = self.rate, self.usock, self.a.spin_us * 1000
        poll_every = max(1, min(1024, rate // 500))  # ~2 ms: well inside the 1024 ticks of § 3.4
        t0 = pc() + self.period_ns
        n = 0
        while self.session is s:
            deadline = t0 + s.seq * 1_000_000_000 // rate
            while True:
                self.drain_udp(s)
                now = pc()
                rem = deadline - now
                if rem <= 0:
                    break
                if rem > spin:
                    try:
                        select.select([us], [], [], (rem - spin) / 1e9)
                    except (OSError, InterruptedError):
                        pass
            overrun = False
            late_by = now - deadline
            if late_by >= self.period_ns and s.seq == 0:  # frames begin at seq 0 (§ 3.4): re-base
                t0 = now
            elif late_by >= self.period_ns:  # the box missed whole ticks: their seqs are skipped
                skip = late_by // self.period_ns
                s.seq += skip
                s.c["overruns"] += 1
                s.c["skipped"] += skip
                overrun = True
            self.tick(s, now, now, overrun)
            n += 1
            if n % poll_every == 0 and self.session is s:
                self.poll_control(0.0)
                if self.stop and self.session is s:
                    self.begin_ending(s, "signal")

    def run_lockstep(self, s):
        t0 = pc()
        while self.session is s:
            box_time = t0 + s.seq * 1_000_000_000 // self.rate  # lockstep: a clock of sample periods
            self.tick(s, pc(), box_time)
            if self.session is not s:
                return
            wait_end = s.sent[(s.seq - 1) & 0xFFFF] + self.late_ls
            while self.session is s and not s.answered_last:
                rem = wait_end - pc()
                if rem <= 0:
                    break
                fds = self.control_fds() + [self.usock]
                try:
                    r, _, _ = select.select(fds, [], [], min(rem / 1e9, 0.05))
                except (OSError, ValueError):
                    r = []
                for sock in r:
                    if sock is self.usock:
                        self.drain_udp(s)
                    else:
                        self.on_readable(sock)
                self.check_deadlines()
                if self.stop and self.session is s:
                    self.begin_ending(s, "signal")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] + " Written from "
                                 "docs/crio-protocol.md alone.", formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--listen", default="127.0.0.1:47800", help="TCP control address HOST:PORT")
    ap.add_argument("--udp-port", type=int, default=0, help="UDP command port (0: any free one)")
    ap.add_argument("--rate-hz", type=int, default=10000, help="the box's sample rate")
    ap.add_argument("--patches", type=int, default=4, help="collocated patch pairs n (n+1 in, n+1 out)")
    ap.add_argument("--ai-bits", type=int, default=16, choices=range(2, 17), metavar="2..16",
                    help="input converter bits")
    ap.add_argument("--range-v", type=float, default=10.0, help="converter range +-V")
    ap.add_argument("--watchdog-k", type=int, default=20, help="K: consecutive missing/late ticks that trip")
    ap.add_argument("--watchdog-permille", type=int, default=100, help="P: late per mille of the window that trips")
    ap.add_argument("--watchdog-window", type=int, default=0, help="W in samples (0: one second, at most 65536)")
    ap.add_argument("--watchdog-ramp", type=int, default=50, help="R: ramp to zero over R ticks")
    ap.add_argument("--late-after-ns", type=int, default=0, help="real time: late after (0: one period)")
    ap.add_argument("--lockstep-wait-ms", type=float, default=400.0, help="lockstep: wait for a command")
    ap.add_argument("--cutoff-hz", type=float, default=50.0, help="plant low-pass corner")
    ap.add_argument("--noise", type=float, default=0.0, help="plant noise std [V]")
    ap.add_argument("--sine-v", type=float, default=0.0, help="sine disturbance amplitude [V] through the plant")
    ap.add_argument("--sine-hz", type=float, default=7.0, help="sine disturbance frequency")
    ap.add_argument("--seed", type=int, default=1, help="noise seed")
    ap.add_argument("--spin-us", type=int, default=None,
                    help="busy-wait the last N us before a tick (default 2000, i.e. spin at >= 500 Hz: "
                    "sleeps can wake ms late; with --rt-prio 100)")
    ap.add_argument("--rt-prio", type=int, default=0,
                    help="run under SCHED_FIFO at this priority (needs the privilege; 0: don't)")
    ap.add_argument("--accept-anything", action="store_true",
                    help="testing aid: ACCEPT any HELLO with the box's own rate and map (no REJECT 1-3)")
    ap.add_argument("--trace", help="write every sample frame sent (counts in and out) to this CSV")
    a = ap.parse_args()
    if not (1 <= a.rate_hz <= 100000 and 1 <= a.watchdog_k <= 65535 and 1 <= a.watchdog_ramp <= 65535
            and 0 <= a.watchdog_permille <= 1000 and 0 <= a.watchdog_window <= 65536
            and 1 <= a.patches <= 63 and 1 <= a.lockstep_wait_ms <= 4294):
        ap.error("a setting is out of its range")
    try:
        ctypes.CDLL(None).prctl(29, 1000, 0, 0, 0)  # PR_SET_TIMERSLACK 1 us: finer sleeps
    except Exception:
        pass
    if a.rt_prio:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(a.rt_prio))
        except (OSError, AttributeError) as e:
            print(f"pybox: warning: SCHED_FIFO {a.rt_prio}: {e}", file=sys.stderr)
    if a.spin_us is None:  # an RT task wakes on time; spinning at RT priority gets throttled
        a.spin_us = 100 if a.rt_prio else 2000
    box = Box(a)

    def on_signal(sig, _):
        box.stop = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    box.run()
    box.log("exit")


if __name__ == "__main__":
    main()
