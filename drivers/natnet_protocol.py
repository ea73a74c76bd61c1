"""NatNet 3.x / 4.x messages (OptiTrack Motive): bytes in, dataclasses out, and back. No sockets, no clock.

Every message is ``uint16 id, uint16 payload size, payload``, little-endian. `decode(packet, version)` returns
one dataclass per message; the frame of data and the model definitions depend on the NatNet version the
server streams (from its `ServerInfo`, or `detect_frame_version`). From 4.1 every count in a frame (and every
description in the model definitions) is followed by a uint32 byte size, which this decoder uses to step over
sections it does not know and to read records that a newer version made longer. A truncated or inconsistent
packet raises `MalformedPacket`, never anything else; versions before 3.0 raise `UnsupportedVersion`.

Frame of data, in order (``[4.1]`` = only from 4.1, ``size`` = the 4.1 uint32 byte size)::

    frame number u32
    marker sets   u32 n [size]  n x (name\\0, u32 k, k x 3 f32)
    legacy markers u32 n [size] n x 3 f32
    rigid bodies  u32 n [size]  n x (i32 id, 3 f32, 4 f32 quat xyzw, f32 mean error, i16 params)
    skeletons     u32 n [size]  n x (i32 id, u32 k, k x rigid body)
    [4.1] assets  u32 n size    n x (i32 id, u32 k, k x rigid body, u32 m, m x marker)
    labeled markers u32 n [size] n x (u32 model << 16 | marker, 3 f32, f32 size, i16 params, f32 residual)
    force plates  u32 n [size]  n x (i32 id, u32 c, c x (u32 k, k x f32))
    devices       u32 n [size]  same as force plates
    suffix: u32 timecode, u32 subframe, f64 timestamp s, u64 mid-exposure, u64 data received, u64 transmit
            (clock ticks), [4.1] u32 precision s, u32 precision fraction, i16 params, u32 end tag 0

The precision timestamp is read from 4.1 on, as the SDK's PacketClient does (its Python sample reads it from
4.0: a 4.0 frame with 8 bytes to spare before its params is read with it). The end tag is optional. From 4.2
a rigid body description carries its parent offset rotation (quaternion) after the offset. A description of a
version newer than `KNOWN_VERSION` that does not decode is kept as an `UnknownDescription` (its byte size
bounds it), so one changed record does not cost the names of all the others.
"""

from __future__ import annotations

import operator
import socket
import struct
from dataclasses import dataclass, field
from enum import IntEnum
from typing import NamedTuple

import numpy as np

from livelaban.errors import DriverError


class MessageId(IntEnum):
    """Message ids of NatNetTypes.h."""

    CONNECT = 0
    SERVER_INFO = 1
    REQUEST = 2
    RESPONSE = 3
    REQUEST_MODELDEF = 4
    MODELDEF = 5
    REQUEST_FRAMEOFDATA = 6
    FRAME_OF_DATA = 7
    MESSAGE_STRING = 8
    DISCONNECT = 9
    KEEP_ALIVE = 10
    DISCONNECT_BY_TIMEOUT = 11
    ECHO_REQUEST = 12
    ECHO_RESPONSE = 13
    DISCOVERY = 14
    UNRECOGNIZED_REQUEST = 100


class MalformedPacket(DriverError):
    """A NatNet packet is truncated, inconsistent with its header, or holds impossible counts."""


class UnsupportedVersion(DriverError):
    """The NatNet version is older than 3.0 (bitstreams this decoder does not read)."""


class Version(NamedTuple):
    """A NatNet or application version, ordered as a tuple.

    Examples:
        >>> Version.parse("4.1") > Version(4, 0, 9)
        True
        >>> str(Version(3))
        '3.0.0.0'
    """

    major: int
    minor: int = 0
    build: int = 0
    revision: int = 0

    @classmethod
    def parse(cls, text: str) -> Version:
        """``"4.1"`` or ``"3.0.0.0"`` -> Version; raises ValueError for anything else."""
        parts = text.strip().split(".")
        if not 1 <= len(parts) <= 4 or not all(p.isdigit() and int(p) < 256 for p in parts):
            raise ValueError(f"not a NatNet version (like 3.0 or 4.1): {text!r}")
        return cls(*(int(p) for p in parts))

    def __str__(self) -> str:
        return ".".join(str(v) for v in self)


MIN_VERSION = Version(3, 0)
LATEST_VERSION = Version(4, 1)  # what the driver asks for in its hello
KNOWN_VERSION = Version(4, 2)  # the newest layout this decoder knows field by field
# Tried in turn when no server info told the version (3.0 before 4.0: a 4.0 frame without precision stamp is
# byte for byte a 3.0 frame; model definitions tell 4.0 by their marker names).
CANDIDATE_VERSIONS = (Version(4, 1), Version(3, 0), Version(4, 0))
DEFINITION_CANDIDATES = (Version(4, 2), Version(4, 1), Version(4, 0), Version(3, 0))

_HEADER = struct.Struct("<HH")
_U16 = struct.Struct("<H")
_I16 = struct.Struct("<h")
_U32 = struct.Struct("<I")
_I32 = struct.Struct("<i")
_U64 = struct.Struct("<Q")
_F32 = struct.Struct("<f")
_VEC3 = struct.Struct("<3f")
_QUAT = struct.Struct("<4f")
_VERSION = struct.Struct("<4B")
_SUFFIX3 = struct.Struct("<IIdQQQ")
_PRECISION = struct.Struct("<II")
_TAIL = struct.Struct("<IIdQQQh")  # suffix and params (no precision stamp): FrameLayout's one read
_TAIL_PRECISION = struct.Struct("<IIdQQQIIh")
_NAME_BYTES = 256

