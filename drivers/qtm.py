"""The Qualisys QTM driver: ``qtm://HOST[:22223]?transport=tcp|udp&components=3d&...`` (RT protocol, 1.x).

Two parts, as for NatNet. `QtmSession` (`drivers/qtm_session.py`) is the protocol state without sockets or clock: fed RT packets with their
receive times, it keeps the 3D parameters (labels, rate, up axis), tracks frame numbers and turns data packets
into `QtmFrame`s. `QtmDriver` owns the sockets and the reader thread (`drivers/live.py`).

Connection (on every (re)connect): TCP with Nagle off, the welcome string, ``Version 1.22`` (refused ->
`DriverError`), ``GetParameters General 3D`` (its XML names the markers and gives the capture rate), then
``StreamFrames AllFrames|Frequency:n [UDP:port] 3D``. With UDP the data packets arrive on a local UDP socket
(datagrams from other hosts than the server are counted as ``foreign`` and ignored); the TCP connection stays
open for events, errors and parameter replies, and its loss is what tells that QTM went away.

Frames: one performer (`performer`, default "0") per stream. `Frame.index` = QTM's frame number, `Frame.t_s` =
QTM's timestamp (µs since the measurement started, in seconds), positions in metres (QTM sends mm), rows in the
order of the labels; a missing marker (all bits set, NaN) is a NaN row. No-labels components (3dnolabels,
3dnolabelsres) have no names: their rows are QTM's marker ids in order of first appearance (``id7``), the
`StreamInfo` growing (and counted in ``relabels``) as new ids appear, up to `MAX_IDS` rows (ids beyond are
counted as ``unnamed``).

Counting: a gap in frame numbers counts its missing frames as ``dropped``, in steps of the stride: with
``Frequency:n`` the capture rate / n, else the smallest step among the last 64 (1, unless QTM's real-time
processing runs below the capture rate and numbers frames 0, 2, 4, ...); a repeated number is a ``duplicate`` (skipped; over UDP a
frame split into several datagrams repeats its number, and only the datagram holding the 3D component counts);
a number going back (a new measurement) is a ``rewind``. A packet that does not decode is ``malformed`` and
skipped; over TCP a bad packet header means the stream lost its framing, so the driver reconnects. A labeled
frame whose marker count differs from the labels is ``mismatched`` (skipped) and the parameters are asked for
again, as they are after the event "camera settings changed". Error packets count as ``server_errors``
(`last_error` keeps the text), events as ``events`` (`last_event`). "No more data" (type 4) and the events
capture stopped, connection closed and RT-from-file stopped mark the stream ``idle``: the watchdog still counts
the silence but does not reconnect, since QTM said it has nothing to send (the TCP connection shows when QTM
itself goes away); it sends ``GetState`` instead, whose reply "capture started" ends the idle state.
"""

from __future__ import annotations

import select
import socket
import time

from livelaban.drivers import qtm_protocol as qp
from livelaban.drivers.base import (
    ALLOW_HELP,
    AllowList,
    Option,
    at_least,
    bad_setting,
    choice,
    port,
    positive,
)
from livelaban.drivers.live import LiveDriver, close_sockets
from livelaban.drivers.qtm_session import QtmSession

from livelaban.errors import DriverError

RECV_BUFFER_BYTES = 4 * 1024 * 1024
COMPONENT_OPTIONS = {
    "3d": qp.ComponentType.THREE_D,
    "3dres": qp.ComponentType.THREE_D_RESIDUALS,
    "3dnolabels": qp.ComponentType.THREE_D_NO_LABELS,
    "3dnolabelsres": qp.ComponentType.THREE_D_NO_LABELS_RESIDUALS,
}


def _version(text: str) -> str:
    parts = text.strip().split(".")
    if len(parts) != 2 or not all(p.isdigit() for p in parts) or parts[0] != "1":
        raise ValueError(f"not an RT protocol version 1.x (like 1.22): {text!r}")
    return f"{int(parts[0])}.{int(parts[1])}"


