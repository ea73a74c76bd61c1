"""OSC output: events encoded to the schema of `docs/osc.md`, sent to UDP and TCP targets without blocking.

One plain message per event, no bundles. Arguments are 32-bit floats (``f``), 32-bit ints (``i``) and
strings (``s``) only. A float that may be missing (segment Effort, status fps and latency) is sent as 0.0
with its bit cleared in the message's ``valid_mask`` when it is NaN, infinite or beyond float32; one that
must exist (times, strength) makes `encode` raise instead::

    <prefix>/boundary  performer:s frame:i t_s:f strength:f decided_at:i status:s
    <prefix>/segment   performer:s start:i end:i t_start:f t_end:f space:f time:f weight:f flow:f valid_mask:i
    <prefix>/phrase    performer:s frame:i t_s:f strength:f decided_at:i status:s index:i
    <prefix>/status    fps:f frames:i dropped:i malformed:i skipped:i latency_ms:f performers:i valid_mask:i

Targets are ``udp://host:port`` (a connected non-blocking socket, unlike python-osc's `UDPClient`, so
that "connection refused" can be counted; the caller's thread sends, nothing waits) or
``tcp://host:port[?framing=length|slip]`` (a background thread with a bounded queue that connects,
reconnects with backoff and drops the oldest message when full). A dead or unreachable target is counted,
never raised.
"""

from __future__ import annotations

import math
import operator
import select
import socket
import struct
import threading
import time
from collections import deque
from typing import Any
from urllib.parse import parse_qsl, urlsplit

from pythonosc import slip
from pythonosc.osc_message_builder import OscMessageBuilder

from livelaban.config import OscConfig  # the one source of the defaults
from livelaban.errors import ConfigError, LivelabanError
from livelaban.output.events import FACTORS, Boundary, Event, Mark, Phrase, Segment, Status
from livelaban.params import check_int, check_number

DEFAULT_PREFIX = OscConfig.prefix
BOUNDARY_STATUSES = ("provisional", "final", "retracted")
STATUS_FPS_VALID, STATUS_LATENCY_VALID = 1, 2  # bits of the status message's valid_mask
_INT32 = (-(2**31), 2**31 - 1)
_FORBIDDEN_IN_ADDRESS = set(" #*,?[]{}\0")
_CONNECT_TIMEOUT_S = 1.0
_SEND_TIMEOUT_S = 2.0  # a TCP peer that stops reading this long is dropped and reconnected
_IDLE_POLL_S = 0.25  # how often an idle TCP connection is checked for a closed peer
_MIN_BACKOFF_S = 0.05
_CLOSE_TIMEOUT_S = 2.0  # close() waits this long, in all, for TCP targets to send what they hold

Arg = tuple[str, Any]  # (OSC type tag, value): ("i", 12), ("f", 0.5), ("s", "0")


def _f32(value: float) -> float | None:
    """`value` rounded to float32, or None if it is NaN, infinite or beyond float32's range."""
    try:
        value = float(value)
        if not math.isfinite(value):
            return None
        return struct.unpack(">f", struct.pack(">f", value))[0]
    except (OverflowError, TypeError, ValueError):
        return None


def _float(value: float, name: str) -> Arg:
    out = _f32(value)
    if out is None:
        raise LivelabanError(f"OSC {name}: expected a finite float32, got {value!r}")
    return ("f", out)


def _int(value: int, name: str) -> Arg:
    try:
        out = operator.index(value)
    except TypeError:
        raise LivelabanError(f"OSC {name}: expected an int, got {value!r}") from None
    if not _INT32[0] <= out <= _INT32[1]:
        raise LivelabanError(f"OSC {name}: {out!r} does not fit a 32-bit int")
    return ("i", out)


def _str(value: str, name: str) -> Arg:
    if not isinstance(value, str) or "\0" in value:
        raise LivelabanError(f"OSC {name}: expected a string without NUL, got {value!r}")
    return ("s", value)


def _flagged(values: list[float]) -> tuple[list[Arg], int]:
    """Floats that may be missing: 0.0 where missing, and a mask with bit k set where value k is valid."""
    args, mask = [], 0
    for k, value in enumerate(values):
        out = _f32(value)
        if out is not None:
            mask |= 1 << k
        args.append(("f", 0.0 if out is None else out))
    return args, mask


def check_prefix(prefix: str) -> str:
    """Return `prefix` if it is a valid OSC address prefix ("" or "/a/b"), else raise `ConfigError`."""
    if not isinstance(prefix, str):
        raise ConfigError(f"osc.prefix: expected str, got {prefix!r}")
    bad = (prefix and not prefix.startswith("/")) or prefix.endswith("/") or "//" in prefix
    if bad or _FORBIDDEN_IN_ADDRESS & set(prefix):
        raise ConfigError(f"osc.prefix: expected '' or '/name[/name...]' without spaces or #*,?[]{{}}, got {prefix!r}")
    return prefix