# One record of the fixed-size arrays (packed, little-endian).
RIGID_BODY_DTYPE = np.dtype(
    [("id", "<i4"), ("pos", "<f4", (3,)), ("rot", "<f4", (4,)), ("err", "<f4"), ("params", "<i2")]
)
MARKER_DTYPE = np.dtype([("id", "<u4"), ("pos", "<f4", (3,)), ("size", "<f4"), ("params", "<i2"), ("residual", "<f4")])
VEC3_DTYPE = np.dtype(("<f4", (3,)))

# Labeled marker params bits.
OCCLUDED, PC_SOLVED, MODEL_SOLVED, HAS_MODEL, UNLABELED, ACTIVE = 0x01, 0x02, 0x04, 0x08, 0x10, 0x20
# Frame params bits.
IS_RECORDING, MODELS_CHANGED = 0x01, 0x02


# --------------------------------------------------------------------------------------------- messages


@dataclass(frozen=True)
class Hello:
    """Connect (id 0) or discovery (id 14) from a client: its name and versions."""

    message_id: int
    name: str
    app_version: Version
    natnet_version: Version


@dataclass(frozen=True)
class ServerInfo:
    """Server info (id 1), the answer to connect or discovery. The last four fields exist from NatNet 3.0."""

    app_name: str
    app_version: Version
    natnet_version: Version
    clock_hz: int | None = None
    data_port: int | None = None
    multicast: bool | None = None
    multicast_address: str | None = None


@dataclass(frozen=True)
class EchoRequest:
    """Echo request (id 12): the client's clock in ticks."""

    client_ticks: int


@dataclass(frozen=True)
class EchoResponse:
    """Echo response (id 13): the client's ticks sent back and the server's high-resolution ticks."""

    client_ticks: int
    server_ticks: int


@dataclass(frozen=True)
class Message:
    """Any other message: request (2), response (3), message string (8), keep-alive (10), unrecognized (100)."""

    message_id: int
    payload: bytes

    @property
    def text(self) -> str:
        """The payload as a NUL-terminated string (requests, string responses)."""
        return self.payload.split(b"\0", 1)[0].decode("utf-8", "replace")


# --------------------------------------------------------------------------------------- model definitions


@dataclass(frozen=True)
class MarkerSetDescription:
    """A marker set (type 0): its name and marker names; Motive streams one per asset, plus "all"."""

    name: str
    marker_names: tuple[str, ...]


@dataclass(frozen=True, eq=False)
class RigidBodyDescription:
    """A rigid body (type 1) or a skeleton bone: id, parent, offset; its markers, from 4.0 their names."""

    name: str
    id: int
    parent_id: int
    offset: tuple[float, float, float]
    marker_offsets: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    marker_labels: tuple[int, ...] = ()
    marker_names: tuple[str, ...] = ()
    offset_rotation: tuple[float, float, float, float] | None = None  # from 4.2: quaternion x, y, z, w


@dataclass(frozen=True)
class SkeletonDescription:
    """A skeleton (type 2): name, id and its bones (bone id = skeleton id << 16 | bone in the frame)."""

    name: str
    id: int
    bones: tuple[RigidBodyDescription, ...]


@dataclass(frozen=True)
class MarkerDescription:
    """One marker of a 4.1 asset description."""

    name: str
    id: int
    position: tuple[float, float, float]
    size: float
    params: int


@dataclass(frozen=True)
class AssetDescription:
    """An asset (type 6, NatNet 4.1+): trained markersets and the like."""

    name: str
    asset_type: int
    id: int
    rigid_bodies: tuple[RigidBodyDescription, ...]
    markers: tuple[MarkerDescription, ...]


@dataclass(frozen=True)
class ForcePlateDescription:
    """A force plate (type 3); only what names its channels is kept."""

    id: int
    serial: str
    channel_names: tuple[str, ...]


@dataclass(frozen=True)
class DeviceDescription:
    """A peripheral device (type 4), such as an analog board."""

    id: int
    name: str
    serial: str
    device_type: int
    channel_data_type: int
    channel_names: tuple[str, ...]


@dataclass(frozen=True)
class CameraDescription:
    """A camera (type 5): name, position and orientation."""

    name: str
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]


@dataclass(frozen=True)
class UnknownDescription:
    """A description type this decoder does not know, stepped over by its 4.1 byte size."""

    type: int
    n_bytes: int


@dataclass(frozen=True)
class ModelDefinitions:
    """Model definitions (id 5), in the order the server sent them."""

    descriptions: tuple

    def of(self, kind: type) -> tuple:
        return tuple(d for d in self.descriptions if isinstance(d, kind))

    @property
    def marker_sets(self) -> tuple[MarkerSetDescription, ...]:
        return self.of(MarkerSetDescription)

    @property
    def rigid_bodies(self) -> tuple[RigidBodyDescription, ...]:
        return self.of(RigidBodyDescription)

    @property
    def skeletons(self) -> tuple[SkeletonDescription, ...]:
        return self.of(SkeletonDescription)

    @property
    def assets(self) -> tuple[AssetDescription, ...]:
        return self.of(AssetDescription)


# ------------------------------------------------------------------------------------------ frame of data


@dataclass(frozen=True, eq=False)
class MarkerSet:
    """One marker set of a frame: its name and `[k, 3]` positions (no occlusion flags in this section)."""

    name: str
    positions: np.ndarray


@dataclass(frozen=True, eq=False)
class RigidBodies:
    """Rigid bodies of a frame, as one structured array (`RIGID_BODY_DTYPE` fields, possibly wider records)."""

    records: np.ndarray

    def __len__(self) -> int:
        return len(self.records)

    @property
    def ids(self) -> np.ndarray:
        return self.records["id"]

    @property
    def positions(self) -> np.ndarray:
        return self.records["pos"]

    @property
    def orientations(self) -> np.ndarray:
        """Quaternions `[n, 4]` as x, y, z, w."""
        return self.records["rot"]

    @property
    def mean_errors(self) -> np.ndarray:
        return self.records["err"]

    @property
    def params(self) -> np.ndarray:
        return self.records["params"]

    @property
    def tracking_valid(self) -> np.ndarray:
        return (self.records["params"] & 0x01) != 0


