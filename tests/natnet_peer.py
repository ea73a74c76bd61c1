"""Motive's side of NatNet for tests: the captured session of ``../shared/data/natnet/test_data/raw/traffic.pcapng``
replayed over loopback (shared by the NatNet driver tests, the drivers' contract suite and the recorder tests)."""

import socket
import threading
import time
from pathlib import Path

import pytest
from livelaban.drivers import natnet_messages as nm

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "natnet" / "test_data"
TRAFFIC = DATA / "raw" / "traffic.pcapng"


def need_traffic():
    """The parsed capture (`pcap.read_udp`), or a skip naming what is missing."""
    if not TRAFFIC.is_file():
        pytest.skip(f"real NatNet traffic not found at {TRAFFIC}")
    pytest.importorskip("dpkt")
    from livelaban.drivers.pcap import read_udp

    return read_udp(TRAFFIC)


def capture_frames(capture) -> list[bytes]:
    """The frames of data of the capture, as sent to the data port."""
    return [d.payload for d in capture.to_port(1511)]


def defs_and_info(capture) -> tuple[bytes, bytes]:
    """The captured server info and model definitions datagrams."""
    info = next(d.payload for d in capture.datagrams if d.src[1] == 1510 and d.payload[:2] == b"\x01\x00")
    defs = next(d.payload for d in capture.datagrams if d.payload[:2] == b"\x05\x00")
    return info, defs


class MotivePeer:
    """Motive's side of NatNet on 127.0.0.1, answering with the replies captured in traffic.pcapng.

    It answers connect with the captured server info, a request for model definitions with the captured
    definitions, and each NAT_REQUEST with the reply Motive gave to that same request in the capture. Like
    Motive in unicast mode it streams only to clients that connected since it (re)started.
    """

    def __init__(self, capture, port: int = 0) -> None:
        self.server_info, self.definitions = defs_and_info(capture)
        self.replies: dict[bytes, bytes] = {}
        asked = None
        for d in capture.datagrams:
            if d.dst[1] == 1510 and d.payload[:2] == b"\x02\x00":
                asked = d.payload[4:]
            elif d.src[1] == 1510 and d.payload[:2] in (b"\x03\x00", b"\x64\x00") and asked is not None:
                self.replies[asked] = d.payload
                asked = None
        self.stream = [d.payload for d in capture.datagrams if d.src[1] == 1511 or d.payload[:2] == b"\x0d\x00"]
        self.port = port
        self.received: list[int] = []
        self.clients: list[tuple[str, int]] = []
        self.sock = None
        self.start()

    def start(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(("127.0.0.1", self.port))
        self.port = self.sock.getsockname()[1]
        self.sock.settimeout(0.02)
        self.clients = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, args=(self.sock, self._stop), daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()

    def _serve(self, sock, stop) -> None:
        while not stop.is_set():
            try:
                packet, addr = sock.recvfrom(65536)
            except (TimeoutError, OSError):
                continue
            mid = int.from_bytes(packet[:2], "little")
            self.received.append(mid)
            if mid == nm.MessageId.CONNECT:
                if addr not in self.clients:
                    self.clients.append(addr)
                sock.sendto(self.server_info, addr)
            elif mid == nm.MessageId.REQUEST_MODELDEF:
                sock.sendto(self.definitions, addr)
            elif mid == nm.MessageId.REQUEST and packet[4:] in self.replies:
                sock.sendto(self.replies[packet[4:]], addr)

    def wait_client(self, timeout_s: float = 3.0) -> tuple[str, int]:
        t_end = time.monotonic() + timeout_s
        while not self.clients and time.monotonic() < t_end:
            time.sleep(0.005)
        assert self.clients, "the driver never connected"
        return self.clients[-1]

    def send_in_background(self, packets, rate_hz: float = 2000.0, to=None) -> threading.Thread:
        to = to or self.wait_client()
        thread = threading.Thread(target=self.send, args=(packets, rate_hz, to), daemon=True)
        thread.start()
        return thread

    def send(self, packets, rate_hz: float = 2000.0, to: tuple[str, int] | None = None) -> None:
        """Send datagrams to the newest client (or `to`), paced at `rate_hz` without drift."""
        to = to or self.wait_client()
        t0 = time.monotonic()
        for k, packet in enumerate(packets):
            due = t0 + k / rate_hz
            while (wait := due - time.monotonic()) > 0:
                time.sleep(min(wait, 0.002))
            self.sock.sendto(packet, to)