def encode(event: Event, *, prefix: str = DEFAULT_PREFIX) -> tuple[str, list[Arg]]:
    """The OSC address and typed arguments of `event`, as `docs/osc.md` lays them out.

    Floats come back rounded to float32, as the receiver will see them. Raises `LivelabanError` for an
    event that cannot be encoded (a NaN boundary time, an int beyond 32 bits, an unknown status).

    Examples:
        >>> encode(Boundary(frame=90, t_s=3.0, strength=41.0, decided_at=195, status="final"))
        ('/livelaban/boundary', [('s', '0'), ('i', 90), ('f', 3.0), ('f', 41.0), ('i', 195), ('s', 'final')])
    """
    check_prefix(prefix)
    if isinstance(event, Boundary):
        if event.status not in BOUNDARY_STATUSES:
            raise LivelabanError(f"OSC boundary status: expected one of {BOUNDARY_STATUSES}, got {event.status!r}")
        return f"{prefix}/boundary", [
            _str(event.performer, "boundary performer"),
            _int(event.frame, "boundary frame"),
            _float(event.t_s, "boundary t_s"),
            _float(event.strength, "boundary strength"),
            _int(event.decided_at, "boundary decided_at"),
            ("s", event.status),
        ]
    if isinstance(event, Phrase):
        if event.status not in ("provisional", "final"):
            raise LivelabanError(f"OSC phrase status: expected provisional or final, got {event.status!r}")
        return f"{prefix}/phrase", [
            _str(event.performer, "phrase performer"),
            _int(event.frame, "phrase frame"),
            _float(event.t_s, "phrase t_s"),
            _float(event.strength, "phrase strength"),
            _int(event.decided_at, "phrase decided_at"),
            ("s", event.status),
            _int(event.index, "phrase index"),
        ]
    if isinstance(event, Segment):
        if len(event.effort) != len(FACTORS):
            raise LivelabanError(f"OSC segment effort: expected {len(FACTORS)} values {FACTORS}, got {event.effort!r}")
        effort, mask = _flagged(list(event.effort))
        return f"{prefix}/segment", [
            _str(event.performer, "segment performer"),
            _int(event.start, "segment start"),
            _int(event.end, "segment end"),
            _float(event.t_start_s, "segment t_start_s"),
            _float(event.t_end_s, "segment t_end_s"),
            *effort,
            ("i", mask),
        ]
    if isinstance(event, Status):
        (fps, latency), mask = _flagged([event.fps, event.latency_ms])
        return f"{prefix}/status", [
            fps,
            _int(event.frames, "status frames"),
            _int(event.dropped, "status dropped"),
            _int(event.malformed, "status malformed"),
            _int(event.skipped, "status skipped"),
            latency,
            _int(event.performers, "status performers"),
            ("i", mask),
        ]
    if isinstance(event, Mark):
        (t_s,), mask = _flagged([event.t_s])
        return f"{prefix}/mark", [_str(event.name, "mark name"), t_s, _int(event.frames, "mark frames"), ("i", mask)]
    raise LivelabanError(
        f"OSC: cannot encode {type(event).__name__} {event!r}; expected Boundary, Segment, Phrase, Status or Mark"
    )


def build(address: str, args: list[Arg]) -> bytes:
    """The OSC message bytes, built by python-osc with the explicit type tags of `args`."""
    builder = OscMessageBuilder(address=address)
    for tag, value in args:
        if tag not in ("i", "f", "s"):
            raise LivelabanError(f"OSC {address}: type tag {tag!r} is not one of 'i', 'f', 's'")
        builder.add_arg(value, tag)
    return builder.build().dgram


