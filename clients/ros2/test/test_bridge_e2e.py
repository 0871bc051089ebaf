"""End to end, for real: two covisd over covis-air with the oracle pose model, the bridge as its
own process (the package installed by its setup.py; its entry point and installed parameters
file), an rclpy subscriber here. Run by
`cargo test -p covisd --test ros2` (daemon/tests/ros2.rs), which provides the environment:

    COVISD_BIN               the covisd binary
    COVIS_ENC_MODEL          the tiny `enc` test model (the bridge's camera encoder)
    COVIS_A_CONFIG, COVIS_A_SOCKET, COVIS_B_CONFIG, COVIS_B_SOCKET
                             two robots of one team (node ids 1 and 2, same hub, oracle model)

Checks, against the oracle's true relative pose: a peer 5 m ahead is +x, 3 m to the left +y,
one turned 90 degrees left has yaw +90 degrees; frame ids carry the robot prefix; stamps are the
capture time on the ROS clock; covariance is in the message's units. The BEV (the oracle BEV
pair, docs/models.md): a world point robot 2's view holds, 2 m ahead of robot 1 and 1 m to its
left, is painted in robot 1's OccupancyGrid at (2, 1) in robot1/base_link (REP 103), nothing
else is; the grid's size, resolution, origin, occupancy values and stamp (robot 1's capture
time, as its poses'). Then: covisd
restarts (the bridge reconnects), the peer is lost (diagnostics say so), the peer comes back
with another model (diagnostics say so, and no pose of it is published); robot 1's camera
images go through the bridge's encoder to robot 2. Prints the bridge's
latency: pose event (read by a direct covisd client here) to ROS message (received here).
"""

import math
import os
import select
import shutil
import signal
import statistics
import subprocess
import sys
import threading
import time

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped, TransformStamped
from nav_msgs.msg import OccupancyGrid
from rclpy.executors import SingleThreadedExecutor

HERE = os.path.dirname(os.path.abspath(__file__))
PACKAGE = os.path.dirname(HERE)
sys.path.insert(0, PACKAGE)
from covisd_client import Client, CovisdError  # noqa: E402
from covis_ros2.frames import matrix_to_rpy, quaternion_to_matrix  # noqa: E402

MODEL_ID = "oyu1brtpe18"
ROWS, FEATURES = 128, 24
OWN = (1.0, 2.0, 0.3)  # robot 1's true world pose (x, z, heading)


#: Log files shown when a check fails.
LOGS = []


def fail(message):
    for path in LOGS:
        with open(path, errors="replace") as f:
            print(f"--- {path} (last 40 lines)\n" + "".join(f.readlines()[-40:]), flush=True)
    print(f"FAIL: {message}", flush=True)
    raise SystemExit(1)


def check(condition, message):
    if not condition:
        fail(message)


#: An unused view point of the oracle BEV pair's encoding: outside every grid.
VIEW_UNUSED = 1000.0


