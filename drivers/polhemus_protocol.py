"""Polhemus Liberty / Patriot / Fastrak command sets and output records; pure encode/decode, no I/O.

Commands are ASCII and end in CR, except the one-letter ``P`` (one record per station): ``F1`` binary
output, ``F0`` ASCII (the Fastrak spells them ``f`` and ``F``), ``U1`` centimetres, ``U0`` inches (Fastrak:
``u`` and ``U``), ``O*,2,7,8,9,0`` the output list of every station (the Fastrak takes one station at a
time: ``O1,2,11,1``), ``C`` continuous output, ``P`` to stop it or ask for one record.

Output items (Liberty/Patriot numbering; the Fastrak's quaternion is item 11, see `FASTRAK_ITEMS`):
0 space, 1 CR LF, 2 position x y z, 3 position (extended precision), 4 Euler azimuth elevation roll in
degrees, 5 Euler (extended), 6 direction cosine matrix (9), 7 quaternion w x y z, 8 timestamp (ms, uint32),
9 frame count (uint32), 10 stylus flag (int32), 11 distortion (int32). Binary values are little-endian
float32 (integers for 8-11), space and CR LF are sent as their bytes.

Records, one per station:
- Liberty/Patriot binary: ``LY`` (Liberty), ``PA`` (Patriot) or ``LU`` (Liberty Latus/HS) frame tag, station
  (1 byte), initiating command (``C`` = 67 or ``P`` = 80), error (0 or space = none), reserved, uint16 size of
  the payload, then the payload in output-list order.
- Fastrak binary: ``0``, the station digit, the status character (space = none), then the payload.
- ASCII: the same header in text (Liberty/Patriot: station in 2 characters, the command letter, the error
  character; Fastrak: ``0``, station digit, status character), then the values as decimal numbers, ending
  in CR LF (so item 1 must end an ASCII output list). Numbers are read by pattern, not by column, because
  Fastrak fields of 7 characters can touch (``-100.00-100.00``).
"""

from __future__ import annotations

import math
import re
import struct
from dataclasses import dataclass, field
from operator import itemgetter

from livelaban.drivers.byte_decoder import ByteDecoder

from livelaban.errors import DriverError

TAGS = (b"LY", b"PA", b"LU")
MODELS = ("liberty", "fastrak")
MAX_STATIONS = {"liberty": 16, "fastrak": 4}
HEADER_BYTES = {"liberty": 8, "fastrak": 3}
MAX_PAYLOAD = 1024
MAX_LINE = 512
COMMAND_CONTINUOUS, COMMAND_SINGLE = ord("C"), ord("P")


@dataclass(frozen=True)
class Item:
    """One output-list item: the field of `StationRecord` it fills, how many values, and their binary type."""

    field: str
    n: int
    kind: str  # "f" float32, "I" uint32, "i" int32, "space", "crlf"

    @property
    def n_bytes(self) -> int:
        return {"space": 1, "crlf": 2}.get(self.kind, 4 * self.n)


LIBERTY_ITEMS: dict[int, Item] = {
    0: Item("", 0, "space"),
    1: Item("", 0, "crlf"),
    2: Item("position", 3, "f"),
    3: Item("position", 3, "f"),
    4: Item("euler_deg", 3, "f"),
    5: Item("euler_deg", 3, "f"),
    6: Item("matrix", 9, "f"),
    7: Item("quaternion", 4, "f"),
    8: Item("timestamp_ms", 1, "I"),
    9: Item("frame_count", 1, "I"),
    10: Item("stylus", 1, "i"),
    11: Item("distortion", 1, "i"),
}
FASTRAK_ITEMS: dict[int, Item] = {
    0: Item("", 0, "space"),
    1: Item("", 0, "crlf"),
    2: Item("position", 3, "f"),
    4: Item("euler_deg", 3, "f"),
    11: Item("quaternion", 4, "f"),
}
ITEMS = {"liberty": LIBERTY_ITEMS, "fastrak": FASTRAK_ITEMS}

_NUMBER = re.compile(rb"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")


class MalformedRecord(DriverError):
    """A Polhemus record that cannot be decoded (bad header, size, terminator, values)."""


@dataclass(frozen=True)
class StationRecord:
    """One station's record: position in the device's units (cm after ``U1``), the rest as the items say."""

    station: int
    command: int = COMMAND_CONTINUOUS
    error: int = 0
    position: tuple[float, float, float] | None = None
    euler_deg: tuple[float, float, float] | None = None
    matrix: tuple[float, ...] | None = None
    quaternion: tuple[float, float, float, float] | None = None
    timestamp_ms: int | None = None
    frame_count: int | None = None
    stylus: int | None = None
    distortion: int | None = None
    tag: bytes = b"LY"


