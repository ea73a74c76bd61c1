"""The magnetic trackers' sessions, without a port of their own (the serial and USB drivers share them).

- `SensorFrames` gathers per-sensor records (a bird's, a station's) into one frame per measurement cycle.
- `FobSession` and `PolhemusSession` hold a device's protocol state: they configure the device over a `link`
  (``write``, ``read(timeout_s)``, ``read_exact(n, timeout_s)``, ``discard_input(settle_s)``, ``close``:
  `serial_trackers.SerialLink`, `usb_trackers.UsbLink`) and turn received bytes into `TrackerFrame`s
  (`drivers/fob_protocol.py`, `drivers/polhemus_protocol.py`, `drivers/polhemus_stream.py`).

Markers, performer, units and frame numbering are described in `drivers/serial_trackers.py`.
"""

from __future__ import annotations

import struct
import time
from dataclasses import dataclass

import numpy as np
from livelaban.drivers import fob_protocol as fob
from livelaban.drivers import polhemus_protocol as ph
from livelaban.drivers import polhemus_stream as ps
from livelaban.drivers.base import bad_setting

from livelaban.capture.frame import Frame, StreamInfo
from livelaban.errors import DriverError

INCH_M = 0.0254
CM_M = 0.01
DEVICES = ("fob", "polhemus")


@dataclass(frozen=True, eq=False)
class TrackerFrame(Frame):
    """A `Frame` with the decoded records behind it (`BirdRecord`/`StationRecord`, None where missing)."""

    records: tuple = ()


class SensorFrames:
    """Per-sensor records in, one frame per cycle out.

    Sensors report in order (a flock in group mode by address, a Polhemus by station), so a cycle ends when
    every sensor has reported, when a sensor reports that comes at or before the last one in that order, or
    when the frame number changes; a cycle that ended with sensors missing gives NaN rows and counts one
    ``incomplete``.

    Examples:
        >>> sf = SensorFrames(ids=(1, 2))
        >>> sf.add(1, (0.0, 0.0, 0.0), "r1", 0.0, None)
        []
        >>> [f[0].tolist() for f in sf.add(2, (1.0, 1.0, 1.0), "r2", 0.0, None)]
        [[[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]]
    """

    def __init__(self, *, ids: tuple[int, ...]) -> None:
        if not ids or len(set(ids)) != len(ids):
            raise bad_setting("trackers", f"sensor ids must be distinct and at least one, got {ids!r}")
        self.ids = tuple(ids)
        self._row = {s: k for k, s in enumerate(self.ids)}
        self.counters = {"incomplete": 0, "unknown_sensor": 0}
        self.reset()

    def reset(self) -> None:
        self._pos = np.full((len(self.ids), 3), np.nan)
        self._recs: list = [None] * len(self.ids)
        self._seen = 0
        self._last_row = -1
        self._t_s = 0.0
        self._number: int | None = None

    @property
    def pending(self) -> int:
        """Sensors of the cycle being gathered that have reported."""
        return self._seen

    def _flush(self) -> tuple:
        if self._seen < len(self.ids):
            self.counters["incomplete"] += 1
        out = (self._pos, tuple(self._recs), self._t_s, self._number)
        self.reset()
        return out

    def add(self, sensor: int, position, record, t_s: float, number: int | None) -> list[tuple]:
        """Add one record (position: 3 numbers); returns the finished cycles as (positions [n, 3] float64,
        records, t_s, number)."""
        row = self._row.get(sensor)
        if row is None:
            self.counters["unknown_sensor"] += 1
            return []
        out = []
        if self._seen and (row <= self._last_row or (number is not None and number != self._number)):
            out.append(self._flush())
        if not self._seen:
            self._t_s, self._number = t_s, number
        self._pos[row] = position
        self._recs[row] = record
        self._seen += 1
        self._last_row = row
        if self._seen == len(self.ids):
            out.append(self._flush())
        return out


