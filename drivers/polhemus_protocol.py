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

from livelaban.drivers.base import bad_setting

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
            raise bad_setting('polhemus', f"model must be one of {MODELS}, got {model!r}")
        table = ITEMS[model]
        items = tuple(int(i) for i in items)
        bad = [i for i in items if i not in table]
        if bad:
            raise bad_setting('polhemus', f"output item {bad[0]!r} is not one of {model}'s items {sorted(table)}")
        if not binary and (not items or items[-1] != 1 or 1 in items[:-1]):
            raise bad_setting('polhemus', f"an ASCII output list must end with item 1 (CR LF) once, got {items}")
        fields = [table[i].field for i in items if table[i].field]
        if len(fields) != len(set(fields)):
            raise bad_setting('polhemus', f"output list {items} asks for the same value twice")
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
            raise bad_setting('polhemus', "the Fastrak sets output lists one station at a time")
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


