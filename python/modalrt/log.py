"""The MRTLOG reader in numpy (log format 2, ``src/log/format.rs`` and the README's § Log).

``read_log(path)`` reads a log directory (every ``log-<index>.mrtlog`` in order) or one file and
returns a :class:`Log`: a mapping from the CSV export's column names (``seq``, ``t_sample_ns``,
``act1``…, ``stack``, ``sensor1``…, ``acc``, ``modal_y1``…, ``modal_u1``…, ``param_version``,
``t_cmd_rx_ns``, ``t_cmd_tx_ns``, ``flags``, ``has_command``) to numpy arrays, with the gaps,
events and parameter sets beside them and the same accounting as ``modalrt log verify``.

Every file header's CRC is checked, and so are every chunk header's and payload's CRCs. A damaged payload is
skipped by its intact header's length, a damaged header by searching for the next chunk magic;
the samples lost with them are listed as ``unaccounted`` (never silently missing), and a
directory mixing two runs is refused. Files are memory-mapped: memory is the arrays returned.
"""

import mmap
import os
import struct
import zlib
from collections.abc import Mapping

import numpy as np

FILE_MAGIC = b"MRTLOG01"
VERSION = 3
OLDEST_VERSION = 2
FILE_HEADER_LEN = 88
CHUNK_MAGIC = b"CHNK"
CHUNK_HEADER_LEN = 32
MAX_CHUNK_PAYLOAD = 8 << 20
MAX_EVENT_LEN = 64 << 10
KIND_SAMPLES, KIND_GAP, KIND_EVENT, KIND_KERNEL = 1, 2, 3, 4
U64_MAX = (1 << 64) - 1
INTEGER_TAIL = ("param_version", "t_cmd_rx_ns", "t_cmd_tx_ns", "flags", "has_command")


class LogError(Exception):
    """A log that cannot be read (the message names the file)."""


def columns(n_act, n_sens, n_modal, commands=False):
    """The export's column names for a row layout (``commands``: format version 3, whose rows
    hold the loop's commands ``cmd…``, their excitation ``exc…`` and ``loop_cycle``)."""
    cmd = ([f"cmd{i}" for i in range(1, n_act + 1)] + [f"exc{i}" for i in range(1, n_act + 1)]
           if commands else [])
    return (
        ["seq", "t_sample_ns"]
        + [f"act{i}" for i in range(1, n_act + 1)]
        + ["stack"]
        + [f"sensor{i}" for i in range(1, n_sens + 1)]
        + ["acc"]
        + [f"modal_y{i}" for i in range(1, n_modal + 1)]
        + [f"modal_u{i}" for i in range(1, n_modal + 1)]
        + cmd
        + list(INTEGER_TAIL)
        + (["loop_cycle"] if commands else [])
    )


def row_dtype(n_act, n_sens, n_modal, commands=False):
    """The numpy dtype of one stored row: seq u64, t_sample_ns u64, flags u32, has_command u32,
    param_version u64, t_cmd_rx_ns u64, t_cmd_tx_ns u64, then the f64 signals; version 3 rows
    then loop_cycle u64, cmd f64 × n_act, exc f64 × n_act."""
    head = [("seq", "<u8"), ("t_sample_ns", "<u8"), ("flags", "<u4"), ("has_command", "<u4"),
            ("param_version", "<u8"), ("t_cmd_rx_ns", "<u8"), ("t_cmd_tx_ns", "<u8")]
    signals = columns(n_act, n_sens, n_modal)[2:-len(INTEGER_TAIL)]
    tail = []
    if commands:
        tail = ([("loop_cycle", "<u8")] + [(f"cmd{i}", "<f8") for i in range(1, n_act + 1)]
                + [(f"exc{i}", "<f8") for i in range(1, n_act + 1)])
    return np.dtype(head + [(n, "<f8") for n in signals] + tail)