@dataclass(frozen=True, eq=False)
class Markers:
    """Labeled markers (or an asset's markers) as one structured array (`MARKER_DTYPE` fields)."""

    records: np.ndarray

    def __len__(self) -> int:
        return len(self.records)

    @property
    def ids(self) -> np.ndarray:
        return self.records["id"]

    @property
    def model_ids(self) -> np.ndarray:
        return self.records["id"] >> 16

    @property
    def marker_ids(self) -> np.ndarray:
        return self.records["id"] & 0xFFFF

    @property
    def positions(self) -> np.ndarray:
        return self.records["pos"]

    @property
    def sizes(self) -> np.ndarray:
        return self.records["size"]

    @property
    def params(self) -> np.ndarray:
        return self.records["params"]

    @property
    def residuals(self) -> np.ndarray:
        return self.records["residual"]

    @property
    def occluded(self) -> np.ndarray:
        return (self.records["params"] & OCCLUDED) != 0


@dataclass(frozen=True, eq=False)
class Skeleton:
    """One skeleton of a frame: its id and its bones as rigid bodies."""

    id: int
    bones: RigidBodies


@dataclass(frozen=True, eq=False)
class Asset:
    """One asset of a frame (4.1+): its rigid bodies and markers."""

    id: int
    rigid_bodies: RigidBodies
    markers: Markers


@dataclass(frozen=True, eq=False)
class Analog:
    """One force plate or device of a frame: per channel, the float samples of this mocap frame."""

    id: int
    channels: tuple[np.ndarray, ...]


@dataclass(frozen=True, eq=False)
class FrameOfData:
    """Frame of data (id 7). Stamps are in the server's high-resolution clock ticks (`ServerInfo.clock_hz`)."""

    frame_number: int
    marker_sets: tuple[MarkerSet, ...]
    legacy_markers: np.ndarray
    rigid_bodies: RigidBodies
    skeletons: tuple[Skeleton, ...]
    assets: tuple[Asset, ...]
    labeled_markers: Markers
    force_plates: tuple[Analog, ...]
    devices: tuple[Analog, ...]
    timecode: int
    timecode_subframe: int
    timestamp_s: float
    stamp_mid_exposure: int
    stamp_data_received: int
    stamp_transmit: int
    precision_s: int = 0
    precision_fraction: int = 0
    params: int = 0

    @property
    def is_recording(self) -> bool:
        return bool(self.params & IS_RECORDING)

    @property
    def models_changed(self) -> bool:
        """The server's tracked models changed: request the model definitions again."""
        return bool(self.params & MODELS_CHANGED)


def timecode_string(timecode: int, subframe: int) -> str:
    """SMPTE ``hh:mm:ss:ff.s`` as the NatNet SDK prints it (`NatNet_DecodeTimecode`).

    Examples:
        >>> timecode_string(0x01020304, 1)
        '01:02:03:04.1'
    """
    hours, minutes = (timecode >> 24) & 0xFF, (timecode >> 16) & 0xFF
    seconds, frames = (timecode >> 8) & 0xFF, timecode & 0xFF
    return f"{hours:02d}:{minutes:02d}:{seconds:02d}:{frames:02d}.{subframe}"


# ------------------------------------------------------------------------------------------------ decoding


def _records(raw: bytes, dtype: np.dtype, n: int, start: int, stride: int) -> np.ndarray:
    """`n` records of `dtype` at `start`, `stride` bytes apart (a newer version may have widened them)."""
    if stride == dtype.itemsize:
        return np.frombuffer(raw, dtype, n, start)
    # A newer version made the records longer: read the fields we know at the stated stride.
    if dtype.names is None:
        wide = np.dtype({"names": ["v"], "formats": [dtype], "offsets": [0], "itemsize": stride})
        return np.frombuffer(raw, wide, n, start)["v"]
    wide = np.dtype({"names": list(dtype.names), "formats": [dtype.fields[k][0] for k in dtype.names],
                     "offsets": [dtype.fields[k][1] for k in dtype.names], "itemsize": stride})
    return np.frombuffer(raw, wide, n, start)


class _Cursor:
    """Bounds-checked reads from ``raw[pos:end]``; every overrun is a `MalformedPacket` naming the section."""

    __slots__ = ("raw", "pos", "end", "what")

    def __init__(self, raw: bytes, pos: int, end: int, what: str) -> None:
        self.raw, self.pos, self.end, self.what = raw, pos, end, what

    def take(self, n: int, what: str = "") -> int:
        start = self.pos
        if n < 0 or start + n > self.end:
            raise MalformedPacket(
                f"{self.what}: {what or 'field'} needs {n} bytes at offset {start}, {self.end - start} left"
            )
        self.pos = start + n
        return start

    def unpack(self, st: struct.Struct, what: str = "") -> tuple:
        return st.unpack_from(self.raw, self.take(st.size, what))

    def u32(self, what: str = "") -> int:
        return _U32.unpack_from(self.raw, self.take(4, what))[0]

    def i32(self, what: str = "") -> int:
        return _I32.unpack_from(self.raw, self.take(4, what))[0]

    def count(self, what: str, item_min: int) -> int:
        """A uint32 count whose items (at least `item_min` bytes each) must fit in what is left."""
        n = self.u32(f"{what} count")
        if n * item_min > self.end - self.pos:
            raise MalformedPacket(
                f"{self.what}: {what} count {n} cannot fit in the {self.end - self.pos} bytes left (offset {self.pos})"
            )
        return n

    def cstr(self, what: str = "name") -> str:
        stop = self.raw.find(b"\0", self.pos, self.end)
        if stop < 0:
            raise MalformedPacket(f"{self.what}: {what} at offset {self.pos} has no terminating NUL")
        text = self.raw[self.pos : stop].decode("utf-8", "replace")
        self.pos = stop + 1
        return text

    def records(self, dtype: np.dtype, n: int, what: str, stride: int | None = None) -> np.ndarray:
        stride = dtype.itemsize if stride is None else stride
        return _records(self.raw, dtype, n, self.take(n * stride, what), stride)

    def section(self, what: str, sized: bool) -> tuple[int, int | None]:
        """Read a count and (from 4.1) its byte size; return (count, end offset of the section or None)."""
        n = self.u32(f"{what} count")
        if not sized:
            return n, None
        size = self.u32(f"{what} byte size")
        if size > self.end - self.pos:
            raise MalformedPacket(
                f"{self.what}: {what} says {size} bytes, {self.end - self.pos} left (offset {self.pos})"
            )
        return n, self.pos + size

    def close_section(self, what: str, end: int | None) -> None:
        if end is None:
            return
        if self.pos > end:
            raise MalformedPacket(f"{self.what}: {what} ran {self.pos - end} bytes past its stated size")
        self.pos = end  # step over what a newer version appended