class _UdpTarget:
    """A connected, non-blocking UDP socket; connecting lets Linux report ICMP port-unreachable."""

    def __init__(self, url: str, host: str, port: int) -> None:
        self._addr: tuple
        try:
            family, _, _, _, self._addr = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
        except socket.gaierror as exc:
            raise ConfigError(f"osc target {url!r}: cannot resolve host {host!r}: {exc.strerror}") from None
        self.counters = {"sent": 0, "dropped": 0, "errors": 0}
        self._sock: socket.socket | None = socket.socket(family, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        if family == socket.AF_INET:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
        self._connected = False
        self._lock = threading.Lock()  # send() may come from several threads (events, status)

    def send(self, packet: bytes) -> None:
        with self._lock:
            self._send(packet)

    def _send(self, packet: bytes) -> None:
        sock, counts = self._sock, self.counters
        if sock is None:
            counts["dropped"] += 1
            return
        for attempt in (0, 1):
            try:
                if not self._connected:
                    sock.connect(self._addr)  # no packet sent: it only fixes the peer (and can fail on routes)
                    self._connected = True
                sock.send(packet)
                counts["sent"] += 1
                return
            except ConnectionRefusedError:  # an earlier datagram was refused; the error is now cleared
                counts["errors"] += 1
                if attempt == 1:
                    break
            except (BlockingIOError, InterruptedError):  # send buffer full: drop, never wait
                break
            except OSError:
                counts["errors"] += 1
                break
        counts["dropped"] += 1

    def close(self) -> None:
        with self._lock:
            if self._sock is not None:
                self._sock.close()
                self._sock = None


class _TcpTarget:
    """A worker thread draining a bounded queue into a TCP stream, framed per OSC 1.0 or 1.1 (SLIP)."""

    def __init__(self, url: str, host: str, port: int, *, framing: str, queue_size: int, max_backoff_s: float) -> None:
        self._host, self._port, self._framing = host, port, framing
        self._queue_size, self._max_backoff_s = queue_size, max_backoff_s
        self.counters = {"sent": 0, "dropped": 0, "errors": 0}
        self._queue: deque[bytes] = deque()
        self._cond = threading.Condition()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=f"livelaban osc {url}", daemon=True)
        self._thread.start()

    def send(self, packet: bytes) -> None:
        framed = slip.encode(packet) if self._framing == "slip" else struct.pack(">i", len(packet)) + packet
        with self._cond:  # held only for a few list operations by either thread
            if self._closed:
                self.counters["dropped"] += 1
                return
            if len(self._queue) >= self._queue_size:
                self._queue.popleft()
                self.counters["dropped"] += 1
            self._queue.append(framed)
            self._cond.notify()

    def stop(self) -> None:
        """Ask the worker to finish: what is queued still goes to a connected peer, then it exits."""
        with self._cond:
            self._closed = True
            self._cond.notify()

    def join(self, timeout_s: float) -> None:
        self._thread.join(timeout_s)

    def close(self) -> None:
        self.stop()
        self.join(_CLOSE_TIMEOUT_S)

    def _count(self, key: str, n: int = 1) -> None:
        with self._cond:
            self.counters[key] += n

    def _run(self) -> None:
        backoff = _MIN_BACKOFF_S
        while not self._closed:
            try:
                sock = socket.create_connection((self._host, self._port), timeout=_CONNECT_TIMEOUT_S)
                if sock.getsockname() == sock.getpeername():  # TCP self-connect to a free local port
                    sock.close()
                    raise ConnectionRefusedError(f"nobody listens on {self._host}:{self._port}")
            except OSError:  # refused, unreachable, unresolvable, timed out
                self._count("errors")
                retry_at = time.monotonic() + backoff
                with self._cond:  # sends notify too: wait out the backoff unless closed
                    while not self._closed and (left := retry_at - time.monotonic()) > 0:
                        self._cond.wait(left)
                backoff = min(2 * backoff, self._max_backoff_s)
                continue
            backoff = _MIN_BACKOFF_S
            try:
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                sock.settimeout(_SEND_TIMEOUT_S)
                self._serve(sock)
            finally:
                sock.close()
        with self._cond:  # closed while disconnected: what is left will never be sent
            self.counters["dropped"] += len(self._queue)
            self._queue.clear()

    def _serve(self, sock: socket.socket) -> None:
        """Send queued messages until the connection breaks or the target is closed and drained."""
        while True:
            with self._cond:
                if not self._queue and not self._closed:
                    self._cond.wait(_IDLE_POLL_S)
                if not self._queue and self._closed:
                    return
            if _peer_closed(sock):
                self._count("errors")
                return
            with self._cond:
                if not self._queue:
                    continue
                framed = self._queue.popleft()
            try:
                sock.sendall(framed)
            except OSError:  # reset, broken pipe, a peer that stopped reading: retry it on a new connection
                with self._cond:
                    self.counters["errors"] += 1
                    if len(self._queue) < self._queue_size and not self._closed:
                        self._queue.appendleft(framed)
                    else:
                        self.counters["dropped"] += 1
                return
            self._count("sent")


def _peer_closed(sock: socket.socket) -> bool:
    """True if the peer closed or reset the connection (peers never send us anything; drain what they do)."""
    try:
        readable, _, _ = select.select([sock], [], [], 0)
        if not readable:
            return False
        sock.setblocking(False)
        try:
            return sock.recv(4096) == b""
        finally:
            sock.settimeout(_SEND_TIMEOUT_S)
    except BlockingIOError:
        return False
    except OSError:
        return True


