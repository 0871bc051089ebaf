"""Per-peer link state for the diagnostics topic. Plain Python (unit-tested without ROS).

Fed by covisd's peer events (joined, restarted, lost), by its `peers` table polled once a
second (embeddings received, the peer's scheduled rate, last heard) and by pose events. The
loss rate is measured, not assumed: embeddings received over the poll interval against what the
peer's schedule says it sends (`rate_hz` of its latest schedule block).
"""


class PeerLink:
    """What this robot knows of one peer's link."""

    def __init__(self, peer):
        self.peer = peer
        self.state = "joined"
        self.last_heard_ms = None
        self.scheduled_rate_hz = None
        self.received_rate_hz = None
        self.loss_rate = None
        self.pose_age_ms = None
        self.capture_skew_ms = None
        self.poses = 0
        self.model_id = None  # set when covisd reports this peer's model differs
        self._received = None  # (embeddings_received, at_s) of the previous poll

    def update_from_table(self, entry, at_s):
        """One row of the `peers` reply (docs/local-api.md), polled at `at_s` seconds."""
        self.state = "lost" if entry.get("lost") else ("joined" if self.state == "lost"
                                                       else self.state)
        self.last_heard_ms = entry.get("last_heard_ms")
        self.scheduled_rate_hz = entry.get("rate_hz")
        received = entry.get("embeddings_received", 0)
        if self._received is not None and at_s > self._received[1]:
            count = max(0, received - self._received[0])
            self.received_rate_hz = count / (at_s - self._received[1])
            if self.scheduled_rate_hz:
                self.loss_rate = max(0.0, 1.0 - self.received_rate_hz / self.scheduled_rate_hz)
        self._received = (received, at_s)

    def level(self):
        """0 OK, 1 WARN (lost, or losing over half), 2 ERROR (another model: never paired)."""
        if self.model_id is not None:
            return 2
        if self.state == "lost" or (self.loss_rate is not None and self.loss_rate > 0.5):
            return 1
        return 0

    def message(self):
        """One line for the diagnostic status."""
        if self.model_id is not None:
            return f"runs model {self.model_id!r}, not this team's: never paired"
        return self.state

    def values(self):
        """Key-value pairs for the diagnostic status (strings)."""
        fields = [("state", self.state), ("last_heard_ms", self.last_heard_ms),
                  ("scheduled_rate_hz", self.scheduled_rate_hz),
                  ("received_rate_hz", self.received_rate_hz), ("loss_rate", self.loss_rate),
                  ("pose_age_ms", self.pose_age_ms), ("capture_skew_ms", self.capture_skew_ms),
                  ("poses", self.poses), ("model_id", self.model_id)]
        return [(k, "" if v is None else (f"{v:.3f}" if isinstance(v, float) else str(v)))
                for k, v in fields]


class PeerLinks:
    """Every peer's PeerLink, by node id."""

    def __init__(self):
        self.by_peer = {}

    def get(self, peer):
        """The peer's link, created on first mention."""
        if peer not in self.by_peer:
            self.by_peer[peer] = PeerLink(peer)
        return self.by_peer[peer]

    def on_event(self, header):
        """A peer event: peer_joined, peer_restarted, peer_lost."""
        kind = header["event"]
        self.get(header["peer"]).state = {"peer_joined": "joined", "peer_restarted": "restarted",
                                          "peer_lost": "lost"}[kind]

    def on_table(self, peers, at_s):
        """The `peers` reply."""
        for entry in peers:
            self.get(entry["node_id"]).update_from_table(entry, at_s)

    def on_status(self, status):
        """The status object: which peers covisd found running another model."""
        inference = status.get("inference") or {}
        mismatched = {m["peer"]: m["model_id"] for m in inference.get("model_mismatch", [])}
        for peer in set(mismatched) | set(self.by_peer):
            self.get(peer).model_id = mismatched.get(peer)
