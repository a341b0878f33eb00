"""read_log against modalrt's own export and verifier, on a real lockstep run and on files
written here by the format's definition (gaps, events, mixed layouts, damage)."""

import json
import os
import shutil
import struct
import tempfile
import unittest
import zlib

import numpy as np

import modalrt
from modalrt.log import row_dtype

import rig


def bits(a):
    """An array's bytes as integers, so NaN == NaN and -0.0 != 0.0."""
    return np.ascontiguousarray(a).view(np.uint64 if a.dtype.itemsize == 8 else np.uint32)


def header(run_id, index, rig_name=b"synth", fs=10_000.0):
    h = b"MRTLOG01" + struct.pack("<IIQ", 2, 88, 123) + run_id + rig_name.ljust(32, b"\0")
    h += struct.pack("<dI", fs, index)
    return h + struct.pack("<I", zlib.crc32(h))


def chunk(kind, layout, first, count, payload=b""):
    h = b"CHNK" + struct.pack("<BBBBIQI", kind, *layout, len(payload), first, count)
    return h + struct.pack("<II", zlib.crc32(h), zlib.crc32(payload)) + payload


def rows(layout, seqs, scale=1.0):
    r = np.zeros(len(seqs), row_dtype(*layout))
    r["seq"] = seqs
    r["t_sample_ns"] = np.asarray(seqs, np.uint64) * 100_000
    r["has_command"] = 1
    r["param_version"] = 3
    for name in r.dtype.names[7:]:
        r[name] = np.sin(np.asarray(seqs) * (1 + len(name))) * scale
    return chunk(1, layout, seqs[0], len(seqs), r.tobytes())


class Exported(unittest.TestCase):
    """Compares read_log with `modalrt log export --npy` and `log verify --json`."""

    def assert_same_as_modalrt(self, path, tmp):
        log = modalrt.read_log(path)
        npy = os.path.join(tmp, "npy-" + os.path.basename(path))
        rig.modalrt("log", "export", path, "--npy", npy)
        self.assertEqual(sorted(log), sorted(f[:-4] for f in os.listdir(npy)))
        for c in log:
            want = np.load(os.path.join(npy, c + ".npy"))
            self.assertEqual(log[c].dtype, want.dtype, c)
            np.testing.assert_array_equal(bits(log[c]), bits(want), err_msg=c)
        verify = json.loads(rig.modalrt("log", "verify", "--json", path, check=False).stdout)
        mine = log.summary()
        for key in set(mine) & set(verify):
            self.assertEqual(mine[key], verify[key], key)
        self.assertEqual([list(g) for g in log.gaps.tolist()], verify["gaps"])
        self.assertEqual([list(u) for u in log.unaccounted], verify["unaccounted"])
        return log, verify


