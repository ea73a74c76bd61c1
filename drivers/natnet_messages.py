"""NatNet 3.x / 4.x messages (OptiTrack Motive): ids, versions, wire constants and the dataclasses a
datagram decodes to (`natnet_decode`) or is encoded from (`natnet_encode`). No sockets, no clock.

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

HEADER = struct.Struct("<HH")
U16 = struct.Struct("<H")
I16 = struct.Struct("<h")
U32 = struct.Struct("<I")
I32 = struct.Struct("<i")
U64 = struct.Struct("<Q")
F32 = struct.Struct("<f")
VEC3 = struct.Struct("<3f")
QUAT = struct.Struct("<4f")
VERSION = struct.Struct("<4B")
SUFFIX3 = struct.Struct("<IIdQQQ")
PRECISION = struct.Struct("<II")
TAIL = struct.Struct("<IIdQQQh")  # suffix and params (no precision stamp): FrameLayout's one read
TAIL_PRECISION = struct.Struct("<IIdQQQIIh")
NAME_BYTES = 256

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


def check_version(version: Version) -> Version:
    """`version` as a `Version`; `UnsupportedVersion` if it is older than `MIN_VERSION`."""
    version = Version(*version)
    if version < MIN_VERSION:
        raise UnsupportedVersion(f"NatNet {version} is not supported; this decoder reads 3.0 and later")
    return version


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
