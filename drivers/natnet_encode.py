"""NatNet encoding: the message dataclasses of `natnet_messages` back to datagrams, in a version's layout.

The driver sends hellos, requests and keep-alives; the frame, server info and model definition encoders serve
the tests and the benches (a loopback server, fuzzing, the fast-path checks), writing exactly the layouts that
`natnet_decode` reads.
"""

from __future__ import annotations

import socket

import numpy as np
from livelaban.drivers.natnet_messages import (
    HEADER,
    I16,
    I32,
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
    VERSION,
    FrameOfData,
    Hello,
    MarkerSetDescription,
    MessageId,
    ModelDefinitions,
    RigidBodyDescription,
    ServerInfo,
    SkeletonDescription,
    Version,
    check_version,
)


def encode(message_id: int, payload: bytes = b"") -> bytes:
    """Header + payload."""
    if len(payload) > 0xFFFF:
        raise ValueError(f"NatNet payload of {len(payload)} bytes does not fit the uint16 size field")
    return HEADER.pack(int(message_id), len(payload)) + payload


def _name_field(name: str) -> bytes:
    raw = name.encode("utf-8")[: NAME_BYTES - 1]
    return raw + b"\0" * (NAME_BYTES - len(raw))


def encode_hello(hello: Hello) -> bytes:
    """Connect or discovery, as NatNetLib sends it: 256-byte name, application and NatNet versions."""
    payload = _name_field(hello.name) + VERSION.pack(*hello.app_version) + VERSION.pack(*hello.natnet_version)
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
    return encode(MessageId.ECHO_REQUEST, U64.pack(client_ticks))


def encode_server_info(info: ServerInfo) -> bytes:
    payload = _name_field(info.app_name) + VERSION.pack(*info.app_version) + VERSION.pack(*info.natnet_version)
    if info.clock_hz is not None:
        payload += U64.pack(info.clock_hz) + U16.pack(info.data_port or 0) + bytes([bool(info.multicast)])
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
    return U32.pack(n) + (U32.pack(len(body)) if sized else b"") + body


def encode_frame(frame: FrameOfData, version: Version, end_tag: bool = True) -> bytes:
    """A frame of data in `version`'s layout, with the 4-byte end tag Motive sends unless `end_tag` is False."""
    version = check_version(version)
    sized = version >= (4, 1)
    parts = [U32.pack(frame.frame_number)]
    body = b"".join(_cstr(m.name) + U32.pack(len(m.positions)) + np.asarray(m.positions, "<f4").tobytes()
                    for m in frame.marker_sets)
    parts.append(_section(len(frame.marker_sets), body, sized))
    legacy = np.asarray(frame.legacy_markers, "<f4").reshape(-1, 3)
    parts.append(_section(len(legacy), legacy.tobytes(), sized))
    rb = frame.rigid_bodies.records
    parts.append(_section(len(rb), _pack_records(rb, RIGID_BODY_DTYPE), sized))
    body = b"".join(I32.pack(s.id) + U32.pack(len(s.bones)) + _pack_records(s.bones.records, RIGID_BODY_DTYPE)
                    for s in frame.skeletons)
    parts.append(_section(len(frame.skeletons), body, sized))
    if sized:
        body = b"".join(
            I32.pack(a.id) + U32.pack(len(a.rigid_bodies)) + _pack_records(a.rigid_bodies.records, RIGID_BODY_DTYPE)
            + U32.pack(len(a.markers)) + _pack_records(a.markers.records, MARKER_DTYPE)
            for a in frame.assets
        )
        parts.append(_section(len(frame.assets), body, sized))
    lm = frame.labeled_markers.records
    parts.append(_section(len(lm), _pack_records(lm, MARKER_DTYPE), sized))
    for group in (frame.force_plates, frame.devices):
        body = b"".join(
            I32.pack(a.id) + U32.pack(len(a.channels))
            + b"".join(U32.pack(len(ch)) + np.asarray(ch, "<f4").tobytes() for ch in a.channels)
            for a in group
        )
        parts.append(_section(len(group), body, sized))
    parts.append(SUFFIX3.pack(frame.timecode, frame.timecode_subframe, frame.timestamp_s, frame.stamp_mid_exposure,
                               frame.stamp_data_received, frame.stamp_transmit))
    if version >= (4, 0):
        parts.append(PRECISION.pack(frame.precision_s, frame.precision_fraction))
    parts.append(I16.pack(frame.params))
    if end_tag:
        parts.append(U32.pack(0))
    return encode(MessageId.FRAME_OF_DATA, b"".join(parts))


def _encode_rigid_body_description(d: RigidBodyDescription, version: Version) -> bytes:
    offsets = np.asarray(d.marker_offsets, "<f4").reshape(-1, 3)
    out = _cstr(d.name) + I32.pack(d.id) + I32.pack(d.parent_id) + VEC3.pack(*d.offset)
    if version >= (4, 2):
        out += QUAT.pack(*(d.offset_rotation or (0.0, 0.0, 0.0, 1.0)))
    out += U32.pack(len(offsets)) + offsets.tobytes() + np.asarray(d.marker_labels, "<i4").tobytes()
    if version >= (4, 0):
        names = d.marker_names or tuple("" for _ in range(len(offsets)))
        out += b"".join(_cstr(n) for n in names)
    return out


def encode_model_definitions(defs: ModelDefinitions, version: Version) -> bytes:
    """Model definitions of marker sets, rigid bodies and skeletons (the kinds a marker stream needs)."""
    version = check_version(version)
    parts = [U32.pack(len(defs.descriptions))]
    for d in defs.descriptions:
        if isinstance(d, MarkerSetDescription):
            kind, body = 0, _cstr(d.name) + U32.pack(len(d.marker_names)) + b"".join(_cstr(n) for n in d.marker_names)
        elif isinstance(d, RigidBodyDescription):
            kind, body = 1, _encode_rigid_body_description(d, version)
        elif isinstance(d, SkeletonDescription):
            kind = 2
            body = _cstr(d.name) + I32.pack(d.id) + U32.pack(len(d.bones))
            body += b"".join(_encode_rigid_body_description(b, version) for b in d.bones)
        else:
            raise ValueError(f"encode_model_definitions: cannot encode {type(d).__name__}")
        parts.append(U32.pack(kind) + (U32.pack(len(body)) if version >= (4, 1) else b"") + body)
    return encode(MessageId.MODELDEF, b"".join(parts))
