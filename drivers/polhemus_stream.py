"""Polhemus output as a byte stream: `PolhemusDecoder` finds the records of `polhemus_protocol` in whatever bytes a
port delivers (resynchronising after garbage, counting what it skips), and `CycleLayout` reads whole Liberty /
Patriot binary cycles (one record per station) in one struct call. No I/O.
"""

from __future__ import annotations

import math
import struct
from operator import itemgetter

from livelaban.drivers.base import bad_setting
from livelaban.drivers.byte_decoder import ByteDecoder
from livelaban.drivers.polhemus_protocol import (
    COMMAND_CONTINUOUS,
    COMMAND_SINGLE,
    HEADER_BYTES,
    MAX_LINE,
    MAX_PAYLOAD,
    MAX_STATIONS,
    TAGS,
    MalformedRecord,
    OutputList,
    StationRecord,
    decode_ascii_line,
    decode_payload,
)


def _getter(indices: list[int]):
    """A function giving `vals[i] for i in indices` as a tuple (also for one index)."""
    if len(indices) == 1:
        (i,) = indices
        return lambda vals: (vals[i],)
    return itemgetter(*indices)


class CycleLayout:
    """Whole Liberty/Patriot binary cycles read in one struct call: one record per station, stations in order.

    A cycle is taken only when it decodes as `PolhemusDecoder` would decode its records one by one in sync (the
    header of each station acceptable and its size the output list's, every space there, every float finite)
    and when it makes one whole frame (`SensorFrames`: all stations, one frame count); `read` stops at the first
    cycle that does not, leaving it to the general path. The header bytes accepted last are kept, so a stream
    of unchanged headers is checked with one tuple comparison.
    """

    def __init__(self, output: OutputList, stations: tuple[int, ...]) -> None:
        if not output.binary or output.model != "liberty":
            raise bad_setting('polhemus', f"cycles are read for Liberty binary records, not {output.model} "
                              f"{'binary' if output.binary else 'ASCII'}")
        stations = tuple(int(s) for s in stations)
        if not stations or not all(1 <= s <= MAX_STATIONS["liberty"] for s in stations):
            raise bad_setting('polhemus', f"stations must be 1..{MAX_STATIONS['liberty']}, got {stations}")
        self.output, self.stations = output, stations
        self.record_bytes = HEADER_BYTES["liberty"] + output.payload_bytes
        self.cycle_bytes = len(stations) * self.record_bytes
        per = 1 + len(output._struct.unpack(bytes(output.payload_bytes)))  # header, then the payload's values
        self._struct = struct.Struct("<" + ("8s" + output._struct.format.lstrip("<")) * len(stations))
        heads, seps, floats, pos, fields = [], [], [], [], []
        for r in range(len(stations)):
            base = r * per + 1
            heads.append(r * per)
            seps += [base + k for k, _ in output._seps]
            lay = []
            for name, k, n, kind in output._layout:
                if kind == "f":
                    floats += range(base + k, base + k + n)
                lay.append((name, base + k, base + k + n if kind == "f" else None))
                if name == "position":
                    pos += range(base + k, base + k + n)
            fields.append(tuple(lay))
        self._heads = _getter(heads)
        self._seps = _getter(seps) if seps else (lambda vals: ())
        self._sep_values = tuple(e for _ in stations for _, e in output._seps)
        self._floats = _getter(floats) if floats else (lambda vals: ())
        self._pos = _getter(pos)
        self._fields = tuple(fields)
        names = [name for name, _, _ in fields[0]]
        self._time = names.index("timestamp_ms") if "timestamp_ms" in names else None
        self._count = _getter([lay[names.index("frame_count")][1] for lay in fields]) if "frame_count" in names \
            else None
        self._known: tuple | None = None  # header bytes accepted last
        self._bases: tuple = ()  # the record fields those headers give, one dict per station

    def _accept(self, heads: tuple) -> bool:
        """Headers the general path takes in sync, for these stations in order: remember them."""
        bases = []
        for h, station in zip(heads, self.stations):
            (size,) = struct.unpack_from("<H", h, 6)
            if h[0:2] not in TAGS or h[2] != station or h[3] not in (COMMAND_CONTINUOUS, COMMAND_SINGLE) \
                    or size != self.output.payload_bytes:
                return False
            base = dict.fromkeys(StationRecord.__dataclass_fields__)
            base.update(station=station, command=h[3], error=0 if h[4] == 0x20 else h[4], tag=h[0:2])
            bases.append(base)
        self._known, self._bases = heads, tuple(bases)
        return True

    def read(self, data: bytes) -> list[tuple]:
        """The whole cycles at the start of `data`, up to the first that the general path must see: for each,
        (records, positions: 3 per station in device units, timestamp_ms or None, frame count or None)."""
        out = []
        unpack, size = self._struct.unpack_from, self.cycle_bytes
        for off in range(0, len(data) - size + 1, size):
            vals = unpack(data, off)
            heads = self._heads(vals)
            if heads != self._known and not self._accept(heads):
                break
            if self._seps(vals) != self._sep_values or not math.isfinite(sum(self._floats(vals))):
                break
            number = None
            if self._count is not None:
                counts = self._count(vals)
                number = counts[0]
                if counts.count(number) != len(counts):
                    break
            records = []
            for base, lay in zip(self._bases, self._fields):
                rec = object.__new__(StationRecord)  # a frozen dataclass: fill its fields as __init__ would
                d = rec.__dict__
                d.update(base)
                for name, a, b in lay:
                    d[name] = vals[a] if b is None else vals[a:b]
                records.append(rec)
            t_ms = records[0].timestamp_ms if self._time is not None else None
            out.append((tuple(records), self._pos(vals), t_ms, number))
        return out


