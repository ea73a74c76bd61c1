"""The OptiTrack NatNet driver (Motive): ``natnet://SERVER[:CMD_PORT]?option=value&...``.

Two parts. `NatNetSession` (`drivers/natnet_session.py`) is the protocol state without sockets or clock: fed
datagrams with their receive times, it learns the version and the model definitions, tracks frame numbers, and
turns frames of data into one `Frame` per performer (its docstring says how performers and marker names are
decided). `NatNetDriver` here owns the sockets and the reader thread (`drivers/live.py`).
"""

from __future__ import annotations

import ipaddress
import operator
import select
import socket
import time

from livelaban.drivers import natnet_encode as ne
from livelaban.drivers import natnet_messages as nm
from livelaban.drivers.base import (
    ALLOW_HELP,
    AllowList,
    Option,
    at_least,
    bad_setting,
    choice,
    ipv4,
    non_negative,
    port,
    positive,
)
from livelaban.drivers.live import LiveDriver, close_sockets
from livelaban.drivers.natnet_session import NatNetFrame, NatNetSession

from livelaban.capture.frame import UP_AXES
from livelaban.errors import DriverError

COMMAND_PORT = 1510
DATA_PORT = 1511
MULTICAST_GROUP = "239.255.42.99"
RECV_BUFFER_BYTES = 4 * 1024 * 1024
_COPIED_KEYS = ("malformed", "dropped", "duplicates", "rewinds", "unnamed", "overflow")  # overflow last
_COPIED = operator.itemgetter(*_COPIED_KEYS)  # the session's counters the driver shows (a change is looked for)


def _multicast_group(text: str) -> str:
    addr = ipv4(text)
    if not ipaddress.IPv4Address(addr).is_multicast:
        raise ValueError(f"not a multicast address (224.0.0.0/4): {text!r}")
    return addr


def _version(text: str) -> nm.Version:
    version = nm.Version.parse(text)
    if version < nm.MIN_VERSION:
        raise ValueError(f"NatNet {version} is older than the 3.0 this driver reads")
    return version