_KNOWN_IDS = frozenset(int(m) for m in MessageId)


def split_header(packet: bytes) -> tuple[int, memoryview]:
    """(message id, payload) of one datagram; the header's size must match the datagram's length."""
    if len(packet) < 4:
        raise MalformedPacket(f"packet of {len(packet)} bytes is shorter than the 4-byte header")
    message_id, size = _HEADER.unpack_from(packet, 0)
    if size != len(packet) - 4:
        raise MalformedPacket(
            f"message {message_id}: header says {size} payload bytes, the datagram holds {len(packet) - 4}"
        )
    return message_id, memoryview(packet)[4:]


def check_version(version: Version) -> Version:
    version = Version(*version)
    if version < MIN_VERSION:
        raise UnsupportedVersion(f"NatNet {version} is not supported; this decoder reads 3.0 and later")
    return version


def decode(packet: bytes, version: Version = LATEST_VERSION):
    """Decode one datagram into its message dataclass (`FrameOfData`, `ModelDefinitions`, `ServerInfo`, ...).

    Examples:
        >>> decode(encode_request("FrameRate")).text
        'FrameRate'
        >>> decode(b"\\x07\\x00\\x09\\x00abc")
        Traceback (most recent call last):
        ...
        livelaban.drivers.natnet_protocol.MalformedPacket: message 7: header says 9 payload bytes, the datagram holds 3
    """
    packet = bytes(packet)
    message_id, _ = split_header(packet)
    if message_id == MessageId.FRAME_OF_DATA:
        return _frame(packet, 4, len(packet), check_version(version))
    if message_id == MessageId.MODELDEF:
        return _model_definitions(packet, 4, len(packet), check_version(version))
    if message_id == MessageId.SERVER_INFO:
        return _server_info(packet, 4, len(packet))
    if message_id in (MessageId.CONNECT, MessageId.DISCOVERY):
        return _hello(message_id, packet, 4, len(packet))
    if message_id == MessageId.ECHO_REQUEST:
        c = _Cursor(packet, 4, len(packet), "echo request")
        return EchoRequest(*c.unpack(_U64, "client ticks"))
    if message_id == MessageId.ECHO_RESPONSE:
        c = _Cursor(packet, 4, len(packet), "echo response")
        return EchoResponse(c.unpack(_U64, "client ticks")[0], c.unpack(_U64, "server ticks")[0])
    if message_id in _KNOWN_IDS:
        return Message(int(message_id), packet[4:])
    raise MalformedPacket(f"unknown message id {message_id} ({len(packet) - 4} payload bytes)")


def decode_frame(packet: bytes, version: Version) -> FrameOfData:
    """Decode a datagram that must be a frame of data."""
    packet = bytes(packet)
    message_id, _ = split_header(packet)
    if message_id != MessageId.FRAME_OF_DATA:
        raise MalformedPacket(f"expected a frame of data (id 7), got message id {message_id}")
    return _frame(packet, 4, len(packet), check_version(version))