class _Session:
    """What both device sessions share: the frame assembly, numbering, counters, stream info."""

    kind = ""

    def __init__(self, *, ids, names, performer: str, z_down: bool, rate_hz: float, source: str,
                 stream: bool, settle_s: float) -> None:
        names = tuple(names) if names else tuple(f"{self.kind}{i}" for i in ids)
        if len(names) != len(ids):
            raise bad_setting(self.kind, f"names= gives {len(names)} names for {len(ids)} sensors: {list(names)}")
        if len(set(names)) != len(names):
            raise bad_setting(self.kind, f"names= repeats a name: {list(names)}")
        self.ids, self.names, self.performer = tuple(ids), names, performer
        self.z_down, self.stream, self.settle_s = bool(z_down), bool(stream), float(settle_s)
        self.info = StreamInfo(performer, names, float(rate_hz), "z", source)
        self.frames = SensorFrames(ids=self.ids)
        self.counters: dict[str, int] = {"dropped": 0, "rewinds": 0}
        self._count = 0
        self._last_number: int | None = None

    def _set_scale(self, metres_per_unit: float) -> None:
        """Device units to metres, and the turn about x when z points down, as one factor per axis."""
        flip = (1.0, -1.0, -1.0) if self.z_down else (1.0, 1.0, 1.0)
        self._factor = np.array(flip, dtype=np.float64) * metres_per_unit
        self._row_factors = tuple(float(f) for f in self._factor) * len(self.ids)  # one cycle's, as Python floats

    def _numbered(self, number: int | None) -> int:
        """The frame's number (the device's, else a running count); gaps and rewinds counted."""
        if number is None:
            number = self._count
        elif self._last_number is not None:
            if number > self._last_number + 1:
                self.counters["dropped"] += number - self._last_number - 1
            elif number <= self._last_number:
                self.counters["rewinds"] += 1
        self._last_number = number
        self._count += 1
        return number

    def _emit(self, cycles: list[tuple], recv_s: float) -> list[TrackerFrame]:
        """Rows in device units -> metres, numbered, counted; one `TrackerFrame` per cycle."""
        out = []
        for pos, recs, t_s, number in cycles:
            number = self._numbered(number)
            p = (pos * self._factor).astype(np.float32)
            out.append(TrackerFrame(int(number), float(t_s), recv_s, p, self.performer, recs))
        return out

    def all_counters(self) -> dict[str, int]:
        c = dict(self.decoder.counters)
        c.update(self.counters)
        c.update(self.frames.counters)
        return c

    def _quiet(self, link) -> None:
        link.discard_input(self.settle_s)
        self.decoder.discard()
        self.frames.reset()


