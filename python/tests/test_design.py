"""The design report's loop margins against python-control's ``stability_margins`` on the same
loop gain: ``modalrt design --loop-frd`` writes each modal loop's L(jω) (u = K y, the others
open); its negative-feedback form −L is what python-control takes."""

import json
import os
import shutil
import tempfile
import unittest

import numpy as np

import modalrt

import rig


class Margins(unittest.TestCase):
    def setUp(self):
        self.tmp = tempfile.mkdtemp()

    def tearDown(self):
        shutil.rmtree(self.tmp, ignore_errors=True)

    def test_gain_phase_and_modulus_margins_agree_with_python_control(self):
        try:
            import control
        except ImportError:
            self.skipTest("no python-control here (pip install control)")
        p = lambda n: os.path.join(self.tmp, n)  # noqa: E731
        rig.modalrt("frd", "model", "--out", p("g.csv"))
        out = rig.modalrt("design", "--frd", p("g.csv"), "--target", "3", "--target", "2",
                          "--out", p("s.toml"), "--loop-frd", p("L.csv"), "--json").stdout
        designs = json.loads(out)["designs"]
        loops = modalrt.read_frd(p("L.csv"))
        self.assertEqual(loops.inputs, ["mode3", "mode2"])
        w = 2 * np.pi * loops.freq_hz
        for j, d in enumerate(designs):
            m = d["margins"]
            neg = -loops.response[:, 0, j]
            gm, pm, sm, wpc, wgc, wms = control.stability_margins(control.frd(neg, w))
            self.assertAlmostEqual(m["phase_margin_deg"], pm, delta=1e-3)
            self.assertAlmostEqual(m["gain_crossover_hz"], wgc / (2 * np.pi), delta=1e-3)
            if np.isinf(gm):
                self.assertIsNone(m["gain_margin_db"])
            else:
                self.assertAlmostEqual(m["gain_margin_db"], 20 * np.log10(gm), delta=1e-2)
            # python-control takes the interior minima of |1 + L'|; modalrt the whole grid,
            # whose ends (DC: the PPF's static loop gain κ = 0.5) can be lower
            ends = min(abs(1 + neg[0]), abs(1 + neg[-1]))
            self.assertAlmostEqual(m["modulus_margin"], min(sm, ends), delta=1e-9)
            self.assertAlmostEqual(m["modulus_margin"], 0.5, delta=1e-3)
            self.assertAlmostEqual(m["sensitivity_peak_db"], -20 * np.log10(m["modulus_margin"]),
                                   delta=1e-9)


if __name__ == "__main__":
    unittest.main()
