"""Unit tests of the time mapping, the reconnect backoff and the link state (no ROS needed).

    cd clients/ros2/test && python3 -m unittest test_timebase_links
"""

import os
import sys
import unittest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from covis_ros2.links import PeerLinks  # noqa: E402
from covis_ros2.timebase import Backoff, capture_stamp_ns, ros_minus_monotonic_ns  # noqa: E402

S = 1_000_000_000  # ns


class CaptureStampTest(unittest.TestCase):
    def test_the_capture_is_placed_on_the_ros_clock_by_its_age(self):
        # Computed at monotonic 50 s, the capture 30 ms old then; ROS = monotonic + 950 s.
        stamp = capture_stamp_ns(50_000_000, 30_000, 950 * S)
        self.assertEqual(stamp, 1000 * S - 30_000_000)
        # An older daemon without the age: the computation's own time.
        self.assertEqual(capture_stamp_ns(50_000_000, 0, 950 * S), 1000 * S)

    def test_the_clock_offset_takes_the_tightest_reading(self):
        # Readings: monotonic 0, ROS, monotonic; the first try was preempted for 5 ms.
        mono = iter([0, 5_000_000, 6_000_000, 6_000_100, 7_000_000, 7_000_400])
        ros = iter([100 * S + 1_000_000, 100 * S + 6_000_050, 100 * S + 7_000_200])
        offset = ros_minus_monotonic_ns(lambda: next(ros), lambda: next(mono))
        self.assertEqual(offset, 100 * S)


class BackoffTest(unittest.TestCase):
    def test_doubles_to_the_maximum_and_resets(self):
        b = Backoff(0.1, 1.0)
        self.assertEqual([b.next_delay() for _ in range(6)], [0.1, 0.2, 0.4, 0.8, 1.0, 1.0])
        b.reset()
        self.assertEqual(b.next_delay(), 0.1)


class PeerLinksTest(unittest.TestCase):
    def test_events_table_and_model_mismatch(self):
        links = PeerLinks()
        links.on_event({"event": "peer_joined", "peer": 2})
        row = {"node_id": 2, "lost": False, "last_heard_ms": 12.0, "embeddings_received": 100,
               "rate_hz": 15.0}
        links.on_table([row], 10.0)
        links.on_table([dict(row, embeddings_received=112)], 11.0)  # 12 of 15: 20 % lost
        link = links.get(2)
        self.assertAlmostEqual(link.received_rate_hz, 12.0)
        self.assertAlmostEqual(link.loss_rate, 0.2)
        self.assertEqual(link.level(), 0)
        links.on_event({"event": "peer_lost", "peer": 2})
        self.assertEqual((link.state, link.level()), ("lost", 1))
        links.on_status({"inference": {"model_mismatch": [{"peer": 2, "model_id": "m2"}]}})
        self.assertEqual((link.level(), link.model_id), (2, "m2"))
        self.assertIn("m2", link.message())
        links.on_status({"inference": {"model_mismatch": []}})
        self.assertIsNone(link.model_id)
        values = dict(link.values())
        self.assertEqual(values["loss_rate"], "0.200")
        self.assertEqual(values["model_id"], "")


if __name__ == "__main__":
    unittest.main(verbosity=2)