@dataclass(frozen=True)
class OutputList:
    """A checked output list for one model and mode (binary or ASCII)."""

    model: str
    items: tuple[int, ...]
    binary: bool
    table: dict[int, Item] = field(repr=False, compare=False, default_factory=dict)

    def __post_init__(self) -> None:
        # One struct for the whole binary payload; where each field and separator sits in its unpacked tuple.
        fmt, layout, seps, k = "<", [], [], 0
        for i in self.items:
            item = self.table[i]
            if item.kind in ("space", "crlf"):
                fmt += "%ds" % item.n_bytes
                seps.append((k, b" " if item.kind == "space" else b"\r\n"))
                k += 1
            else:
                fmt += "%d%s" % (item.n, item.kind)
                layout.append((item.field, k, item.n, item.kind))
                k += item.n
        object.__setattr__(self, "_struct", struct.Struct(fmt))
        # ASCII: exactly n numbers, blanks allowed (not required) between them, nothing else. The atomic
        # group keeps each number whole (as findall would), so "1.5 2.5" is never read as 1.5, 2, .5.
        number = rb"\s*((?>" + _NUMBER.pattern + rb"))"
        object.__setattr__(self, "_line", re.compile(number * self.n_numbers + rb"\s*"))
        object.__setattr__(self, "_layout", tuple(layout))
        object.__setattr__(self, "_seps", tuple(seps))

    @classmethod
    def make(cls, items, *, model: str = "liberty", binary: bool = True) -> OutputList:
        if model not in MODELS:
            raise DriverError(f"polhemus: model must be one of {MODELS}, got {model!r}")
        table = ITEMS[model]
        items = tuple(int(i) for i in items)
        bad = [i for i in items if i not in table]
        if bad:
            raise DriverError(f"polhemus: output item {bad[0]!r} is not one of {model}'s items {sorted(table)}")
        if not binary and (not items or items[-1] != 1 or 1 in items[:-1]):
            raise DriverError(f"polhemus: an ASCII output list must end with item 1 (CR LF) once, got {items}")
        fields = [table[i].field for i in items if table[i].field]
        if len(fields) != len(set(fields)):
            raise DriverError(f"polhemus: output list {items} asks for the same value twice")
        return cls(model, items, bool(binary), table)

    @property
    def payload_bytes(self) -> int:
        return sum(self.table[i].n_bytes for i in self.items)

    @property
    def n_numbers(self) -> int:
        return sum(self.table[i].n for i in self.items)

    def command(self, station: int | None = None) -> bytes:
        """The ``O`` command that sets this list (``*`` = all stations; the Fastrak needs a station)."""
        if station is None and self.model == "fastrak":
            raise DriverError("polhemus: the Fastrak sets output lists one station at a time")
        target = "*" if station is None else str(int(station))
        return ("O" + target + "," + ",".join(str(i) for i in self.items) + "\r").encode("ascii")


def format_command(binary: bool, *, model: str = "liberty") -> bytes:
    if model == "fastrak":
        return b"f" if binary else b"F"
    return b"F1\r" if binary else b"F0\r"


def units_command(centimetres: bool, *, model: str = "liberty") -> bytes:
    if model == "fastrak":
        return b"u" if centimetres else b"U"
    return b"U1\r" if centimetres else b"U0\r"


CONTINUOUS = b"C\r"
SINGLE = b"P"


# ------------------------------------------------------------------------------------------------ encoding


def _values(rec: StationRecord, out: OutputList) -> list:
    vals: list = []
    for i in out.items:
        item = out.table[i]
        if not item.field:
            continue
        v = getattr(rec, item.field)
        if v is None:
            v = (0,) * item.n
        vals.extend(v if isinstance(v, tuple) else (v,))
    return vals


def encode_binary(rec: StationRecord, out: OutputList) -> bytes:
    """The bytes of one binary record (header, then the payload in output-list order)."""
    payload = bytearray()
    for i in out.items:
        item = out.table[i]
        if item.kind == "space":
            payload += b" "
        elif item.kind == "crlf":
            payload += b"\r\n"
        else:
            v = getattr(rec, item.field)
            v = (0,) * item.n if v is None else (v if isinstance(v, tuple) else (v,))
            payload += struct.pack("<%d%s" % (item.n, item.kind), *v)
    if out.model == "fastrak":
        status = b" " if rec.error == 0 else bytes([rec.error])
        return b"0" + str(rec.station).encode() + status + bytes(payload)
    head = rec.tag + bytes([rec.station, rec.command, rec.error, 0]) + struct.pack("<H", len(payload))
    return head + bytes(payload)


