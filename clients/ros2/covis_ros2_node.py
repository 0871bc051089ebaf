#!/usr/bin/env python3
"""ROS 2 bridge: republishes covisd's pose estimates as geometry_msgs/PoseWithCovarianceStamped
and as TF frames.

Not run in this project's CI: ROS 2 cannot be installed on its build machines. It uses only
rclpy, geometry_msgs, tf2_ros and the standard-library covisd client
(clients/python/covisd_client.py), and follows docs/local-api.md and docs/models.md: each pose
is peer j in this robot's frame, p_ij = R_i^-1 (p_j - p_i), quaternion XYZW.

    ros2 run ... or: PYTHONPATH=clients/python python3 clients/ros2/covis_ros2_node.py \
        --ros-args -p socket:=/run/covisd/covisd.sock -p frame_id:=base_link

Topics: covis/peer_<id>/pose (PoseWithCovarianceStamped, frame `frame_id`); TF from
`frame_id` to `covis_peer_<id>`.
"""

import threading

import rclpy
from geometry_msgs.msg import PoseWithCovarianceStamped, TransformStamped
from rclpy.node import Node
from tf2_ros import TransformBroadcaster

from covisd_client import Client


def covariance(position_var, rotation_var):
    """6x6 row-major covariance: position variances, then the rotation variance on each axis
    (the model predicts one isotropic rotation variance)."""
    cov = [0.0] * 36
    for i, v in enumerate(list(position_var) + [rotation_var] * 3):
        cov[i * 6 + i] = float(v)
    return cov


class CovisBridge(Node):
    def __init__(self):
        super().__init__("covis_bridge")
        self.socket = self.declare_parameter("socket", "/run/covisd/covisd.sock").value
        self.frame_id = self.declare_parameter("frame_id", "base_link").value
        self.tf = TransformBroadcaster(self)
        self.publishers_by_peer = {}
        threading.Thread(target=self.read_poses, daemon=True).start()

    def publisher_for(self, peer):
        if peer not in self.publishers_by_peer:
            self.publishers_by_peer[peer] = self.create_publisher(
                PoseWithCovarianceStamped, f"covis/peer_{peer}/pose", 10
            )
        return self.publishers_by_peer[peer]

    def read_poses(self):
        with Client(self.socket) as client:
            for header, _payload in client.subscribe(["pose"]):
                if header.get("event") == "pose":
                    self.publish_pose(header)
                elif header.get("event") == "lagged":
                    self.get_logger().warn(f"lost {header.get('lost')} covisd events")

    def publish_pose(self, h):
        stamp = self.get_clock().now().to_msg()
        x, y, z = h["position"]
        qx, qy, qz, qw = h["rotation"]
        msg = PoseWithCovarianceStamped()
        msg.header.stamp = stamp
        msg.header.frame_id = self.frame_id
        p = msg.pose.pose
        p.position.x, p.position.y, p.position.z = float(x), float(y), float(z)
        p.orientation.x, p.orientation.y = float(qx), float(qy)
        p.orientation.z, p.orientation.w = float(qz), float(qw)
        msg.pose.covariance = covariance(h["position_var"], h["rotation_var"])
        self.publisher_for(h["peer"]).publish(msg)

        t = TransformStamped()
        t.header.stamp = stamp
        t.header.frame_id = self.frame_id
        t.child_frame_id = f"covis_peer_{h['peer']}"
        t.transform.translation.x, t.transform.translation.y = float(x), float(y)
        t.transform.translation.z = float(z)
        t.transform.rotation = p.orientation
        self.tf.sendTransform(t)


def main():
    rclpy.init()
    node = CovisBridge()
    try:
        rclpy.spin(node)
    finally:
        node.destroy_node()
        rclpy.shutdown()


if __name__ == "__main__":
    main()