class RealRun(Exported):
    @classmethod
    def setUpClass(cls):
        rig.need_binary()
        cls.tmp = tempfile.mkdtemp()
        frd, cls.params = (os.path.join(cls.tmp, n) for n in ("m.csv", "p.toml"))
        rig.modalrt("frd", "model", "--config", rig.config("beam.toml"), "--out", frd)
        rig.modalrt("design", "--frd", frd, "--target", "3", "--out", cls.params)
        cls.log_dir = os.path.join(cls.tmp, "log")
        up = rig.Up(cls.tmp, "--seconds", 2, "--log-dir", cls.log_dir, "--log-rotate-mb", 1,
                    "--params", cls.params)
        code, err = up.wait()
        assert code == 0, err

    @classmethod
    def tearDownClass(cls):
        shutil.rmtree(cls.tmp, ignore_errors=True)

    def test_every_column_equals_the_npy_export_bit_for_bit(self):
        log, verify = self.assert_same_as_modalrt(self.log_dir, self.tmp)
        self.assertGreaterEqual(len(log.files), 3)  # rotated at 1 MB
        self.assertEqual(log.n_samples, 20_000)
        np.testing.assert_array_equal(log["seq"], np.arange(20_000, dtype=np.uint64))
        self.assertEqual((log.fs_hz, log.rig, len(log.gaps)), (10_000.0, verify["rig"], 0))
        self.assertTrue(np.all(np.isfinite(log["sensor3"])))

    def test_hdf5_strings_read_as_str_in_h5py(self):
        try:
            import h5py
        except ImportError:
            self.skipTest("no h5py here (pip install h5py)")
        out = os.path.join(self.tmp, "log.h5")
        rig.modalrt("log", "export", self.log_dir, "--h5", out)
        log = modalrt.read_log(self.log_dir)
        with h5py.File(out, "r") as f:
            self.assertIsInstance(f.attrs["rig"], str)
            self.assertEqual(f.attrs["rig"], log.rig)
            self.assertEqual(sorted(f.attrs["columns"].split(",")), sorted(log))
            self.assertEqual(f["sensor3"].attrs["unit"], "V")
            np.testing.assert_array_equal(bits(f["sensor3"][()]), bits(log["sensor3"]))

    def test_the_parameter_set_is_there_with_its_toml(self):
        log = modalrt.read_log(self.log_dir)
        active = [p for p in log.params if p["version"] == 1]
        self.assertEqual(len(active), 1, log.params)
        with open(self.params) as f:
            want_b = [line for line in f.read().splitlines() if line.startswith("b = ")]
        self.assertTrue(want_b and all(b in active[0]["toml"] for b in want_b), active[0])
        first = active[0]["active_from_seq"]
        self.assertTrue(np.all(log["param_version"][first:] == 1))

    def test_a_flipped_payload_byte_costs_exactly_that_chunk(self):
        d = os.path.join(self.tmp, "damaged")
        shutil.copytree(self.log_dir, d, dirs_exist_ok=True)
        f = os.path.join(d, "log-00000.mrtlog")
        with open(f, "r+b") as fh:
            fh.seek(os.path.getsize(f) // 2)  # inside a chunk with intact ones around it
            b = fh.read(1)
            fh.seek(-1, 1)
            fh.write(bytes([b[0] ^ 0x10]))
        log, verify = self.assert_same_as_modalrt(d, self.tmp)
        self.assertEqual(log.crc_errors, 1)
        # a damaged first chunk leaves the log's head unknown: missing at its start
        lost = sum(n for _, n in log.unaccounted) + log.summary()["missing_at_start"]
        self.assertEqual(log.n_samples + lost, 20_000)
        self.assertGreater(lost, 0)

    def test_a_cut_tail_is_counted_as_truncated_bytes(self):
        d = os.path.join(self.tmp, "cut")
        shutil.copytree(self.log_dir, d, dirs_exist_ok=True)
        last = sorted(os.listdir(d))[-1]
        with open(os.path.join(d, last), "r+b") as fh:
            fh.truncate(os.path.getsize(os.path.join(d, last)) - 100)
        log, _ = self.assert_same_as_modalrt(d, self.tmp)
        self.assertGreater(log.truncated_bytes, 0)

    def test_a_file_of_another_run_is_refused_naming_both(self):
        d = os.path.join(self.tmp, "mixed")
        shutil.copytree(self.log_dir, d, dirs_exist_ok=True)
        f = os.path.join(d, "log-00001.mrtlog")
        with open(f, "r+b") as fh:
            h = bytearray(fh.read(88))
            h[24:40] = bytes(16)
            h[84:88] = struct.pack("<I", zlib.crc32(bytes(h[:84])))
            fh.seek(0)
            fh.write(h)
        with self.assertRaisesRegex(modalrt.LogError, "log-00001.mrtlog: run 0{32}, but .*log-00000"):
            modalrt.read_log(d)
        self.assertNotEqual(rig.modalrt("log", "verify", d, check=False).returncode, 0)


class Synthetic(Exported):
    def setUp(self):
        self.tmp = tempfile.mkdtemp()
        self.run = bytes(range(16))

    def tearDown(self):
        shutil.rmtree(self.tmp, ignore_errors=True)

    def write(self, name, *parts, index=0):
        path = os.path.join(self.tmp, name)
        with open(path, "wb") as f:
            f.write(header(self.run, index) + b"".join(parts))
        return path

    def test_gaps_events_and_two_layouts(self):
        path = self.write(
            "a.mrtlog",
            rows((2, 2, 1), list(range(0, 10))),
            chunk(2, (0, 0, 0), 10, 5),
            chunk(3, (0, 0, 0), 15, 0, "parameter set version 3 published\nx = 1".encode()),
            rows((3, 4, 0), list(range(15, 40))),
            chunk(2, (0, 0, 0), 40, 2),
        )
        log, _ = self.assert_same_as_modalrt(path, self.tmp)
        self.assertEqual(log.gaps.tolist(), [[10, 5], [40, 2]])
        self.assertEqual(log.events, [(15, "parameter set version 3 published\nx = 1")])
        self.assertEqual(log.params, [{"version": 3, "active_from_seq": 0, "toml": "x = 1"}])
        self.assertTrue(np.all(np.isnan(log["act3"][:10])) and np.all(np.isnan(log["modal_y1"][10:])))
        self.assertEqual((log.first_seq, log.last_seq, log.unaccounted), (0, 41, []))

    def test_two_million_gap_records_are_read_as_arrays_with_the_same_accounting(self):
        # runs of gap chunks with holes between them (unaccounted), one damaged in the middle,
        # one out of order, then rows: the fast path must agree with modalrt log verify
        n = 2_000_000
        firsts = np.arange(n, dtype=np.uint64) * 3 + 10
        firsts[n // 2:] += 1  # a hole of 1 unaccounted sample halfway
        one = bytearray(chunk(2, (0, 0, 0), 0, 2))
        hdr = np.frombuffer(bytes(one), np.uint8).copy()
        block = np.tile(hdr, (n, 1))
        block[:, 12:20] = firsts.view(np.uint8).reshape(n, 8)
        crc = [zlib.crc32(bytes(r[:24])) for r in block[:: n // 8]]  # spot check below
        # header CRCs of every record, vectorized through the reader's own routine
        from modalrt.log import _crc32_rows
        block[:, 24:28] = _crc32_rows(block[:, :24]).view(np.uint8).reshape(n, 4)
        self.assertEqual([int(x) for x in block[:: n // 8, 24:28].copy().view("<u4").ravel()], crc)
        block[1_234_567, 20] ^= 1  # a damaged count: its header CRC fails, the loss unaccounted
        n_ok = n - 1
        tail = rows((1, 1, 0), list(range(int(firsts[-1]) + 2, int(firsts[-1]) + 12)))
        path = self.write("g.mrtlog", block.tobytes(), chunk(2, (0, 0, 0), 5, 1), tail)
        import time
        t = time.perf_counter()
        log = modalrt.read_log(path)
        took = time.perf_counter() - t
        verify = json.loads(rig.modalrt("log", "verify", "--json", path, check=False).stdout)
        s = log.summary()
        for key in set(s) & set(verify):
            self.assertEqual(s[key], verify[key], key)
        self.assertEqual([list(g) for g in log.gaps[:1000].tolist()], verify["gaps"])
        self.assertEqual(log.unaccounted[:1000], [tuple(u) for u in verify["unaccounted"]])
        self.assertEqual((s["gap_records"], s["crc_errors"], s["out_of_order_count"]), (n_ok + 1, 1, 1))
        self.assertEqual(log.gaps.shape, (n_ok + 1, 2))
        # the n − 1 holes, one more halfway, and the damaged record joining two of them
        self.assertEqual(s["unaccounted_samples"], n + 2)
        print(f"\n2e6 gap records: read_log in {took:.2f} s", end=" ")

    def test_the_end_of_run_record_says_what_is_missing_at_the_end(self):
        end = "end of run: io published 30 samples, the last seq 29".encode()
        path = self.write("e.mrtlog", rows((1, 1, 0), list(range(0, 20))),
                          chunk(3, (0, 0, 0), 29, 1, end))
        log, verify = self.assert_same_as_modalrt(path, self.tmp)
        s = log.summary()
        self.assertEqual((s["ended"], s["clean_end"], s["missing_at_end"]), (True, True, 10))
        self.assertEqual(s["end_of_run"], {"io_published": 30, "io_last_seq": 29})
        self.assertEqual(verify["missing_at_end"], 10)
        bare = self.write("f.mrtlog", rows((1, 1, 0), list(range(0, 20))))
        s = modalrt.read_log(bare).summary()
        self.assertEqual((s["ended"], s["clean_end"], s["missing_at_end"]), (False, False, 0))

    def test_a_damaged_header_resyncs_and_the_loss_is_unaccounted(self):
        bad = bytearray(rows((1, 1, 0), list(range(5, 10))))
        bad[9] ^= 1  # the payload length: the header CRC fails
        path = self.write("b.mrtlog", rows((1, 1, 0), list(range(0, 5))), bytes(bad),
                          rows((1, 1, 0), list(range(10, 15))))
        log, _ = self.assert_same_as_modalrt(path, self.tmp)
        self.assertEqual((log.crc_errors, log.unaccounted, log.n_samples), (1, [(5, 5)], 10))

    def test_seq_backwards_is_out_of_order(self):
        path = self.write("c.mrtlog", rows((1, 1, 0), list(range(0, 5))),
                          rows((1, 1, 0), list(range(3, 8))))
        log, verify = self.assert_same_as_modalrt(path, self.tmp)
        self.assertEqual(log.out_of_order[:2], [(3, 5), (4, 5)])
        self.assertEqual(len(log.out_of_order), verify["out_of_order_count"])

    def test_chosen_columns_only_and_the_same_accounting(self):
        path = self.write("d.mrtlog", rows((1, 2, 0), list(range(0, 6))), chunk(2, (0, 0, 0), 6, 4),
                          rows((1, 2, 0), list(range(10, 12))))
        full, part = modalrt.read_log(path), modalrt.read_log(path, columns=["sensor2"])
        self.assertEqual(list(part), ["sensor2"])
        np.testing.assert_array_equal(part["sensor2"], full["sensor2"])
        self.assertEqual(part.summary(), full.summary())
        with self.assertRaisesRegex(modalrt.LogError, "d.mrtlog: no column sensor9"):
            modalrt.read_log(path, columns=["sensor9"])

    def test_a_rig_name_padded_with_anything_but_nul_is_refused_as_by_modalrt(self):
        path = os.path.join(self.tmp, "p.mrtlog")
        with open(path, "wb") as f:
            f.write(header(self.run, 0, rig_name=b"seed".ljust(24, b"\0") + b"]"))
        with self.assertRaisesRegex(modalrt.LogError, "p.mrtlog: damaged file header \\(rig\\)"):
            modalrt.read_log(path)
        self.assertNotEqual(rig.modalrt("log", "verify", path, check=False).returncode, 0)

    def test_not_a_log_and_a_foreign_version_are_one_line_errors(self):
        path = os.path.join(self.tmp, "x.mrtlog")
        with open(path, "wb") as f:
            f.write(b"hello, world, this is not a log")
        with self.assertRaisesRegex(modalrt.LogError, "x.mrtlog: not a modalrt log"):
            modalrt.read_log(path)
        with open(path, "wb") as f:
            f.write(b"MRTLOG01" + struct.pack("<I", 1) + bytes(80))
        with self.assertRaisesRegex(modalrt.LogError, "x.mrtlog: format version 1"):
            modalrt.read_log(path)
        with self.assertRaisesRegex(modalrt.LogError, "no log-\\*.mrtlog files"):
            modalrt.read_log(self.tmp)
        with self.assertRaisesRegex(modalrt.LogError, "nothing.mrtlog: No such file"):
            modalrt.read_log(os.path.join(self.tmp, "nothing.mrtlog"))


if __name__ == "__main__":
    unittest.main()