class FrameLayout:
    """Where everything sits in frames of data laid out as one learned frame: a fast path for the live reader.

    `FrameLayout.learn(packet, version)` walks a frame of data and keeps the offsets of its sections and the
    bytes that fix them (header, every count and 4.1 byte size, the marker set names). `decode(packet)` reads a
    packet of the same length whose fixing bytes are equal, at those offsets, into the very `FrameOfData` that
    `decode_frame` gives (every check of the general decoder depends only on those bytes and the length); any
    other packet gives None, and the general decoder decides. Frames with skeletons, assets, force plates or
    devices are not learned (None).

    Examples:
        >>> frame = FrameOfData(5, (), np.zeros((0, 3), np.float32), RigidBodies(np.zeros(0, RIGID_BODY_DTYPE)),
        ...                     (), (), Markers(np.zeros(2, MARKER_DTYPE)), (), (), 0, 0, 1.5, 0, 0, 0)
        >>> layout = FrameLayout.learn(encode_frame(frame, Version(4, 1)), Version(4, 1))
        >>> layout.decode(encode_frame(frame, Version(4, 1))).timestamp_s
        1.5
        >>> layout.decode(encode_frame(frame, Version(3, 0))) is None
        True
    """

    __slots__ = ("version", "n_bytes", "_fixed", "_expected", "_sets", "_legacy", "_rigid", "_labeled",
                 "_tail", "_tail_at", "_empty")

    @classmethod
    def learn(cls, packet: bytes, version: Version) -> FrameLayout | None:
        """The layout of `packet` (a frame of data in `version`), or None when it has sections not learned."""
        try:
            return cls._walk(bytes(packet), check_version(version))
        except MalformedPacket:
            return None

    @classmethod
    def _walk(cls, raw: bytes, version: Version) -> FrameLayout | None:
        message_id, _ = split_header(raw)
        if message_id != MessageId.FRAME_OF_DATA:
            return None
        c = _Cursor(raw, 4, len(raw), "frame of data")
        sized = version >= (4, 1)
        fixed = [(0, 4)]

        def section(what: str) -> tuple[int, int | None]:
            start = c.pos
            n, stop = c.section(what, sized)
            fixed.append((start, c.pos))
            return n, stop

        def table(what: str, item: int) -> tuple[int, int, int]:
            n, stop = section(what)
            stride = _stride(n, c.pos, stop, item, what, c) or item
            out = (n, c.take(n * stride, what), stride)
            c.close_section(what, stop)
            return out

        c.take(4, "frame number")
        n, stop = section("marker sets")
        sets = []
        for _ in range(n):
            start = c.pos
            name = c.cstr("marker set name")
            k = c.count("markers of set", 12)
            fixed.append((start, c.pos))
            sets.append((name, k, c.take(12 * k, "markers of set")))
        c.close_section("marker sets", stop)
        legacy = table("legacy markers", 12)
        rigid = table("rigid bodies", 38)
        for what in ("skeletons",) + (("assets",) if sized else ()):
            n, stop = section(what)
            if n:
                return None
            c.close_section(what, stop)
        labeled = table("labeled markers", 26)
        for what in ("force plates", "devices"):
            n, stop = section(what)
            if n:
                return None
            c.close_section(what, stop)
        suffix = c.take(_SUFFIX3.size, "frame suffix")
        precision = None
        if version >= (4, 1) or (version >= (4, 0) and c.end - c.pos >= 10):
            precision = c.take(_PRECISION.size, "precision timestamp")
        c.take(_I16.size, "frame params")
        self = cls.__new__(cls)
        self.version, self.n_bytes = version, len(raw)
        offsets = [i for a, b in fixed for i in range(a, b)]
        self._fixed = operator.itemgetter(*offsets)
        self._expected = self._fixed(raw)
        self._sets, self._legacy, self._rigid, self._labeled = tuple(sets), legacy, rigid, labeled
        self._tail_at = suffix  # suffix, precision stamp (if read) and params follow each other
        self._tail = _TAIL_PRECISION if precision is not None else _TAIL
        # a section without records is the same empty (read-only) array in every frame
        self._empty = (np.frombuffer(raw, VEC3_DTYPE, 0, legacy[1]) if legacy[0] == 0 else None,
                       RigidBodies(np.frombuffer(raw, RIGID_BODY_DTYPE, 0, rigid[1])) if rigid[0] == 0 else None)
        return self

    @property
    def labeled_markers(self) -> tuple[int, int, int]:
        """(count, offset of the first record in the packet, record stride) of the labeled markers."""
        return self._labeled

    def decode(self, packet: bytes) -> FrameOfData | None:
        """The frame of data in `packet` if it has this layout, else None."""
        if len(packet) != self.n_bytes or self._fixed(packet) != self._expected:
            return None
        marker_sets = tuple(MarkerSet(name, np.frombuffer(packet, VEC3_DTYPE, k, at)) for name, k, at in self._sets)
        legacy, rigid = self._empty
        if legacy is None:
            legacy = _records(packet, VEC3_DTYPE, *self._legacy)
        if rigid is None:
            rigid = RigidBodies(_records(packet, RIGID_BODY_DTYPE, *self._rigid))
        labeled = Markers(_records(packet, MARKER_DTYPE, *self._labeled))
        tail = self._tail.unpack_from(packet, self._tail_at)
        if len(tail) == 7:
            tail = tail[:6] + (0, 0) + tail[6:]
        return FrameOfData(_U32.unpack_from(packet, 4)[0], marker_sets, legacy, rigid, (), (), labeled, (), (), *tail)


def detect_frame_version(packet: bytes) -> Version:
    """The NatNet version a frame of data was written in: the newest candidate that decodes it exactly.

    Used only when no server info told the version: 4.1 is recognised by its byte sizes, 4.0 by its precision
    timestamp; a frame with neither reads as 3.0 (whose layout it then has).
    """
    packet = bytes(packet)
    split_header(packet)
    for version in CANDIDATE_VERSIONS:
        try:
            frame_end = _frame(packet, 4, len(packet), version, strict=True)
        except MalformedPacket:
            continue
        if frame_end is not None:
            return version
    raise MalformedPacket("frame of data fits none of the NatNet versions " + ", ".join(map(str, CANDIDATE_VERSIONS)))


def decode_model_definitions(packet: bytes, version: Version | None = None) -> ModelDefinitions:
    """Decode model definitions; with no `version`, the newest candidate whose layout fits the packet exactly."""
    packet = bytes(packet)
    message_id, _ = split_header(packet)
    if message_id != MessageId.MODELDEF:
        raise MalformedPacket(f"expected model definitions (id 5), got message id {message_id}")
    if version is not None:
        return _model_definitions(packet, 4, len(packet), check_version(version))
    for candidate in DEFINITION_CANDIDATES:
        try:
            return _model_definitions(packet, 4, len(packet), candidate, strict=True)
        except MalformedPacket:
            continue
    tried = ", ".join(map(str, DEFINITION_CANDIDATES))
    raise MalformedPacket(f"model definitions fit none of the NatNet versions {tried}")


def _version_of(c: _Cursor, what: str) -> Version:
    return Version(*c.unpack(_VERSION, what))


def _hello(message_id: int, raw: bytes, pos: int, end: int) -> Hello:
    c = _Cursor(raw, pos, end, "connect" if message_id == MessageId.CONNECT else "discovery")
    name = _fixed_name(c)
    return Hello(int(message_id), name, _version_of(c, "application version"), _version_of(c, "NatNet version"))