class FobSession(_Session):
    """The Flock of Birds (and the trakSTAR's Flock-compatible commands) over a byte link.

    Args:
        birds: how many birds; several are run in group mode (records carry their address).
        first: FBB address of the first bird (2 when an extended-range controller sits at address 1).
        record: record mode with positions: position, position_angles, position_matrix, position_quaternion.
        range_in: position scale in inches: 36 (standard), 72, 144 (extended-range transmitter).
        stream: STREAM mode; else POINT requests, one per frame.
        settle_s: pause after commands that reset the bird's output (the manual asks >= 300 ms around
            FBB auto-configuration).
    """

    kind = "bird"

    def __init__(self, *, birds: int = 1, first: int = 1, record: str = "position_angles", range_in: float = 36.0,
                 stream: bool = True, names=(), performer: str = "0", z_down: bool = True, rate_hz: float = 0.0,
                 source: str = "fob", settle_s: float = 0.3, init_s: float = 0.5) -> None:
        if not 1 <= birds <= 14 or not 1 <= first <= 14 or first + birds - 1 > 14:
            raise bad_setting('fob', f"birds at addresses {first}..{first + birds - 1} do not fit in 1..14")
        if record not in fob.FORMATS or not fob.FORMATS[record].has_position:
            with_pos = sorted(k for k, f in fob.FORMATS.items() if f.has_position)
            raise bad_setting('fob', f"record mode must carry positions, one of {with_pos}; got {record!r}")
        self.group = birds > 1
        ids = tuple(range(first, first + birds)) if self.group else (first,)
        super().__init__(ids=ids, names=names, performer=performer, z_down=z_down, rate_hz=rate_hz, source=source,
                         stream=stream, settle_s=settle_s)
        self.birds, self.first, self.record, self.init_s = birds, first, record, float(init_s)
        self.range_in = fob.check_range(float(range_in))
        self.decoder = fob.FobDecoder(record=record, group=self.group, range_in=self.range_in,
                                      addresses=ids if self.group else None)
        self.revision: tuple[int, int] | None = None
        self._set_scale(INCH_M)

    def start(self, link) -> None:
        """Stop any stream, check the bird answers, set group and record modes, start streaming."""
        link.write(fob.POINT)
        self._quiet(link)
        link.write(fob.examine(fob.SOFTWARE_REVISION))
        reply = link.read_exact(2, self.init_s)
        if len(reply) < 2:
            raise DriverError(
                f"fob: no answer to EXAMINE software revision within {self.init_s * 1000:.0f} ms "
                f"(got {bytes(reply)!r}): is the Flock on, in FLY, at this baud rate?"
            )
        self.revision = (reply[0], reply[1])
        fmt = fob.FORMATS[self.record]
        if self.group:
            link.write(fob.change(fob.FBB_AUTOCONFIG, self.ids[-1]))
            link.discard_input(self.settle_s)
            link.write(fob.change(fob.GROUP_MODE, 1))
            for a in self.ids:
                link.write(fob.fbb(a, fmt.command))
        else:
            link.write(fmt.command if self.first == 1 else fob.fbb(self.first, fmt.command))
        link.write(fob.STREAM if self.stream else fob.POINT)

    def request(self, link) -> None:
        link.write(fob.POINT)

    def stop(self, link) -> None:
        link.write(fob.POINT + fob.SLEEP)

    def feed(self, data: bytes, recv_s: float) -> list[TrackerFrame]:
        cycles: list[tuple] = []
        for rec in self.decoder.feed(data):
            sensor = rec.address if self.group else self.first
            cycles.extend(self.frames.add(sensor, rec.position_in, rec, recv_s, None))
        return self._emit(cycles, recv_s)