def _list_files(path):
    """[(index or None, file)] of a directory or one file."""
    if not os.path.isdir(path):
        return [(None, path)]
    try:
        names = os.listdir(path)
    except OSError as e:
        raise LogError(f"{path}: {e.strerror}") from None
    found = []
    for name in names:
        mid = name[4:-7] if name.startswith("log-") and name.endswith(".mrtlog") else ""
        if mid.isdigit() and int(mid) < 1 << 32 and name == f"log-{int(mid):05d}.mrtlog":
            found.append((int(mid), os.path.join(path, name)))
    if not found:
        raise LogError(f"{path}: no log-*.mrtlog files")
    return sorted(found)


def _header(path, b):
    """The file header as a dict, or None for a file too short to hold one."""
    if len(b) < 12 or b[:8] != FILE_MAGIC:
        if len(b) < 8 and FILE_MAGIC.startswith(b):
            return None
        raise LogError(f"{path}: not a modalrt log (bad file magic)")
    version = struct.unpack_from("<I", b, 8)[0]
    if not OLDEST_VERSION <= version <= VERSION:
        raise LogError(f"{path}: format version {version}; this reader reads versions "
                       f"{OLDEST_VERSION} to {VERSION}")
    if len(b) < FILE_HEADER_LEN:
        return None
    if zlib.crc32(b[:84]) != struct.unpack_from("<I", b, 84)[0]:
        raise LogError(f"{path}: damaged file header (CRC)")
    hlen, created_ns = struct.unpack_from("<IQ", b, 12)
    fs_hz, index = struct.unpack_from("<dI", b, 72)
    if hlen != FILE_HEADER_LEN:
        raise LogError(f"{path}: damaged file header (length)")
    if not 0 < fs_hz <= 1e7:
        raise LogError(f"{path}: damaged file header (sample rate)")
    rig = bytes(b[40:72]).split(b"\0")[0]
    if any(b[40 + len(rig):72]):  # NUL-padded, as `FileHeader::decode` requires
        raise LogError(f"{path}: damaged file header (rig)")
    try:
        rig = rig.decode("utf-8")
    except UnicodeDecodeError:
        raise LogError(f"{path}: damaged file header (rig)") from None
    return {"created_ns": created_ns, "run_id": bytes(b[24:40]).hex(), "rig": rig,
            "fs_hz": fs_hz, "file_index": index, "version": version}


_HEADER = np.dtype([("magic", "S4"), ("kind", "u1"), ("n_act", "u1"), ("n_sens", "u1"),
                    ("n_modal", "u1"), ("plen", "<u4"), ("first", "<u8"), ("count", "<u4"),
                    ("hcrc", "<u4"), ("pcrc", "<u4")])
_EMPTY_CRC = zlib.crc32(b"")


def _crc_table():
    t = np.arange(256, dtype=np.uint32)
    for _ in range(8):
        t = np.where(t & 1, (t >> 1) ^ np.uint32(0xEDB88320), t >> 1).astype(np.uint32)
    return t


_CRC_TABLE = _crc_table()


def _crc32_rows(b):
    """zlib.crc32 of every row of a uint8 matrix, vectorized over the rows."""
    crc = np.full(len(b), 0xFFFFFFFF, dtype=np.uint32)
    for i in range(b.shape[1]):
        crc = _CRC_TABLE[(crc ^ b[:, i]) & 0xFF] ^ (crc >> 8)
    return crc ^ np.uint32(0xFFFFFFFF)