class NatNetDriver(LiveDriver):
    """OptiTrack Motive over NatNet 3.x/4.x, multicast or unicast (see `docs/drivers.md`, section natnet)."""

    scheme = "natnet"
    summary = "OptiTrack Motive over NatNet 3.x/4.x (UDP multicast or unicast)"
    options = {
        "data_port": Option(port(allow_zero=True), DATA_PORT,
                            "UDP port the server streams frames to (Motive's Data Port)"),
        "multicast": Option(_multicast_group, MULTICAST_GROUP, "multicast group of the stream (multicast mode)"),
        "interface": Option(ipv4, "0.0.0.0", "local IPv4 address to bind and join the group on"),
        "mode": Option(choice("multicast", "unicast"), "multicast",
                       "multicast (join the group) or unicast (connect, keep-alives)"),
        "version": Option(_version, None, "NatNet version to decode; default: the server's, from its server info"),
        "rejoin_s": Option(non_negative, 60.0, "re-join the multicast group every rejoin_s seconds; 0 = never"),
        "watchdog_ms": Option(positive, 1000.0, "no frame for this long counts as silence and triggers a reconnect"),
        "queue": Option(at_least(1), 256, "frames waiting for read(); when full the oldest is dropped (counted)"),
        "names_ms": Option(non_negative, 1000.0, "how long frames wait for the model definitions (marker names)"),
        "keepalive_s": Option(positive, 1.0, "unicast: send a keep-alive to the command port this often"),
        "up": Option(choice(*UP_AXES), "y", "the vertical axis of Motive's streaming settings (Motive's default: y)"),
        "allow": Option(AllowList.parse, None, ALLOW_HELP + "; default: any"),
    }

    def __init__(
        self,
        target: str,
        *,
        data_port: int = DATA_PORT,
        multicast: str = MULTICAST_GROUP,
        interface: str = "0.0.0.0",
        mode: str = "multicast",
        version: nm.Version | str | None = None,
        rejoin_s: float = 60.0,
        watchdog_ms: float = 1000.0,
        queue: int = 256,
        names_ms: float = 1000.0,
        keepalive_s: float = 1.0,
        up: str = "y",
        allow: AllowList | str | None = None,
    ) -> None:
        given = {"data_port": data_port, "multicast": multicast, "interface": interface, "mode": mode,
                 "version": version, "rejoin_s": rejoin_s, "watchdog_ms": watchdog_ms, "queue": queue,
                 "names_ms": names_ms, "keepalive_s": keepalive_s, "up": up, "allow": allow}
        o = self.check_options(given)  # the same checks as the URL options, for direct construction too
        super().__init__(queue_size=o["queue"], watchdog_ms=o["watchdog_ms"], thread_name="livelaban-natnet")
        host, _, port_text = target.strip().rpartition(":") if ":" in target else (target.strip(), "", "")
        host = host.strip().strip("[]")
        if not host:
            raise bad_setting('natnet', f"give the Motive host, as natnet://HOST[:CMD_PORT], got {target!r}")
        try:
            self.command_port = port()(port_text) if port_text else COMMAND_PORT
        except ValueError:
            raise bad_setting('natnet', f"bad command port in {target!r}") from None
        try:
            server = socket.gethostbyname(host)
        except OSError as exc:
            raise DriverError(f"natnet: cannot resolve host {host!r}: {exc}") from None
        self.mode = o["mode"]
        self.group = o["multicast"]
        self.server: str | None = server
        self.data_port = o["data_port"]
        if ipaddress.IPv4Address(server).is_multicast:  # natnet://239.255.42.99:1511: a group, no server to ask
            self.mode, self.group, self.server = "multicast", server, None
            self.data_port = self.command_port if port_text else o["data_port"]
        self.interface = o["interface"]
        self.rejoin_s, self.keepalive_s = o["rejoin_s"], o["keepalive_s"]
        self.session = NatNetSession(
            version=o["version"], names_wait_s=o["names_ms"] / 1000.0, max_held=o["queue"], up_axis=o["up"],
            source=f"natnet://{target}",
        )
        self.streams = self.session.streams
        self.counters.update({"rejoins": 0, "duplicates": 0, "rewinds": 0, "unnamed": 0, "foreign": 0})
        self.allow: AllowList | None = o["allow"].resolve("natnet") if o["allow"] is not None else None
        self._cmd: socket.socket | None = None
        self._data: socket.socket | None = None
        self._next_keepalive = self._next_rejoin = self._next_defs = 0.0
        self._held_overflow = 0
        self._copied: tuple[int, ...] = ()
        self.start()

    # ------------------------------------------------------------------------------------------ sockets

    @property
    def command_address(self) -> tuple[str, int] | None:
        """Local address of the command socket (where unicast frames and replies arrive)."""
        return self._cmd.getsockname() if self._cmd else None

    @property
    def data_address(self) -> tuple[str, int] | None:
        """Local address of the data socket."""
        return self._data.getsockname() if self._data else None

    def _open(self) -> None:
        data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        self._data = data
        data.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        data.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECV_BUFFER_BYTES)
        if self.mode == "multicast":
            data.bind(("", self.data_port))
            self._join()
        else:
            data.bind((self.interface, self.data_port))
        data.setblocking(False)
        if self.server is not None:
            cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
            self._cmd = cmd
            cmd.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECV_BUFFER_BYTES)
            cmd.bind((self.interface, 0))
            cmd.setblocking(False)
            self._connect()
        now = time.monotonic()
        self._next_keepalive = now + self.keepalive_s
        self._next_rejoin = now + self.rejoin_s

    def _join(self, drop_first: bool = False) -> None:
        mreq = socket.inet_aton(self.group) + socket.inet_aton(self.interface)
        if drop_first:
            try:
                self._data.setsockopt(socket.IPPROTO_IP, socket.IP_DROP_MEMBERSHIP, mreq)
            except OSError:
                pass
        self._data.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)

    def _send(self, packet: bytes) -> None:
        if self._cmd is not None and self.server is not None:
            try:
                self._cmd.sendto(packet, (self.server, self.command_port))
            except (BlockingIOError, InterruptedError):
                pass  # a full send buffer: the next keep-alive or request goes out later

    def _connect(self) -> None:
        """Say hello, then ask for the frame rate and the model definitions."""
        self._send(ne.encode_connect("livelaban", self.session.fixed_version or nm.LATEST_VERSION))
        self._send(ne.encode_request("FrameRate"))
        self.session.sent_request("FrameRate")
        self._request_definitions(time.monotonic())

    def _request_definitions(self, now: float) -> None:
        self._send(ne.encode_request_model_definitions())
        self._next_defs = now + 0.5

    def _close_source(self) -> None:
        if self._cmd is not None and self.mode == "unicast":
            try:  # tell Motive to stop streaming to this socket
                self._cmd.sendto(ne.encode(nm.MessageId.DISCONNECT), (self.server, self.command_port))
            except OSError:
                pass
        close_sockets(self._cmd, self._data)
        self._cmd = self._data = None

    # --------------------------------------------------------------------------------------- the thread

    def _poll(self, timeout_s: float) -> None:
        socks = [s for s in (self._data, self._cmd) if s is not None]
        if not socks:
            raise DriverError("natnet: no socket open")
        ready, _, _ = select.select(socks, [], [], timeout_s)
        allow = self.allow
        for sock in ready:
            while True:  # drain: a burst costs one wake-up
                try:
                    if allow is None:
                        packet = sock.recv(65536)
                    else:
                        packet, addr = sock.recvfrom(65536)
                        if addr[0] not in allow:
                            self.counters["foreign"] += 1
                            continue
                except (BlockingIOError, InterruptedError):
                    break
                self._handle(packet, time.monotonic())
        frames = self.session.expire(time.monotonic())
        self._emit(frames)

    def _handle(self, packet: bytes, recv_s: float) -> None:
        c = self.session.counters
        before = c["frames_of_data"] + c["duplicates"]
        frames = self.session.feed(packet, recv_s)
        if c["frames_of_data"] + c["duplicates"] != before:  # a frame of data, even a repeated one (paused)
            self._alive(recv_s)
        self._emit(frames)

    def _emit(self, frames: list[NatNetFrame]) -> None:
        session = self.session
        s = session.counters
        seen = _COPIED(s)
        if seen != self._copied:  # the counters are copied only when one changed
            self._copied = seen
            for key, value in zip(_COPIED_KEYS[:-1], seen):  # overflow is added to the queue's own count below
                self.counters[key] = value
            if s["overflow"] != self._held_overflow:  # frames dropped while waiting for the definitions
                self.counters["overflow"] += s["overflow"] - self._held_overflow
                self._held_overflow = s["overflow"]
        if self.streams is not session.streams:
            self.streams = session.streams  # before the frames that need it
        for f in frames:
            self._deliver(f)
        if session.last_error:
            self.last_error = session.last_error

    def _tick(self, now_s: float) -> None:
        if self.mode == "unicast" and now_s >= self._next_keepalive:
            self._send(ne.encode_keep_alive())
            self._next_keepalive = now_s + self.keepalive_s
        if self.mode == "multicast" and self.rejoin_s > 0 and now_s >= self._next_rejoin and self._data:
            self._join(drop_first=True)
            self.counters["rejoins"] += 1
            self._next_rejoin = now_s + self.rejoin_s
        if self.session.need_definitions and now_s >= self._next_defs:
            self._request_definitions(now_s)

    def _on_silence(self, silent_s: float) -> None:
        """Reopen the sockets: re-join the group, say hello again (a restarted Motive forgets its clients)."""
        self._reopen()
