"""The covis ROS 2 bridge node: covisd's pose estimates as geometry_msgs/PoseWithCovarianceStamped
per peer (and TF where tf2_ros is installed), its BEV grids as nav_msgs/OccupancyGrid, the link's
state on /diagnostics.

    ros2 launch covis_ros2 covis_bridge.launch.py robot:=robot1
    ros2 run covis_ros2 covis_bridge --ros-args --params-file config/covis_bridge.yaml

Topics (relative: under the node's namespace): `covis/peer_<id>/pose`, frame
`<frame_prefix><base_frame>`, the peer's base_link in this robot's (REP 103, frames.py), stamped
with this robot's capture time on the ROS clock (timebase.py). TF: parent
`<frame_prefix><base_frame>`, child `<frame_prefix><peer_frame>`. With `bev.enabled`, `bev.topic`
(`covis/bev`): each `bev` event as an OccupancyGrid in `<frame_prefix><base_frame>` (bev.py),
stamped as the poses of its own embedding. `/diagnostics`
(diagnostic_msgs/DiagnosticArray): `covis_bridge: link` (connected or not, reconnects, events
lost, the team's model, the bridge's own time per pose and per grid: event read to publish()
returned, median and largest of the last 256) and `covis_bridge: peer <id>` per peer (joined,
restarted, lost; rate, loss rate, age; another model), on every peer event and once a second.

With `encoder.model` set, it also subscribes to `encoder.image_topic` (sensor_msgs/Image) and
publishes each image's embedding to covisd (camera.py), reported as `covis_bridge: encoder`.

The reader thread reconnects with exponential backoff (0.1 s doubling to 5 s) whenever covisd
is unreachable or restarts; each pose is published from that thread as soon as it is read.
"""

import collections
import threading
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseWithCovarianceStamped, TransformStamped
from nav_msgs.msg import OccupancyGrid
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from covisd_client import Client, CovisdError
from covis_ros2.bev import bev_to_grid
from covis_ros2.frames import Extrinsic, frame_names, model_to_base
from covis_ros2.links import PeerLinks
from covis_ros2.timebase import Backoff, capture_stamp_ns, ros_minus_monotonic_ns

try:  # Not on PyPI; part of every ROS 2 distribution.
    from tf2_ros import TransformBroadcaster
except ImportError:
    TransformBroadcaster = None