class PolhemusSession(_Session):
    """Polhemus Liberty/Patriot/Latus (``model="liberty"``) or Fastrak over a byte link.

    Args:
        stations: station numbers 1..N are read (16 at most on a Liberty, 4 on a Fastrak).
        binary: ``F1`` binary records, else ``F0`` ASCII records.
        centimetres: ``U1``, else ``U0`` (inches).
        items: the output list without its terminator (space in binary, CR LF in ASCII is appended).
        stream: ``C`` continuous output; else one ``P`` request per frame.
    """

    kind = "station"

    def __init__(self, *, stations: int = 1, model: str = "liberty", binary: bool = True, centimetres: bool = True,
                 items=(2, 7, 8, 9), stream: bool = True, names=(), performer: str = "0", z_down: bool = True,
                 rate_hz: float = 0.0, source: str = "polhemus", settle_s: float = 0.1, init_s: float = 0.5) -> None:
        if model not in ph.MODELS:
            raise bad_setting('polhemus', f"model must be one of {ph.MODELS}, got {model!r}")
        if not 1 <= stations <= ph.MAX_STATIONS[model]:
            raise bad_setting('polhemus', f"a {model} has 1..{ph.MAX_STATIONS[model]} stations, got {stations!r}")
        items = tuple(int(i) for i in items if int(i) not in (0, 1))
        if 2 not in items and 3 not in items:
            raise bad_setting('polhemus', f"the output list must hold positions (item 2 or 3), got {items}")
        self.output = ph.OutputList.make(items + ((0,) if binary else (1,)), model=model, binary=binary)
        super().__init__(ids=tuple(range(1, stations + 1)), names=names, performer=performer, z_down=z_down,
                         rate_hz=rate_hz, source=source, stream=stream, settle_s=settle_s)
        self.model, self.binary, self.centimetres, self.init_s = model, bool(binary), bool(centimetres), float(init_s)
        self.decoder = ps.PolhemusDecoder(self.output)
        # Liberty binary: whole cycles of unchanged headers skip the record-by-record path (`feed`).
        self._cycles = ps.CycleLayout(self.output, self.ids) if binary and model == "liberty" else None
        self.scale = CM_M if centimetres else INCH_M
        self._set_scale(self.scale)
        self.tag: bytes | None = None

    def start(self, link) -> None:
        """Stop continuous output, set format, units and output list, check one record comes, then ``C``."""
        link.write(ph.SINGLE)
        self._quiet(link)
        link.write(ph.format_command(self.binary, model=self.model))
        link.write(ph.units_command(self.centimetres, model=self.model))
        if self.model == "fastrak":
            for s in self.ids:
                link.write(self.output.command(s))
        else:
            link.write(self.output.command())
        self._quiet(link)
        link.write(ph.SINGLE)
        deadline = time.monotonic() + self.init_s
        got: list = []
        while not got and time.monotonic() < deadline:
            data = link.read(max(0.0, deadline - time.monotonic()))
            got = self.decoder.feed(data) if data else []
        if not got:
            raise DriverError(
                f"polhemus: no {'binary' if self.binary else 'ASCII'} record in answer to P within "
                f"{self.init_s * 1000:.0f} ms: is the tracker on, and the baud rate right?"
            )
        self.tag = got[0].tag or None
        self._quiet(link)
        if self.stream:
            link.write(ph.CONTINUOUS)
        else:
            self.request(link)

    def request(self, link) -> None:
        link.write(ph.SINGLE)

    def stop(self, link) -> None:
        link.write(ph.SINGLE)

    def feed(self, data: bytes, recv_s: float) -> list[TrackerFrame]:
        frames: list[TrackerFrame] = []
        if self._cycles is not None and not self.frames.pending:
            whole, data = self.decoder.feed_cycles(data, self._cycles)
            if whole:
                frames = self._emit_whole(whole, recv_s)
            if not data:
                return frames
        cycles: list[tuple] = []
        for rec in self.decoder.feed(data):
            t_s = rec.timestamp_ms / 1000.0 if rec.timestamp_ms is not None else recv_s
            cycles.extend(self.frames.add(rec.station, rec.position, rec, t_s, rec.frame_count))
        return frames + self._emit(cycles, recv_s) if frames else self._emit(cycles, recv_s)

    def _emit_whole(self, whole: list[tuple], recv_s: float) -> list[TrackerFrame]:
        """`_emit` for the whole cycles of `CycleLayout.read`, with one numpy call a frame: the positions scaled
        in Python floats (the float64 products `_emit` makes) and rounded to float32 by one `struct` pack into a
        buffer the frames' arrays share."""
        n = len(whole)
        if n == 1:
            flat = whole[0][1]
        else:
            flat = []
            for _, pos, _, _ in whole:
                flat += pos
        factors = self._row_factors if n == 1 else self._row_factors * n
        buf = bytearray(4 * len(flat))
        struct.pack_into(f"={len(flat)}f", buf, 0, *[v * f for v, f in zip(flat, factors)])
        shape, row_bytes, out = (len(self.ids), 3), 12 * len(self.ids), []
        for k, (recs, _, t_ms, number) in enumerate(whole):
            t_s = t_ms / 1000.0 if t_ms is not None else recv_s
            p = np.ndarray(shape, np.float32, buf, k * row_bytes)
            out.append(TrackerFrame(int(self._numbered(number)), float(t_s), recv_s, p, self.performer, recs))
        return out
