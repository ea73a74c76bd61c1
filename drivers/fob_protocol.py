"""Ascension Flock of Birds (and trakSTAR) byte protocol: commands, records, and a resynchronising decoder.

Pure encode/decode, no I/O (the serial and USB drivers own the ports). What the protocol says:

- Commands are single bytes: POINT ``B`` (stop streaming, send one record, or one per bird in group mode),
  STREAM ``@``, RUN ``F``, SLEEP ``G``, EXAMINE ``O`` + parameter (the answer is raw bytes), CHANGE ``P`` +
  parameter + value bytes, and the record modes below. ``0xF0 + address`` before a command sends it over the
  Fast Bird Bus to one bird (RS-232 to FBB addressing); the trakSTAR keeps that form (sensor n is ``0xF1 + n``).
- Records are 16-bit words sent low byte first, 7 data bits per byte: the low byte carries word bits 2..8,
  the high byte bits 9..15, bit 7 of every byte is 0 except the PHASING bit, set only on a record's first
  byte. The decoder therefore resynchronises on the first byte with bit 7 set after garbage. A word is
  ``((hi << 7) | (lo & 0x7F)) << 2`` as a signed 16-bit number (14 significant bits).
- Scales: position ``word * range_in / 32768`` inches (36 in standard, 72 or 144 with the extended-range
  transmitter), angles ``word * 180 / 32768`` degrees, matrix and quaternion elements ``word / 32768``.
  The resolution of a position is one step of 14 bits: ``4 * range_in / 32768`` inches.
- In group mode each bird's record is followed by one byte, its FBB address (bit 7 clear).
"""

from __future__ import annotations

from dataclasses import dataclass

from livelaban.drivers.base import bad_setting
from livelaban.drivers.byte_decoder import ByteDecoder

from livelaban.errors import DriverError

POINT, STREAM, RUN, SLEEP, EXAMINE, CHANGE = b"B", b"@", b"F", b"G", b"O", b"P"
RS232_TO_FBB = 0xF0
PHASING = 0x80

# EXAMINE / CHANGE parameter numbers (the Flock manual's "parameter number" column).
BIRD_STATUS = 0
SOFTWARE_REVISION = 1
POSITION_SCALING = 3
GROUP_MODE = 35
SYSTEM_STATUS = 36
FBB_AUTOCONFIG = 50

MAX_ADDRESS = 30  # normal addressing uses 1..14, expanded addressing up to 30


class MalformedRecord(DriverError):
    """A Flock record that cannot be decoded (wrong length, phasing bit misplaced, bad address)."""


@dataclass(frozen=True)
class RecordFormat:
    """One record mode: its command byte, how many words it holds and which parts, in order."""

    name: str
    command: bytes
    parts: tuple[str, ...]

    @property
    def n_words(self) -> int:
        return sum(_PART_WORDS[p] for p in self.parts)

    @property
    def n_bytes(self) -> int:
        return 2 * self.n_words

    @property
    def has_position(self) -> bool:
        return "position" in self.parts


_PART_WORDS = {"position": 3, "angles": 3, "matrix": 9, "quaternion": 4}

FORMATS: dict[str, RecordFormat] = {
    f.name: f
    for f in (
        RecordFormat("position", b"V", ("position",)),
        RecordFormat("angles", b"W", ("angles",)),
        RecordFormat("matrix", b"X", ("matrix",)),
        RecordFormat("position_angles", b"Y", ("position", "angles")),
        RecordFormat("position_matrix", b"Z", ("position", "matrix")),
        RecordFormat("quaternion", b"\\", ("quaternion",)),
        RecordFormat("position_quaternion", b"]", ("position", "quaternion")),
    )
}
BY_COMMAND: dict[bytes, RecordFormat] = {f.command: f for f in FORMATS.values()}


@dataclass(frozen=True)
class BirdRecord:
    """One decoded record: positions in inches, angles (azimuth/Z, elevation/Y, roll/X) in degrees,
    the rotation matrix row-major, the quaternion (q0 = w, q1, q2, q3); parts the mode lacks are None."""

    address: int | None
    position_in: tuple[float, float, float] | None = None
    angles_deg: tuple[float, float, float] | None = None
    matrix: tuple[float, ...] | None = None
    quaternion: tuple[float, float, float, float] | None = None