def parse_target(url: str) -> tuple[str, str, int, dict[str, str]]:
    """Split ``udp://host:port`` or ``tcp://host:port?framing=slip`` into scheme, host, port and options."""
    if not isinstance(url, str):
        raise ConfigError(f"osc target: expected a string like 'udp://127.0.0.1:9000', got {url!r}")
    parts = urlsplit(url)
    try:
        port = parts.port
    except ValueError:
        port = None
    if parts.scheme not in ("udp", "tcp") or not parts.hostname or port is None or port == 0:
        raise ConfigError(f"osc target: expected 'udp://host:port' or 'tcp://host:port', got {url!r}")
    if parts.path not in ("", "/") or parts.fragment or parts.username:
        raise ConfigError(f"osc target {url!r}: unexpected path, fragment or user; expected 'scheme://host:port'")
    options = dict(parse_qsl(parts.query, keep_blank_values=True))
    known = {"udp": {}, "tcp": {"framing": ("length", "slip")}}[parts.scheme]
    for key, value in options.items():
        if key not in known:
            raise ConfigError(f"osc target {url!r}: unknown option {key!r}; known options: {sorted(known)}")
        if value not in known[key]:
            raise ConfigError(f"osc target {url!r}: option {key}={value!r}; expected one of {known[key]}")
    return parts.scheme, parts.hostname, port, options


class OscSink:
    """Sends each event as one OSC message to every target; `send()` never blocks and never raises for a target.

    Args:
        targets: ``udp://host:port`` or ``tcp://host:port`` (OSC 1.0 length-prefixed framing;
            ``?framing=slip`` for OSC 1.1 SLIP). A UDP host is resolved here; a TCP host on each connect.
        prefix: prepended to every address (see `docs/osc.md`).
        queue_size: messages each TCP target holds while it cannot send; the oldest is dropped when full.
        max_backoff_s: longest wait between TCP reconnection attempts (the wait doubles from 0.05 s).

    `counters[target]` holds ``sent`` (handed to the kernel), ``dropped`` (never to be sent: queue full,
    send failed, sent after close) and ``errors`` (refused, failed connects, broken connections).

    Examples:
        >>> with OscSink(["udp://127.0.0.1:9"]) as sink:
        ...     sink.send(Status(fps=30.0, frames=30, dropped=0, malformed=0, skipped=0, latency_ms=2.0, performers=1))
        ...     sink.counters["udp://127.0.0.1:9"]["sent"]
        1
    """

    def __init__(
        self, targets: list[str], *, prefix: str = DEFAULT_PREFIX, queue_size: int = 1024, max_backoff_s: float = 2.0
    ) -> None:
        self.prefix = check_prefix(prefix)
        if isinstance(targets, str):
            raise ConfigError(f"osc.targets: expected a list of target URLs, got the string {targets!r}")
        check_int("osc queue_size", queue_size, low=1)
        check_number("osc max_backoff_s", max_backoff_s, low=_MIN_BACKOFF_S)
        parsed = [parse_target(url) for url in targets]
        if len(set(targets)) != len(targets):
            raise ConfigError(f"osc.targets: a target is listed twice in {targets!r}")
        self.targets = list(targets)
        self._targets: dict[str, _UdpTarget | _TcpTarget] = {}
        try:
            for url, (scheme, host, port, options) in zip(targets, parsed):
                if scheme == "udp":
                    self._targets[url] = _UdpTarget(url, host, port)
                else:
                    framing = options.get("framing", "length")
                    self._targets[url] = _TcpTarget(
                        url, host, port, framing=framing, queue_size=queue_size, max_backoff_s=max_backoff_s
                    )
        except BaseException:
            self.close()
            raise

    def send(self, event: Event) -> None:
        """Encode `event` once and hand it to every target; raises only for an event that cannot be encoded.

        Safe to call from several threads; returns in microseconds whatever the targets' state.
        """
        packet = build(*encode(event, prefix=self.prefix))
        for target in self._targets.values():
            target.send(packet)

    @property
    def counters(self) -> dict[str, dict[str, int]]:
        """A snapshot: target URL -> {"sent", "dropped", "errors"}."""
        return {url: dict(target.counters) for url, target in self._targets.items()}

    def close(self) -> None:
        """Close every target (TCP targets get up to 2 s to send what they hold); safe to call twice."""
        tcp = [t for t in self._targets.values() if isinstance(t, _TcpTarget)]
        for target in self._targets.values():
            target.stop() if isinstance(target, _TcpTarget) else target.close()
        deadline = time.monotonic() + _CLOSE_TIMEOUT_S
        for target in tcp:
            target.join(max(0.0, deadline - time.monotonic()))

    def __enter__(self) -> OscSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
