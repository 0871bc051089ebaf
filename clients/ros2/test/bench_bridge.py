"""The bridge's own time per pose, in one process with nothing else in it: pose events fed to
CovisBridge.on_event by hand (the reader thread is not started, no covisd is needed), timed
from the call to publish() returned, as the bridge reports on /diagnostics.

    .cache/ros2/bin/python clients/ros2/test/bench_bridge.py [COUNT]
"""

import os
import sys
import threading
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import rclpy  # noqa: E402

from covis_ros2 import bridge  # noqa: E402

POSE = {"event": "pose", "peer": 2, "position": [0.1, 0.0, -5.0],
        "position_var": [0.1, 0.2, 0.3], "rotation": [0.0, 0.2, 0.0, 0.98], "rotation_var": 0.01,
        "own_capture_time_us": 10**12, "peer_capture_time_us": 10**12 - 5000,
        "computed_at_us": 1, "own_capture_age_us": 0}


def main():
    count = int(sys.argv[1]) if len(sys.argv) > 1 else 2000
    rclpy.init()
    start = threading.Thread.start
    threading.Thread.start = lambda self: None  # keep the reader thread from starting
    try:
        node = bridge.CovisBridge()
    finally:
        threading.Thread.start = start
    for _ in range(100):  # warm-up
        node.on_event(POSE, time.monotonic_ns())
    times = []
    for _ in range(count):
        t = time.monotonic_ns()
        node.on_event(POSE, t)
        times.append(time.monotonic_ns() - t)
    times.sort()
    print(f"bridge's own time per pose, {count} poses: p50 {times[count // 2] / 1e3:.1f} us, "
          f"p99 {times[int(count * 0.99)] / 1e3:.1f} us, max {times[-1] / 1e3:.1f} us")
    node.destroy_node()
    rclpy.try_shutdown()


if __name__ == "__main__":
    main()
