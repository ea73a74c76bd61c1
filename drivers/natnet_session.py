"""NatNet's protocol state without sockets or clock: `NatNetSession`, fed datagrams with their receive times,
learns the version and the model definitions, tracks frame numbers, and turns frames of data into one
`NatNetFrame` per performer. The driver around it (sockets, reader thread) is `drivers/natnet.py`.

Performers and marker names (decided from the model definitions, id 5):
- Each rigid body, skeleton or 4.1 asset that has a marker set description of the same name (Motive streams
  one per asset) becomes a performer named after it, its marker names taken from that marker set (else from
  a 4.0+ rigid body's own marker names, else ``NAME_1``, ``NAME_2``, ... for a rigid body's markers). Its
  positions come from the labeled markers whose model id is the asset's id, row = marker id - 1 (active
  markers, which carry their active id, by the rigid body's required active labels); a marker flagged
  occluded (params bit 0x01) or absent from the frame is NaN.
- A marker set that names no asset (Motive's "all" excepted: it repeats the others) becomes a performer fed
  by the marker set section of the frame, once that section carries it (no occlusion flags exist there).
- Until the definitions arrive, frames are held (at most `queue` of them, oldest dropped and counted as
  overflow), for at most `names_ms` after the first one; the driver requests the definitions at start and
  again whenever an unknown model id appears or the server flags its models as changed. If the wait runs out,
  the fallback names performers by model id: ``model7`` with markers ``model7_1`` ... ``model7_K``, K the
  largest marker id of that model in the first frame (labeled markers beyond K are counted as ``unnamed``).
  When the definitions come later, the named performers replace the fallback ones (new performer ids).
  A performer's `StreamInfo` is replaced when new definitions change its marker names.

Frames: `Frame.index` = the sender's frame number, `Frame.t_s` = the sender's timestamp (seconds since Motive
started), `Frame.recv_s` = `time.monotonic()` when the datagram was read. The frames are `NatNetFrame`s that
also carry the whole decoded `FrameOfData` (rigid bodies, the three high-resolution stamps, timecode) and the
server's clock frequency. Frame-number gaps are counted as ``dropped``; a repeated number is a ``duplicate``
(skipped); a number going back (Motive restarted or looped its take) is a ``rewind`` and restarts the count.
"""

from __future__ import annotations

import operator
import struct
from collections import deque
from dataclasses import dataclass

import numpy as np
from livelaban.drivers import natnet_decode as nd
from livelaban.drivers import natnet_layout as nl
from livelaban.drivers import natnet_messages as nm
from livelaban.drivers.base import bad_setting

from livelaban.capture.frame import UP_AXES, Frame, StreamInfo

ALL_SET = "all"
MAX_FALLBACK_MARKERS = 512  # fallback rows per model; a marker id beyond is counted as unnamed
MAX_FRAME_LAYOUTS = 16  # frame layouts remembered (by packet length) for the fast decoding path
_UNSEEN = object()
_NAN3 = np.full(3, np.nan, "<f4").tobytes()
_PAD = _NAN3 + b"\x01\x00"  # appended to a packet for the rows no marker fills: NaN positions, occluded
_ODD = bytes(b & nm.OCCLUDED for b in range(256))  # a params low byte -> its occluded bit
_INF, _MINUS_INF = np.float32(np.inf).tobytes(), np.float32(-np.inf).tobytes()


@dataclass(frozen=True, eq=False)
class NatNetFrame(Frame):
    """A `Frame` with what the sender said beside the markers: the decoded packet and its clock frequency."""

    data: nm.FrameOfData | None = None
    clock_hz: int = 0

    @property
    def software_latency_s(self) -> float:
        """Motive's time from camera data received to transmit (as the SDK's "software latency")."""
        d = self.data
        return (d.stamp_transmit - d.stamp_data_received) / self.clock_hz if d and self.clock_hz else float("nan")

    @property
    def system_latency_s(self) -> float:
        """Motive's time from mid-exposure to transmit (the SDK's "system latency")."""
        d = self.data
        return (d.stamp_transmit - d.stamp_mid_exposure) / self.clock_hz if d and self.clock_hz else float("nan")