def _liberty_start(buf: bytearray, i: int) -> bool:
    return bytes(buf[i : i + 2]) in TAGS


def _fastrak_start(buf: bytearray, i: int) -> bool:
    return buf[i] == 0x30 and 0x31 <= buf[i + 1] <= 0x34


class PolhemusDecoder(ByteDecoder):
    """Bytes in (any split), `StationRecord`s out; garbage and broken records are counted and skipped.

    Counters: ``records``; ``malformed``, each loss of synchronisation in binary (a header that does not fit,
    a size other than the output list's, a missing space or CR LF, non-finite values, bytes outside any
    record) and each bad ASCII line; ``garbage_bytes``, every byte skipped; ``other`` (and ``other_bytes``),
    well-formed answers to other commands, skipped. After garbage or a broken record, a binary
    record is accepted only once the next record's header follows it (as the Flock decoder does).

    Examples:
        >>> from livelaban.drivers.polhemus_protocol import encode_binary
        >>> out = OutputList.make((2, 7, 8, 9, 0))
        >>> rec = StationRecord(1, position=(10.0, -2.5, 30.0), quaternion=(1.0, 0.0, 0.0, 0.0),
        ...                     timestamp_ms=1500, frame_count=7)
        >>> d = PolhemusDecoder(out)
        >>> data = encode_binary(rec, out)
        >>> d.feed(b"xx" + data)  # after garbage: held until the next header confirms the boundary
        []
        >>> r = d.feed(data[:2])[0]
        >>> r.position, r.timestamp_ms, r.frame_count, d.counters["garbage_bytes"]
        ((10.0, -2.5, 30.0), 1500, 7, 2)
    """

    COUNTERS = ("records", "malformed", "garbage_bytes", "other", "other_bytes")

    def __init__(self, output: OutputList) -> None:
        self.output = output
        super().__init__()

    def feed(self, data: bytes) -> list[StationRecord]:
        self._buf.extend(data)
        if not self.output.binary:
            return self._feed_ascii()
        if self.output.model == "fastrak":
            return self._feed_fastrak()
        return self._feed_liberty()

    def feed_cycles(self, data: bytes, layout: CycleLayout) -> tuple[list[tuple], bytes]:
        """The fast path for Liberty binary: when in sync with nothing held, the whole cycles at the start of
        `data` (`CycleLayout.read`), counted as `feed` counts their records; and the bytes left for `feed`."""
        if not self._trusted or self._buf:
            return [], data
        cycles = layout.read(data)
        if not cycles:
            return cycles, data
        self.counters["records"] += len(cycles) * len(layout.stations)
        return cycles, data[len(cycles) * layout.cycle_bytes:]

    def _skip_to(self, i: int, j: int) -> int:
        if j > i:
            self._skip(f"polhemus: {j - i} bytes outside a record (lost sync)", j - i)
        return j

    def _confirmed(self, end: int, starts) -> bool | None:
        """After garbage, a record counts only when the next one's header follows it: True, False, or
        None while that header has not arrived yet."""
        if self._trusted:
            return True
        buf = self._buf
        if len(buf) - end < 2:
            return None
        return starts(buf, end)

    def _keep(self, rec: StationRecord, i: int, total: int, starts, out: list) -> int | None:
        """Keep the record decoded at `i` once `_confirmed`: where to go on (past it, or one byte on when it
        follows garbage and no header follows it), or None to wait for the bytes that decide."""
        ok = self._confirmed(i + total, starts)
        if ok is None:
            return None
        if not ok:
            self._skip("polhemus: a record after garbage not followed by a header")
            return i + 1
        out.append(rec)
        self.counters["records"] += 1
        self._trusted = True
        return i + total

    def _feed_liberty(self) -> list[StationRecord]:
        buf, out = self._buf, []
        n, i, total = len(buf), 0, HEADER_BYTES["liberty"] + self.output.payload_bytes
        while i < n:
            if bytes(buf[i : i + 2]) in TAGS:  # in sync: the next record starts right here
                j = i
            else:
                j = min((k for k in (buf.find(t, i) for t in TAGS) if k >= 0), default=-1)
            if j < 0:  # keep a last byte that may be the first half of a tag
                i = self._skip_to(i, n - 1 if buf[n - 1 : n] in (b"L", b"P") else n)
                break
            i = self._skip_to(i, j)
            if n - i < 8:
                break
            station, command, error = buf[i + 2], buf[i + 3], buf[i + 4]
            (size,) = struct.unpack_from("<H", buf, i + 6)
            if not 1 <= station <= MAX_STATIONS["liberty"] or size > MAX_PAYLOAD:
                self._skip(f"polhemus: bad header (station {station}, size {size})")
                i += 1
                continue
            if command not in (COMMAND_CONTINUOUS, COMMAND_SINGLE):
                if not self._trusted:  # after garbage, a header like this is more likely noise
                    self._skip(f"polhemus: unexpected command byte {command!r} after garbage")
                    i += 1
                    continue
                end = i + 8 + size
                if n - end < 2:
                    break
                if not _liberty_start(buf, end):  # not followed by a header: a broken record, not an answer
                    self._skip(f"polhemus: command byte {command!r} and no header after it")
                    i += 1
                    continue
                self.counters["other"] += 1  # an answer to another command: skip it whole
                self.counters["other_bytes"] += 8 + size
                i += 8 + size
                continue
            if 8 + size != total:
                self._skip(f"polhemus: record of {size} bytes, the output list makes {total - 8}")
                i += 1
                continue
            if n - i < total:
                break
            try:
                rec = decode_payload(
                    bytes(buf[i + 8 : i + total]), self.output, station=station, command=command,
                    error=0 if error == 0x20 else error, tag=bytes(buf[i : i + 2]),
                )
            except MalformedRecord as exc:
                self._skip(exc)
                i += 1
                continue
            after = self._keep(rec, i, total, _liberty_start, out)
            if after is None:
                break
            i = after
        del buf[:i]
        return out

    def _feed_fastrak(self) -> list[StationRecord]:
        buf, out = self._buf, []
        n, i, total = len(buf), 0, HEADER_BYTES["fastrak"] + self.output.payload_bytes
        while i < n:
            j = buf.find(b"0", i)
            if j < 0:
                i = self._skip_to(i, n)
                break
            i = self._skip_to(i, j)
            if n - i < total:
                break
            station = buf[i + 1] - 0x30
            if not 1 <= station <= MAX_STATIONS["fastrak"]:
                self._skip(f"polhemus: bad Fastrak station byte {buf[i + 1]!r}")
                i += 1
                continue
            err = buf[i + 2]
            try:
                rec = decode_payload(
                    bytes(buf[i + 3 : i + total]), self.output, station=station, error=0 if err == 0x20 else err,
                    tag=b"",
                )
            except MalformedRecord as exc:
                self._skip(exc)
                i += 1
                continue
            after = self._keep(rec, i, total, _fastrak_start, out)
            if after is None:
                break
            i = after
        del buf[:i]
        return out

    def _feed_ascii(self) -> list[StationRecord]:
        buf, out = self._buf, []
        i = 0
        while True:
            j = buf.find(b"\r\n", i)
            if j < 0:
                if len(buf) - i > MAX_LINE:  # no line end in sight: garbage
                    self.counters["malformed"] += 1
                    self.counters["garbage_bytes"] += len(buf) - i
                    i = len(buf)
                break
            line = bytes(buf[i:j])
            i = j + 2
            if not line.strip():
                continue
            try:
                rec = decode_ascii_line(line, self.output)
            except MalformedRecord as exc:
                self.counters["malformed"] += 1
                self.counters["garbage_bytes"] += len(line) + 2
                self.last_error = str(exc)
                continue
            if rec.command not in (COMMAND_CONTINUOUS, COMMAND_SINGLE):
                self.counters["other"] += 1
                self.counters["other_bytes"] += len(line) + 2
                continue
            out.append(rec)
            self.counters["records"] += 1
        del buf[:i]
        return out