class QtmDriver(LiveDriver):
    """Qualisys Track Manager over the RT protocol, 3D markers over TCP or UDP (see `docs/drivers.md`, qtm)."""

    scheme = "qtm"
    summary = "Qualisys Track Manager over the RT protocol (TCP 22223; UDP streaming optional)"
    options = {
        "transport": Option(choice("tcp", "udp"), "tcp",
                            "tcp (frames on the command connection) or udp (frames on a UDP port)"),
        "udp_port": Option(port(allow_zero=True, lowest=1023), 0,  # the range the specification allows
                           "udp: local port QTM streams to; 0 = any free port"),
        "frequency": Option(positive, None, "ask QTM for about this many frames/s (Frequency:n); default AllFrames"),
        "components": Option(choice(*COMPONENT_OPTIONS), "3d",
                             "3D component to stream: 3d, 3dres, 3dnolabels or 3dnolabelsres"),
        "watchdog_ms": Option(positive, 1000.0, "no frame for this long counts as silence and triggers a reconnect"),
        "queue": Option(at_least(1), 256, "frames waiting for read(); when full the oldest is dropped (counted)"),
        "version": Option(_version, "1.22", "RT protocol version sent in the Version command"),
        "timeout_ms": Option(positive, 2000.0, "how long connecting and each handshake reply may take"),
        "performer": Option(str, "0", "performer id of the stream's frames"),
        "allow": Option(AllowList.parse, None, "UDP: " + ALLOW_HELP + "; default: the QTM host only"),
    }

    def __init__(
        self,
        target: str,
        *,
        transport: str = "tcp",
        udp_port: int = 0,
        frequency: float | None = None,
        components: str = "3d",
        watchdog_ms: float = 1000.0,
        queue: int = 256,
        version: str = "1.22",
        timeout_ms: float = 2000.0,
        performer: str = "0",
        allow: AllowList | str | None = None,
    ) -> None:
        given = {"transport": transport, "udp_port": udp_port, "frequency": frequency, "components": components,
                 "watchdog_ms": watchdog_ms, "queue": queue, "version": version, "timeout_ms": timeout_ms,
                 "performer": performer, "allow": allow}
        o = self.check_options(given)  # the same checks as the URL options, for direct construction too
        super().__init__(queue_size=o["queue"], watchdog_ms=o["watchdog_ms"], thread_name="livelaban-qtm")
        host, sep, port_text = target.strip().rpartition(":")
        if not sep:
            host, port_text = target.strip(), ""
        host = host.strip("[]/ ")
        if not host:
            raise bad_setting('qtm', f"give the QTM host, as qtm://HOST[:PORT], got {target!r}")
        try:
            self.port = port()(port_text) if port_text else qp.PORT
        except ValueError:
            raise bad_setting('qtm', f"bad port in {target!r}") from None
        try:
            self.host = socket.gethostbyname(host)
        except OSError as exc:
            raise DriverError(f"qtm: cannot resolve host {host!r}: {exc}") from None
        self.transport, self.udp_port = o["transport"], o["udp_port"]
        self.version, self.timeout_s = o["version"], o["timeout_ms"] / 1000.0
        self.component = COMPONENT_OPTIONS[o["components"]]
        self.session = QtmSession(component=self.component, performer=o["performer"], frequency_hz=o["frequency"],
                                  source=f"qtm://{target}")
        self.streams = self.session.streams
        self.counters.update({k: 0 for k in self.session.counters if k not in self.counters})
        self.counters["foreign"] = 0
        # UDP data is taken from the QTM host only, or from the hosts of allow= (QTM on another interface)
        self.allow = o["allow"].resolve("qtm") if o["allow"] is not None else AllowList((self.host,)).resolve("qtm")
        self.last_event: qp.Event | int | None = None
        self.qtm_version: str | None = None
        self._tcp: socket.socket | None = None
        self._udp: socket.socket | None = None
        self._reader = qp.PacketReader()
        self._params_due = 0.0
        self._stream_malformed = 0  # framing losses of the TCP stream (the session counts the rest)
        self.start()

    # ------------------------------------------------------------------------------------------ sockets

    @property
    def udp_address(self) -> tuple[str, int] | None:
        """Local address of the UDP socket QTM streams to (udp transport)."""
        return self._udp.getsockname() if self._udp else None

    def _open(self) -> None:
        self._reader.reset()
        tcp = socket.create_connection((self.host, self.port), timeout=self.timeout_s)
        self._tcp = tcp
        tcp.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        tcp.setsockopt(socket.SOL_SOCKET, socket.SO_KEEPALIVE, 1)
        if self.transport == "udp":
            udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._udp = udp
            udp.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECV_BUFFER_BYTES)
            udp.bind(("", self.udp_port))
            udp.setblocking(False)
        self._handshake()
        tcp.setblocking(False)

    def _handshake(self) -> None:
        """Welcome, Version, GetParameters General 3D, StreamFrames; on the caller's (or reader's) thread."""
        welcome = self._expect((qp.PacketType.COMMAND,), "the welcome message")
        if "connected" not in welcome.lower():
            raise DriverError(f"qtm: {self.host}:{self.port} did not welcome us: {welcome!r}")
        reply = self._command(f"Version {self.version}", (qp.PacketType.COMMAND,))
        if not reply.lower().startswith("version set to"):
            raise DriverError(f"qtm: QTM refused protocol version {self.version}: {reply!r}")
        qtm = self._command("QTMVersion", (qp.PacketType.COMMAND,))
        self.qtm_version = qtm
        xml = self._command("GetParameters General 3D", (qp.PacketType.XML,))
        self.session.set_parameters(qp.decode_parameters(xml))
        udp_port = self._udp.getsockname()[1] if self._udp else None
        self._send(qp.stream_command(self.component, frequency_hz=self.session.frequency_hz, udp_port=udp_port))

    def _send(self, command: str) -> None:
        if self._tcp is None:
            raise DriverError("qtm: not connected")
        self._tcp.sendall(qp.encode_command(command))

    def _command(self, command: str, want: tuple[qp.PacketType, ...]) -> str:
        self._send(command)
        return self._expect(want, repr(command))

    def _expect(self, want: tuple[qp.PacketType, ...], what: str) -> str:
        """Read packets until one of type `want` (returned as a string); an error packet raises."""
        deadline = time.monotonic() + self.timeout_s
        tcp = self._tcp
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise DriverError(f"qtm: no reply to {what} within {self.timeout_s:g} s")
            tcp.settimeout(left)
            try:
                chunk = tcp.recv(65536)
            except TimeoutError:
                continue
            if not chunk:
                raise DriverError(f"qtm: QTM closed the connection while waiting for {what}")
            for packet in self._reader.feed(chunk):
                if packet.type in want:
                    return qp.decode_string(packet.data)
                if packet.type == qp.PacketType.ERROR:
                    raise DriverError(f"qtm: QTM answered {what} with an error: {qp.decode_string(packet.data)!r}")
                self._handle(packet, time.monotonic())  # events and the like may come at any time

    def _close_source(self) -> None:
        """Close the sockets (on the reader thread, or after it was joined: never two threads on one socket)."""
        if self._reader.pending and not self._reader.broken:  # a packet begun and never finished: truncated
            self._stream_malformed += 1
            self._reader.reset()
        if self._tcp is not None:
            try:  # be polite: stop the stream before closing (a lost connection stops it anyway)
                self._tcp.send(qp.encode_command("StreamFrames Stop"), socket.MSG_DONTWAIT)
            except OSError:
                pass
        close_sockets(self._tcp, self._udp)
        self._tcp = self._udp = None

    # --------------------------------------------------------------------------------------- the thread

    def _poll(self, timeout_s: float) -> None:
        tcp = self._tcp
        if tcp is None:
            raise DriverError("qtm: no connection open")
        socks = [tcp] if self._udp is None else [tcp, self._udp]
        ready, _, _ = select.select(socks, [], [], timeout_s)
        for sock in ready:
            if sock is tcp:
                self._read_tcp(tcp)
            else:
                self._read_udp(sock)
        self._sync_counters()

    def _read_tcp(self, tcp: socket.socket) -> None:
        while True:  # drain: a burst costs one wake-up
            try:
                chunk = tcp.recv(1 << 16)
            except (BlockingIOError, InterruptedError):
                return
            if not chunk:
                raise DriverError("qtm: QTM closed the connection")
            now = time.monotonic()
            try:
                packets = self._reader.feed(chunk)
            except qp.MalformedPacket as exc:
                self._stream_malformed += 1
                raise DriverError(f"qtm: TCP stream lost its framing: {exc}") from None
            for packet in packets:
                self._handle(packet, now)

    def _read_udp(self, udp: socket.socket) -> None:
        while True:
            try:
                datagram, addr = udp.recvfrom(1 << 16)
            except (BlockingIOError, InterruptedError):
                return
            now = time.monotonic()
            if addr[0] not in self.allow:
                self.counters["foreign"] += 1
                continue
            try:
                packets = qp.decode_datagram(datagram)
            except qp.MalformedPacket as exc:
                self.session.counters["malformed"] += 1
                self.session.last_error = str(exc)
                continue
            for packet in packets:
                self._handle(packet, now)

    def _handle(self, packet: qp.Packet, recv_s: float) -> None:
        frames = self.session.feed(packet, recv_s)
        if frames:
            self._alive(recv_s)
            self._sync_counters()  # a frame read sees the counts that include it
            for frame in frames:
                self._deliver(frame)

    def _sync_counters(self) -> None:
        s = self.session
        self.counters.update(s.counters)
        self.counters["malformed"] = s.counters["malformed"] + self._stream_malformed
        self.last_event = s.last_event
        if s.last_error:
            self.last_error = s.last_error

    def _tick(self, now_s: float) -> None:
        if self.session.need_parameters and now_s >= self._params_due and self._tcp is not None:
            self._send("GetParameters General 3D")
            self._params_due = now_s + 1.0

    def _on_silence(self, silent_s: float) -> None:
        """Reconnect, unless QTM said it has no data: then ask for its state instead (a reply "capture started"
        ends the idle state, so the next silence reconnects; a dead connection shows on the next read)."""
        if not self.session.idle:
            self._reopen()
            return
        try:
            self._send("GetState")
        except (OSError, DriverError):
            pass

    def _reopen(self) -> None:
        super()._reopen()
        self._sync_counters()
