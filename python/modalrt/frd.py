"""FRD files as numpy arrays, and as python-control ``FrequencyResponseData``.

modalrt writes FRDs as CSV (``src/frf/csv_io.rs``)::

    # modalrt frd v1
    # outputs: sensor1 [V]; …; acc [m/s^2]
    # inputs: act1 [V]; …; stack [V]
    freq_hz,G1_1_re,G1_1_im,…,coh1_1,…
    1,0.0123,-0.0004,…

``G{output}_{input}`` is 1-based; the ``coh`` columns are optional; columns may come in any
order. Numbers are written losslessly, so ``read_frd`` gives the very doubles modalrt computed.
"""

import math
import os
import re

import numpy as np

MAX_CHANNELS = 64
"""Most outputs or inputs a file may claim (as modalrt's own reader)."""
MAX_POINTS = 1_000_000
"""Most frequencies read."""
MAX_BYTES = 1 << 30
"""Largest file read."""

_COLUMN = re.compile(r"^(?:G(\d+)_(\d+)_(re|im)|coh(\d+)_(\d+))$")


class FrdError(Exception):
    """An FRD file that cannot be read (the message names the file, and the line)."""


class Frd:
    """A MIMO frequency response: ``response[k, i, j]`` is G_ij at ``freq_hz[k]`` (output i,
    input j, 0-based), ``coherence`` the same shape or None; channel names and units."""

    def __init__(self, freq_hz, response, coherence=None, outputs=None, inputs=None,
                 output_units=None, input_units=None):
        self.freq_hz = np.asarray(freq_hz, dtype=float)
        self.response = np.asarray(response, dtype=complex)
        self.coherence = None if coherence is None else np.asarray(coherence, dtype=float)
        _, ny, nu = self.response.shape
        self.outputs = list(outputs or [f"y{i}" for i in range(1, ny + 1)])
        self.inputs = list(inputs or [f"u{j}" for j in range(1, nu + 1)])
        self.output_units = list(output_units or [""] * ny)
        self.input_units = list(input_units or [""] * nu)

    @property
    def omega(self):
        """Frequencies [rad/s]."""
        return 2 * math.pi * self.freq_hz

    def __getitem__(self, key):
        """``frd["sensor3", "act3"]``: one channel pair's response over frequency."""
        out, inp = key
        i = self.outputs.index(out) if isinstance(out, str) else out
        j = self.inputs.index(inp) if isinstance(inp, str) else inp
        return self.response[:, i, j]

    def __repr__(self):
        ny, nu = self.response.shape[1:]
        return (f"<modalrt.Frd {ny}×{nu}, {len(self.freq_hz)} points "
                f"{self.freq_hz[0]:g}…{self.freq_hz[-1]:g} Hz>") if len(self.freq_hz) else "<Frd>"


def _channels(text):
    """[(name, unit)] of a ``# outputs:`` / ``# inputs:`` line."""
    out = []
    for t in (s.strip() for s in text.split(";")):
        if not t:
            continue
        a, b = t.find("["), t.rfind("]")
        out.append((t[:a].strip(), t[a + 1:b].strip()) if 0 <= a < b else (t, ""))
    return out


def _layout(path, header, line_no):
    """{column index: (kind, i, j, part)} and the channel counts, from the header line."""
    cols = [c.strip() for c in header.split(",")]
    if not cols or cols[0] != "freq_hz":
        raise FrdError(f"{path}: line {line_no}: the first column must be freq_hz")
    where, ny, nu = {}, 0, 0
    for k, c in enumerate(cols[1:], start=1):
        m = _COLUMN.match(c)
        if not m:
            raise FrdError(f"{path}: line {line_no}: unknown column '{c}'")
        i, j = (int(m[1]), int(m[2])) if m[1] else (int(m[4]), int(m[5]))
        if not (1 <= i <= MAX_CHANNELS and 1 <= j <= MAX_CHANNELS):
            raise FrdError(f"{path}: line {line_no}: column '{c}': channel beyond {MAX_CHANNELS}")
        key = ("G", i - 1, j - 1, m[3]) if m[1] else ("coh", i - 1, j - 1, None)
        if key in where.values():
            raise FrdError(f"{path}: line {line_no}: column '{c}' twice")
        where[k] = key
        ny, nu = max(ny, i), max(nu, j)
    return where, ny, nu