def check_range(range_in: float) -> float:
    if range_in not in (36.0, 72.0, 144.0):
        raise bad_setting('fob', f"position range must be 36, 72 or 144 inches, got {range_in!r}")
    return float(range_in)


# ------------------------------------------------------------------------------------------------ commands


def fbb(address: int, command: bytes) -> bytes:
    """`command` addressed to one bird over the Fast Bird Bus (``0xF0 + address`` prefix)."""
    if not 1 <= address <= 14:
        raise bad_setting('fob', f"RS-232 to FBB addressing reaches birds 1..14, got address {address!r}")
    return bytes([RS232_TO_FBB + address]) + command


def examine(parameter: int) -> bytes:
    return EXAMINE + bytes([parameter])


def change(parameter: int, *values: int) -> bytes:
    return CHANGE + bytes([parameter, *values])


# -------------------------------------------------------------------------------------------------- words


def encode_word(value: int) -> bytes:
    """A signed 16-bit word as the two 7-bit bytes of a record (the low 2 bits are not sent)."""
    u = (int(value) & 0xFFFF) >> 2
    return bytes([u & 0x7F, (u >> 7) & 0x7F])


def decode_word(lo: int, hi: int) -> int:
    w = (((hi & 0x7F) << 7) | (lo & 0x7F)) << 2
    return w - 0x10000 if w & 0x8000 else w


def _to_word(value: float, scale: float) -> int:
    """The nearest word the 14 bits sent can carry (a multiple of 4), clipped to the signed range."""
    w = 4 * int(round(value / (4.0 * scale)))
    return max(-32768, min(32764, w))


