"""A client for covisd's local API (docs/local-api.md), Python standard library only.

    from covisd_client import Client
    with Client("/run/covisd/covisd.sock") as c:
        print(c.status()["peers_live"])
        c.publish(tensor_bytes, rows=128, features=24, dtype="f16", model_id="oyu1brtpe18")
    with Client() as c:
        for header, payload in c.subscribe(["embedding", "pose", "bev"]):
            print(header["event"], header.get("peer"), len(payload))
            if header["event"] == "bev":
                grid = bev_grid(header, payload)   # rows of logits, row 0 forward

Every frame is: header length (u32 big-endian), payload length (u32 big-endian), the
header (a UTF-8 JSON object), the payload (bytes).
"""

import json
import os
import socket
import struct

DEFAULT_SOCKET = "/run/covisd/covisd.sock"
MAX_HEADER = 64 * 1024
MAX_PAYLOAD = 256 * 96 * 4  # the largest tensor, 256 x 96 f32


def bev_grid(header, payload):
    """A `bev` event's grid as `rows` lists of `columns` logits (row 0 forward, column 0 left;
    docs/local-api.md, "The bev event"). Raises ValueError on a payload of the wrong size."""
    rows, columns = header["rows"], header["columns"]
    if header.get("dtype") != "f32" or len(payload) != rows * columns * 4:
        raise ValueError(f"a {rows} x {columns} f32 grid is {rows * columns * 4} bytes, "
                         f"got {len(payload)} ({header.get('dtype')})")
    values = struct.unpack(f"<{rows * columns}f", payload)
    return [list(values[r * columns:(r + 1) * columns]) for r in range(rows)]


def bev_cell_centre(header, row, column):
    """The (x, z) centre of a `bev` grid's cell, metres in the robot's frame."""
    (x0, z0), cell = header["origin_m"], header["cell_m"]
    return (x0 + (column + 0.5) * cell, z0 + (row + 0.5) * cell)


class CovisdError(Exception):
    """The daemon refused a request (its `error` text), or the connection failed."""


def encode_frame(header, payload=b""):
    """The bytes of one frame."""
    h = json.dumps(header, separators=(",", ":")).encode()
    return struct.pack(">II", len(h), len(payload)) + h + bytes(payload)


class Client:
    """One connection to a running covisd."""

    def __init__(self, path=None, timeout=10.0):
        path = path or os.environ.get("COVISD_SOCKET", DEFAULT_SOCKET)
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.settimeout(timeout)
        try:
            self.sock.connect(path)
        except OSError as e:
            self.sock.close()
            raise CovisdError(f"{path}: {e} (is covisd running?)") from e

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        self.sock.close()

    def _read_exact(self, n):
        chunks = []
        while n:
            b = self.sock.recv(min(n, 1 << 16))
            if not b:
                raise CovisdError("the daemon closed the connection")
            chunks.append(b)
            n -= len(b)
        return b"".join(chunks)

    def read_frame(self):
        """The next frame as (header dict, payload bytes)."""
        hlen, plen = struct.unpack(">II", self._read_exact(8))
        if hlen > MAX_HEADER or plen > MAX_PAYLOAD:
            raise CovisdError(f"frame too large: header {hlen}, payload {plen}")
        header = json.loads(self._read_exact(hlen))
        return header, self._read_exact(plen) if plen else b""

    def request(self, header, payload=b""):
        """Sends a request; returns the reply header, or raises CovisdError."""
        self.sock.sendall(encode_frame(header, payload))
        reply, _ = self.read_frame()
        if reply.get("ok") is not True:
            raise CovisdError(reply.get("error", "request failed"))
        return reply

    def status(self):
        """The daemon's status (see `covisd status --json`)."""
        return self.request({"op": "status"})

    def peers(self):
        """The peer table: a list of dicts."""
        return self.request({"op": "peers"})["peers"]

    def publish(self, tensor, rows, features, dtype="f16", model_id="oyu1brtpe18",
                stream=0, capture_time_us=None, quantization=None):
        """Publishes an embedding (row-major little-endian tensor bytes); returns the
        capture time used (network time, microseconds)."""
        header = {"op": "publish", "rows": rows, "features": features, "dtype": dtype,
                  "model_id": model_id, "stream": stream}
        if capture_time_us is not None:
            header["capture_time_us"] = capture_time_us
        if quantization is not None:
            header["quantization"] = [list(q) for q in quantization]
        return self.request(header, tensor)["capture_time_us"]

    def subscribe(self, events=None, timeout=None):
        """Subscribes (None: all kinds) and yields (header, payload) for every event. A
        `lagged` event says how many events this client lost by reading too slowly."""
        header = {"op": "subscribe"}
        if events is not None:
            header["events"] = list(events)
        self.request(header)
        self.sock.settimeout(timeout)
        while True:
            yield self.read_frame()
