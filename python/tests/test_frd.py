"""read_frd and to_control on modalrt's FRDs: the model FRD equals the modal sum of the
beam's own modes (``beam modes --json``), collocated pairs are symmetric, python-control sees
the same numbers; malformed files are one-line errors naming file and line."""

import json
import os
import shutil
import tempfile
import unittest

import numpy as np

import modalrt

import rig


class ModelFrd(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        rig.need_binary()
        cls.tmp = tempfile.mkdtemp()
        cls.path = os.path.join(cls.tmp, "model.csv")
        beam = rig.config("beam.toml")
        rig.modalrt("frd", "model", "--config", beam, "--out", cls.path, "--f-max", 600)
        cls.modes = json.loads(rig.modalrt("beam", "modes", "--config", beam, "--json").stdout)
        cls.frd = modalrt.read_frd(cls.path)

    @classmethod
    def tearDownClass(cls):
        shutil.rmtree(cls.tmp, ignore_errors=True)

    def test_it_is_the_modal_sum_of_the_beams_modes(self):
        m, frd = self.modes, self.frd
        wr = 2 * np.pi * np.array(m["frequencies_hz"])
        z = np.array(m["damping"])
        s = 1j * frd.omega[:, None]
        modal = 1 / (s**2 + 2 * z * wr * s + wr**2)
        c, b = np.array(m["output_gains"]), np.array(m["input_gains"])
        g = np.einsum("ri,nr,rj->nij", c, modal, b)
        acc = m["outputs"].index("acc")
        g[:, acc, :] *= s[:, 0:1] ** 2  # the accelerometer sees acceleration
        scale = np.abs(frd.response).max(axis=0)
        self.assertLess((np.abs(g - frd.response) / scale).max(), 1e-9)
        self.assertEqual(frd.outputs, m["outputs"])
        self.assertEqual(frd.inputs, m["inputs"])
        self.assertEqual(frd.output_units[:4], ["V"] * 4)

    def test_collocated_patch_pairs_are_symmetric(self):
        g = self.frd.response[:, :4, :4]
        self.assertLess(np.abs(g - np.transpose(g, (0, 2, 1))).max() / np.abs(g).max(), 1e-12)

    def test_the_third_resonance_is_at_the_third_mode(self):
        f = self.frd.freq_hz
        band = (f > 140) & (f < 160)
        peak = f[band][np.argmax(np.abs(self.frd["sensor3", "act3"][band]))]
        f3, z3 = self.modes["frequencies_hz"][2], self.modes["damping"][2]
        # the other modes' background moves the peak, by less than a quarter of the
        # half-power bandwidth 2ζf (1.8 Hz here)
        self.assertLess(abs(peak - f3), 0.25 * 2 * z3 * f3)

    def test_python_control_sees_the_same_numbers(self):
        try:
            import control  # noqa: F401
        except ImportError:
            self.skipTest("no python-control here (pip install control)")
        fr = modalrt.to_control(self.frd)
        self.assertEqual((fr.noutputs, fr.ninputs), (5, 5))
        self.assertEqual(list(fr.output_labels), self.frd.outputs)
        k = 2_000
        np.testing.assert_array_equal(fr.eval(self.frd.omega[k]), self.frd.response[k])
        np.testing.assert_array_equal(fr.omega, self.frd.omega)


class EstimatedFrd(unittest.TestCase):
    def test_an_identified_frd_has_its_coherence_in_0_1(self):
        rig.need_binary()
        with tempfile.TemporaryDirectory() as d:
            path = os.path.join(d, "sim.csv")
            rig.modalrt("frd", "simulate", "--config", rig.config("beam.toml"), "--out", path,
                        "--duration", 4, "--tail", 1, "--repeats", 1, "--inputs", "act3",
                        "--f-min", 20, "--f-max", 400)
            frd = modalrt.read_frd(path)
            self.assertEqual(frd.response.shape[1:], (5, 1))
            self.assertEqual(frd.coherence.shape, frd.response.shape)
            self.assertTrue(np.all((frd.coherence >= 0) & (frd.coherence <= 1)))
            near = np.abs(frd.freq_hz - 150.08) < 1
            self.assertGreater(np.median(frd.coherence[near, 2, 0]), 0.9)


class Malformed(unittest.TestCase):
    HEAD = "# modalrt frd v1\nfreq_hz,G1_1_re,G1_1_im\n"

    def read(self, text):
        with tempfile.TemporaryDirectory() as d:
            path = os.path.join(d, "bad.csv")
            with open(path, "w") as f:
                f.write(text)
            return modalrt.read_frd(path)

    def test_each_defect_is_named_with_file_and_line(self):
        cases = [
            (self.HEAD + "1,0.5,nan\n", r"bad.csv: line 3: a value is not finite"),
            (self.HEAD + "1,0.5\n", r"bad.csv: line 3: 2 values, want 3"),
            (self.HEAD + "2,1,0\n1,1,0\n", r"bad.csv: line 4: frequencies must be"),
            (self.HEAD + "1,x,0\n", r"bad.csv: line 3: not a number"),
            ("freq_hz,G1_1_re\n1,0\n", r"bad.csv: line 1: no column G1_1_im"),
            ("freq_hz,G1_1_re,G1_1_im,G1_1_re\n1,0,0,0\n", r"line 1: column 'G1_1_re' twice"),
            ("freq_hz,G99_1_re,G99_1_im\n1,0,0\n", r"line 1: column 'G99_1_re': channel beyond 64"),
            ("freq_hz,G1_1_re,G1_1_im,coh1_1\n1,0,0,1.5\n", r"bad.csv: coherence outside"),
            ("freq,G1_1_re\n1,0\n", r"line 1: the first column must be freq_hz"),
            ("# only a comment\n", r"bad.csv: no header line or no data"),
        ]
        for text, want in cases:
            with self.subTest(want=want), self.assertRaisesRegex(modalrt.FrdError, want):
                self.read(text)

    def test_columns_in_any_order_and_default_names(self):
        frd = self.read("freq_hz,G1_2_im,G1_1_re,G1_2_re,G1_1_im\n1,4,1,3,2\n")
        np.testing.assert_array_equal(frd.response[0], [[1 + 2j, 3 + 4j]])
        self.assertEqual((frd.outputs, frd.inputs), (["y1"], ["u1", "u2"]))


if __name__ == "__main__":
    unittest.main()
