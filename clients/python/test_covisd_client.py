"""Tests of covisd_client against running daemons (run by tests/tests/air.rs).

Environment: COVISD_SOCKET (daemon A) and COVISD_PEER_SOCKET (daemon B, same team).
"""

import os
import struct
import sys
import threading
import time
import unittest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from covisd_client import Client, CovisdError, bev_cell_centre, bev_grid, encode_frame  # noqa: E402

ROWS, FEATURES = 128, 24


def tensor(counter):
    # Finite f16 values: keep every high byte below 0x7c.
    return bytes((counter + i) % 256 if i % 2 == 0 else (i // 2) % 0x7b
                 for i in range(ROWS * FEATURES * 2))


class ClientTest(unittest.TestCase):
    def test_status_and_peers(self):
        with Client(os.environ["COVISD_SOCKET"]) as c:
            s = c.status()
            self.assertIn("node_id", s)
            self.assertFalse(s["insecure"])
            self.assertIsInstance(c.peers(), list)

    def test_errors_are_raised(self):
        with Client(os.environ["COVISD_SOCKET"]) as c:
            with self.assertRaises(CovisdError):
                c.request({"op": "frobnicate"})
            with self.assertRaises(CovisdError):
                c.publish(b"\0" * 10, rows=ROWS, features=FEATURES)
            with self.assertRaises(CovisdError):
                c.publish(tensor(0), rows=ROWS, features=FEATURES, dtype="f64")
            self.assertIn("node_id", c.status())  # the connection survives errors

    def test_published_embedding_arrives_at_the_peer(self):
        a_path, b_path = os.environ["COVISD_SOCKET"], os.environ["COVISD_PEER_SOCKET"]
        with Client(a_path) as a:
            a_node = a.status()["node_id"]
        published = set()
        received = []

        def listen():
            with Client(b_path) as b:
                for header, payload in b.subscribe(["embedding"], timeout=20):
                    if header.get("event") == "embedding" and header["peer"] == a_node:
                        received.append((header, payload))
                        if len(received) >= 3:
                            return

        t = threading.Thread(target=listen, daemon=True)
        t.start()
        with Client(a_path) as a:
            deadline = time.monotonic() + 15
            n = 0
            while t.is_alive() and time.monotonic() < deadline:
                payload = tensor(n)
                a.publish(payload, rows=ROWS, features=FEATURES)
                published.add(payload)
                n += 1
                time.sleep(0.066)
        t.join(1)
        self.assertGreaterEqual(len(received), 3)
        for header, payload in received:
            self.assertEqual(header["rows"], ROWS)
            self.assertEqual(header["dtype"], "f16")
            self.assertIn(payload, published)

    def test_bev_grid_decoding(self):
        header = {"event": "bev", "rows": 2, "columns": 3, "dtype": "f32", "cell_m": 0.1,
                  "origin_m": [-0.15, -0.1]}
        payload = struct.pack("<6f", 0, 1, 2, 3, 4, -5.5)
        self.assertEqual(bev_grid(header, payload), [[0, 1, 2], [3, 4, -5.5]])
        with self.assertRaises(ValueError):
            bev_grid(header, payload[:-4])
        x, z = bev_cell_centre(header, 1, 2)
        self.assertAlmostEqual(x, 0.1)
        self.assertAlmostEqual(z, 0.05)

    def test_frame_encoding(self):
        f = encode_frame({"op": "status"}, b"xy")
        self.assertEqual(f[:8], b"\0\0\0\x0f\0\0\0\x02")
        self.assertEqual(f[8:-2], b'{"op":"status"}')


if __name__ == "__main__":
    unittest.main(verbosity=2)
