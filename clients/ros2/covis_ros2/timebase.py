"""Network time to ROS time, and the reconnect backoff. Plain Python (unit-tested without ROS).

covisd stamps everything in the team's *network time* (microseconds; the TDMA scheduler keeps
every robot's network time within its sync error of the others', docs/scheduling.md): a pose
event carries the capture times of both embeddings it was computed from. ROS stamps are this
robot's ROS clock (the system clock, nanoseconds). The bridge samples both clocks: it reads the
ROS clock, asks covisd for `status` (`network_time_us`), reads the ROS clock again; the
daemon's reading lies between the two, so offset = midpoint - network time, within half the
round trip. Of the samples of the last `window` seconds the one with the shortest round trip
is used (a late reply can only make a sample worse), so the mapping follows drift between the
two clocks and says how good it is (`uncertainty_ns`, on the diagnostics topic).

Across robots: each bridge maps onto its own ROS clock. Two robots' stamps of the same moment
agree as well as their system clocks do (NTP or PTP between robots, if any); the network time
itself is common to the team, so the capture skew between own and peer embedding
(`peer_capture_time_us - own_capture_time_us`) is meaningful on every robot and reported.
"""


class NetworkClock:
    """The offset from covisd's network time to the ROS clock, from timed status samples."""

    def __init__(self, window_s=10.0):
        self.window_ns = int(window_s * 1e9)
        self.samples = []  # (taken_at_ns, round_trip_ns, offset_ns)

    def add_sample(self, ros_before_ns, network_time_us, ros_after_ns):
        """One status reply, bracketed by ROS clock readings before and after."""
        midpoint = (ros_before_ns + ros_after_ns) // 2
        self.samples.append((ros_after_ns, ros_after_ns - ros_before_ns,
                             midpoint - network_time_us * 1000))
        self.samples = [s for s in self.samples if s[0] >= ros_after_ns - self.window_ns]

    def best(self):
        """(offset_ns, uncertainty_ns) of the tightest sample, or None before any."""
        if not self.samples:
            return None
        _, rtt, offset = min(self.samples, key=lambda s: s[1])
        return offset, rtt // 2

    def to_ros_ns(self, network_time_us):
        """The ROS time (ns) of a network time (us); None before the first sample."""
        best = self.best()
        return None if best is None else network_time_us * 1000 + best[0]


class Backoff:
    """Reconnect delays: `initial` doubling up to `maximum`; `reset` after a success."""

    def __init__(self, initial=0.1, maximum=5.0):
        self.initial, self.maximum = initial, maximum
        self.delay = initial

    def next_delay(self):
        """The delay before the next attempt; doubles the one after."""
        d = self.delay
        self.delay = min(self.delay * 2, self.maximum)
        return d

    def reset(self):
        """A connection succeeded: the next failure waits `initial` again."""
        self.delay = self.initial