def _gap_run(data, pos, n):
    """How many intact gap chunks follow one another from ``pos`` (at most 65 536), and their
    first seqs and counts — many gaps are read as arrays, not one by one."""
    m = min((n - pos) // CHUNK_HEADER_LEN, 1 << 16)
    if m < 64:
        return 0, None, None
    h = np.frombuffer(data, _HEADER, m, pos)
    raw = np.frombuffer(data, np.uint8, m * CHUNK_HEADER_LEN, pos).reshape(m, CHUNK_HEADER_LEN)
    ok = ((h["magic"] == CHUNK_MAGIC) & (h["kind"] == KIND_GAP) & (h["plen"] == 0)
          & (h["pcrc"] == _EMPTY_CRC) & (_crc32_rows(raw[:, :24]) == h["hcrc"]))
    k = m if ok.all() else int(np.argmin(ok))
    return k, h["first"][:k].copy(), h["count"][:k].astype(np.uint64)


class _Scan:
    """The chunks of one mapped file, linear in its size whatever the damage (as
    ``src/log/scan.rs``): yields (kind, first_seq, count, layout, payload offset, length), and
    for a run of gap chunks one ("gaps", firsts, counts, None, 0, 0) with arrays."""

    def __init__(self, data, version=VERSION):
        self.data, self.pos, self.commands = data, FILE_HEADER_LEN, version >= 3
        self.damaged, self.truncated_bytes, self._in_damage = 0, 0, False

    def _mark_damage(self):
        self.damaged += 0 if self._in_damage else 1
        self._in_damage = True

    def __iter__(self):
        data, n = self.data, len(self.data)
        while True:
            if n - self.pos < CHUNK_HEADER_LEN:
                self.truncated_bytes += n - self.pos
                return
            if data[self.pos + 4] == KIND_GAP:
                k, firsts, counts = _gap_run(data, self.pos, n)
                if k:
                    self.pos += k * CHUNK_HEADER_LEN
                    self._in_damage = False
                    yield "gaps", firsts, counts, None, 0, 0
                    continue
            h = data[self.pos:self.pos + CHUNK_HEADER_LEN]
            (kind, n_act, n_sens, n_modal, plen, first, count, hcrc, pcrc) = struct.unpack(
                "<4xBBBBIQIII", h)
            if h[:4] != CHUNK_MAGIC or zlib.crc32(h[:24]) != hcrc or plen > MAX_CHUNK_PAYLOAD:
                self._mark_damage()
                i = data.find(CHUNK_MAGIC, self.pos + 1)
                if i < 0:
                    return
                self.pos = i
                continue
            start = self.pos + CHUNK_HEADER_LEN
            end = start + plen
            if end > n:
                i = data.find(CHUNK_MAGIC, self.pos + len(CHUNK_MAGIC))
                if i >= 0:
                    self._mark_damage()
                    self.pos = i
                    continue
                self.truncated_bytes += n - self.pos
                return
            layout = (n_act, n_sens, n_modal, self.commands)
            ok = (zlib.crc32(memoryview(data)[start:end]) == pcrc
                  and _sizes_fit(kind, plen, count, layout))
            self.pos = end
            self._in_damage = False
            if ok:
                yield kind, first, count, layout, start, plen
            else:
                self.damaged += 1


def _sizes_fit(kind, plen, count, layout):
    """Whether an intact chunk's sizes agree with its kind."""
    if kind == KIND_SAMPLES:
        return count > 0 and count * row_dtype(*layout).itemsize == plen
    if kind == KIND_GAP:
        return plen == 0
    if kind == KIND_KERNEL:  # version 3: where a replay resumes (read by modalrt.replay)
        return layout[3] and count == 1 and plen >= 64 and (plen - 64) % 16 == 0
    return kind == KIND_EVENT and plen <= MAX_EVENT_LEN


class _Accounting:
    """Every seq logged, in a gap, unaccounted or out of order (``src/log/verify.rs``)."""

    def __init__(self):
        self.next, self.ended = None, False
        self.first_seq = self.last_seq = None
        self.unaccounted, self.out_of_order = [], []

    def see(self, first, last):
        if self.first_seq is None:
            self.first_seq = first
        if self.ended or (self.next is not None and first < self.next):
            self.out_of_order.append((first, U64_MAX if self.next is None else self.next))
            return
        if self.next is not None and first > self.next:
            self.unaccounted.append((self.next, first - self.next))
        self.last_seq = last
        self.next = last + 1 if last < U64_MAX else None
        self.ended = self.next is None

    def rows(self, seq):
        """Rows whose seq are ``seq`` (consecutive runs at once)."""
        breaks = np.flatnonzero(np.diff(seq) != 1) + 1
        for run in np.split(seq, breaks):
            a, b = int(run[0]), int(run[-1])
            if self.ended or (self.next is not None and a < self.next):
                for s in run:
                    self.see(int(s), int(s))
            else:
                self.see(a, b)

    def gap(self, first, length):
        if length == 0:
            return
        if first + length - 1 > U64_MAX:
            self.out_of_order.append((first, U64_MAX))
        else:
            self.see(first, first + length - 1)

    def gaps(self, firsts, counts):
        """A run of gap records at once; one by one where any is out of order or empty."""
        last = firsts + (counts - np.uint64(1))
        in_order = (counts.all() and not self.ended and (last >= firsts).all()
                    and (self.next is None or int(firsts[0]) >= self.next)
                    and (firsts[1:] > last[:-1]).all())
        if not in_order:
            for f, c in zip(firsts.tolist(), counts.tolist()):
                self.gap(f, c)
            return
        if self.first_seq is None:
            self.first_seq = int(firsts[0])
        prev = np.concatenate(([self.next if self.next is not None else int(firsts[0])],
                               last[:-1] + np.uint64(1))).astype(np.uint64)
        holes = np.flatnonzero(firsts > prev)
        self.unaccounted.extend(zip(prev[holes].tolist(), (firsts[holes] - prev[holes]).tolist()))
        self.last_seq = int(last[-1])
        self.next = self.last_seq + 1 if self.last_seq < U64_MAX else None
        self.ended = self.next is None


class Log(Mapping):
    """A read log: ``log["sensor1"]`` is a numpy array (the CSV export's columns; f64 signals,
    NaN where a row's layout lacks the channel; uint64 counters and times).

    Attributes: ``fs_hz``, ``rig``, ``run_id`` (32 hex digits), ``created_ns``, ``files``;
    ``gaps`` (k × 2 uint64: first seq, length — samples never received, recorded as such);
    ``events`` [(seq, text)]; ``params`` [{"version", "active_from_seq", "toml"}] (every set
    that answered a logged sample, the TOML as recorded when it was published);
    ``unaccounted`` [(first, length)] (samples lost with damaged chunks), ``crc_errors``,
    ``truncated_bytes``, ``out_of_order``, ``missing_files``.
    """

    def __init__(self, cols, meta):
        self._cols = cols
        self.__dict__.update(meta)

    def __getitem__(self, name):
        return self._cols[name]

    def __iter__(self):
        return iter(self._cols)

    def __len__(self):
        return len(self._cols)

    @property
    def n_samples(self):
        """Rows logged."""
        return self._rows

    def time_s(self):
        """Each row's time from sample 0 [s] (seq / fs_hz)."""
        return self._cols["seq"] / self.fs_hz

    def summary(self):
        """The counts ``modalrt log verify --json`` prints, computed here."""
        widest = getattr(self, "_layout", None)
        return {
            "run_id": self.run_id, "rig": self.rig, "fs_hz": self.fs_hz,
            "samples": self.n_samples, "first_seq": self.first_seq, "last_seq": self.last_seq,
            "channels": None if widest is None else dict(
                zip(("n_act", "n_sens", "n_modal", "commands"), widest)),
            "gap_records": len(self.gaps),
            "gap_samples": int(self.gaps[:, 1].sum(dtype=np.uint64)) if len(self.gaps) else 0,
            "crc_errors": self.crc_errors,
            "unaccounted_samples": sum(n for _, n in self.unaccounted),
            "rows_without_command": self._without_command,
            "events": len(self.events), "kernel_states": self._kernel_states,
            "files": len(self.files),
            "missing_files": self.missing_files, "truncated_bytes": self.truncated_bytes,
            "out_of_order_count": len(self.out_of_order),
            "ended": self.ended, "end_of_run": self.end_of_run,
            "clean_end": self.ended and self.end_of_run is not None,
            "missing_at_end": self._missing_at_end(),
            "missing_at_start": self._missing_at_start(),
        }

    def _missing_at_start(self):
        """Samples io published before the first one the log accounts for (io's seqs are
        consecutive from its last + 1 − what it published; a lower bound where a box skipped)."""
        e = self.end_of_run or {}
        s, n = e.get("io_last_seq"), e.get("io_published")
        if s is None or n is None or self.first_seq is None:
            return 0
        return max(0, self.first_seq - max(0, s + 1 - n))

    def _missing_at_end(self):
        """Samples io published after the last one the log accounts for."""
        s = (self.end_of_run or {}).get("io_last_seq")
        if s is None:
            return 0
        return s + 1 if self.last_seq is None else max(0, s - self.last_seq)

    def __repr__(self):
        return (f"<modalrt.Log {self.rig!r} run {self.run_id}: {self.n_samples} samples at "
                f"{self.fs_hz:g} Hz, {len(self.gaps)} gaps, {len(self.events)} events>")


def _open_files(path):
    """[(file, header, mmap or None)], checking run ids and indices."""
    opened, missing, headerless = [], [], 0
    for index, p in _list_files(path):
        try:
            with open(p, "rb") as f:
                size = os.fstat(f.fileno()).st_size
                data = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) if size else b""
        except OSError as e:
            raise LogError(f"{p}: {e.strerror}") from None
        h = _header(p, data[:FILE_HEADER_LEN])
        if h is None:
            headerless += len(data)
            continue
        if index is not None and index != h["file_index"]:
            raise LogError(f"{p}: its header says it is file {h['file_index']}")
        if opened and opened[0][1]["run_id"] != h["run_id"]:
            raise LogError(f"{p}: run {h['run_id']}, but {opened[0][0]} is run "
                           f"{opened[0][1]['run_id']}: a log directory holds one run")
        if index is not None and opened:
            missing.extend(range(opened[-1][1]["file_index"] + 1, index))
        opened.append((p, h, data))
    return opened, missing, headerless


