"""``modalrt.replay(log, params=None)``: the loop's own kernel over a recorded run, as arrays.

It runs the Rust code itself (``modalrt log replay``, the same kernel, swap rule, enable ramp,
limits and non-finite guard as the 10 kHz loop), so that what Python reports is what the rig
would do. Without ``params`` it is an audit: the log's own parameter sets, every computed command
compared bit for bit with the logged one. With ``params`` (a parameter-set file) it is a what-if:
the commands that set would have sent on the same samples (open loop — the structure would have
responded differently); ``model`` (a rig file) or ``frd`` (an FRD file) adds its closed loop,
re-simulated or predicted, beside the stack → acc peaks measured in the log.

The modalrt binary is ``binary``, else ``$MODALRT_BIN/modalrt``, else ``modalrt`` on PATH.
"""

import json
import os
import shutil
import subprocess
import tempfile

import numpy as np


class ReplayError(Exception):
    """The replay could not run (the message is modalrt's, naming the file)."""


class Replay:
    """A replay's result: ``r.report`` (dict: rows, replayed, bit_equal, differing,
    differences, without_command, unreplayable, unreplayable_spans, loop_starts, versions,
    gaps, events, notes), ``r.closed_loop`` (dict or None), and the computed commands by column
    name — ``r["seq"]``, ``r["cmd1"]``, ``r["modal_y1"]``, ``r["modal_u1"]``,
    ``r["logged_version"]``, ``r["equal_to_logged"]``."""

    def __init__(self, report, closed_loop, columns):
        self.report, self.closed_loop, self._cols = report, closed_loop, columns

    def __getitem__(self, name):
        return self._cols[name]

    def __iter__(self):
        return iter(self._cols)

    def __len__(self):
        return len(self._cols)

    @property
    def all_equal(self):
        """Commands were replayed, and every one is bit-equal to the logged one."""
        r = self.report
        return r["replayed"] > 0 and r["differing"] == 0 and r["replayed"] == r["bit_equal"]

    def __repr__(self):
        r = self.report
        return (f"<modalrt.Replay {r['mode']}: {r['replayed']} commands, {r['bit_equal']} "
                f"bit-equal, {r['differing']} differing, {r['unreplayable']} not replayable>")


def _binary(binary):
    if binary:
        return os.fspath(binary)
    d = os.environ.get("MODALRT_BIN")
    if d and os.path.isfile(os.path.join(d, "modalrt")):
        return os.path.join(d, "modalrt")
    found = shutil.which("modalrt")
    if not found:
        raise ReplayError("no modalrt binary: pass binary=, set MODALRT_BIN, or put it on PATH")
    return found


def replay(log, params=None, start_s=None, stop_s=None, model=None, frd=None, binary=None,
           timeout_s=3600):
    """Replays the log directory (or ``.mrtlog`` file) ``log``; see the module's text.
    ``start_s``/``stop_s``: the samples kept [s from the log's first sample] (the kernel runs
    from the log's start either way). An audit that finds a difference still returns (its
    ``report["differences"]`` say where); a log or set modalrt cannot read raises
    :class:`ReplayError`."""
    args = [_binary(binary), "log", "replay", os.fspath(log), "--json"]
    for flag, v in (("--params", params), ("--model", model), ("--frd", frd)):
        if v is not None:
            args += [flag, os.fspath(v)]
    for flag, v in (("--from", start_s), ("--to", stop_s)):
        if v is not None:
            args += [flag, repr(float(v))]
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "out")
        try:
            p = subprocess.run(args + ["--out", out], capture_output=True, text=True,
                               timeout=timeout_s, check=False)
        except (OSError, subprocess.TimeoutExpired) as e:
            raise ReplayError(f"{log}: {e}") from None
        try:
            j = json.loads(p.stdout)
        except ValueError:
            raise ReplayError(p.stderr.strip() or f"{log}: modalrt exited {p.returncode}") from None
        cols = {}
        if os.path.isdir(out):
            for name in os.listdir(out):
                if name.endswith(".npy"):
                    cols[name[:-4]] = np.load(os.path.join(out, name))
    return Replay(j["report"], j.get("closed_loop"), cols)
