"""The bridge's block format (docs/bridge.md § 3) against modalrt.bridge.decode: blocks built
here from the document's byte table alone (struct, not the package), and hostile ones."""

import ctypes
import struct
import unittest

import numpy as np

from modalrt import bridge, payload


def block(stream, type_name, records, count=None, size=None, version=1, magic=b"MRTB"):
    """A block as § 3.1 lays it out: 72 header bytes, then the records' bytes."""
    body = b"".join(records)
    size = size if size is not None else (len(records[0]) if records else 0)
    count = count if count is not None else len(records)
    head = struct.pack("<4sHHIIQQQ32s", magic, version, stream, size, count, 7, 99, 3,
                       type_name.encode())
    assert len(head) == 72
    return head + body


def sample(seq, s1):
    s = payload.Sample()
    s.layout, s.n_sensors, s.n_actuators, s.seq = 1, 4, 4, seq
    s.sensors[0], s.acc = s1, -s1
    return bytes(s)


class Blocks(unittest.TestCase):
    def test_a_block_decodes_into_the_payload_columns(self):
        data = block(1, "modalrt::Sample_v1", [sample(10, 0.25), sample(11, -1.5)])
        h, rows = bridge.decode(data, 1)
        self.assertEqual((h["count"], h["block_seq"], h["session"], h["missed"]), (2, 7, 99, 3))
        self.assertEqual(h["type_name"], "modalrt::Sample_v1")
        self.assertEqual(rows["seq"].tolist(), [10, 11])
        self.assertEqual(rows["sensors"][:, 0].tolist(), [0.25, -1.5])
        self.assertEqual(rows["acc"].tolist(), [-0.25, 1.5])
        self.assertEqual(len(data), 72 + 2 * ctypes.sizeof(payload.Sample))

    def test_hostile_blocks_are_refused_before_slicing(self):
        good = block(1, "modalrt::Sample_v1", [sample(1, 0.0)])
        cases = {
            "short header": good[:71],
            "short records": good[:-1],
            "trailing byte": good + b"\0",
            "huge count": block(1, "modalrt::Sample_v1", [sample(1, 0.0)], count=2**32 - 1),
            "zero count": block(1, "modalrt::Sample_v1", [sample(1, 0.0)], count=0),
            "record size": block(1, "modalrt::Sample_v1", [sample(1, 0.0)], size=8),
            "type name": block(1, "modalrt::Sample_v9", [sample(1, 0.0)]),
            "version": block(1, "modalrt::Sample_v1", [sample(1, 0.0)], version=2),
            "magic": block(1, "modalrt::Sample_v1", [sample(1, 0.0)], magic=b"XXXX"),
            "stream": block(9, "modalrt::Sample_v1", [sample(1, 0.0)]),
        }
        for what, data in cases.items():
            with self.assertRaises(bridge.WireError, msg=what):
                bridge.decode(data)
        with self.assertRaises(bridge.WireError, msg="a command block where samples are due"):
            cmd = payload.Command()
            bridge.decode(block(2, "modalrt::Command_v4", [bytes(cmd)]), 1)

    def test_the_header_dtype_is_the_documented_72_bytes(self):
        self.assertEqual(bridge.HEADER.itemsize, 72)
        self.assertEqual(bridge.HEADER.fields["count"][1], 12)
        self.assertEqual(bridge.HEADER.fields["type_name"][1], 40)
        self.assertEqual(np.dtype(payload.Command).itemsize, 496)


if __name__ == "__main__":
    unittest.main()