def oracle_embedding(x, z, heading, view=()):
    """docs/models.md, "The oracle pose model and its encoding", and in rows 1.. the points
    (x, z) of the robot's view in its own frame ("The oracle BEV pair and its view encoding")."""
    heading = (heading + math.pi) % (2 * math.pi) - math.pi
    values = []
    for v in (x, z, heading):
        rest = v
        for _ in range(3):
            term = np.float16(rest)
            values.append(term)
            rest -= float(term)
    t = np.full((ROWS, FEATURES), VIEW_UNUSED, dtype="<f2")
    t[0, :] = 0
    t[0, :9] = values
    per_row = FEATURES // 2
    for k, (px, pz) in enumerate(view):
        t[1 + k // per_row, 2 * (k % per_row):2 * (k % per_row) + 2] = (px, pz)
    return t.tobytes()


def world_pose_of(forward, left, yaw):
    """Robot 2's world pose that puts it `forward`/`left` of robot 1, turned by `yaw` (REP 103
    terms). Model frame: x right, z back, so p_ij = (-left, 0, -forward); p_j = p_i + R_i p_ij
    with R_i the rotation by the heading about +Y."""
    x, z, h = OWN
    px, pz = -left, -forward
    c, s = math.cos(h), math.sin(h)
    return x + c * px + s * pz, z - s * px + c * pz, h + yaw


class Daemon:
    def __init__(self, name):
        self.config = os.environ[f"COVIS_{name}_CONFIG"]
        self.socket = os.environ[f"COVIS_{name}_SOCKET"]
        self.log = open(self.config + ".log", "ab")
        LOGS.append(self.log.name)
        self.proc = None

    def start(self):
        self.proc = subprocess.Popen([os.environ["COVISD_BIN"], "run", "--config", self.config],
                                     stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                     stderr=self.log)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            check(self.proc.poll() is None, f"covisd {self.config} exited: see {self.log.name}")
            try:
                with Client(self.socket) as c:
                    c.status()
                return
            except CovisdError:
                time.sleep(0.05)
        fail(f"covisd {self.config} did not open {self.socket}")

    def stop(self):
        if self.proc and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            self.proc.wait(10)


class Publisher(threading.Thread):
    """Publishes each robot's oracle embedding at 15 Hz, whatever the daemons do."""

    def __init__(self, daemons):
        super().__init__(daemon=True)
        self.daemons = daemons
        self.poses = {"A": OWN, "B": world_pose_of(5.0, 0.0, 0.0)}
        self.models = {"A": MODEL_ID, "B": MODEL_ID}
        #: What each robot's camera sees: points (x, z) in its own frame.
        self.views = {"A": [], "B": []}
        self.running = True
        #: Robot 1's publications: capture_time_us -> (monotonic ns before, after the call).
        self.published_a = {}
        #: Robots not published for (robot 1, once its camera takes over).
        self.skip = set()

    def run(self):
        clients = {}
        while self.running:
            for name, daemon in self.daemons.items():
                if name in self.skip:
                    continue
                try:
                    if name not in clients:
                        clients[name] = Client(daemon.socket)
                    before = time.monotonic_ns()
                    embedding = oracle_embedding(*self.poses[name], self.views[name])
                    capture = clients[name].publish(embedding, ROWS, FEATURES,
                                                    model_id=self.models[name])
                    if name == "A":
                        self.published_a[capture] = (before, time.monotonic_ns())
                except (CovisdError, OSError):
                    clients.pop(name, None)
            time.sleep(1 / 15)


class DirectEvents(threading.Thread):
    """covisd's pose and bev events as a client reads them, with their arrival times
    (monotonic ns)."""

    def __init__(self, socket):
        super().__init__(daemon=True)
        self.socket, self.events, self.grids = socket, [], []

    def run(self):
        try:
            with Client(self.socket) as c:
                for header, _ in c.subscribe(["pose", "bev"]):
                    if header.get("event") == "pose":
                        self.events.append((time.monotonic_ns(), header))
                    elif header.get("event") == "bev":
                        self.grids.append((time.monotonic_ns(), header))
        except (CovisdError, OSError):
            pass


class Listener:
    """The ROS side: pose messages of peer 2, the BEV grids and the diagnostics, with arrival
    times."""

    def __init__(self):
        self.node = rclpy.create_node("covis_bridge_test")
        self.poses, self.diagnostics, self.transforms, self.grids = [], [], [], []
        self.node.create_subscription(PoseWithCovarianceStamped, "/covis/peer_2/pose",
                                      lambda m: self.poses.append((time.monotonic_ns(), m)), 50)
        self.node.create_subscription(OccupancyGrid, "/covis/bev",
                                      lambda m: self.grids.append((time.monotonic_ns(), m)), 50)
        self.node.create_subscription(TransformStamped, "/tf_test",
                                      lambda m: self.transforms.append(m), 50)
        self.node.create_subscription(DiagnosticArray, "/diagnostics",
                                      lambda m: self.diagnostics.append(m), 50)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.spinner = threading.Thread(target=self.executor.spin, daemon=True)
        self.spinner.start()

    def close(self):
        """Stops spinning before ROS shuts down: a middleware thread still running at exit
        aborts the process."""
        self.executor.shutdown(timeout_sec=5)
        self.spinner.join(5)
        self.node.destroy_node()

    def ros_now_ns(self):
        return self.node.get_clock().now().nanoseconds

    def wait_pose(self, want, after_ns, limit=15.0):
        """The first pose received after `after_ns` within 1 mm of `want` (x, y, z)."""
        deadline = time.monotonic() + limit
        while time.monotonic() < deadline:
            for rx, m in list(self.poses):
                p = m.pose.pose.position
                if rx > after_ns and math.dist((p.x, p.y, p.z), want) < 1e-3:
                    return rx, m
            time.sleep(0.02)
        last = self.poses[-1][1].pose.pose.position if self.poses else None
        fail(f"no pose near {want} within {limit} s (last: {last})")

    def wait_status(self, name, predicate, limit=15.0):
        """The first diagnostic status called `name` (received from now on) that satisfies
        `predicate(status, values)`."""
        seen = len(self.diagnostics)
        deadline = time.monotonic() + limit
        last = None
        while time.monotonic() < deadline:
            for array in self.diagnostics[seen:]:
                for s in array.status:
                    if s.name == name:
                        last = s
                        if predicate(s, {kv.key: kv.value for kv in s.values}):
                            return s
            time.sleep(0.05)
        fail(f"no diagnostic {name!r} as expected within {limit} s (last: {last})")


def ros_minus_monotonic_ns(listener):
    """The ROS clock minus CLOCK_MONOTONIC, read together (tightest of 20 tries)."""
    best = None
    for _ in range(20):
        before = time.monotonic_ns()
        ros = listener.ros_now_ns()
        after = time.monotonic_ns()
        if best is None or after - before < best[0]:
            best = (after - before, ros - (before + after) // 2)
    return best[1]


def expected_stamp_ns(h, clock_ns):
    """Where this test puts a pose event's own capture on the ROS clock: its computation time
    (CLOCK_MONOTONIC) less the capture's age then."""
    return (h["computed_at_us"] - h["own_capture_age_us"]) * 1000 + clock_ns


def matching_event(direct, stamp_ns, clock_ns, limit=3.0):
    """The direct pose event of peer 2 whose expected stamp is nearest to a ROS stamp, waiting
    for the direct client to have read it; and how far apart the two are (ms)."""
    deadline = time.monotonic() + limit
    while True:
        events = [h for _, h in direct.events if h["peer"] == 2]
        if events:
            h = min(events, key=lambda h: abs(expected_stamp_ns(h, clock_ns) - stamp_ns))
            error_ms = abs(expected_stamp_ns(h, clock_ns) - stamp_ns) / 1e6
            if error_ms < 1.0 or time.monotonic() > deadline:
                return h, error_ms
        elif time.monotonic() > deadline:
            fail("the direct client read no pose event")
        time.sleep(0.02)


def check_scenario(listener, publisher, direct, forward, left, yaw):
    publisher.poses["B"] = world_pose_of(forward, left, yaw)
    rx, m = listener.wait_pose((forward, left, 0.0), time.monotonic_ns())
    clock_ns = ros_minus_monotonic_ns(listener)
    check(m.header.frame_id == "robot1/base_link", f"frame id {m.header.frame_id}")
    roll, pitch, got_yaw = matrix_to_rpy(quaternion_to_matrix(
        (m.pose.pose.orientation.x, m.pose.pose.orientation.y, m.pose.pose.orientation.z,
         m.pose.pose.orientation.w)))
    check(abs(roll) < 1e-4 and abs(pitch) < 1e-4 and abs(got_yaw - yaw) < 1e-4,
          f"rpy {(roll, pitch, got_yaw)}, want yaw {yaw}")
    # The stamp is robot 1's capture time on the ROS clock, not the time of publication.
    stamp_ns = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
    h, error_ms = matching_event(direct, stamp_ns, clock_ns)
    check(error_ms < 1.0, f"stamp {stamp_ns} is {error_ms:.3f} ms off the capture time")
    # And that is when robot 1 published its embedding (the capture time covisd gave it): the
    # stamp falls within that publish call, not at the pose's publication.
    before, after = publisher.published_a[h["own_capture_time_us"]]
    check(before + clock_ns - 1_000_000 <= stamp_ns <= after + clock_ns + 1_000_000,
          f"stamp {stamp_ns} outside the publish call [{before + clock_ns}, {after + clock_ns}]"
          f" (received {rx + clock_ns})")
    # Covariance in the message's units: the oracle's variances (docs/models.md) on REP 103
    # axes, the rotation's as rad^2 (4 x the chordal variance).
    d = math.hypot(forward, left)
    overlap = min(1.0, max(0.0, (math.cos(yaw) + 0.5) / 1.5))
    grow = 1 + 99 * (1 - overlap)
    pos_var = (0.05 + 0.02 * d) ** 2 * grow
    rot_var = 4 * (0.01 + 0.002 * d) ** 2 * grow
    cov = m.pose.covariance
    for i, want in enumerate([pos_var] * 3 + [rot_var] * 3):
        check(abs(cov[i * 7] - want) < 1e-3 * want, f"covariance[{i}][{i}] {cov[i * 7]} vs {want}")
    # The same pose to TF, between this robot's prefixed frames.
    deadline = time.monotonic() + 5
    tf = None
    while tf is None and time.monotonic() < deadline:
        tf = next((t for t in list(listener.transforms) if t.header.stamp == m.header.stamp),
                  None)
        time.sleep(0.02)
    check(tf is not None, "no transform with the pose's stamp")
    check((tf.header.frame_id, tf.child_frame_id) == ("robot1/base_link", "robot1/covis_peer_2"),
          f"TF {tf.header.frame_id} -> {tf.child_frame_id}")
    tr, p = tf.transform.translation, m.pose.pose.position
    check((tr.x, tr.y, tr.z) == (p.x, p.y, p.z) and tf.transform.rotation == m.pose.pose.orientation,
          f"TF {tf.transform} vs pose {m.pose.pose}")
    print(f"ok: peer {forward} m ahead, {left} m left, yaw {math.degrees(yaw):.0f} deg -> "
          f"({m.pose.pose.position.x:.4f}, {m.pose.pose.position.y:.4f}, "
          f"{m.pose.pose.position.z:.4f}) yaw {math.degrees(got_yaw):.4f} deg, "
          f"stamp within {error_ms:.3f} ms of the capture time, "
          f"{(rx + clock_ns - stamp_ns) / 1e6:.1f} ms before its arrival", flush=True)


def stamp_of(m):
    return m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec


def wait_grid(listener, after_ns, predicate, limit=15.0):
    """The first OccupancyGrid received after `after_ns` that satisfies `predicate(data)`."""
    deadline = time.monotonic() + limit
    while time.monotonic() < deadline:
        for rx, m in list(listener.grids):
            if rx > after_ns and predicate(m.data):
                return rx, m
        time.sleep(0.02)
    fail(f"no BEV grid as expected within {limit} s ({len(listener.grids)} received)")


def check_bev(listener, publisher, direct, forward, left):
    """Robot 2 sees a world point `forward` m ahead of robot 1 and `left` m to its left: robot
    1's OccupancyGrid paints the oracle's coarse cell (0.3 m) around it at (forward, left) in
    robot1/base_link, and nothing else; the grid is stamped at robot 1's capture time."""
    # Before: nobody sees anything, so every cell is free (-5 logits: 1), none unknown (-1).
    wait_grid(listener, time.monotonic_ns(), lambda data: set(data) == {1})
    x, z, h = OWN
    px, pz = -left, -forward  # the point in robot 1's model frame (x right, z back)
    c, s = math.cos(h), math.sin(h)
    wx, wz = x + c * px + s * pz, z - s * px + c * pz
    bx, bz, bh = publisher.poses["B"]
    dx, dz = wx - bx, wz - bz
    c, s = math.cos(bh), math.sin(bh)
    publisher.views["B"] = [(c * dx - s * dz, s * dx + c * dz)]
    rx, m = wait_grid(listener, time.monotonic_ns(), lambda data: max(data) > 50)
    clock_ns = ros_minus_monotonic_ns(listener)
    info, o = m.info, m.info.origin
    check(m.header.frame_id == "robot1/base_link", f"grid frame id {m.header.frame_id}")
    check((info.width, info.height, len(m.data)) == (60, 60, 3600),
          f"grid {info.width} x {info.height}, {len(m.data)} cells")
    check(abs(info.resolution - 0.1) < 1e-6, f"resolution {info.resolution}")
    check(math.dist((o.position.x, o.position.y, o.position.z), (-3.0, -3.0, 0.0)) < 1e-6
          and (o.orientation.x, o.orientation.y, o.orientation.z, o.orientation.w)
          == (0.0, 0.0, 0.0, 1.0), f"origin {o}")
    # The oracle's logits are -5 (free) and 5 (seen by one robot): 1 and 99.
    check(sorted(set(m.data)) == [1, 99], f"occupancy values {sorted(set(m.data))}")
    cells = [(k % info.width, k // info.width) for k, v in enumerate(m.data) if v == 99]
    centres = [(o.position.x + (i + 0.5) * info.resolution,
                o.position.y + (j + 0.5) * info.resolution) for i, j in cells]
    # The point's cell (REP 103: forward is +x, left +y), and the 3 x 3 fine cells of its
    # coarse cell around it, nothing else.
    at = (math.floor((forward - o.position.x) / info.resolution),
          math.floor((left - o.position.y) / info.resolution))
    check(at in cells, f"the point's cell {at} is not painted: {cells}")
    check(len(cells) == 9 and all(abs(cx - forward) < 0.3 and abs(cy - left) < 0.3
                                  for cx, cy in centres), f"painted cells at {centres}")
    # The stamp: robot 1's capture time, as its poses of the same embedding are stamped.
    stamp_ns = stamp_of(m)
    deadline = time.monotonic() + 3
    while True:
        events = [h for _, h in direct.grids if h["peers"]]
        h = min(events, key=lambda h: abs(expected_stamp_ns(h, clock_ns) - stamp_ns),
                default=None)
        error_ms = abs(expected_stamp_ns(h, clock_ns) - stamp_ns) / 1e6 if h else math.inf
        if error_ms < 1.0 or time.monotonic() > deadline:
            break
        time.sleep(0.02)
    check(error_ms < 1.0, f"grid stamp {stamp_ns} is {error_ms:.3f} ms off the capture time")
    check([p["peer"] for p in h["peers"]] == [2], f"contributors {h['peers']}")
    before, after = publisher.published_a[h["own_capture_time_us"]]
    check(before + clock_ns - 1_000_000 <= stamp_ns <= after + clock_ns + 1_000_000,
          f"grid stamp {stamp_ns} outside the publish call [{before + clock_ns}, "
          f"{after + clock_ns}]")
    pose_skew_ms = min((abs(stamp_of(p) - stamp_ns) / 1e6 for _, p in listener.poses),
                       default=math.inf)
    # Network time's corrections between the pose and the grid move one against the other.
    check(pose_skew_ms < 0.5, f"no pose stamped as the grid ({pose_skew_ms:.3f} ms)")
    # What the bridge adds per grid: its arrival here minus the bev event's at a direct client.
    arrivals = {expected_stamp_ns(h, clock_ns): rx for rx, h in direct.grids}
    added = []
    for grid_rx, g in list(listener.grids):
        nearest = min(arrivals, key=lambda s: abs(s - stamp_of(g)))
        if abs(nearest - stamp_of(g)) < 1_000_000:
            added.append((grid_rx - arrivals[nearest]) / 1e6)
    xs, ys = [c[0] for c in centres], [c[1] for c in centres]
    print(f"ok: BEV point {forward} m ahead, {left} m left -> painted cell {at} of "
          f"{len(cells)}, centres x {min(xs):.2f}..{max(xs):.2f} y {min(ys):.2f}..{max(ys):.2f};"
          f" stamp within {error_ms:.3f} ms of the capture time and {pose_skew_ms * 1e3:.1f} us"
          f" of a pose's; bridge latency, bev event to OccupancyGrid: "
          f"{quantiles(sorted(added))}", flush=True)


def latency_ms(listener, direct, clock_ns):
    """Per ROS message: its arrival minus the arrival of the same pose event at a direct client
    (what the bridge adds), and minus the event's `computed_at_us` (the daemon's monotonic
    clock, the same CLOCK_MONOTONIC as time.monotonic_ns: the daemon's forwarding included)."""
    by_stamp = {}
    for rx, h in direct.events:
        if h["peer"] == 2:
            by_stamp.setdefault(expected_stamp_ns(h, clock_ns), (rx, h["computed_at_us"]))
    added, since_computed = [], []
    for rx, m in listener.poses:
        stamp_ns = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
        if not by_stamp:
            break
        nearest = min(by_stamp, key=lambda s: abs(s - stamp_ns))
        if abs(nearest - stamp_ns) < 1_000_000:
            direct_rx, computed_us = by_stamp[nearest]
            added.append((rx - direct_rx) / 1e6)
            since_computed.append((rx - computed_us * 1000) / 1e6)
    return sorted(added), sorted(since_computed)


def quantiles(values):
    """'n=.. p50=.. p99=.. max=..' of sorted values (ms)."""
    p99 = values[min(len(values) - 1, int(0.99 * len(values)))]
    return (f"n={len(values)} p50={statistics.median(values):.3f} ms p99={p99:.3f} ms "
            f"max={values[-1]:.3f} ms")


def network_to_ros_ns(listener, socket):
    """ROS time minus network time (ns), from the tightest of 5 status round trips."""
    best = None
    with Client(socket) as c:
        for _ in range(5):
            before = listener.ros_now_ns()
            network = c.status()["network_time_us"]
            after = listener.ros_now_ns()
            if best is None or after - before < best[0]:
                best = (after - before, (before + after) // 2 - network * 1000)
    return best[1]


def check_camera(listener, publisher, a, b):
    """Robot 1's camera through the bridge's encoder: each image's embedding reaches robot 2
    with the team's model id, the tensor the `enc` model gives, and the image's capture time."""
    from sensor_msgs.msg import Image

    from covis_ros2.encoder import Encoder, image_to_input

    publisher.skip.add("A")
    camera = listener.node.create_publisher(Image, "/camera/image_raw", 1)
    deadline = time.monotonic() + 15
    while camera.get_subscription_count() == 0 and time.monotonic() < deadline:
        time.sleep(0.05)  # discovery: images sent before the bridge subscribes are lost
    check(camera.get_subscription_count() > 0, "the bridge did not subscribe to the camera")
    encoder = Encoder(os.environ["COVIS_ENC_MODEL"])
    received = []
    with Client(b.socket) as c:
        c.request({"op": "subscribe", "events": ["embedding"]})
        for n in range(40):
            w, h = 320, 240
            y, x = np.mgrid[0:h, 0:w]
            pixels = np.stack([(x + n) % 256, (y * 2) % 256, np.full_like(x, n * 5 % 256)],
                              axis=-1).astype(np.uint8)
            msg = Image(height=h, width=w, encoding="rgb8", step=w * 3, data=pixels.tobytes())
            # Captured 500 ms ago: a bridge stamping at publication would be 500 ms off.
            stamp_ns = listener.ros_now_ns() - 500_000_000
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
            msg.header.frame_id = "robot1/camera"
            want = encoder.encode(image_to_input(msg.data.tobytes(), w, h, "rgb8", w * 3))
            camera.publish(msg)
            deadline = time.monotonic() + 2.0
            while time.monotonic() < deadline:
                if not select.select([c.sock], [], [], 0.2)[0]:
                    continue  # nothing yet: the image may still be on its way
                header, payload = c.read_frame()
                if header.get("event") == "embedding" and header["peer"] == 1 \
                        and payload == want:
                    ros_of_capture = (header["capture_time_us"] * 1000
                                      + network_to_ros_ns(listener, a.socket))
                    received.append((header, (ros_of_capture - stamp_ns) / 1e6))
                    break
            if len(received) >= 5:
                break
    check(len(received) >= 5, f"{len(received)} of the camera's embeddings reached robot 2")
    for header, error_ms in received:
        check(header["model_id"] == MODEL_ID and header["rows"] == 128, f"{header}")
        # Both the bridge's and this test's readings of network time are within half a
        # status round trip, which a loaded machine stretches to tens of milliseconds.
        check(abs(error_ms) < 50.0, f"capture time {error_ms:.3f} ms off the image's stamp")
    enc = listener.wait_status("covis_bridge: encoder", lambda s, v: int(v["published"]) >= 5)
    values = {kv.key: kv.value for kv in enc.values}
    errors = ", ".join(f"{e:+.2f}" for _, e in received)
    print(f"ok: camera to embedding: {len(received)} embeddings at robot 2, capture time vs "
          f"the image stamp (ms): {errors}; encoder (tiny enc, preprocessing included) "
          f"p50={values['encode_p50_ms']} ms max={values['encode_max_ms']} ms", flush=True)


def install_package(folder):
    """Installs the package as a ROS 2 build would (setup.py: modules, the entry point, the
    ament index marker, share/ files) into `folder`; returns the entry point and the installed
    parameters file. From a copy: a build writes into the source tree."""
    source = os.path.join(folder, "source")
    shutil.copytree(PACKAGE, source, ignore=shutil.ignore_patterns("test", "__pycache__"))
    target = os.path.join(folder, "install")
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
                    "--no-build-isolation", "--no-index", "--target", target, source],
                   check=True)
    share = os.path.join(target, "share")
    for path in ("ament_index/resource_index/packages/covis_ros2", "covis_ros2/package.xml",
                 "covis_ros2/launch/covis_bridge.launch.py"):
        check(os.path.isfile(os.path.join(share, path)), f"{path} not installed")
    return target, os.path.join(target, "bin", "covis_bridge"), os.path.join(
        share, "covis_ros2", "config", "covis_bridge.yaml")


def main():
    a, b = Daemon("A"), Daemon("B")
    bridge_log = open(a.config + ".bridge.log", "wb")
    LOGS.append(bridge_log.name)
    target, entry_point, params = install_package(os.path.dirname(a.config))
    # tf2_ros has no PyPI wheel: a stand-in shows what the bridge hands to TF.
    path = [target, os.path.join(HERE, "tf2_stub"), os.environ.get("PYTHONPATH", "")]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(path))
    bridge = subprocess.Popen(
        [entry_point, "--ros-args", "--params-file", params, "-p", f"socket:={a.socket}",
         "-p", "frame_prefix:=robot1/", "-p", "poll_period_s:=0.5",
         "-p", f"encoder.model:={os.environ['COVIS_ENC_MODEL']}", "-p", f"encoder.model_id:={MODEL_ID}"],
        env=env, stdout=bridge_log, stderr=subprocess.STDOUT)
    rclpy.init()
    listener = Listener()
    publisher = None
    try:
        # Started before covisd: the bridge says it cannot reach it, and keeps trying.
        listener.wait_status("covis_bridge: link", lambda s, v: v["connected"] != "True"
                             and "unreachable" in s.message)
        a.start()
        b.start()
        publisher = Publisher({"A": a, "B": b})
        publisher.start()
        direct = DirectEvents(a.socket)
        direct.start()
        check_scenario(listener, publisher, direct, 5.0, 0.0, 0.0)
        check_scenario(listener, publisher, direct, 0.0, 3.0, 0.0)
        check_scenario(listener, publisher, direct, 4.0, 0.0, math.pi / 2)
        check_scenario(listener, publisher, direct, 2.0, -1.0, -0.7)
        check_bev(listener, publisher, direct, 2.0, 1.0)
        listener.wait_status("covis_bridge: peer 2", lambda s, v: v["state"] == "joined"
                             and v["received_rate_hz"] != "" and int(v["poses"]) > 0)
        time.sleep(3.0)  # a few seconds of poses for the latency figures
        lat, since_computed = latency_ms(listener, direct, ros_minus_monotonic_ns(listener))
        check(len(lat) >= 20, f"only {len(lat)} poses matched to their events")
        p50 = statistics.median(lat)
        print(f"bridge latency, pose event to ROS message: {quantiles(lat)}", flush=True)
        print(f"pose computed in covisd to ROS message: {quantiles(since_computed)}", flush=True)
        # A guard against a regression by an order of magnitude, not the target (2 ms): the
        # figure depends on the machine's load; docs/benchmarks.md has it measured.
        check(p50 < 50.0, f"the bridge adds {p50:.3f} ms (median)")
        handling = listener.wait_status("covis_bridge: link",
                                        lambda s, v: v["pose_handling_p50_us"] != ""
                                        and v["grid_handling_p50_us"] != "")
        values = {kv.key: kv.value for kv in handling.values}
        print(f"bridge's own time per pose (event read to publish() returned): "
              f"p50={values['pose_handling_p50_us']} us max={values['pose_handling_max_us']} us;"
              f" per grid: p50={values['grid_handling_p50_us']} us "
              f"max={values['grid_handling_max_us']} us", flush=True)

        # covisd restarts: the bridge reconnects and poses flow again.
        a.stop()
        listener.wait_status("covis_bridge: link", lambda s, v: v["connected"] == "False")
        a.start()
        restarted = time.monotonic_ns()
        listener.wait_pose((2.0, -1.0, 0.0), restarted)
        listener.wait_status("covis_bridge: link", lambda s, v: v["connected"] == "True"
                             and int(v["reconnects"]) >= 1)
        print("ok: reconnected after covisd restarted", flush=True)

        # The peer goes away: lost.
        b.stop()
        listener.wait_status("covis_bridge: peer 2", lambda s, v: v["state"] == "lost"
                             and s.level == b"\x01")
        print("ok: peer loss on /diagnostics", flush=True)

        # It comes back running another model: reported, never paired.
        publisher.models["B"] = "another-model-v2"
        b.start()
        listener.wait_status("covis_bridge: peer 2", lambda s, v: s.level == b"\x02"
                             and v["model_id"] == "another-model-v2")
        listener.wait_status("covis_bridge: link", lambda s, v: v["peers_other_model"] == "1")
        with Client(a.socket) as c:
            inference = c.status()["inference"]
        check(inference["model_id"] == MODEL_ID, f"own model {inference['model_id']}")
        check([m["peer"] for m in inference["model_mismatch"]] == [2], f"{inference}")
        quiet_from = time.monotonic_ns()
        time.sleep(1.5)
        late = [m for rx, m in listener.poses if rx > quiet_from]
        check(not late, f"{len(late)} poses published for a peer of another model")
        print("ok: a peer of another model is reported and never paired", flush=True)
        check_camera(listener, publisher, a, b)
    finally:
        if publisher:
            publisher.running = False
        bridge.send_signal(signal.SIGINT)
        try:
            bridge.wait(10)
        except subprocess.TimeoutExpired:
            bridge.kill()
        a.stop()
        b.stop()
        listener.close()
        rclpy.try_shutdown()
    print("e2e: every check passed", flush=True)


if __name__ == "__main__":
    main()
