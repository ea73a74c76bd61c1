"""A NatNet server on loopback for the soak (`bench/soak.py natnet`) and its fault tests: Motive's side of NatNet
in unicast mode, built on the project's encoder (`drivers/natnet_encode.py`).

It serves `n_performers` marker sets, each the demo session's markers (`replay/demo.c3d`, read with the replay
driver) offset in space (2 m apart along x) and in time (performer p starts at frame ``p * N // n_performers``
of the N-frame session, looping), so no two are equal. Like Motive (and `tests/natnet_peer.py`'s MotivePeer) it
answers connect with its server info, a model definitions request with one marker set description per
performer and ``FrameRate`` with the session's rate, and streams frames of data (NatNet 3.0 layout, the marker
set section) at that rate, paced from its start without drift, to every client that connected since it
(re)started.

Faults for the soak, each from any thread:
- `restart()`: the server goes away and comes back on the same port (its clients forgotten, frame numbers and
  timestamps from 0 again, as a restarted Motive);
- `garbage(n)`: n datagrams of garbage to every client (random bytes, frames cut short, a frame with a wrong
  size field, a valid header with a random body);
- `vanish(p, seconds)`: performer p's marker set is left out of the frames for `seconds`, then comes back.

`sent` counts frames of data sent to a client, `performer_frames` the marker sets they carried; `behind_s()` says how far the sender is
behind its schedule right now.
"""

from __future__ import annotations

import select
import socket
import threading
import time
from pathlib import Path

import numpy as np
from livelaban.drivers import natnet_encode as ne
from livelaban.drivers import natnet_messages as nm
from livelaban.drivers.base import open_driver

from livelaban.errors import EndOfStream

VERSION = nm.Version(3, 0)
CLOCK_HZ = 10_000_000  # the stamps' clock, as Motive's high-resolution timer
SPACING_M = 2.0  # performers stand this far apart along x


def load_session(path: Path) -> tuple[np.ndarray, tuple[str, ...], float, str]:
    """(positions [N, M, 3] float32 metres, marker names, rate, up axis) of the first performer of `path`."""
    frames = []
    with open_driver(f"replay:{path}?speed=0") as driver:
        while True:
            try:
                frame = driver.read(1.0)
            except EndOfStream:
                break
            if frame is None:
                break
            frames.append(frame)
        info = driver.streams[frames[0].performer]
    positions = np.stack([f.positions for f in frames if f.performer == info.performer]).astype(np.float32)
    return positions, info.marker_names, info.rate_hz, info.up_axis