def read_log(path, columns=None):
    """Reads a log directory or one ``.mrtlog`` file into a :class:`Log`; ``columns``: only
    these are kept (the accounting still covers every row). Memory: the columns returned and,
    while they are joined, one column's pieces; the files are mapped one at a time."""
    path = os.fspath(path)
    opened, missing, headerless = _open_files(path)
    r = _Reader(columns)
    r.truncated = headerless
    for _, h, data in opened:
        r.file(data, h["version"])
        if isinstance(data, mmap.mmap):
            data.close()  # its pages leave this process's memory
    h = opened[0][1] if opened else {}
    meta = {
        "fs_hz": h.get("fs_hz"), "rig": h.get("rig"), "run_id": h.get("run_id"),
        "created_ns": h.get("created_ns"), "files": [p for p, _, _ in opened],
        "missing_files": missing, "gaps": r.all_gaps(),
        "ended": r.end is not None, "end_of_run": r.end[1] if r.end else None,
        "events": r.events, "params": _params(r.first_use, r.events),
        "unaccounted": r.acc.unaccounted, "out_of_order": r.acc.out_of_order,
        "first_seq": r.acc.first_seq, "last_seq": r.acc.last_seq, "crc_errors": r.crc_errors,
        "truncated_bytes": r.truncated, "_layout": r.widest, "_rows": r.n_rows,
        "_without_command": r.without_command, "_kernel_states": r.kernel_states,
    }
    return Log(r.columns(path), meta)


