"""The bridge's camera path: sensor_msgs/Image in, the `enc` model's embedding out to covisd
(`publish`), at the image's capture time. On when the parameter `encoder.model` names a model.

Latest wins: the subscription callback only stores the newest image; one thread encodes and
publishes, so a slow model drops frames (counted) instead of queueing them. The capture time
is the image's stamp: its age on the ROS clock (at the midpoint of a `status` request) is
subtracted from covisd's network time in that reply, read just before the publish, so a jump
of network time between frames cannot shift it; the error is at most half that round trip.
"""

import collections
import threading
import time

from sensor_msgs.msg import Image

from covisd_client import Client, CovisdError
from covis_ros2.encoder import Encoder, ImageError, image_to_input


class CameraPublisher:
    """Encodes the newest image of `topic` and publishes it to covisd."""

    def __init__(self, node, socket, model, model_id, topic, providers):
        if not model_id:
            raise ValueError("encoder.model_id is empty: it must name the team's model")
        self.node, self.socket, self.model_id = node, socket, model_id
        self.encoder = Encoder(model, providers)
        self.cond = threading.Condition()
        self.latest = None
        self.counts = {"images": 0, "superseded": 0, "published": 0, "refused": 0}
        self.encode_ns = collections.deque(maxlen=256)
        self.error = ""
        node.create_subscription(Image, topic, self.on_image, 1)
        threading.Thread(target=self.run, daemon=True).start()

    def on_image(self, msg):
        with self.cond:
            self.counts["images"] += 1
            if self.latest is not None:
                self.counts["superseded"] += 1
            self.latest = msg
            self.cond.notify()

    def next_image(self):
        with self.cond:
            while self.latest is None:
                self.cond.wait()
            msg, self.latest = self.latest, None
            return msg

    def run(self):
        client = None
        while True:
            msg = self.next_image()
            try:
                started = time.monotonic_ns()
                x = image_to_input(bytes(msg.data), msg.width, msg.height, msg.encoding,
                                   msg.step)
                tensor = self.encoder.encode(x)
                self.encode_ns.append(time.monotonic_ns() - started)
                client = client or Client(self.socket)
                # The daemon read its network time between these two ROS clock readings.
                before = self.node.get_clock().now().nanoseconds
                network_now = client.status()["network_time_us"]
                after = self.node.get_clock().now().nanoseconds
                stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                age_us = max(0, ((before + after) // 2 - stamp_ns) // 1000)
                client.publish(tensor, self.encoder.rows, self.encoder.features, dtype="f16",
                               model_id=self.model_id, capture_time_us=network_now - age_us)
                self.counts["published"] += 1
            except (ImageError, CovisdError, OSError) as e:
                self.counts["refused"] += 1
                self.error = str(e)
                if not isinstance(e, ImageError) and client is not None:
                    client.close()
                    client = None

    def diagnostic(self):
        """(level, message, values) for the `covis_bridge: encoder` status."""
        times = sorted(self.encode_ns)
        values = [(k, str(v)) for k, v in self.counts.items()] + [
            ("model_id", self.model_id),
            ("encode_p50_ms", f"{times[len(times) // 2] / 1e6:.3f}" if times else ""),
            ("encode_max_ms", f"{times[-1] / 1e6:.3f}" if times else ""),
            ("last_error", self.error)]
        level = 1 if self.counts["refused"] else 0
        return level, (self.error or "encoding"), values
