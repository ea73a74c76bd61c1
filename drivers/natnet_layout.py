"""NatNet's fast path for the live reader: frames of data laid out as one learned frame, read at its offsets.

Motive sends the same layout frame after frame (the same counts, the same marker set names), so the driver
learns it once (`FrameLayout.learn`) and then reads each frame at the learned offsets in one compare and a few
`numpy.frombuffer` calls; a frame whose fixed bytes differ returns None and goes through `natnet_decode`.
"""

from __future__ import annotations

import operator

import numpy as np
from livelaban.drivers.natnet_decode import (
    Cursor,
    read_records,
    record_stride,
    split_header,
)
from livelaban.drivers.natnet_messages import (
    I16,
    MARKER_DTYPE,
    PRECISION,
    RIGID_BODY_DTYPE,
    SUFFIX3,
    TAIL,
    TAIL_PRECISION,
    U32,
    VEC3_DTYPE,
    FrameOfData,
    MalformedPacket,
    Markers,
    MarkerSet,
    MessageId,
    RigidBodies,
    Version,
    check_version,
)


class FrameLayout:
    """Where everything sits in frames of data laid out as one learned frame: a fast path for the live reader.

    `FrameLayout.learn(packet, version)` walks a frame of data and keeps the offsets of its sections and the
    bytes that fix them (header, every count and 4.1 byte size, the marker set names). `decode(packet)` reads a
    packet of the same length whose fixing bytes are equal, at those offsets, into the very `FrameOfData` that
    `decode_frame` gives (every check of the general decoder depends only on those bytes and the length); any
    other packet gives None, and the general decoder decides. Frames with skeletons, assets, force plates or
    devices are not learned (None).

    Examples:
        >>> from livelaban.drivers.natnet_encode import encode_frame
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
        c = Cursor(raw, 4, len(raw), "frame of data")
        sized = version >= (4, 1)
        fixed = [(0, 4)]

        def section(what: str) -> tuple[int, int | None]:
            start = c.pos
            n, stop = c.section(what, sized)
            fixed.append((start, c.pos))
            return n, stop

        def table(what: str, item: int) -> tuple[int, int, int]:
            n, stop = section(what)
            stride = record_stride(n, c.pos, stop, item, what, c) or item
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
        suffix = c.take(SUFFIX3.size, "frame suffix")
        precision = None
        if version >= (4, 1) or (version >= (4, 0) and c.end - c.pos >= 10):
            precision = c.take(PRECISION.size, "precision timestamp")
        c.take(I16.size, "frame params")
        self = cls.__new__(cls)
        self.version, self.n_bytes = version, len(raw)
        offsets = [i for a, b in fixed for i in range(a, b)]
        self._fixed = operator.itemgetter(*offsets)
        self._expected = self._fixed(raw)
        self._sets, self._legacy, self._rigid, self._labeled = tuple(sets), legacy, rigid, labeled
        self._tail_at = suffix  # suffix, precision stamp (if read) and params follow each other
        self._tail = TAIL_PRECISION if precision is not None else TAIL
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
            legacy = read_records(packet, VEC3_DTYPE, *self._legacy)
        if rigid is None:
            rigid = RigidBodies(read_records(packet, RIGID_BODY_DTYPE, *self._rigid))
        labeled = Markers(read_records(packet, MARKER_DTYPE, *self._labeled))
        tail = self._tail.unpack_from(packet, self._tail_at)
        if len(tail) == 7:
            tail = tail[:6] + (0, 0) + tail[6:]
        return FrameOfData(U32.unpack_from(packet, 4)[0], marker_sets, legacy, rigid, (), (), labeled, (), (), *tail)
