"""The bridge's own time per pose and per BEV grid, in one process with nothing else in it: pose
and bev events fed to CovisBridge.on_event by hand (the reader thread is not started, no covisd
is needed), timed from the call to publish() returned, as the bridge reports on /diagnostics;
and the grid's conversion alone (bev.bev_to_grid: the 60 x 60 logits to OccupancyGrid values
in base_link).

    .cache/ros2/bin/python clients/ros2/test/bench_bridge.py [COUNT]
"""

import os
import random
import struct
import sys
import threading
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import rclpy  # noqa: E402

from covis_ros2 import bridge  # noqa: E402
from covis_ros2.bev import bev_to_grid  # noqa: E402

POSE = {"event": "pose", "peer": 2, "position": [0.1, 0.0, -5.0],
        "position_var": [0.1, 0.2, 0.3], "rotation": [0.0, 0.2, 0.0, 0.98], "rotation_var": 0.01,
        "own_capture_time_us": 10**12, "peer_capture_time_us": 10**12 - 5000,
        "computed_at_us": 1, "own_capture_age_us": 0}
BEV = {"event": "bev", "own_capture_time_us": 10**12, "computed_at_us": 1,
       "own_capture_age_us": 0, "frame": "robot", "rows": 60, "columns": 60, "cell_m": 0.1,
       "origin_m": [-3.0, -3.0], "dtype": "f32",
       "peers": [{"peer": 2, "capture_time_us": 10**12 - 5000, "age_us": 5000}]}
#: Logits of a learned model's spread (seeded): every occupancy value is reached.
LOGITS = struct.pack("<3600f", *(random.Random(1).gauss(0.0, 4.0) for _ in range(3600)))


def timed(count, step):
    """p50, p99, max (us) of `count` calls of step(), after 100 to warm up."""
    for _ in range(100):
        step()
    times = []
    for _ in range(count):
        t = time.monotonic_ns()
        step()
        times.append(time.monotonic_ns() - t)
    times.sort()
    return times[count // 2] / 1e3, times[int(count * 0.99)] / 1e3, times[-1] / 1e3


def report(what, count, figures):
    p50, p99, largest = figures
    print(f"{what}, {count}: p50 {p50:.1f} us, p99 {p99:.1f} us, max {largest:.1f} us")


def main():
    count = int(sys.argv[1]) if len(sys.argv) > 1 else 2000
    rclpy.init()
    start = threading.Thread.start
    threading.Thread.start = lambda self: None  # keep the reader thread from starting
    try:
        node = bridge.CovisBridge()
    finally:
        threading.Thread.start = start
    report("bridge's own time per pose", count,
           timed(count, lambda: node.on_event(POSE, time.monotonic_ns())))
    report("bridge's own time per grid", count,
           timed(count, lambda: node.on_event(BEV, time.monotonic_ns(), LOGITS)))
    report("grid conversion alone (bev_to_grid)", count,
           timed(count, lambda: bev_to_grid(BEV, LOGITS, node.extrinsic)))
    node.destroy_node()
    rclpy.try_shutdown()


if __name__ == "__main__":
    main()