class CovisBridge(Node):
    """One robot's bridge between its covisd and ROS 2."""

    def __init__(self):
        super().__init__("covis_bridge")
        p = self.declare_parameter
        self.socket = p("socket", "/run/covisd/covisd.sock").value
        self.frame_prefix = p("frame_prefix", "").value
        self.base_frame = p("base_frame", "base_link").value
        self.peer_frame = p("peer_frame", "covis_peer_{peer}").value
        self.extrinsic = Extrinsic(p("camera_to_base.translation", [0.0, 0.0, 0.0]).value,
                                   p("camera_to_base.rpy", [0.0, 0.0, 0.0]).value)
        reliability = p("qos.reliability", "reliable").value
        self.qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=p("qos.depth", 10).value,
            reliability={"reliable": ReliabilityPolicy.RELIABLE,
                         "best_effort": ReliabilityPolicy.BEST_EFFORT}[reliability])
        publish_tf = p("publish_tf", True).value
        self.events = ["pose", "peer", "stats"]
        self.grid_publisher = None
        if p("bev.enabled", True).value:
            self.events.append("bev")
            self.grid_publisher = self.create_publisher(
                OccupancyGrid, p("bev.topic", "covis/bev").value, self.qos)
        period = p("poll_period_s", 1.0).value

        self.lock = threading.Lock()
        self.links = PeerLinks()
        self.link = {"connected": None, "reconnects": 0, "events_lost": 0, "error": "",
                     "node_id": None, "model_id": None}
        self.pose_publishers = {}
        # The bridge's own time per pose and per grid, from the event read to publish() returned.
        self.handling_ns = {kind: collections.deque(maxlen=256) for kind in ("pose", "grid")}
        self.diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.tf = None
        if publish_tf and TransformBroadcaster is not None:
            self.tf = TransformBroadcaster(self)
        elif publish_tf:
            self.get_logger().warning("tf2_ros is not installed: poses only, no TF")
        self.camera = None
        encoder_model = p("encoder.model", "").value
        if encoder_model:
            from covis_ros2.camera import CameraPublisher  # needs sensor_msgs, onnxruntime

            self.camera = CameraPublisher(
                self, self.socket, encoder_model, p("encoder.model_id", "").value,
                p("encoder.image_topic", "camera/image_raw").value,
                p("encoder.providers", ["CPUExecutionProvider"]).value)
        self.stopping = threading.Event()
        self.create_timer(period, self.poll)
        self.reader = threading.Thread(target=self.read_events, daemon=True)
        self.reader.start()

    # --- covisd side ---------------------------------------------------------------------

    def read_status(self, client):
        """This robot's node id and covisd's view of the team's model."""
        status = client.status()
        with self.lock:
            self.link["node_id"] = status["node_id"]
            self.links.on_status(status)
            self.link["model_id"] = (status.get("inference") or {}).get("model_id")
        return status

    def read_events(self):
        backoff = Backoff()
        while not self.stopping.is_set():
            try:
                with Client(self.socket) as client:
                    self.read_status(client)
                    # `stats` comes once a second: 5 s of silence is a hung daemon.
                    events = client.subscribe(self.events, timeout=5.0)
                    header, payload = next(events)  # the first event proves the subscription
                    self.set_link(True, "")
                    backoff.reset()
                    while True:
                        self.on_event(header, time.monotonic_ns(), payload)
                        header, payload = next(events)
            except (CovisdError, OSError, ValueError, KeyError) as e:
                delay = backoff.next_delay()
                self.set_link(False, f"{e} (retrying in {delay:.1f} s)")
                self.stopping.wait(delay)

    def set_link(self, connected, error):
        with self.lock:
            if connected and self.link["connected"] is False:
                self.link["reconnects"] += 1
            was = self.link["connected"]
            self.link["connected"], self.link["error"] = connected, error
        if was != connected:
            # One call site per severity: rclpy refuses a call site that changes it.
            if connected:
                self.get_logger().info(f"covisd at {self.socket}: connected")
            else:
                self.get_logger().warning(f"covisd at {self.socket}: {error}")
            self.publish_diagnostics()

    def on_event(self, header, read_ns, payload=b""):
        kind = header.get("event")
        if kind == "pose":
            self.publish_pose(header)
            self.count_handling("pose", read_ns)
        elif kind == "bev":
            self.publish_grid(header, payload)
            self.count_handling("grid", read_ns)
        elif kind in ("peer_joined", "peer_restarted", "peer_lost"):
            with self.lock:
                self.links.on_event(header)
            self.publish_diagnostics()
        elif kind == "stats":
            with self.lock:
                self.links.on_status(header)
                self.link["model_id"] = (header.get("inference") or {}).get("model_id")
        elif kind == "lagged":
            with self.lock:
                self.link["events_lost"] += header.get("lost", 0)

    def count_handling(self, kind, read_ns):
        with self.lock:
            self.handling_ns[kind].append(time.monotonic_ns() - read_ns)

    def poll(self):
        """Once a second: the status, the peer table, the diagnostics."""
        try:
            with Client(self.socket, timeout=1.0) as client:
                self.read_status(client)
                peers = client.peers()
            with self.lock:
                self.links.on_table(peers, time.monotonic())
        except (CovisdError, OSError, ValueError, KeyError):
            pass  # the reader thread reports the link as down
        self.publish_diagnostics()

    # --- ROS side ------------------------------------------------------------------------

    def publisher_for(self, peer):
        if peer not in self.pose_publishers:
            self.pose_publishers[peer] = self.create_publisher(
                PoseWithCovarianceStamped, f"covis/peer_{peer}/pose", self.qos)
        return self.pose_publishers[peer]

    def capture_stamp(self, h):
        """(the ROS time of a pose or bev event's own capture, the ROS time now), ns."""
        offset = ros_minus_monotonic_ns(lambda: self.get_clock().now().nanoseconds,
                                        time.monotonic_ns)
        stamp_ns = capture_stamp_ns(h["computed_at_us"], h.get("own_capture_age_us", 0), offset)
        return stamp_ns, time.monotonic_ns() + offset

    def publish_pose(self, h):
        peer = h["peer"]
        stamp_ns, ros_now_ns = self.capture_stamp(h)
        with self.lock:
            link = self.links.get(peer)
            link.poses += 1
            link.capture_skew_ms = (h["peer_capture_time_us"] - h["own_capture_time_us"]) / 1e3
            link.pose_age_ms = (ros_now_ns - stamp_ns) / 1e6
        pose = model_to_base(h["position"], h["rotation"], h["position_var"], h["rotation_var"],
                             self.extrinsic)
        parent, child = frame_names(self.frame_prefix, self.base_frame, self.peer_frame, peer)
        msg = PoseWithCovarianceStamped()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
        msg.header.frame_id = parent
        m = msg.pose.pose
        m.position.x, m.position.y, m.position.z = pose.position
        o = m.orientation
        o.x, o.y, o.z, o.w = pose.orientation
        msg.pose.covariance = pose.covariance
        self.publisher_for(peer).publish(msg)
        if self.tf is not None:
            t = TransformStamped()
            t.header = msg.header
            t.child_frame_id = child
            t.transform.translation.x, t.transform.translation.y, t.transform.translation.z = (
                pose.position)
            t.transform.rotation = o
            self.tf.sendTransform(t)

    def publish_grid(self, h, payload):
        """A `bev` event as an OccupancyGrid in base_frame (bev.py), stamped at its own
        capture time like the poses of the same embedding."""
        try:
            grid = bev_to_grid(h, payload, self.extrinsic)
        except ValueError as e:
            self.get_logger().warning(f"bev event dropped: {e}")
            return
        msg = OccupancyGrid()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(self.capture_stamp(h)[0],
                                                                1_000_000_000)
        msg.header.frame_id = self.frame_prefix + self.base_frame
        info = msg.info
        info.map_load_time = msg.header.stamp
        info.resolution, info.width, info.height = grid.resolution, grid.width, grid.height
        o = info.origin
        o.position.x, o.position.y, o.position.z = grid.origin
        o.orientation.x, o.orientation.y, o.orientation.z, o.orientation.w = grid.orientation
        msg.data = grid.data
        self.grid_publisher.publish(msg)

    def publish_diagnostics(self):
        def status(name, level, message, values):
            s = DiagnosticStatus(name=name, hardware_id=f"covisd:{self.socket}",
                                 message=message)
            s.level = bytes([level])
            s.values = [KeyValue(key=k, value=v) for k, v in values]
            return s

        with self.lock:
            link = dict(self.link)
            handling = {kind: sorted(times) for kind, times in self.handling_ns.items()}
            peers = [(pl.peer, pl.level(), pl.message(), pl.values())
                     for pl in self.links.by_peer.values()]
        mismatched = sum(1 for _, level, _, _ in peers if level == 2)
        values = [("connected", str(link["connected"])), ("reconnects", str(link["reconnects"])),
                  ("events_lost", str(link["events_lost"])), ("node_id", str(link["node_id"])),
                  ("model_id", str(link["model_id"])), ("peers_other_model", str(mismatched))]
        for kind, times in handling.items():
            values += [(f"{kind}_handling_p50_us",
                        f"{times[len(times) // 2] / 1e3:.1f}" if times else ""),
                       (f"{kind}_handling_max_us", f"{times[-1] / 1e3:.1f}" if times else "")]
        level = 0 if link["connected"] else 2
        message = "connected" if link["connected"] else f"covisd unreachable: {link['error']}"
        if link["connected"] and mismatched:
            level, message = 1, f"{mismatched} peer(s) run another model: never paired"
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [status("covis_bridge: link", level, message, values)] + [
            status(f"covis_bridge: peer {peer}", lvl, msg, vals)
            for peer, lvl, msg, vals in sorted(peers)]
        if self.camera is not None:
            array.status.append(status("covis_bridge: encoder", *self.camera.diagnostic()))
        self.diagnostics.publish(array)


def main(args=None):
    """Entry point `covis_bridge`."""
    rclpy.init(args=args)
    node = CovisBridge()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.stopping.set()
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
