"""modalrt.live against a running lockstep rig: what arrives live is, bit for bit, what the
logger wrote for the same samples, and every sample not received is in a gap."""

import os
import shutil
import subprocess
import sys
import tempfile
import unittest

import numpy as np

import modalrt

import rig

try:
    import iceoryx2
    import modalrt.live as live
except ImportError as e:  # the package's own dependency; absent here
    iceoryx2 = live = None
    WHY = f"no iceoryx2 Python package here ({e}): pip install iceoryx2==0.10.0"


def bits(a):
    return np.ascontiguousarray(a).view(np.uint64)


@unittest.skipIf(live is None, "" if live else WHY)
class Live(unittest.TestCase):
    def setUp(self):
        self.tmp = tempfile.mkdtemp()

    def tearDown(self):
        shutil.rmtree(self.tmp, ignore_errors=True)

    def test_a_rig_that_is_not_running_is_an_error_and_no_service_is_created(self):
        name = rig.rig_name()
        with self.assertRaisesRegex(live.RigNotRunning, f"rig '{name}': cannot open modalrt/{name}/samples"):
            live.subscribe(name)
        exists = iceoryx2.Service.does_exist(
            iceoryx2.ServiceName.new(f"modalrt/{name}/samples"), iceoryx2.config.global_config(),
            iceoryx2.MessagingPattern.PublishSubscribe, iceoryx2.ServiceType.Ipc)
        self.assertFalse(exists)
        with self.assertRaisesRegex(ValueError, "service 'params': one of samples, commands"):
            live.subscribe(name, service="params")

    def test_live_samples_and_commands_are_what_the_log_holds(self):
        p = self.params()
        log_dir = os.path.join(self.tmp, "log")
        up = rig.Up(self.tmp, "--seconds", 5, "--log-dir", log_dir, "--params", p)
        with up:
            got = self.receive(up.rig, 20_000)
            code, err = up.wait()
        self.assertEqual(code, 0, err)
        log = modalrt.read_log(log_dir)
        for kind, blocks in got.items():
            seq = np.concatenate([b.seq for b in blocks])
            missed = sum(b.missed for b in blocks)
            self.assertGreaterEqual(len(seq), 1000, kind)
            self.assertTrue(np.all(np.diff(seq) > 0), kind)
            self.assertEqual(len(seq) + missed, int(seq[-1] - seq[0]) + 1, kind)
            at = np.searchsorted(log["seq"], seq)
            np.testing.assert_array_equal(log["seq"][at], seq)
            columns = ["sensor1", "sensor4", "acc", "stack", "act3", "t_sample_ns"] \
                if kind == "samples" else ["modal_y1", "modal_u1", "param_version"]
            for c in columns:
                col = np.concatenate([b[c] for b in blocks])
                np.testing.assert_array_equal(bits(col), bits(log[c][at]), err_msg=f"{kind} {c}")
        self.assertTrue(np.any(np.concatenate([b["modal_u1"] for b in got["commands"]]) != 0))

    def params(self):
        frd, p = os.path.join(self.tmp, "m.csv"), os.path.join(self.tmp, "p.toml")
        rig.modalrt("frd", "model", "--config", rig.config("beam.toml"), "--out", frd)
        rig.modalrt("design", "--frd", frd, "--target", "3", "--out", p)
        return p

    def receive(self, name, n):
        """Blocks of both services, taken in turn, until `n` samples of each were seen."""
        subs = {k: live.subscribe(name, service=k, block=500, wait_s=60, timeout_s=10)
                for k in ("samples", "commands")}
        got = {k: [] for k in subs}
        got["samples"].append(next(subs["samples"]))
        # loop, logger and designer take three of the stream's eight subscribers, we the
        # fourth: four more are taken, a ninth is refused
        extra = [live.subscribe(name, service="samples") for _ in range(4)]
        with self.assertRaisesRegex(RuntimeError, "cannot subscribe to modalrt/.*/samples"):
            live.subscribe(name, service="samples")
        for s in extra:
            s.close()
        del extra
        while any(sum(len(b) + b.missed for b in got[k]) < n for k in subs):
            for k, s in subs.items():
                got[k].append(next(s))
        for s in subs.values():
            s.close()
        return got

    def test_the_example_plots_live_data(self):
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            self.skipTest("no matplotlib here: the example's plot is not checked")
        out = os.path.join(self.tmp, "live.png")
        example = os.path.join(rig.HERE, "..", "examples", "plot_live.py")
        with rig.Up(self.tmp, "--seconds", 4) as up:
            cmd = [sys.executable, example, up.rig, "--seconds", "1", "--out", out]
            p = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        self.assertEqual(p.returncode, 0, p.stderr)
        with open(out, "rb") as f:
            self.assertEqual(f.read(8), b"\x89PNG\r\n\x1a\n")
        self.assertGreater(os.path.getsize(out), 10_000)


if __name__ == "__main__":
    unittest.main()