class _Reader:
    """What read_log gathers file by file: the wanted columns of every row chunk (copied, so
    the file can be unmapped), gaps, events, parameter versions and the accounting."""

    def __init__(self, wanted):
        self.wanted = None if wanted is None else list(wanted)
        self.acc, self.pieces, self.events, self.first_use = _Accounting(), [], [], {}
        self.gap_arrays, self.gap_singles = [], []
        self.end = None  # (ended, {"io_published", "io_last_seq"} or None)
        self.widest, self.crc_errors, self.truncated = None, 0, 0
        self.n_rows, self.without_command, self.kernel_states = 0, 0, 0

    def file(self, data, version=VERSION):
        scan = _Scan(data, version)
        for kind, first, count, layout, start, plen in scan:
            if kind == "gaps":
                self._flush_singles()
                self.gap_arrays.append(np.stack((first, count), axis=1))
                self.acc.gaps(first, count)
            elif kind == KIND_SAMPLES:
                self.rows(np.frombuffer(data, row_dtype(*layout), count, start), layout)
            elif kind == KIND_GAP:
                self.gap_singles.append((first, count))
                self.acc.gap(first, count)
            elif kind == KIND_KERNEL:
                self.kernel_states += 1
            else:
                text = bytes(data[start:start + plen]).decode("utf-8", "replace")
                self.events.append((first, text))
                end = end_of_run(text)
                if end is not False:
                    self.end = (True, end)
        self.crc_errors += scan.damaged
        self.truncated += scan.truncated_bytes

    def _flush_singles(self):
        if self.gap_singles:
            self.gap_arrays.append(np.array(self.gap_singles, dtype=np.uint64).reshape(-1, 2))
            self.gap_singles = []

    def all_gaps(self):
        """Every gap record, k × 2 (first, length), in file order."""
        self._flush_singles()
        if not self.gap_arrays:
            return np.zeros((0, 2), dtype=np.uint64)
        return np.concatenate(self.gap_arrays).astype(np.uint64)

    def rows(self, rows, layout):
        self.acc.rows(rows["seq"])
        self.widest = layout if self.widest is None else tuple(map(max, self.widest, layout))
        _note_params(rows, self.first_use)
        self.without_command += int(np.count_nonzero(rows["has_command"] == 0))
        self.n_rows += len(rows)
        keep = {c: rows[c].astype(np.float64 if rows.dtype[c].kind == "f" else np.uint64)
                for c in rows.dtype.names if self.wanted is None or c in self.wanted}
        self.pieces.append((len(rows), keep))

    def columns(self, path):
        """The export's columns (or the wanted ones), padded with NaN by column name."""
        if self.widest is None:
            return {"seq": np.zeros(0, np.uint64)}
        every = columns(*self.widest)
        unknown = [c for c in self.wanted or [] if c not in every]
        if unknown:
            raise LogError(f"{path}: no column {', '.join(unknown)} (it has {', '.join(every)})")
        out = {}
        for c in (c for c in every if self.wanted is None or c in self.wanted):
            parts = [keep.pop(c) if c in keep else np.full(n, np.nan) for n, keep in self.pieces]
            out[c] = np.concatenate(parts) if parts else np.zeros(0)
        self.pieces = []
        return out


