"""NatNet decoding: one datagram's bytes in, the message dataclasses of `natnet_messages` out. No sockets, no clock.

`decode(packet, version)` returns one dataclass per message; the frame of data and the model definitions
depend on the NatNet version the server streams (from its `ServerInfo`, or `detect_frame_version`). From 4.1
every count in a frame (and every description in the model definitions) is followed by a uint32 byte size,
which this decoder uses to step over sections it does not know and to read records that a newer version made
longer. A truncated or inconsistent packet raises `MalformedPacket`, never anything else; versions before 3.0
raise `UnsupportedVersion`. `FrameLayout` is the live reader's fast path over frames laid out as one it learned.
"""

from __future__ import annotations

import socket
import struct

import numpy as np
from livelaban.drivers.natnet_messages import (
    CANDIDATE_VERSIONS,
    DEFINITION_CANDIDATES,
    F32,
    HEADER,
    I16,
    I32,
    KNOWN_VERSION,
    LATEST_VERSION,
    MARKER_DTYPE,
    NAME_BYTES,
    PRECISION,
    QUAT,
    RIGID_BODY_DTYPE,
    SUFFIX3,
    U16,
    U32,
    U64,
    VEC3,
    VEC3_DTYPE,
    VERSION,
    Analog,
    Asset,
    AssetDescription,
    CameraDescription,
    DeviceDescription,
    EchoRequest,
    EchoResponse,
    ForcePlateDescription,
    FrameOfData,
    Hello,
    MalformedPacket,
    MarkerDescription,
    Markers,
    MarkerSet,
    MarkerSetDescription,
    Message,
    MessageId,
    ModelDefinitions,
    RigidBodies,
    RigidBodyDescription,
    ServerInfo,
    Skeleton,
    SkeletonDescription,
    UnknownDescription,
    Version,
    check_version,
)


def read_records(raw: bytes, dtype: np.dtype, n: int, start: int, stride: int) -> np.ndarray:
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


class Cursor:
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
        return U32.unpack_from(self.raw, self.take(4, what))[0]

    def i32(self, what: str = "") -> int:
        return I32.unpack_from(self.raw, self.take(4, what))[0]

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
        return read_records(self.raw, dtype, n, self.take(n * stride, what), stride)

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
    message_id, size = HEADER.unpack_from(packet, 0)
    if size != len(packet) - 4:
        raise MalformedPacket(
            f"message {message_id}: header says {size} payload bytes, the datagram holds {len(packet) - 4}"
        )
    return message_id, memoryview(packet)[4:]