def encode_ascii(rec: StationRecord, out: OutputList) -> bytes:
    """The text line of one ASCII record (values with the Fastrak's or Liberty's usual widths)."""
    if out.model == "fastrak":
        status = " " if rec.error == 0 else chr(rec.error)
        head = "0" + str(rec.station) + status
    else:
        err = " " if rec.error == 0 else chr(rec.error)
        head = "%2d%s%s" % (rec.station, chr(rec.command), err)
    parts = [head]
    for i in out.items:
        item = out.table[i]
        if item.kind == "space":
            parts.append(" ")
            continue
        if item.kind == "crlf":
            continue
        v = getattr(rec, item.field)
        v = (0,) * item.n if v is None else (v if isinstance(v, tuple) else (v,))
        if item.kind in ("I", "i"):
            parts.extend(" %d" % int(x) for x in v)
        elif out.model == "fastrak":
            fmt = "%7.2f" if item.field in ("position", "euler_deg") else "%7.4f"
            parts.extend(fmt % x for x in v)
        else:
            fmt = "%9.3f" if item.field in ("position", "euler_deg") else "%9.4f"
            parts.extend(fmt % x for x in v)
    return ("".join(parts) + "\r\n").encode("ascii")


# ------------------------------------------------------------------------------------------------ decoding


def _record(values: list, out: OutputList, **head) -> StationRecord:
    fields: dict = {}
    k = 0
    for i in out.items:
        item = out.table[i]
        if not item.field:
            continue
        chunk = values[k : k + item.n]
        k += item.n
        if item.kind == "f":
            if not all(math.isfinite(x) for x in chunk):
                raise MalformedRecord(f"polhemus: non-finite {item.field} in station {head['station']}'s record")
            fields[item.field] = tuple(float(x) for x in chunk)
        else:
            if any(x != int(x) for x in chunk):
                raise MalformedRecord(f"polhemus: {item.field} must be an integer, got {chunk}")
            lo, hi = (0, 2**32 - 1) if item.kind == "I" else (-(2**31), 2**31 - 1)
            if not all(lo <= x <= hi for x in chunk):
                raise MalformedRecord(f"polhemus: {item.field} out of range: {chunk}")
            fields[item.field] = int(chunk[0])
    return StationRecord(**head, **fields)


def decode_payload(payload: bytes, out: OutputList, **head) -> StationRecord:
    """Decode a binary payload in output-list order; its length and its space/CR LF bytes are checked."""
    if len(payload) != out.payload_bytes:
        raise MalformedRecord(f"polhemus: payload of {len(payload)} bytes, the output list makes {out.payload_bytes}")
    values = out._struct.unpack(payload)
    for k, expected in out._seps:
        if values[k] != expected:
            raise MalformedRecord(f"polhemus: expected {expected!r} in the record, got {values[k]!r}")
    fields: dict = {}
    for name, k, n, kind in out._layout:
        if kind == "f":
            chunk = values[k : k + n]
            if not math.isfinite(sum(chunk)):  # float32 values: the float64 sum is finite iff all are
                raise MalformedRecord(f"polhemus: non-finite {name} in station {head['station']}'s record")
            fields[name] = chunk
        else:
            fields[name] = values[k]
    return StationRecord(**head, **fields)


def decode_ascii_line(line: bytes, out: OutputList) -> StationRecord:
    """Decode one ASCII record without its CR LF."""
    if out.model == "fastrak":
        if len(line) < 3 or line[0:1] != b"0" or not line[1:2].isdigit():
            raise MalformedRecord(f"polhemus: not a Fastrak record header: {line[:3]!r}")
        station, command, err, body = int(line[1:2]), COMMAND_CONTINUOUS, line[2], line[3:]
        tag = b""
    else:
        if len(line) < 4 or not line[0:2].strip().isdigit() or not line[2:3].isalpha():
            raise MalformedRecord(f"polhemus: not a Liberty/Patriot record header: {line[:4]!r}")
        station, command, err, body = int(line[0:2].strip()), line[2], line[3], line[4:]
        tag = b""
    if not 1 <= station <= MAX_STATIONS[out.model]:
        raise MalformedRecord(f"polhemus: station {station} out of range 1..{MAX_STATIONS[out.model]}")
    m = out._line.fullmatch(body)
    if m is None:
        raise MalformedRecord(f"polhemus: expected {out.n_numbers} numbers in {bytes(line[:60])!r}")
    values = [float(x) for x in m.groups()]
    return _record(values, out, station=station, command=command, error=0 if err == 0x20 else err, tag=tag)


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
            raise DriverError(f"polhemus: cycles are read for Liberty binary records, not {output.model} "
                              f"{'binary' if output.binary else 'ASCII'}")
        stations = tuple(int(s) for s in stations)
        if not stations or not all(1 <= s <= MAX_STATIONS["liberty"] for s in stations):
            raise DriverError(f"polhemus: stations must be 1..{MAX_STATIONS['liberty']}, got {stations}")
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