def _note_params(rows, first_use):
    """Records the first seq at which each parameter version answered a sample."""
    answered = rows[rows["has_command"] != 0]
    versions, at = np.unique(answered["param_version"], return_index=True)
    for v, i in sorted(zip(versions.tolist(), at.tolist()), key=lambda x: x[1]):
        first_use.setdefault(v, int(answered["seq"][i]))


END_OF_RUN = "end of run: "


def end_of_run(event):
    """The end-of-run record ``modalrt up`` appends (``src/log/end_of_run.rs``): False if
    ``event`` is not one, None if io did not report, else {"io_published", "io_last_seq"}."""
    if not event.startswith(END_OF_RUN):
        return False
    rest = event[len(END_OF_RUN):]
    if rest.startswith("io did not report"):
        return None
    if rest == "io published 0 samples":
        return {"io_published": 0, "io_last_seq": None}
    head, sep, last = rest.partition(" samples, the last seq ")
    n = head[len("io published "):] if head.startswith("io published ") else ""
    if not (sep and n.isdigit() and last.isdigit()):
        return False
    return {"io_published": int(n), "io_last_seq": int(last)}


def set_toml(event, version):
    """The TOML of parameter set ``version`` if the event text carries it (the logger's
    "parameter set version V published …" or "… loaded at start …"), else None."""
    head, sep, toml = event.partition("\n")
    rest = head[len(f"parameter set version {version} "):]
    if not sep or not head.startswith(f"parameter set version {version} "):
        return None
    return toml if rest.startswith(("published", "loaded at start")) else None


def _params(first_use, events):
    """[{"version", "active_from_seq", "toml"}] in the order the versions became active."""
    out = []
    for v, seq in first_use.items():
        text = next((t for t in (set_toml(e, v) for _, e in reversed(events)) if t is not None), "")
        out.append({"version": v, "active_from_seq": seq, "toml": text})
    return out