def _fixed_name(c: _Cursor) -> str:
    start = c.take(_NAME_BYTES, "256-byte name")
    return c.raw[start : start + _NAME_BYTES].split(b"\0", 1)[0].decode("utf-8", "replace")


def _server_info(raw: bytes, pos: int, end: int) -> ServerInfo:
    c = _Cursor(raw, pos, end, "server info")
    name = _fixed_name(c)
    app, natnet = _version_of(c, "application version"), _version_of(c, "NatNet version")
    if c.end - c.pos < 15:  # before 3.0: no clock and connection info
        return ServerInfo(name, app, natnet)
    (clock_hz,) = c.unpack(_U64, "clock frequency")
    (data_port,) = c.unpack(_U16, "data port")
    start = c.take(5, "multicast flag and address")
    multicast = raw[start] != 0
    address = socket.inet_ntoa(raw[start + 1 : start + 5])
    return ServerInfo(name, app, natnet, clock_hz, data_port, multicast, address)


def _rigid_bodies(c: _Cursor, n: int, what: str, stride: int | None = None) -> RigidBodies:
    return RigidBodies(c.records(RIGID_BODY_DTYPE, n, what, stride))


def _stride(n: int, start: int, end: int | None, item: int, what: str, c: _Cursor) -> int | None:
    """Record size of a fixed-record section from its 4.1 byte size (a newer version may widen records)."""
    if end is None or n == 0:
        return None
    size = end - start
    if size % n or size // n < item:
        raise MalformedPacket(f"{c.what}: {what}: {size} bytes cannot hold {n} records of at least {item} bytes")
    return size // n


def _markers(c: _Cursor, n: int, what: str, stride: int | None = None) -> Markers:
    return Markers(c.records(MARKER_DTYPE, n, what, stride))


def _analog(c: _Cursor, what: str, sized: bool) -> tuple[Analog, ...]:
    n, end = c.section(what, sized)
    if n * 8 > (end or c.end) - c.pos:
        raise MalformedPacket(f"{c.what}: {what} count {n} cannot fit in the bytes left (offset {c.pos})")
    out = []
    for _ in range(n):
        ident = c.i32(f"{what} id")
        n_channels = c.count(f"{what} channels", 4)
        channels = []
        for _ in range(n_channels):
            k = c.count(f"{what} samples", 4)
            channels.append(np.frombuffer(c.raw, "<f4", k, c.take(4 * k, f"{what} samples")))
        out.append(Analog(ident, tuple(channels)))
    c.close_section(what, end)
    return tuple(out)


def _frame(raw: bytes, pos: int, end: int, version: Version, strict: bool = False):
    c = _Cursor(raw, pos, end, "frame of data")
    sized = version >= (4, 1)
    (frame_number,) = c.unpack(_U32, "frame number")

    n, stop = c.section("marker sets", sized)
    if n * 5 > c.end - c.pos:
        raise MalformedPacket(f"frame of data: marker set count {n} cannot fit in {c.end - c.pos} bytes")
    marker_sets = []
    for _ in range(n):
        name = c.cstr("marker set name")
        k = c.count(f"markers of set {name!r}", 12)
        marker_sets.append(MarkerSet(name, c.records(VEC3_DTYPE, k, f"markers of set {name!r}")))
    c.close_section("marker sets", stop)

    n, stop = c.section("legacy markers", sized)
    legacy = c.records(VEC3_DTYPE, n, "legacy markers", _stride(n, c.pos, stop, 12, "legacy markers", c))
    c.close_section("legacy markers", stop)

    n, stop = c.section("rigid bodies", sized)
    rigid_bodies = _rigid_bodies(c, n, "rigid bodies", _stride(n, c.pos, stop, 38, "rigid bodies", c))
    c.close_section("rigid bodies", stop)

    n, stop = c.section("skeletons", sized)
    if n * 8 > c.end - c.pos:
        raise MalformedPacket(f"frame of data: skeleton count {n} cannot fit in {c.end - c.pos} bytes")
    skeletons = []
    for _ in range(n):
        ident = c.i32("skeleton id")
        k = c.count("skeleton bones", 38)
        skeletons.append(Skeleton(ident, _rigid_bodies(c, k, "skeleton bones")))
    c.close_section("skeletons", stop)

    assets = []
    if sized:
        n, stop = c.section("assets", sized)
        if n * 12 > stop - c.pos:
            raise MalformedPacket(f"frame of data: asset count {n} cannot fit in {stop - c.pos} bytes")
        for _ in range(n):
            ident = c.i32("asset id")
            k = c.count("asset rigid bodies", 38)
            bodies = _rigid_bodies(c, k, "asset rigid bodies")
            m = c.count("asset markers", 26)
            assets.append(Asset(ident, bodies, _markers(c, m, "asset markers")))
        c.close_section("assets", stop)

    n, stop = c.section("labeled markers", sized)
    labeled = _markers(c, n, "labeled markers", _stride(n, c.pos, stop, 26, "labeled markers", c))
    c.close_section("labeled markers", stop)

    force_plates = _analog(c, "force plates", sized)
    devices = _analog(c, "devices", sized)

    timecode, subframe, timestamp, mid, received, transmit = c.unpack(_SUFFIX3, "frame suffix")
    precision = (0, 0)
    if version >= (4, 1) or (version >= (4, 0) and c.end - c.pos >= 10):
        precision = c.unpack(_PRECISION, "precision timestamp")
    (params,) = c.unpack(_I16, "frame params")
    if strict and c.end - c.pos not in (0, 4):  # version detection: the end, or the 4-byte end tag
        return None
    return FrameOfData(
        frame_number, tuple(marker_sets), legacy, rigid_bodies, tuple(skeletons), tuple(assets), labeled,
        force_plates, devices, timecode, subframe, timestamp, mid, received, transmit, precision[0], precision[1],
        params,
    )