def encode_record(
    fmt: RecordFormat,
    *,
    position_in=(0.0, 0.0, 0.0),
    angles_deg=(0.0, 0.0, 0.0),
    matrix=(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
    quaternion=(1.0, 0.0, 0.0, 0.0),
    range_in: float = 36.0,
    address: int | None = None,
) -> bytes:
    """The bytes a bird sends for one record (with the phasing bit, and the address byte in group mode)."""
    words: list[int] = []
    for part in fmt.parts:
        if part == "position":
            words += [_to_word(v, range_in / 32768.0) for v in position_in]
        elif part == "angles":
            words += [_to_word(v, 180.0 / 32768.0) for v in angles_deg]
        elif part == "matrix":
            words += [_to_word(v, 1.0 / 32768.0) for v in matrix]
        else:
            words += [_to_word(v, 1.0 / 32768.0) for v in quaternion]
    out = bytearray(b"".join(encode_word(w) for w in words))
    out[0] |= PHASING
    if address is not None:
        if not 1 <= address <= MAX_ADDRESS:
            raise bad_setting('fob', f"group-mode address must be 1..{MAX_ADDRESS}, got {address!r}")
        out.append(address)
    return bytes(out)


def decode_record(data: bytes, fmt: RecordFormat, *, range_in: float = 36.0, group: bool = False) -> BirdRecord:
    """Decode exactly one record (plus the address byte in group mode); raise `MalformedRecord` otherwise."""
    size = fmt.n_bytes + (1 if group else 0)
    if len(data) != size:
        raise MalformedRecord(f"fob: a {fmt.name} record is {size} bytes, got {len(data)}")
    if not data[0] & PHASING:
        raise MalformedRecord(f"fob: record does not start with the phasing bit: first byte 0x{data[0]:02x}")
    for j in range(1, size):
        if data[j] & PHASING:
            raise MalformedRecord(f"fob: phasing bit inside a record at byte {j} (a truncated record)")
    if group and not 1 <= data[-1] <= MAX_ADDRESS:
        raise MalformedRecord(f"fob: bad group-mode address byte {data[-1]!r}")
    return _fields(data, fmt, range_in, group)


def _fields(data: bytes, fmt: RecordFormat, range_in: float, group: bool) -> BirdRecord:
    """The values of a record whose framing has been checked."""
    words = []
    for i in range(0, 2 * fmt.n_words, 2):
        w = (((data[i + 1] & 0x7F) << 7) | (data[i] & 0x7F)) << 2
        words.append(w - 0x10000 if w & 0x8000 else w)
    fields: dict[str, tuple] = {}
    k = 0
    for part in fmt.parts:
        n = _PART_WORDS[part]
        chunk = words[k : k + n]
        k += n
        if part == "position":
            fields["position_in"] = tuple(w * range_in / 32768.0 for w in chunk)
        elif part == "angles":
            fields["angles_deg"] = tuple(w * 180.0 / 32768.0 for w in chunk)
        elif part == "matrix":
            fields["matrix"] = tuple(w / 32768.0 for w in chunk)
        else:
            fields["quaternion"] = tuple(w / 32768.0 for w in chunk)
    return BirdRecord(data[-1] if group else None, **fields)


# ------------------------------------------------------------------------------------------------ decoder


class FobDecoder(ByteDecoder):
    """Bytes in (any split), `BirdRecord`s out; garbage and broken records are counted and skipped.

    Synchronisation: a record starts at a byte with the phasing bit. After garbage or a broken record the
    decoder is not sure of its footing, so the next candidate is accepted only once the byte after it is a
    phasing byte too (the next record's start); records that follow a good one are accepted at once.

    Counters: ``records``; ``malformed``, each loss of synchronisation (a truncated record, a bad address or
    one not in `addresses`, bytes without a phasing bit where a record should start); ``garbage_bytes``,
    every byte skipped; ``resyncs``, each time a record is accepted again after a loss.

    Examples:
        >>> fmt = FORMATS["position_angles"]
        >>> rec = encode_record(fmt, position_in=(12.0, -3.0, 7.5), range_in=36.0)
        >>> d = FobDecoder(record="position_angles")
        >>> d.feed(b"\\x01\\x02" + rec[:5])  # two garbage bytes, then half a record
        []
        >>> [round(v, 2) for v in d.feed(rec[5:] + rec[:1])[0].position_in]  # confirmed by the next phasing byte
        [12.0, -3.0, 7.5]
        >>> d.counters["garbage_bytes"], d.counters["records"]
        (2, 1)
    """

    COUNTERS = ("records", "malformed", "garbage_bytes", "resyncs")

    def __init__(
        self, *, record: str = "position_angles", group: bool = False, range_in: float = 36.0,
        addresses: tuple[int, ...] | None = None,
    ) -> None:
        if record not in FORMATS:
            raise bad_setting('fob', f"unknown record mode {record!r}; known: {sorted(FORMATS)}")
        self.format = FORMATS[record]
        self.group = bool(group)
        self.range_in = check_range(float(range_in))
        self.addresses = None if addresses is None else frozenset(addresses)
        self.size = self.format.n_bytes + (1 if self.group else 0)
        super().__init__()

    def feed(self, data: bytes) -> list[BirdRecord]:
        buf = self._buf
        buf.extend(data)
        out: list[BirdRecord] = []
        size, n, i = self.size, len(buf), 0
        while i < n:
            if not buf[i] & PHASING:  # garbage, or lost sync: skip to the next phasing byte
                j = i
                while j < n and not buf[j] & PHASING:
                    j += 1
                self._skip(f"fob: {j - i} bytes without a phasing bit (lost sync)", j - i)
                i = j
                continue
            if n - i < size:
                break
            inner = None
            if max(buf[i + 1 : i + size]) & PHASING:  # (max: one C call for the common, clean case)
                inner = next(j for j in range(i + 1, i + size) if buf[j] & PHASING)
            if inner is not None:  # the record was cut short: the next one starts inside it
                self._skip(f"fob: truncated record ({inner - i} of {size} bytes)", inner - i)
                i = inner
                continue
            if not self._trusted:
                if n - i == size:
                    break  # wait for the byte that confirms the record boundary
                if not buf[i + size] & PHASING:
                    self._skip("fob: record boundary not confirmed")
                    i += 1
                    continue
            if self.group and not 1 <= buf[i + size - 1] <= MAX_ADDRESS:
                self._skip(f"fob: bad group-mode address byte {buf[i + size - 1]!r}")
                i += 1
                continue
            rec = _fields(buf[i : i + size], self.format, self.range_in, self.group)
            if self.addresses is not None and rec.address not in self.addresses:
                self._skip(f"fob: record from address {rec.address!r}, expected one of {sorted(self.addresses)}")
                i += 1
                continue
            out.append(rec)
            self.counters["records"] += 1
            if not self._trusted:
                self.counters["resyncs"] += 1
            self._trusted = True
            i += size
        del buf[:i]
        return out