def decode(packet: bytes, version: Version = LATEST_VERSION):
    """Decode one datagram into its message dataclass (`FrameOfData`, `ModelDefinitions`, `ServerInfo`, ...).

    Examples:
        >>> decode(b"\\x02\\x00\\x0a\\x00FrameRate\\x00").text
        'FrameRate'
        >>> decode(b"\\x07\\x00\\x09\\x00abc")
        Traceback (most recent call last):
        ...
        livelaban.drivers.natnet_messages.MalformedPacket: message 7: header says 9 payload bytes, the datagram holds 3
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
        c = Cursor(packet, 4, len(packet), "echo request")
        return EchoRequest(*c.unpack(U64, "client ticks"))
    if message_id == MessageId.ECHO_RESPONSE:
        c = Cursor(packet, 4, len(packet), "echo response")
        return EchoResponse(c.unpack(U64, "client ticks")[0], c.unpack(U64, "server ticks")[0])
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


def _version_of(c: Cursor, what: str) -> Version:
    return Version(*c.unpack(VERSION, what))


def _hello(message_id: int, raw: bytes, pos: int, end: int) -> Hello:
    c = Cursor(raw, pos, end, "connect" if message_id == MessageId.CONNECT else "discovery")
    name = _fixed_name(c)
    return Hello(int(message_id), name, _version_of(c, "application version"), _version_of(c, "NatNet version"))


def _fixed_name(c: Cursor) -> str:
    start = c.take(NAME_BYTES, "256-byte name")
    return c.raw[start : start + NAME_BYTES].split(b"\0", 1)[0].decode("utf-8", "replace")


def _server_info(raw: bytes, pos: int, end: int) -> ServerInfo:
    c = Cursor(raw, pos, end, "server info")
    name = _fixed_name(c)
    app, natnet = _version_of(c, "application version"), _version_of(c, "NatNet version")
    if c.end - c.pos < 15:  # before 3.0: no clock and connection info
        return ServerInfo(name, app, natnet)
    (clock_hz,) = c.unpack(U64, "clock frequency")
    (data_port,) = c.unpack(U16, "data port")
    start = c.take(5, "multicast flag and address")
    multicast = raw[start] != 0
    address = socket.inet_ntoa(raw[start + 1 : start + 5])
    return ServerInfo(name, app, natnet, clock_hz, data_port, multicast, address)


def _rigid_bodies(c: Cursor, n: int, what: str, stride: int | None = None) -> RigidBodies:
    return RigidBodies(c.records(RIGID_BODY_DTYPE, n, what, stride))


def record_stride(n: int, start: int, end: int | None, item: int, what: str, c: Cursor) -> int | None:
    """Record size of a fixed-record section from its 4.1 byte size (a newer version may widen records)."""
    if end is None or n == 0:
        return None
    size = end - start
    if size % n or size // n < item:
        raise MalformedPacket(f"{c.what}: {what}: {size} bytes cannot hold {n} records of at least {item} bytes")
    return size // n


def _markers(c: Cursor, n: int, what: str, stride: int | None = None) -> Markers:
    return Markers(c.records(MARKER_DTYPE, n, what, stride))


def _analog(c: Cursor, what: str, sized: bool) -> tuple[Analog, ...]:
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
    c = Cursor(raw, pos, end, "frame of data")
    sized = version >= (4, 1)
    (frame_number,) = c.unpack(U32, "frame number")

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
    legacy = c.records(VEC3_DTYPE, n, "legacy markers", record_stride(n, c.pos, stop, 12, "legacy markers", c))
    c.close_section("legacy markers", stop)

    n, stop = c.section("rigid bodies", sized)
    rigid_bodies = _rigid_bodies(c, n, "rigid bodies", record_stride(n, c.pos, stop, 38, "rigid bodies", c))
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
    labeled = _markers(c, n, "labeled markers", record_stride(n, c.pos, stop, 26, "labeled markers", c))
    c.close_section("labeled markers", stop)

    force_plates = _analog(c, "force plates", sized)
    devices = _analog(c, "devices", sized)

    timecode, subframe, timestamp, mid, received, transmit = c.unpack(SUFFIX3, "frame suffix")
    precision = (0, 0)
    if version >= (4, 1) or (version >= (4, 0) and c.end - c.pos >= 10):
        precision = c.unpack(PRECISION, "precision timestamp")
    (params,) = c.unpack(I16, "frame params")
    if strict and c.end - c.pos not in (0, 4):  # version detection: the end, or the 4-byte end tag
        return None
    return FrameOfData(
        frame_number, tuple(marker_sets), legacy, rigid_bodies, tuple(skeletons), tuple(assets), labeled,
        force_plates, devices, timecode, subframe, timestamp, mid, received, transmit, precision[0], precision[1],
        params,
    )


def _rigid_body_description(c: Cursor, version: Version) -> RigidBodyDescription:
    name = c.cstr("rigid body name")
    ident, parent = c.i32("rigid body id"), c.i32("parent id")
    offset = c.unpack(VEC3, "parent offset")
    rotation = c.unpack(QUAT, "parent offset rotation") if version >= (4, 2) else None
    n = c.count(f"markers of rigid body {name!r}", 16)
    offsets = np.frombuffer(c.raw, VEC3_DTYPE, n, c.take(12 * n, "marker offsets")).astype(np.float32)
    labels = tuple(np.frombuffer(c.raw, "<i4", n, c.take(4 * n, "active labels")).tolist())
    names: tuple[str, ...] = ()
    if version >= (4, 0):
        names = tuple(c.cstr("marker name") for _ in range(n))
    return RigidBodyDescription(name, ident, parent, offset, offsets.reshape(n, 3), labels, names, rotation)


def _description(c: Cursor, kind: int, version: Version, end: int | None):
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
        return CameraDescription(name, c.unpack(VEC3, "camera position"), c.unpack(QUAT, "camera orientation"))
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
            position = c.unpack(VEC3, "marker position")
            (size,) = c.unpack(F32, "marker size")
            (params,) = c.unpack(I16, "marker params")
            markers.append(MarkerDescription(mname, mid, position, size, params))
        return AssetDescription(name, asset_type, ident, bodies, tuple(markers))
    if end is None:
        raise MalformedPacket(f"model definitions: unknown description type {kind} and no byte size to skip it")
    return UnknownDescription(kind, end - c.pos)


def _model_definitions(raw: bytes, pos: int, end: int, version: Version, strict: bool = False) -> ModelDefinitions:
    c = Cursor(raw, pos, end, "model definitions")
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