def _check_columns(path, where, ny, nu, line_no):
    """Every pair needs _re and _im; coherence all or none."""
    keys = set(where.values())
    for i in range(ny):
        for j in range(nu):
            for part in ("re", "im"):
                if ("G", i, j, part) not in keys:
                    raise FrdError(f"{path}: line {line_no}: no column G{i + 1}_{j + 1}_{part}")
    n_coh = sum(1 for k in keys if k[0] == "coh")
    if n_coh not in (0, ny * nu):
        raise FrdError(f"{path}: line {line_no}: coherence for some channel pairs only")
    return n_coh > 0


def _values(path, rows, ncols):
    """The numeric table, every value finite."""
    table = np.empty((len(rows), ncols))
    for r, (line_no, line) in enumerate(rows):
        parts = line.split(",")
        if len(parts) != ncols:
            raise FrdError(f"{path}: line {line_no}: {len(parts)} values, want {ncols}")
        try:
            table[r] = [float(p) for p in parts]
        except ValueError:
            raise FrdError(f"{path}: line {line_no}: not a number") from None
        if not np.all(np.isfinite(table[r])):
            raise FrdError(f"{path}: line {line_no}: a value is not finite")
    return table


def read_frd(path):
    """Reads a modalrt FRD CSV into an :class:`Frd` (checked: sizes, finiteness, frequencies
    strictly increasing, coherence within [0, 1])."""
    path = os.fspath(path)
    try:
        if os.path.getsize(path) > MAX_BYTES:
            raise FrdError(f"{path}: larger than {MAX_BYTES} bytes")
        with open(path, encoding="utf-8") as f:
            lines = f.read().splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise FrdError(f"{path}: {getattr(e, 'strerror', None) or e}") from None
    names, header, rows = {}, None, []
    for n, line in enumerate(lines, start=1):
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            for key in ("outputs", "inputs"):
                if s[1:].strip().startswith(key + ":"):
                    names[key] = _channels(s[1:].strip()[len(key) + 1:])
        elif header is None:
            header = (n, s)
        else:
            rows.append((n, s))
            if len(rows) > MAX_POINTS:
                raise FrdError(f"{path}: more than {MAX_POINTS} frequencies")
    if header is None or not rows:
        raise FrdError(f"{path}: no header line or no data")
    where, ny, nu = _layout(path, header[1], header[0])
    has_coh = _check_columns(path, where, ny, nu, header[0])
    table = _values(path, rows, len(where) + 1)
    return _build(path, table, where, (ny, nu), has_coh, names, rows)


def _build(path, table, where, dims, has_coh, names, rows):
    """The Frd from the checked table."""
    freq = table[:, 0]
    bad = np.flatnonzero(np.diff(freq) <= 0)
    if freq[0] < 0 or len(bad):
        line_no = rows[bad[0] + 1][0] if len(bad) else rows[0][0]
        raise FrdError(f"{path}: line {line_no}: frequencies must be ≥ 0 and increase")
    g = np.zeros((len(freq),) + dims, dtype=complex)
    coh = np.zeros((len(freq),) + dims) if has_coh else None
    for k, (kind, i, j, part) in where.items():
        if kind == "coh":
            coh[:, i, j] = table[:, k]
        elif part == "re":
            g[:, i, j] += table[:, k]
        else:
            g[:, i, j] += 1j * table[:, k]
    if coh is not None and (np.any(coh < 0) or np.any(coh > 1)):
        raise FrdError(f"{path}: coherence outside [0, 1]")
    outs, ins = names.get("outputs"), names.get("inputs")
    for what, chans, n in (("outputs", outs, dims[0]), ("inputs", ins, dims[1])):
        if chans is not None and len(chans) != n:
            raise FrdError(f"{path}: the '# {what}:' line names {len(chans)}, the columns {n}")
    return Frd(freq, g, coh,
               outputs=[c[0] for c in outs] if outs else None,
               inputs=[c[0] for c in ins] if ins else None,
               output_units=[c[1] for c in outs] if outs else None,
               input_units=[c[1] for c in ins] if ins else None)


def to_control(frd):
    """The FRD as a python-control ``FrequencyResponseData`` (ω in rad/s, channel names as
    its input and output labels). Needs ``pip install control`` (or ``./python[control]``)."""
    try:
        import control
    except ImportError as e:
        raise ImportError("to_control needs python-control: pip install control") from e
    return control.FrequencyResponseData(
        np.transpose(frd.response, (1, 2, 0)), frd.omega,
        outputs=frd.outputs, inputs=frd.inputs)
