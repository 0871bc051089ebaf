"""A stand-in for tf2_ros in the end-to-end test only (PyPI has no tf2_ros wheel): its
TransformBroadcaster publishes each geometry_msgs/TransformStamped on `/tf_test`, so the test
sees exactly what the bridge hands to TF. Never installed with the package."""

from geometry_msgs.msg import TransformStamped


class TransformBroadcaster:
    """tf2_ros.TransformBroadcaster's interface: sendTransform(transform)."""

    def __init__(self, node):
        self.publisher = node.create_publisher(TransformStamped, "/tf_test", 50)

    def sendTransform(self, transform):  # noqa: N802 (tf2_ros's name)
        self.publisher.publish(transform)
