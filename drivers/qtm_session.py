"""QTM's protocol state without sockets or clock: `QtmSession`, fed RT packets with their receive times, keeps the
3D parameters (labels, rate, up axis), tracks frame numbers and turns data packets into `QtmFrame`s. The driver
around it (TCP/UDP sockets, reader thread) is `drivers/qtm.py`, whose docstring says how frames are counted.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from livelaban.drivers import qtm_protocol as qp
from livelaban.drivers.base import bad_setting

from livelaban.capture.frame import Frame, StreamInfo

MM_TO_M = 0.001
MAX_IDS = 1024
_IDLE_EVENTS = {qp.Event.CAPTURE_STOPPED, qp.Event.CONNECTION_CLOSED, qp.Event.RT_FROM_FILE_STOPPED}
_BUSY_EVENTS = {qp.Event.CAPTURE_STARTED, qp.Event.RT_FROM_FILE_STARTED}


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
            raise bad_setting('qtm', f"component must be one of {known}, got {component!r}")
        if frequency_hz is not None and not (math.isfinite(frequency_hz) and frequency_hz > 0):
            raise bad_setting('qtm', f"frequency must be a finite number > 0 Hz, got {frequency_hz!r}")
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
            with np.errstate(invalid="ignore"):  # a signalling NaN (a flipped bit) becomes a quiet one, set below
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
