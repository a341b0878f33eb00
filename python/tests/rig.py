"""What the tests need from a modalrt build: its binaries (``MODALRT_BIN``, the directory of
``modalrt``; else ``modalrt`` on PATH) and the repository's configs (``MODALRT_CONFIGS``)."""

import itertools
import os
import shutil
import signal
import subprocess
import unittest

HERE = os.path.dirname(os.path.abspath(__file__))
CONFIGS = os.environ.get("MODALRT_CONFIGS") or os.path.join(HERE, "..", "..", "configs")
_found = shutil.which("modalrt")
BIN = os.environ.get("MODALRT_BIN") or (os.path.dirname(_found) if _found else "")
_names = itertools.count()


def need_binary():
    """Skips the calling test without a modalrt build."""
    if not os.path.isfile(os.path.join(BIN, "modalrt")):
        raise unittest.SkipTest("no modalrt binary: set MODALRT_BIN to target/release")


def modalrt(*args, check=True):
    """Runs ``modalrt ARGS…``; its CompletedProcess (text)."""
    need_binary()
    p = subprocess.run([os.path.join(BIN, "modalrt"), *map(str, args)], capture_output=True,
                       text=True, timeout=300)
    if check and p.returncode != 0:
        raise AssertionError(f"modalrt {' '.join(map(str, args))} failed: {p.stderr}")
    return p


def rig_name():
    """A rig name no other test (or test process) uses."""
    return f"py{os.getpid()}-{next(_names)}"


def config(name):
    """A file of the repository's configs/."""
    return os.path.join(CONFIGS, name)


class Up:
    """``modalrt up CONFIG --lockstep …`` in the background; stopped by ``stop()``/``with``."""

    def __init__(self, tmp, *args, config_file="sim.toml"):
        need_binary()
        self.rig = rig_name()
        cmd = [os.path.join(BIN, "modalrt"), "up", config(config_file), "--rig", self.rig,
               "--lockstep", "--latency-dir", os.path.join(tmp, "run"), *map(str, args)]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                     text=True)

    def wait(self, timeout=120):
        """Waits for it to end; (exit code, stderr)."""
        _, err = self.proc.communicate(timeout=timeout)
        return self.proc.returncode, err

    def stop(self):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        return self.wait()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()