class NatNetSoakServer:
    """Motive in unicast mode on 127.0.0.1 serving `n_performers` offset copies of the session in `path`."""

    def __init__(self, path: Path, n_performers: int = 16, *, port: int = 0, seed: int = 0) -> None:
        if n_performers < 1:
            raise ValueError(f"n_performers must be >= 1, got {n_performers}")
        self.positions, self.marker_names, self.rate_hz, self.up_axis = load_session(Path(path))
        self.n_performers = n_performers
        self.names = tuple(f"P{p:02d}" for p in range(n_performers))
        n = len(self.positions)
        self.time_offsets = [p * n // n_performers for p in range(n_performers)]
        self.space_offsets = np.array([[SPACING_M * p, 0.0, 0.0] for p in range(n_performers)], np.float32)
        defs = nm.ModelDefinitions(tuple(nm.MarkerSetDescription(name, self.marker_names) for name in self.names))
        self.definitions = ne.encode_model_definitions(defs, VERSION)
        self.rng = np.random.default_rng(seed)
        self.sent = 0  # frames of data sent to at least one client
        self.performer_frames = 0  # marker sets in them: frames the loop should read, one per performer each
        self.restarts = 0
        self.garbage_sent = 0
        self.clients: list[tuple[str, int]] = []
        self._hidden: dict[int, float] = {}  # performer -> monotonic time it comes back
        self._lock = threading.Lock()  # the socket and the clients, between serve() and the faults
        self.port = port
        self.sock = self._bind()
        self._k = 0  # frames of data since the (re)start: the frame number and timestamp
        self._t0 = time.monotonic()  # when frame k = 0 was due
        self._next_due = self._t0

    @property
    def url(self) -> str:
        """The driver URL that reads this server (unicast, frames to the command socket, the session's up axis)."""
        return f"natnet://127.0.0.1:{self.port}?mode=unicast&data_port=0&up={self.up_axis}"

    def _bind(self) -> socket.socket:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(("127.0.0.1", self.port))
        self.port = sock.getsockname()[1]
        sock.setblocking(False)
        return sock

    def server_info(self) -> bytes:
        return ne.encode_server_info(nm.ServerInfo("Motive", nm.Version(3, 1), VERSION, CLOCK_HZ, 0, False,
                                                   "0.0.0.0"))

    # --------------------------------------------------------------------------------------------- serving

    def frame(self, k: int) -> tuple[bytes, int]:
        """Frame of data k since the (re)start, every performer not hidden at its own point of the session; and
        how many performers it carries."""
        now = time.monotonic()
        n = len(self.positions)
        sets = []
        for p, name in enumerate(self.names):
            back = self._hidden.get(p)
            if back is not None:
                if now < back:
                    continue
                del self._hidden[p]
            sets.append(nm.MarkerSet(name, self.positions[(k + self.time_offsets[p]) % n] + self.space_offsets[p]))
        ticks = int(now * CLOCK_HZ)
        return ne.encode_frame(nm.FrameOfData(
            k, tuple(sets), np.zeros((0, 3), np.float32), nm.RigidBodies(np.zeros(0, nm.RIGID_BODY_DTYPE)), (), (),
            nm.Markers(np.zeros(0, nm.MARKER_DTYPE)), (), (), 0, 0, k / self.rate_hz, ticks, ticks, ticks,
        ), VERSION), len(sets)

    @property
    def next_frame(self) -> int:
        """The number of the next frame of data to send (since the (re)start)."""
        return self._k

    def behind_s(self) -> float:
        """How far the sender is behind its schedule: the next frame's due time to now, 0 when on time."""
        return max(0.0, time.monotonic() - self._next_due)

    def serve(self, stop: threading.Event) -> None:
        """Answer the clients and send frames on schedule (from now on) until `stop` is set."""
        with self._lock:
            self._t0 = self._next_due = time.monotonic() - self._k / self.rate_hz
        while not stop.is_set():
            wait = self._next_due - time.monotonic()
            with self._lock:
                sock = self.sock
            if wait > 0:
                try:
                    ready, _, _ = select.select([sock], [], [], min(wait, 0.05))
                except (OSError, ValueError):  # the socket was closed by a restart
                    continue
                if ready:
                    self._answer()
                continue
            self._answer()
            with self._lock:
                packet, n_sets = self.frame(self._k)
                if self.clients:
                    self.sent += 1
                    self.performer_frames += n_sets
                for client in self.clients:
                    try:
                        self.sock.sendto(packet, client)
                    except OSError:
                        pass  # a client gone: Motive keeps sending to the others
                self._k += 1
                self._next_due = self._t0 + self._k / self.rate_hz

    def _answer(self) -> None:
        with self._lock:
            while True:
                try:
                    packet, addr = self.sock.recvfrom(65536)
                except (BlockingIOError, InterruptedError):
                    return
                except OSError:
                    return
                mid = int.from_bytes(packet[:2], "little")
                if mid == nm.MessageId.CONNECT:
                    if addr not in self.clients:
                        self.clients.append(addr)
                    reply = self.server_info()
                elif mid == nm.MessageId.REQUEST_MODELDEF:
                    reply = self.definitions
                elif mid == nm.MessageId.REQUEST:
                    text = packet[4:].split(b"\0", 1)[0]
                    reply = (ne.encode(nm.MessageId.RESPONSE, np.float32(self.rate_hz).tobytes())
                             if text == b"FrameRate" else ne.encode(nm.MessageId.UNRECOGNIZED_REQUEST))
                elif mid == nm.MessageId.DISCONNECT:
                    if addr in self.clients:
                        self.clients.remove(addr)
                    continue
                else:
                    continue  # keep-alives
                try:
                    self.sock.sendto(reply, addr)
                except OSError:
                    pass

    # ---------------------------------------------------------------------------------------------- faults

    def restart(self, down_s: float = 2.0) -> None:
        """Go away for `down_s`, then come back on the same port with no clients, counting from frame 0."""
        with self._lock:
            self.sock.close()
            self.clients = []
        time.sleep(down_s)
        with self._lock:
            self.sock = self._bind()
            self._k = 0
            self._t0 = self._next_due = time.monotonic()
            self.restarts += 1

    def garbage(self, n: int = 1000) -> int:
        """Send `n` garbage datagrams to every client; return how many went out."""
        good, _ = self.frame(self._k)
        kinds = [
            lambda: self.rng.bytes(int(self.rng.integers(1, 1500))),
            lambda: good[: int(self.rng.integers(1, len(good)))],
            lambda: good[:2] + (len(good) + 7).to_bytes(2, "little") + good[4:],
            lambda: good[:4] + self.rng.bytes(len(good) - 4),
        ]
        out = 0
        with self._lock:
            for i in range(n):
                packet = kinds[i % len(kinds)]()
                for client in self.clients:
                    try:
                        self.sock.sendto(packet, client)
                        out += 1
                    except OSError:
                        pass
        self.garbage_sent += out
        return out

    def vanish(self, performer: int, seconds: float) -> None:
        """Leave performer `performer` out of the frames for `seconds` (it left the capture volume)."""
        with self._lock:
            self._hidden[performer] = time.monotonic() + seconds
