"""The ctypes payloads against the layout file the Rust code writes."""

import copy
import ctypes
import json
import os
import tempfile
import unittest

import numpy as np

from modalrt import payload


class PayloadLayout(unittest.TestCase):
    def test_every_class_matches_the_rust_layout(self):
        self.assertEqual(payload.differences(payload.LAYOUT), [])
        names = [t["type_name"] for t in payload.LAYOUT["types"]]
        self.assertEqual(names, [c.TYPE_NAME for c in payload.PAYLOADS])

    def test_the_sample_has_the_rust_size_and_offsets(self):
        rust = next(t for t in payload.LAYOUT["types"] if t["type_name"] == "modalrt::Sample_v1")
        self.assertEqual(ctypes.sizeof(payload.Sample), rust["size"])
        self.assertEqual(np.dtype(payload.Sample).itemsize, rust["size"])
        sensors = next(f for f in rust["fields"] if f["name"] == "sensors")
        self.assertEqual(payload.Sample.sensors.offset, sensors["offset"])
        self.assertEqual(sensors["count"], payload.MAX_CHANNELS)

    def test_a_drifted_layout_is_named_field_by_field(self):
        bad = copy.deepcopy(payload.LAYOUT)
        sample = next(t for t in bad["types"] if t["type_name"] == "modalrt::Sample_v1")
        sample["fields"][4]["offset"] += 8
        sample["size"] += 8
        diff = payload.differences(bad)
        self.assertEqual(len(diff), 2, diff)
        self.assertTrue(any("'seq'" in d for d in diff), diff)
        self.assertTrue(any("size 192 here, 200 in Rust" in d for d in diff), diff)

    def test_a_renamed_type_and_an_unknown_one_are_reported(self):
        bad = copy.deepcopy(payload.LAYOUT)
        bad["types"][2]["type_name"] = "modalrt::Sample_v2"
        diff = payload.differences(bad)
        self.assertIn("modalrt::Sample_v1: not in the layout file (renamed or new version?)", diff)
        self.assertIn("modalrt::Sample_v2: in the layout file, not here", diff)

    def test_check_raises_import_error_naming_the_file(self):
        with tempfile.TemporaryDirectory() as d:
            path = os.path.join(d, "layout.json")
            bad = copy.deepcopy(payload.LAYOUT)
            bad["types"][4]["align"] = 4
            with open(path, "w") as f:
                json.dump(bad, f)
            with self.assertRaisesRegex(ImportError, "layout.json: .*Status_v4: align 8 here, 4"):
                payload.check(path)
            with open(path, "w") as f:
                f.write("{not json")
            with self.assertRaisesRegex(ImportError, "cannot read the payload layout file"):
                payload.check(path)


if __name__ == "__main__":
    unittest.main()
