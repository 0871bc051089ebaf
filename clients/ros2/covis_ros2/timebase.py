"""Capture time to ROS time, and the reconnect backoff. Plain Python (unit-tested without ROS).

covisd stamps embeddings in the team's *network time* (microseconds; the TDMA scheduler keeps
every robot's network time within its sync error of the others', docs/scheduling.md), and a
pose event carries this robot's capture time in it. Network time is not a clock ROS knows, and
it can jump (a robot joining a team adopts the team's time, docs/scheduling.md, "Network time
without a master"), so the bridge does not map it by sampling. The pose event says how old the
capture was when the pose was computed (`own_capture_age_us`, network time at `computed_at_us`
minus the capture time), and `computed_at_us` is on the daemon's CLOCK_MONOTONIC, the clock
time.monotonic_ns() reads on the same machine. So the capture happened on the monotonic clock
at `computed_at_us - own_capture_age_us`, and its ROS time adds the ROS clock's lead over the
monotonic clock, read locally (a ROS reading bracketed by two monotonic ones, the tightest of
three): no message round trip, exact to microseconds whatever network time does afterwards
(only a jump of network time between the capture and the computation, a few milliseconds,
would shift it).

Across robots: each bridge stamps with its own ROS clock (the system clock, or simulated time).
Two robots' stamps of the same moment agree as well as their system clocks do (NTP or PTP
between them, if any); within one robot, the stamp matches its other sensors' stamps and its
own TF, which is what fusing a peer's relative pose needs. The network time is common to the
team, so the skew between the two embeddings of a pose (`peer_capture_time_us -
own_capture_time_us`) means the same on every robot; the bridge reports it per peer
(`capture_skew_ms` on /diagnostics): a relative pose is only as simultaneous as that.
"""


def capture_stamp_ns(computed_at_us, own_capture_age_us, ros_minus_monotonic):
    """The ROS time (ns) of this robot's capture, from a pose event's `computed_at_us` and
    `own_capture_age_us`, and the ROS clock minus the monotonic clock now (ns)."""
    return (computed_at_us - own_capture_age_us) * 1000 + ros_minus_monotonic


def ros_minus_monotonic_ns(ros_now_ns, monotonic_ns, tries=3):
    """The ROS clock minus CLOCK_MONOTONIC (ns): the ROS reading between two monotonic ones,
    the tightest of `tries` (a thread preempted between two readings would skew one try by
    the time it was off the CPU). `ros_now_ns` and `monotonic_ns` read the clocks."""
    best = None
    for _ in range(tries):
        before = monotonic_ns()
        ros = ros_now_ns()
        after = monotonic_ns()
        if best is None or after - before < best[0]:
            best = (after - before, ros - (before + after) // 2)
    return best[1]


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