def _rigid_body_description(c: _Cursor, version: Version) -> RigidBodyDescription:
    name = c.cstr("rigid body name")
    ident, parent = c.i32("rigid body id"), c.i32("parent id")
    offset = c.unpack(_VEC3, "parent offset")
    rotation = c.unpack(_QUAT, "parent offset rotation") if version >= (4, 2) else None
    n = c.count(f"markers of rigid body {name!r}", 16)
    offsets = np.frombuffer(c.raw, VEC3_DTYPE, n, c.take(12 * n, "marker offsets")).astype(np.float32)
    labels = tuple(np.frombuffer(c.raw, "<i4", n, c.take(4 * n, "active labels")).tolist())
    names: tuple[str, ...] = ()
    if version >= (4, 0):
        names = tuple(c.cstr("marker name") for _ in range(n))
    return RigidBodyDescription(name, ident, parent, offset, offsets.reshape(n, 3), labels, names, rotation)


def _description(c: _Cursor, kind: int, version: Version, end: int | None):
    if kind == 0:
        name = c.cstr("marker set name")
        n = c.count(f"markers of set {name!r}", 1)
        return MarkerSetDescription(name, tuple(c.cstr("marker name") for _ in range(n)))
    if kind == 1:
        return _rigid_body_description(c, version)
    if kind == 2:
        name = c.cstr("skeleton name")
        ident = c.i32("skeleton id")
        n = c.count(f"bones of skeleton {name!r}", 25)
        return SkeletonDescription(name, ident, tuple(_rigid_body_description(c, version) for _ in range(n)))
    if kind == 3:
        ident = c.i32("force plate id")
        serial = c.cstr("force plate serial")
        c.take(4 * (2 + 3 + 144 + 12), "force plate geometry")  # width, length, origin, 12x12 cal, 4 corners
        c.take(8, "force plate types")
        n = c.count("force plate channels", 1)
        return ForcePlateDescription(ident, serial, tuple(c.cstr("channel name") for _ in range(n)))
    if kind == 4:
        ident = c.i32("device id")
        name, serial = c.cstr("device name"), c.cstr("device serial")
        device_type, data_type = c.i32("device type"), c.i32("channel data type")
        n = c.count("device channels", 1)
        names = tuple(c.cstr("channel name") for _ in range(n))
        return DeviceDescription(ident, name, serial, device_type, data_type, names)
    if kind == 5:
        name = c.cstr("camera name")
        return CameraDescription(name, c.unpack(_VEC3, "camera position"), c.unpack(_QUAT, "camera orientation"))
    if kind == 6:
        name = c.cstr("asset name")
        asset_type, ident = c.i32("asset type"), c.i32("asset id")
        n = c.count("asset rigid bodies", 25)
        bodies = tuple(_rigid_body_description(c, version) for _ in range(n))
        m = c.count("asset markers", 23)
        markers = []
        for _ in range(m):
            mname = c.cstr("marker name")
            mid = c.i32("marker id")
            position = c.unpack(_VEC3, "marker position")
            (size,) = c.unpack(_F32, "marker size")
            (params,) = c.unpack(_I16, "marker params")
            markers.append(MarkerDescription(mname, mid, position, size, params))
        return AssetDescription(name, asset_type, ident, bodies, tuple(markers))
    if end is None:
        raise MalformedPacket(f"model definitions: unknown description type {kind} and no byte size to skip it")
    return UnknownDescription(kind, end - c.pos)


def _model_definitions(raw: bytes, pos: int, end: int, version: Version, strict: bool = False) -> ModelDefinitions:
    c = _Cursor(raw, pos, end, "model definitions")
    sized = version >= (4, 1)
    n = c.count("descriptions", 8 if sized else 4)
    out = []
    for _ in range(n):
        kind = c.u32("description type")
        stop = None
        if sized:
            size = c.u32("description byte size")
            if size > c.end - c.pos:
                raise MalformedPacket(f"model definitions: description of {size} bytes, {c.end - c.pos} left")
            stop = c.pos + size
            c.end, outer_end = stop, c.end
        try:
            out.append(_description(c, kind, version, stop))
        except MalformedPacket:
            if not sized or version <= KNOWN_VERSION:
                raise
            out.append(UnknownDescription(kind, size))  # a newer layout of a known type: stepped over
            c.pos = stop
        if sized:
            c.end = outer_end
            c.close_section(f"description type {kind}", stop)
    if strict and c.pos != c.end:
        raise MalformedPacket(f"model definitions: {c.end - c.pos} bytes left after {n} descriptions")
    return ModelDefinitions(tuple(out))


# ------------------------------------------------------------------------------------------------ encoding


def encode(message_id: int, payload: bytes = b"") -> bytes:
    """Header + payload."""
    if len(payload) > 0xFFFF:
        raise ValueError(f"NatNet payload of {len(payload)} bytes does not fit the uint16 size field")
    return _HEADER.pack(int(message_id), len(payload)) + payload


def _name_field(name: str) -> bytes:
    raw = name.encode("utf-8")[: _NAME_BYTES - 1]
    return raw + b"\0" * (_NAME_BYTES - len(raw))


def encode_hello(hello: Hello) -> bytes:
    """Connect or discovery, as NatNetLib sends it: 256-byte name, application and NatNet versions."""
    payload = _name_field(hello.name) + _VERSION.pack(*hello.app_version) + _VERSION.pack(*hello.natnet_version)
    return encode(hello.message_id, payload)


def encode_connect(name: str = "livelaban", natnet_version: Version = LATEST_VERSION) -> bytes:
    return encode_hello(Hello(MessageId.CONNECT, name, Version(*natnet_version), Version(*natnet_version)))


def encode_request(text: str) -> bytes:
    """A NAT_REQUEST command string (``FrameRate``, ``TimelinePlay``, ...)."""
    return encode(MessageId.REQUEST, text.encode("utf-8") + b"\0")


