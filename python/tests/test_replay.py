"""``modalrt.replay`` on a lockstep run with a set: the audit's arrays are the logged commands
bit for bit; a what-if with another set gives what numpy computes from the documented control
law (modal blend, TDF-II biquad, enable ramp, saturation); a damaged set file is an error."""

import os
import shutil
import tempfile
import unittest

import numpy as np

import modalrt
import rig


def bits(a):
    return np.asarray(a, dtype=np.float64).view(np.uint64)


class ReplayRun(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        rig.need_binary()
        cls.tmp = tempfile.mkdtemp()
        frd = os.path.join(cls.tmp, "m.csv")
        cls.p3, cls.p2 = (os.path.join(cls.tmp, n) for n in ("p3.toml", "p2.toml"))
        rig.modalrt("frd", "model", "--config", rig.config("beam.toml"), "--out", frd)
        rig.modalrt("design", "--frd", frd, "--target", "3", "--out", cls.p3)
        rig.modalrt("design", "--frd", frd, "--target", "2", "--out", cls.p2)
        cls.log_dir = os.path.join(cls.tmp, "log")
        code, err = rig.Up(cls.tmp, "--seconds", 2, "--log-dir", cls.log_dir,
                           "--params", cls.p3).wait()
        assert code == 0, err

    @classmethod
    def tearDownClass(cls):
        shutil.rmtree(cls.tmp, ignore_errors=True)

    def test_the_audit_returns_the_logged_commands(self):
        r = modalrt.replay(self.log_dir, binary=os.path.join(rig.BIN, "modalrt"))
        self.assertTrue(r.all_equal, r.report["differences"])
        self.assertEqual(r.report["replayed"], 20_000)
        log = modalrt.read_log(self.log_dir)
        np.testing.assert_array_equal(r["seq"], log["seq"])
        for c in ("cmd1", "cmd4", "modal_y1", "modal_u1"):
            np.testing.assert_array_equal(bits(r[c]), bits(log[c]), err_msg=c)
        self.assertTrue(np.all(r["equal_to_logged"] == 1))

    def test_a_what_if_is_the_documented_control_law(self):
        r = modalrt.replay(self.log_dir, params=self.p2, stop_s=0.5,
                           binary=os.path.join(rig.BIN, "modalrt"))
        log = modalrt.read_log(self.log_dir)
        n = len(r["seq"])
        self.assertEqual(n, 5001)
        import tomllib
        with open(self.p2, "rb") as f:
            p = tomllib.load(f)
        ch, lim = p["channel"][0], p["actuator_limit_v"]
        tu, ty, (b0, b1, b2), (_, a1, a2) = (np.array(ch["tu"]), np.array(ch["ty"]), ch["b"],
                                             ch["a"])
        y = np.stack([log[f"sensor{i}"][:n] for i in range(1, 5)], axis=1)
        ym = np.zeros(n)
        for s in range(4):  # in the kernel's order, skipping unread sensors
            if ty[s] != 0.0:
                ym = ym + ty[s] * y[:, s]
        s1 = s2 = enable = 0.0
        um = np.zeros(n)
        for k in range(n):  # TDF-II, the 10 ms enable ramp of configs/sim.toml's loop
            enable = min(enable + 0.01, 1.0)
            um[k] = b0 * ym[k] + s1
            s1, s2 = b1 * ym[k] - a1 * um[k] + s2, b2 * ym[k] - a2 * um[k]
            for a in range(4):
                u = min(max(0.0 + tu[a] * (um[k] * enable) + log[f"exc{a + 1}"][k], -lim), lim)
                self.assertEqual(bits(u), bits(r[f"cmd{a + 1}"][k]), (k, a))
        np.testing.assert_array_equal(bits(r["modal_u1"]), bits(um))
        self.assertGreater(np.count_nonzero(r["equal_to_logged"] == 0), n // 2)

    def test_a_set_it_cannot_read_is_an_error_naming_it(self):
        bad = os.path.join(self.tmp, "bad.toml")
        with open(bad, "w") as f:
            f.write("version = [")
        with self.assertRaises(modalrt.ReplayError) as e:
            modalrt.replay(self.log_dir, params=bad, binary=os.path.join(rig.BIN, "modalrt"))
        self.assertIn("bad.toml", str(e.exception))


if __name__ == "__main__":
    unittest.main()