@dataclass(frozen=True)
class _Layout:
    """How one performer's rows are filled: from labeled markers of `asset_id`, or from the marker set `name`."""

    name: str
    marker_names: tuple[str, ...]
    asset_id: int | None  # None: fed by the frame's marker set section


def _unique(names: list[str]) -> tuple[str, ...]:
    seen: dict[str, int] = {}
    out = []
    for n in names:
        k = seen.get(n, 0)
        seen[n] = k + 1
        out.append(n if k == 0 else f"{n}#{k + 1}")
    return tuple(out)


def layouts_from(defs: nm.ModelDefinitions) -> dict[str, _Layout]:
    """Performer layouts from model definitions (see the module docstring)."""
    sets = {d.name: d.marker_names for d in defs.marker_sets if d.name != ALL_SET}
    out: dict[str, _Layout] = {}
    assets: list[tuple[str, int, tuple[str, ...]]] = []
    for rb in defs.rigid_bodies:
        own = rb.marker_names or tuple(f"{rb.name}_{k}" for k in range(1, len(rb.marker_offsets) + 1))
        assets.append((rb.name, rb.id, own))
    for sk in defs.skeletons:
        assets.append((sk.name, sk.id, ()))
    for a in defs.assets:
        assets.append((a.name, a.id, tuple(m.name for m in a.markers)))
    for name, ident, own in assets:
        names = sets.get(name) or own
        if not names:
            continue  # an asset without markers (a skeleton without its marker set) has no rows
        out[name] = _Layout(name, _unique(list(names)), ident)
    for name, names in sets.items():
        if name not in out and names:
            out[name] = _Layout(name, _unique(list(names)), None)
    return out