def encode_keep_alive() -> bytes:
    return encode(MessageId.KEEP_ALIVE)


def encode_request_model_definitions() -> bytes:
    return encode(MessageId.REQUEST_MODELDEF)


def encode_echo_request(client_ticks: int) -> bytes:
    return encode(MessageId.ECHO_REQUEST, _U64.pack(client_ticks))


def encode_server_info(info: ServerInfo) -> bytes:
    payload = _name_field(info.app_name) + _VERSION.pack(*info.app_version) + _VERSION.pack(*info.natnet_version)
    if info.clock_hz is not None:
        payload += _U64.pack(info.clock_hz) + _U16.pack(info.data_port or 0) + bytes([bool(info.multicast)])
        payload += socket.inet_aton(info.multicast_address or "0.0.0.0")
    return encode(MessageId.SERVER_INFO, payload)


def _cstr(text: str) -> bytes:
    return text.encode("utf-8") + b"\0"


def _pack_records(arr: np.ndarray, dtype: np.dtype) -> bytes:
    out = np.zeros(len(arr), dtype)
    for name in dtype.names:
        out[name] = arr[name]
    return out.tobytes()


def _section(n: int, body: bytes, sized: bool) -> bytes:
    return _U32.pack(n) + (_U32.pack(len(body)) if sized else b"") + body


def encode_frame(frame: FrameOfData, version: Version, end_tag: bool = True) -> bytes:
    """A frame of data in `version`'s layout, with the 4-byte end tag Motive sends unless `end_tag` is False."""
    version = check_version(version)
    sized = version >= (4, 1)
    parts = [_U32.pack(frame.frame_number)]
    body = b"".join(_cstr(m.name) + _U32.pack(len(m.positions)) + np.asarray(m.positions, "<f4").tobytes()
                    for m in frame.marker_sets)
    parts.append(_section(len(frame.marker_sets), body, sized))
    legacy = np.asarray(frame.legacy_markers, "<f4").reshape(-1, 3)
    parts.append(_section(len(legacy), legacy.tobytes(), sized))
    rb = frame.rigid_bodies.records
    parts.append(_section(len(rb), _pack_records(rb, RIGID_BODY_DTYPE), sized))
    body = b"".join(_I32.pack(s.id) + _U32.pack(len(s.bones)) + _pack_records(s.bones.records, RIGID_BODY_DTYPE)
                    for s in frame.skeletons)
    parts.append(_section(len(frame.skeletons), body, sized))
    if sized:
        body = b"".join(
            _I32.pack(a.id) + _U32.pack(len(a.rigid_bodies)) + _pack_records(a.rigid_bodies.records, RIGID_BODY_DTYPE)
            + _U32.pack(len(a.markers)) + _pack_records(a.markers.records, MARKER_DTYPE)
            for a in frame.assets
        )
        parts.append(_section(len(frame.assets), body, sized))
    lm = frame.labeled_markers.records
    parts.append(_section(len(lm), _pack_records(lm, MARKER_DTYPE), sized))
    for group in (frame.force_plates, frame.devices):
        body = b"".join(
            _I32.pack(a.id) + _U32.pack(len(a.channels))
            + b"".join(_U32.pack(len(ch)) + np.asarray(ch, "<f4").tobytes() for ch in a.channels)
            for a in group
        )
        parts.append(_section(len(group), body, sized))
    parts.append(_SUFFIX3.pack(frame.timecode, frame.timecode_subframe, frame.timestamp_s, frame.stamp_mid_exposure,
                               frame.stamp_data_received, frame.stamp_transmit))
    if version >= (4, 0):
        parts.append(_PRECISION.pack(frame.precision_s, frame.precision_fraction))
    parts.append(_I16.pack(frame.params))
    if end_tag:
        parts.append(_U32.pack(0))
    return encode(MessageId.FRAME_OF_DATA, b"".join(parts))


def _encode_rigid_body_description(d: RigidBodyDescription, version: Version) -> bytes:
    offsets = np.asarray(d.marker_offsets, "<f4").reshape(-1, 3)
    out = _cstr(d.name) + _I32.pack(d.id) + _I32.pack(d.parent_id) + _VEC3.pack(*d.offset)
    if version >= (4, 2):
        out += _QUAT.pack(*(d.offset_rotation or (0.0, 0.0, 0.0, 1.0)))
    out += _U32.pack(len(offsets)) + offsets.tobytes() + np.asarray(d.marker_labels, "<i4").tobytes()
    if version >= (4, 0):
        names = d.marker_names or tuple("" for _ in range(len(offsets)))
        out += b"".join(_cstr(n) for n in names)
    return out


def encode_model_definitions(defs: ModelDefinitions, version: Version) -> bytes:
    """Model definitions of marker sets, rigid bodies and skeletons (the kinds a marker stream needs)."""
    version = check_version(version)
    parts = [_U32.pack(len(defs.descriptions))]
    for d in defs.descriptions:
        if isinstance(d, MarkerSetDescription):
            kind, body = 0, _cstr(d.name) + _U32.pack(len(d.marker_names)) + b"".join(_cstr(n) for n in d.marker_names)
        elif isinstance(d, RigidBodyDescription):
            kind, body = 1, _encode_rigid_body_description(d, version)
        elif isinstance(d, SkeletonDescription):
            kind = 2
            body = _cstr(d.name) + _I32.pack(d.id) + _U32.pack(len(d.bones))
            body += b"".join(_encode_rigid_body_description(b, version) for b in d.bones)
        else:
            raise ValueError(f"encode_model_definitions: cannot encode {type(d).__name__}")
        parts.append(_U32.pack(kind) + (_U32.pack(len(body)) if version >= (4, 1) else b"") + body)
    return encode(MessageId.MODELDEF, b"".join(parts))
