"""The Qualisys QTM driver: ``qtm://HOST[:22223]?transport=tcp|udp&components=3d&...`` (RT protocol, 1.x).

Two parts, as for NatNet. `QtmSession` is the protocol state without sockets or clock: fed RT packets with their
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

import math
import select
import socket
import time
from collections import deque
from dataclasses import dataclass

import numpy as np
from livelaban.drivers import qtm_protocol as qp
from livelaban.drivers.base import Option, at_least, choice, port, positive
from livelaban.drivers.live import LiveDriver, close_sockets

from livelaban.capture.frame import Frame, StreamInfo
from livelaban.errors import DriverError

MM_TO_M = 0.001
MAX_IDS = 1024
RECV_BUFFER_BYTES = 4 * 1024 * 1024
_IDLE_EVENTS = {qp.Event.CAPTURE_STOPPED, qp.Event.CONNECTION_CLOSED, qp.Event.RT_FROM_FILE_STOPPED}
_BUSY_EVENTS = {qp.Event.CAPTURE_STARTED, qp.Event.RT_FROM_FILE_STARTED}
COMPONENT_OPTIONS = {
    "3d": qp.ComponentType.THREE_D,
    "3dres": qp.ComponentType.THREE_D_RESIDUALS,
    "3dnolabels": qp.ComponentType.THREE_D_NO_LABELS,
    "3dnolabelsres": qp.ComponentType.THREE_D_NO_LABELS_RESIDUALS,
}


@dataclass(frozen=True, eq=False)
class QtmFrame(Frame):
    """A `Frame` with what QTM sent beside the positions: the decoded 3D component (drop and out-of-sync
    rates, residuals, ids) and the timestamp in microseconds."""

    markers: qp.Markers3D | None = None
    timestamp_us: int = 0


def _unique(names: tuple[str, ...]) -> tuple[str, ...]:
    seen: dict[str, int] = {}
    out = []
    for i, name in enumerate(names):
        name = name or f"marker{i + 1}"
        k = seen.get(name, 0)
        seen[name] = k + 1
        out.append(name if k == 0 else f"{name}#{k + 1}")
    return tuple(out)


class QtmSession:
    """QTM RT protocol state: packets in, `QtmFrame`s out; no sockets, no threads, no clock of its own.

    Args:
        component: the 3D component type streamed (`qtm_protocol.MARKER_COMPONENTS`).
        performer: the performer id of the stream's frames.
        frequency_hz: the ``Frequency:n`` asked for, or None for all frames (sets the stride of gap counting).
        source: copied into the `StreamInfo`.

    Examples:
        >>> s = QtmSession()
        >>> s.set_parameters(qp.Parameters("1.22", 100.0, "+Z", ("head", "hand")))
        >>> m = qp.Markers3D(qp.ComponentType.THREE_D, 0, 0, np.array([[1000, 0, 0], [np.nan] * 3], np.float32))
        >>> (packet,) = qp.decode_datagram(qp.encode_data(20_000, 2, (m,)))
        >>> (f,) = s.feed(packet, recv_s=0.0)
        >>> f.index, f.t_s, f.positions.tolist(), s.streams["0"].marker_names
        (2, 0.02, [[1.0, 0.0, 0.0], [nan, nan, nan]], ('head', 'hand'))
    """

    def __init__(
        self, *, component: qp.ComponentType = qp.ComponentType.THREE_D, performer: str = "0",
        frequency_hz: float | None = None, source: str = "qtm",
    ) -> None:
        if component not in qp.MARKER_COMPONENTS:
            known = [int(c) for c in qp.MARKER_COMPONENTS]
            raise DriverError(f"qtm: component must be one of {known}, got {component!r}")
        if frequency_hz is not None and not (math.isfinite(frequency_hz) and frequency_hz > 0):
            raise DriverError(f"qtm: frequency must be a finite number > 0 Hz, got {frequency_hz!r}")
        self.component, self.performer = qp.ComponentType(component), str(performer)
        self.frequency_hz, self.source = frequency_hz, source
        self.streams: dict[str, StreamInfo] = {}
        self.counters: dict[str, int] = {}
        self.reset()

    def reset(self) -> None:
        self.streams.clear()
        self.counters.clear()
        self.counters.update({
            "packets": 0, "data_packets": 0, "malformed": 0, "dropped": 0, "duplicates": 0, "rewinds": 0,
            "mismatched": 0, "unnamed": 0, "relabels": 0, "no_more_data": 0, "events": 0, "server_errors": 0,
            "other": 0,
        })
        self.parameters: qp.Parameters | None = None
        self.need_parameters = False  # the driver asks again and clears this
        self.idle = False
        self.last_event: qp.Event | int | None = None
        self.last_error: str | None = None
        self.responses: list[str] = []  # command responses outside the handshake (kept: the last 16)
        self._names: tuple[str, ...] = ()
        self._id_rows: dict[int, int] = {}
        self._last_number: int | None = None
        self._gaps: deque[int] = deque(maxlen=64)  # the last steps of the frame number

    @property
    def labeled(self) -> bool:
        return self.component in qp.LABELED

    @property
    def rate_hz(self) -> float:
        rate = self.parameters.frequency_hz if self.parameters and self.parameters.frequency_hz else 0.0
        if self.frequency_hz is not None:
            rate = min(rate, self.frequency_hz) if rate else self.frequency_hz
        return float(rate)

    # ------------------------------------------------------------------------------------------ input

    def set_parameters(self, params: qp.Parameters) -> None:
        """New 3D parameters: the labels become the marker names (the `StreamInfo` is replaced if they changed)."""
        self.parameters = params
        self.need_parameters = False
        if self.labeled:
            if params.labels is None:
                raise qp.MalformedPacket("qtm: the parameters have no The_3D block (no 3D data: is QTM calibrated?)")
            self._names = _unique(params.labels)
        self._publish()

    def _publish(self) -> None:
        up = self.parameters.up_axis if self.parameters else "z"
        info = self.streams.get(self.performer)
        if info is None or info.marker_names != self._names or info.rate_hz != self.rate_hz or info.up_axis != up:
            self.streams[self.performer] = StreamInfo(self.performer, self._names, self.rate_hz, up, self.source)

    def feed(self, packet: qp.Packet, recv_s: float) -> list[QtmFrame]:
        """Handle one RT packet received at `recv_s`; a bad one is counted as malformed and yields nothing."""
        self.counters["packets"] += 1
        try:
            return self._feed(packet, recv_s)
        except qp.MalformedPacket as exc:
            self.counters["malformed"] += 1
            self.last_error = str(exc)
            return []

    def _feed(self, packet: qp.Packet, recv_s: float) -> list[QtmFrame]:
        kind = packet.type
        if kind == qp.PacketType.DATA:
            return self._on_data(qp.decode_data(packet.data), recv_s)
        if kind == qp.PacketType.XML:
            self.set_parameters(qp.decode_parameters(packet.data))
        elif kind == qp.PacketType.EVENT:
            self._on_event(qp.decode_event(packet.data))
        elif kind == qp.PacketType.NO_MORE_DATA:
            self.counters["no_more_data"] += 1
            self.idle = True
        elif kind == qp.PacketType.ERROR:
            self.counters["server_errors"] += 1
            self.last_error = f"QTM error: {qp.decode_string(packet.data)}"
        elif kind == qp.PacketType.COMMAND:
            self.responses = [*self.responses[-15:], qp.decode_string(packet.data)]
        else:
            self.counters["other"] += 1
        return []

    def _on_event(self, number: int) -> None:
        self.counters["events"] += 1
        try:
            event: qp.Event | int = qp.Event(number)
        except ValueError:  # a newer QTM's event
            event = number
        self.last_event = event
        if event in _IDLE_EVENTS:
            self.idle = True
        elif event in _BUSY_EVENTS:
            self.idle = False
        elif event == qp.Event.CAMERA_SETTINGS_CHANGED:
            self.need_parameters = True

    # ------------------------------------------------------------------------------------- conversion

    def _count_number(self, number: int) -> bool:
        """Track frame numbers; False for a duplicate (to be skipped)."""
        last = self._last_number
        if last is not None:
            if number == last:
                self.counters["duplicates"] += 1
                return False
            if number < last:
                self.counters["rewinds"] += 1
                self._gaps.clear()
            else:
                gap = number - last
                self._gaps.append(gap)
                if self.frequency_hz and self.parameters and self.parameters.frequency_hz:
                    stride = max(1.0, self.parameters.frequency_hz / self.frequency_hz)
                else:  # every real-time frame: QTM's step, > 1 when its real-time rate is below the capture rate
                    stride = float(min(self._gaps))
                self.counters["dropped"] += max(0, round(gap / stride) - 1)
        self._last_number = number
        return True

    @property
    def stride(self) -> int:
        """The step of QTM's frame numbers between frames sent, as learned (1 unless real-time runs slower)."""
        return min(self._gaps) if self._gaps else 1

    def _on_data(self, data: qp.DataPacket, recv_s: float) -> list[QtmFrame]:
        markers = data.markers(self.component)
        if markers is None:  # another component of a frame split over datagrams, or not what was asked for
            self.counters["other"] += 1
            return []
        pos = markers.positions
        if np.isinf(pos).any():
            raise qp.MalformedPacket(f"frame {data.frame_number}: infinite marker coordinate")
        self.counters["data_packets"] += 1
        if not self._count_number(data.frame_number):
            return []
        self.idle = False
        if self.labeled:
            if self.parameters is None or markers.n_markers != len(self._names):
                self.counters["mismatched"] += 1
                self.need_parameters = True
                return []
            out = pos * np.float32(MM_TO_M)
        else:
            out = self._rows_by_id(markers)
        out[np.isnan(out).any(axis=1)] = np.nan
        return [QtmFrame(int(data.frame_number), data.timestamp_us * 1e-6, recv_s, out, self.performer,
                         markers, int(data.timestamp_us))]

    def _rows_by_id(self, markers: qp.Markers3D) -> np.ndarray:
        ids = markers.ids.tolist()
        new = [i for i in dict.fromkeys(ids) if i not in self._id_rows]
        if new:
            for i in new:
                if len(self._id_rows) >= MAX_IDS:
                    break
                self._id_rows[i] = len(self._id_rows)
            self._names = tuple(f"id{i}" for i in self._id_rows)
            self.counters["relabels"] += 1
            self._publish()
        out = np.full((len(self._names), 3), np.nan, np.float32)
        rows = np.fromiter((self._id_rows.get(i, -1) for i in ids), np.int64, len(ids))
        known = rows >= 0
        self.counters["unnamed"] += int((~known).sum())
        out[rows[known]] = markers.positions[known] * np.float32(MM_TO_M)
        return out


# ------------------------------------------------------------------------------------------------- driver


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
    ) -> None:
        given = {"transport": transport, "udp_port": udp_port, "frequency": frequency, "components": components,
                 "watchdog_ms": watchdog_ms, "queue": queue, "version": version, "timeout_ms": timeout_ms,
                 "performer": performer}
        o = self.check_options(given)  # the same checks as the URL options, for direct construction too
        super().__init__(queue_size=o["queue"], watchdog_ms=o["watchdog_ms"], thread_name="livelaban-qtm")
        host, sep, port_text = target.strip().rpartition(":")
        if not sep:
            host, port_text = target.strip(), ""
        host = host.strip("[]/ ")
        if not host:
            raise DriverError(f"qtm: give the QTM host, as qtm://HOST[:PORT], got {target!r}")
        try:
            self.port = port()(port_text) if port_text else qp.PORT
        except ValueError:
            raise DriverError(f"qtm: bad port in {target!r}") from None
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
            if addr[0] != self.host:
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