class NatNetSession:
    """NatNet protocol state: datagrams in, `NatNetFrame`s out; no sockets, no threads, no clock of its own.

    Args:
        version: the NatNet version to decode with; None learns it from the server info (or, before that,
            from the frames themselves with `natnet_decode.detect_frame_version`).
        names_wait_s: how long frames wait for the model definitions before the fallback names them.
        max_held: how many frames may wait; beyond it the oldest is dropped (counted as overflow).
        up_axis, source: copied into every `StreamInfo`.

    Examples:
        >>> session = NatNetSession(names_wait_s=0.0)
        >>> session.feed(b"garbage", 0.0), session.counters["malformed"]
        ([], 1)
    """

    def __init__(
        self, *, version: nm.Version | None = None, names_wait_s: float = 1.0, max_held: int = 256,
        up_axis: str = "y", source: str = "natnet",
    ) -> None:
        if version is not None:
            version = nm.check_version(version)
        if not names_wait_s >= 0:
            raise bad_setting('natnet', f"names wait must be >= 0 s, got {names_wait_s!r}")
        if max_held < 1:
            raise bad_setting('natnet', f"max_held must be >= 1, got {max_held!r}")
        if up_axis not in UP_AXES:
            raise bad_setting('natnet', f"up axis must be one of {UP_AXES}, got {up_axis!r}")
        self.fixed_version = version
        self.names_wait_s, self.max_held, self.up_axis, self.source = names_wait_s, max_held, up_axis, source
        self.streams: dict[str, StreamInfo] = {}
        self.counters: dict[str, int] = {}
        self.reset()

    def reset(self) -> None:
        self.streams = {}
        self.counters.clear()
        self.counters.update({"packets": 0, "frames_of_data": 0, "malformed": 0, "dropped": 0, "duplicates": 0,
                              "rewinds": 0, "overflow": 0, "unnamed": 0, "other": 0})
        self.version: nm.Version | None = self.fixed_version
        self.server_info: nm.ServerInfo | None = None
        self.definitions: nm.ModelDefinitions | None = None
        self.rate_hz = 0.0
        self.need_definitions = True  # the driver sends a request and clears this
        self.last_error: str | None = None
        self._layouts: dict[str, _Layout] = {}
        self._known_models: set[int] = set()
        self._rebuild()
        self._fallback = False
        self._held: deque[tuple[nm.FrameOfData, float]] = deque()
        self._held_since: float | None = None
        self._last_number: int | None = None
        self._pending_requests: deque[str] = deque(maxlen=16)
        self._detected = False  # the version was guessed from a frame; a server info overrides it
        self._frame_layouts: dict[int, nl.FrameLayout | None] = {}  # by packet length; None: not learnable
        self._decoded_by: nl.FrameLayout | None = None  # the layout that decoded the last frame, if one did

    # ------------------------------------------------------------------------------------------- input

    def sent_request(self, command: str) -> None:
        """The driver sent a NAT_REQUEST `command`; its response (untagged in NatNet) comes back in order."""
        self._pending_requests.append(command)

    def feed(self, packet: bytes, recv_s: float) -> list[NatNetFrame]:
        """Handle one datagram received at `recv_s`; a bad one is counted as malformed and yields nothing."""
        self.counters["packets"] += 1
        try:
            return self._feed(packet, recv_s)
        except nm.UnsupportedVersion as exc:
            self.counters["malformed"] += 1
            self.last_error = str(exc)
            return []
        except nm.MalformedPacket as exc:
            self.counters["malformed"] += 1
            self.last_error = str(exc)
            return []

    def expire(self, now_s: float) -> list[NatNetFrame]:
        """Release the held frames under fallback names once the wait for the definitions has run out."""
        if not self._held or self._held_since is None or now_s - self._held_since < self.names_wait_s:
            return []
        self._fallback = True
        return self._release()

    def _feed(self, packet: bytes, recv_s: float) -> list[NatNetFrame]:
        layout = self._frame_layouts.get(len(packet))
        if layout is not None and layout.version == self.version:  # the fast path: a frame laid out as before
            frame = layout.decode(packet)
            if frame is not None:
                self._decoded_by = layout
                return self._on_frame(frame, recv_s, packet)
        message_id, payload = nd.split_header(packet)
        if message_id == nm.MessageId.FRAME_OF_DATA:
            if self.version is None:
                self.version, self._detected = nd.detect_frame_version(packet), True
            return self._on_frame(self._decode_frame(packet), recv_s, packet)
        if message_id == nm.MessageId.SERVER_INFO:
            info = nd.decode(packet)
            self.server_info = info
            if self.fixed_version is None:
                self.version, self._detected = nm.check_version(info.natnet_version), False
            return []
        if message_id == nm.MessageId.MODELDEF:
            self._on_definitions(self._decode_definitions(packet))
            return self._release() if self._held else []
        if message_id in (nm.MessageId.RESPONSE, nm.MessageId.UNRECOGNIZED_REQUEST):
            command = self._pending_requests.popleft() if self._pending_requests else None
            if command == "FrameRate" and message_id == nm.MessageId.RESPONSE and len(payload) == 4:
                (rate,) = struct.unpack("<f", payload)
                if np.isfinite(rate) and rate > 0 and float(rate) != self.rate_hz:
                    self.rate_hz = float(rate)
                    for lay in self._layouts.values():
                        self._stream(lay)
            return []
        nd.decode(packet)  # anything else must at least be a well-formed message
        self.counters["other"] += 1
        return []

    def _decode_frame(self, packet: bytes) -> nm.FrameOfData:
        """`nd.decode_frame`; the frame's layout is learned for the next frames of its length (`_feed`)."""
        n = len(packet)
        layout = self._frame_layouts.get(n, _UNSEEN)
        self._decoded_by = None
        frame = nd.decode_frame(packet, self.version)  # raises for a malformed packet: nothing is learned
        if layout is _UNSEEN or layout is not None:  # new length, or a changed layout: learn it
            if len(self._frame_layouts) >= MAX_FRAME_LAYOUTS:
                self._frame_layouts.clear()
            self._frame_layouts[n] = nl.FrameLayout.learn(packet, self.version)
        return frame

    def _decode_definitions(self, packet: bytes) -> nm.ModelDefinitions:
        if self.version is not None and not self._detected:
            return nd.decode(packet, self.version)
        return nd.decode_model_definitions(packet)  # the version is not known: the layout that fits exactly

    def _on_definitions(self, defs: nm.ModelDefinitions) -> None:
        self.definitions = defs
        self.need_definitions = False
        self._layouts = layouts_from(defs)
        self._known_models = {lay.asset_id for lay in self._layouts.values() if lay.asset_id is not None}
        self._known_models |= {rb.id for rb in defs.rigid_bodies} | {s.id for s in defs.skeletons}
        self._known_models |= {a.id for a in defs.assets}
        self._fallback = False
        self._rebuild()
        for lay in self._layouts.values():
            self._stream(lay)

    def _rebuild(self) -> None:
        """Lookup tables from labeled marker model id to rows of one buffer holding every labeled performer."""
        self._base = np.full(1 << 16, -1, np.int64)  # first row of the model's performer, -1: none
        self._limit = np.zeros(1 << 16, np.int64)  # its number of rows
        self._known = np.zeros(1 << 16, bool)
        self._known[0] = True  # model 0: unlabeled markers, never a performer
        self._known[[m for m in self._known_models if 0 <= m < 1 << 16]] = True
        self._spans: list[tuple[_Layout, int, int]] = []  # (layout, first row, n rows) of the buffer
        self._active: dict[int, int] = {}  # active marker id -> buffer row (rigid bodies' required labels)
        bodies = {rb.id: rb for rb in self.definitions.rigid_bodies} if self.definitions else {}
        rows = 0
        for lay in self._layouts.values():
            n = len(lay.marker_names)
            if lay.asset_id is not None:
                if 0 <= lay.asset_id < 1 << 16:
                    self._base[lay.asset_id], self._limit[lay.asset_id] = rows, n
                rb = bodies.get(lay.asset_id)
                if rb is not None:
                    for j, label in enumerate(rb.marker_labels[:n]):
                        if label > 0:
                            self._active[label] = rows + j
                self._spans.append((lay, rows, n))
                rows += n
        self._n_rows = rows
        self._plan_key: bytes | None = None  # the ids of the last frame's labeled markers, placed by `_plan`
        self._plan: tuple = ()
        self._gather: tuple | None = None  # the same placement as byte offsets in packets of one layout

    def _stream(self, lay: _Layout) -> None:
        info = self.streams.get(lay.name)
        if info is None or info.marker_names != lay.marker_names or info.rate_hz != self.rate_hz:
            # copy on write: a reader on another thread always sees a whole dict, never one being changed
            self.streams = {**self.streams, lay.name: StreamInfo(lay.name, lay.marker_names, self.rate_hz,
                                                                  self.up_axis, self.source)}

    def _on_frame(self, frame: nm.FrameOfData, recv_s: float, packet: bytes | None = None) -> list[NatNetFrame]:
        number = frame.frame_number
        last = self._last_number
        if last is not None:
            if number == last:
                self.counters["duplicates"] += 1
                return []
            if number > last + 1:
                self.counters["dropped"] += number - last - 1
            elif number < last:
                self.counters["rewinds"] += 1
                self.need_definitions = True  # a restarted Motive may have other assets
        self._last_number = number
        self.counters["frames_of_data"] += 1
        if frame.models_changed:
            self.need_definitions = True
        if self.definitions is None and not self._fallback:
            if self._held_since is None:
                self._held_since = recv_s
            if len(self._held) >= self.max_held:
                self._held.popleft()
                self.counters["overflow"] += 1
            self._held.append((frame, recv_s))
            return self.expire(recv_s)
        return self._convert(frame, recv_s, packet)

    def _release(self) -> list[NatNetFrame]:
        out: list[NatNetFrame] = []
        while self._held:
            frame, recv_s = self._held.popleft()
            try:
                out.extend(self._convert(frame, recv_s))
            except nm.MalformedPacket as exc:  # one bad held frame is counted; the others still come out
                self.counters["malformed"] += 1
                self.last_error = str(exc)
        self._held_since = None
        return out

    # ------------------------------------------------------------------------------------- conversion

    def _fallback_layouts(self, lm: nm.Markers) -> None:
        models = lm.model_ids
        for model in np.unique(models[models != 0]).tolist():
            name = f"model{model}"
            if name in self._layouts:
                continue
            k = min(int(lm.marker_ids[models == model].max()), MAX_FALLBACK_MARKERS)
            if k < 1:
                continue
            lay = _Layout(name, tuple(f"{name}_{i}" for i in range(1, k + 1)), int(model))
            self._layouts[name] = lay
            self._known_models.add(int(model))
            self._stream(lay)
            self._rebuild()

    def _place(self, lm: nm.Markers, key: bytes) -> tuple:
        """Where the labeled markers with these ids go (kept for the next frames with the same ids): records
        `src` to buffer `rows`, active markers' records `idx` to rows `act` (or None), the unnamed count, and
        whether a model unknown to the definitions is among them."""
        ids = lm.ids.astype(np.int64)
        models, marker = ids >> 16, ids & 0xFFFF
        base = self._base[models]
        ok = (base >= 0) & (marker >= 1) & (marker <= self._limit[models])
        src = np.flatnonzero(ok)
        rows = base[ok] + marker[ok] - 1
        idx = act = None
        unnamed, unknown = 0, False
        if len(rows) != len(ids):
            if self._active:  # active markers carry their active id, listed in the rigid body's labels
                miss = np.flatnonzero(~ok)
                active = self._active
                hits = [(i, active[k]) for i, k in zip(miss.tolist(), ids[miss].tolist()) if k in active]
                if hits:
                    idx, act = (np.array(v) for v in zip(*hits))
            unnamed = int(((base >= 0) & ~ok).sum())
            unknown = self.definitions is not None and not self._known[models].all()
        self._plan_key, self._plan = key, (src, rows, idx, act, unnamed, unknown)
        return self._plan

    def _gather_plan(self, labeled: tuple[int, int, int], packet: bytes) -> tuple | None:
        """The current placement `_plan` as byte offsets in packets whose labeled markers sit at `labeled`
        (count, offset, stride): each buffer row's 12 position bytes and its params byte, or those of a pad of
        NaN positions flagged occluded appended to the packet. None when rows are placed twice (the general
        path keeps its order of assignment)."""
        src, rows, idx, act, unnamed, unknown = self._plan
        placed = np.concatenate([rows, act]) if idx is not None else rows
        if len(set(placed.tolist())) != len(placed) or not self._n_rows:
            return None
        record = np.full(self._n_rows, -1, np.int64)
        record[rows] = src
        if idx is not None:
            record[act] = idx
        n, at, stride = labeled
        # the pad is addressed from the end: frames of other lengths (an end tag or a 4.0 precision stamp more
        # or less) with their labeled markers at the same place share this plan
        pad = -len(_PAD)
        start = np.where(record >= 0, at + record * stride, 0)
        pos_at = nm.MARKER_DTYPE.fields["pos"][1]
        params_at = nm.MARKER_DTYPE.fields["params"][1]  # little-endian: the occluded bit is in its low byte
        pos = np.where(record >= 0, start + pos_at, pad).tolist()
        params = np.where(record >= 0, start + params_at, pad + 12).tolist()
        get_rows = operator.itemgetter(*(slice(a, a + 12) for a in pos), slice(0, 0))  # never a lone item
        get_flags = operator.itemgetter(*params, -1)  # the pad's last byte, 0: never occluded
        id_bytes = [at + j * stride + k for j in range(n) for k in range(4)]
        get_ids = operator.itemgetter(*id_bytes)
        expected = get_ids(packet)
        if bytes(expected) != self._plan_key:  # the plan is not this packet's (cannot happen: kept safe)
            return None
        return (labeled, get_ids, expected, get_rows, get_flags, unnamed, unknown, len(placed) > 0)

    def _convert(self, frame: nm.FrameOfData, recv_s: float, packet: bytes | None = None) -> list[NatNetFrame]:
        lm = frame.labeled_markers
        if self._fallback:
            self._fallback_layouts(lm)
        layout = self._decoded_by if packet is not None else None
        g = self._gather
        if layout is not None and g is not None and g[0] == layout.labeled_markers and g[1](packet) == g[2]:
            # the same labeled markers at the same places as before: one gather of their bytes
            # (bytes operations only: cold, at 360 Hz, each numpy call costs tens of microseconds)
            padded = packet + _PAD
            rows = bytearray(b"".join(g[3](padded)))
            flags = bytes(g[4](padded)).translate(_ODD)  # 1 where the occluded bit is set
            i = flags.find(1)
            while i >= 0:
                rows[12 * i : 12 * i + 12] = _NAN3
                i = flags.find(1, i + 1)
            buf = np.frombuffer(rows, nm.VEC3_DTYPE)
            if g[5]:
                self.counters["unnamed"] += g[5]
            if g[6]:
                self.need_definitions = True
            if g[7] and (_INF in rows or _MINUS_INF in rows) and np.isinf(buf).any():
                raise nm.MalformedPacket(f"frame {frame.frame_number}: infinite labeled marker position")
            return self._frames(frame, recv_s, buf)
        # every labeled performer's rows in one buffer: row = base[model] + marker id - 1
        buf = np.full((self._n_rows, 3), np.nan, dtype=np.float32)
        if len(lm):
            key = lm.ids.tobytes()
            if key == self._plan_key:
                plan = self._plan
                if layout is not None and self._gather is None:  # twice the same ids: worth a gather plan
                    self._gather = self._gather_plan(layout.labeled_markers, packet)
            else:
                plan = self._place(lm, key)
                self._gather = None
            src, rows, idx, act, unnamed, unknown = plan
            positions, occluded = lm.positions, lm.occluded
            buf[rows] = positions[src]
            buf[rows[occluded[src]]] = np.nan  # occluded: NaN, whatever position was sent
            if idx is not None:
                buf[act] = positions[idx]
                buf[act[occluded[idx]]] = np.nan
            if unnamed:
                self.counters["unnamed"] += unnamed
            if unknown:
                self.need_definitions = True  # a model the definitions do not name yet
            if (len(rows) or idx is not None) and np.isinf(buf).any():
                raise nm.MalformedPacket(f"frame {frame.frame_number}: infinite labeled marker position")
        return self._frames(frame, recv_s, buf)

    def _frames(self, frame: nm.FrameOfData, recv_s: float, buf: np.ndarray) -> list[NatNetFrame]:
        """One `NatNetFrame` per performer: the labeled ones' rows of `buf`, then the marker set ones."""
        clock = self.server_info.clock_hz if self.server_info and self.server_info.clock_hz else 0
        number, t_s = frame.frame_number, float(frame.timestamp_s)
        out = []
        for lay, first, n in self._spans:  # their streams are current (definitions, fallback, frame rate)
            out.append(NatNetFrame(number, t_s, recv_s, buf[first : first + n], lay.name, frame, clock))
        if frame.marker_sets:
            for ms in frame.marker_sets:
                lay = self._layouts.get(ms.name)
                if lay is None or lay.asset_id is not None:
                    continue
                n = len(lay.marker_names)
                pos = np.full((n, 3), np.nan, dtype=np.float32)
                k = min(n, len(ms.positions))
                pos[:k] = ms.positions[:k]
                if np.isinf(pos).any():
                    raise nm.MalformedPacket(f"frame {number}: infinite position in marker set {ms.name!r}")
                out.append(NatNetFrame(number, t_s, recv_s, pos, lay.name, frame, clock))
        return out
