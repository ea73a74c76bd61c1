"""VMC protocol input: OSC datagrams → Unity humanoid bone poses → world joint positions. No sockets, no clock.

The VMC protocol (sh-akira/VirtualMotionCaptureProtocol, docs/english.markdown) streams an avatar over OSC::

    /VMC/Ext/Root/Pos  name:s px py pz qx qy qz qw [sx sy sz ox oy oz]   the model root, in world space
    /VMC/Ext/Bone/Pos  name:s px py pz qx qy qz qw                       one HumanBodyBones bone, LOCAL
    /VMC/Ext/OK        loaded:i [calibration state:i mode:i tracking:i]   status, sent once per frame
    /VMC/Ext/T         time:f                                             the sender's relative time, seconds

Positions and rotations of ``Bone/Pos`` are the bone transform's ``localPosition`` and ``localRotation`` (the
reference sender, Virtual Motion Capture's ExternalSender, sends ``Transform.localPosition/localRotation``; EVMC4U
applies them as such): relative to the parent transform. ``Root/Pos`` is the root transform's world pose
(the spec: "model root absolute position"). World joint positions therefore come by forward kinematics down the
Unity humanoid hierarchy (`PARENTS`, as ``HumanTrait.GetParentBone`` gives it)::

    R_world(b) = R_world(parent) * q_local(b)
    p_world(b) = p_world(parent) + R_world(parent) (p_local(b))

with the root as the parent of Hips. Assumptions the protocol cannot tell us: the transforms between root
and Hips and between a bone and its humanoid parent carry no offset of their own (true of VRM models, where
the humanoid bones are each other's direct children), and bone scales are 1 (VMC sends no bone scale; the
v2.1 MR scale/offset of ``Root/Pos`` is ignored). Optional humanoid bones (Chest, UpperChest, Neck, the
shoulders, toes, eyes, jaw, fingers) that the avatar lacks are never sent; a bone's parent is then its
nearest ancestor that the sender has sent at least once. A known bone missing from one frame (a lost
datagram) makes itself and its descendants NaN in that frame, rather than hanging them on the wrong parent.

Coordinates. Unity is left-handed, Y up, X right, Z forward (an avatar faces +Z, its right hand on +X). The
quaternion algebra above is the same in either handedness, so the kinematics run on Unity's numbers as they
arrive; the world positions are then made right-handed by negating Z: ``(x, y, z)_livelaban = (x, y, -z)_Unity``
(Y up, X right, Z backward: the avatar faces -Z). Units are Unity's metres.

Frames. Senders delimit a frame differently: Virtual Motion Capture sends bones in bundles of 13, then one
bundle with the root, the remaining bones, and ``/VMC/Ext/OK`` followed by ``/VMC/Ext/T`` last; other senders
(VMC4U-style Unity scripts) send one bundle ``T, Root, Bone..., OK``. `VmcAssembler` closes a frame at the end
of a datagram that carried ``/VMC/Ext/OK`` or ``/VMC/Ext/T``, when bones have arrived since the last frame;
the frame's time is a ``/VMC/Ext/T`` from that datagram, else the last one received since the previous
frame, else (a sender that sends T only every few frames) the last T plus the receive time elapsed since it,
else (no T ever) the receive time. A sender that sends no delimiter at all is still framed: a bone arriving again
before a delimiter closes the frame before it. (An unbundled sender that sends ``T`` in its own datagram
after ``OK`` has each ``T`` attributed to the following frame.) The root pose is state: a frame without
``Root/Pos`` uses the last one (identity at the origin before the first).

Malformed input. A datagram that is not OSC, is truncated, nests bundles deeper than `MAX_DEPTH`, or has an
element size that is negative, unaligned or past its end is skipped whole (`MalformedPacket`; framing and
message decoding are `drivers/osc_codec.py`'s, which accepts and refuses what python-osc's `OscMessage` does).
A well-formed message with too few or wrongly typed arguments or
non-finite numbers is skipped and counted (``bad_messages``), as the spec asks; unknown addresses are
ignored and counted (``ignored``); extra arguments are ignored.
"""

from __future__ import annotations

import math

import numpy as np
from livelaban.drivers.base import bad_setting
from livelaban.drivers.osc_codec import (
    OscAssembler,
    OscMessage,
    PacketLayout,
    numbers,
)
from livelaban.drivers.vmc_skeleton import (
    BONE_INDEX,
    HUMAN_BONES,
    N_BONES,
    Quat,
    Vec,
    forward_kinematics_rows,
    unit_quaternion,
    unity_to_right_handed,
)

from livelaban.capture.frame import Frame, StreamInfo

POSE_TAGS = "sfffffff"  # Bone/Pos and Root/Pos as senders write them: name, position, rotation


class _Plan:
    """What one `PacketLayout` means to `VmcAssembler`: float indices of each bone's pose, the root's, the T's."""

    __slots__ = ("delimited", "ignored", "p_idx", "q_idx", "root", "rows", "t")

    def __init__(self, layout: PacketLayout) -> None:
        rows, poses = [], []
        self.root = self.t = None
        self.delimited, self.ignored = False, 0
        for address, tags, strings, first, _count in layout.messages:
            if address == "/VMC/Ext/Bone/Pos":
                if not tags.startswith(POSE_TAGS) or strings[0] not in BONE_INDEX or BONE_INDEX[strings[0]] in rows:
                    raise ValueError("not a bone the fast path takes")  # bad, unknown or repeated: general path
                rows.append(BONE_INDEX[strings[0]])
                poses.append(first)
            elif address == "/VMC/Ext/Root/Pos":
                if not tags.startswith(POSE_TAGS):
                    raise ValueError("bad root")
                self.root = first
            elif address == "/VMC/Ext/T":
                if not tags.startswith("f"):
                    raise ValueError("bad time")
                self.t, self.delimited = first, True
            elif address == "/VMC/Ext/OK":
                self.delimited = True
            else:
                self.ignored += 1
        self.rows = np.array(rows, dtype=np.intp)
        self.p_idx = np.array(poses, dtype=np.intp).reshape(-1, 1) + np.arange(3)
        self.q_idx = np.array(poses, dtype=np.intp).reshape(-1, 1) + np.arange(3, 7)


class VmcAssembler(OscAssembler):
    """VMC datagrams in, `Frame`s of world joint positions out (see the module docstring for the policies).

    A datagram with the layout of one seen before (same size, same addresses, names and tags: a sender sends its
    avatar alike every frame) is read by its `PacketLayout`, its floats in one gather, and gives what the general
    path gives; any other datagram, or one with a non-finite number, a zero quaternion or a bone already waiting,
    takes the general path (`fast=False`: always).

    Args:
        performer: the performer id of the one stream (VMC carries a single avatar).
        source: copied into the `StreamInfo`.
        fast: read repeated layouts by `PacketLayout` (the default); False decodes every message.

    Examples:
        >>> from pythonosc.osc_message_builder import OscMessageBuilder
        >>> def msg(address, *args):
        ...     b = OscMessageBuilder(address)
        ...     for a in args:
        ...         b.add_arg(a)
        ...     return b.build().dgram
        >>> vmc = VmcAssembler()
        >>> vmc.process(msg("/VMC/Ext/Bone/Pos", "Hips", 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0), 0.5)
        []
        >>> vmc.process(msg("/VMC/Ext/Bone/Pos", "Spine", 0.0, 0.1, 0.25, 0.0, 0.0, 0.0, 1.0), 0.5)
        []
        >>> (frame,) = vmc.process(msg("/VMC/Ext/T", 12.5), 0.5)
        >>> frame.t_s, frame.positions[BONE_INDEX["Spine"]].tolist()
        (12.5, [0.0, 1.100000023841858, -0.25])
    """

    max_layouts = 16  # datagram layouts remembered (a sender uses a few; garbage must not grow memory)
    layouts_per_size = 4  # of them, of one datagram size (two bundles of different bones may be the same size)
    max_misses = 16  # datagrams in a row that no layout read, before learning pauses
    learn_pause = 64  # datagrams the general path takes without learning, after those misses

    def __init__(self, *, performer: str = "0", source: str = "vmc", fast: bool = True) -> None:
        if not isinstance(performer, str) or not performer:
            raise bad_setting('vmc', f"performer must be a non-empty string, got {performer!r}")
        self.performer, self.source, self.fast = performer, source, bool(fast)
        self.info = StreamInfo(performer, HUMAN_BONES, 0.0, "y", source)
        self.streams: dict[str, StreamInfo] = {}
        self.counters: dict[str, int] = {}
        self.reset()

    def reset(self) -> None:
        self.streams.clear()
        self.counters.clear()
        self.counters.update({"packets": 0, "malformed": 0, "bad_messages": 0, "ignored": 0, "unknown_bones": 0,
                              "frames": 0, "incomplete": 0, "rewinds": 0})
        self.last_error: str | None = None
        self.known: set[str] = set()
        self._known = np.zeros(N_BONES, dtype=bool)
        self._root_p: Vec = (0.0, 0.0, 0.0)
        self._root_q: Quat = (0.0, 0.0, 0.0, 1.0)
        self._p = np.zeros((N_BONES, 3))  # the pending bones' local poses, rows flagged in `_has`
        self._q = np.zeros((N_BONES, 4))
        self._has = np.zeros(N_BONES, dtype=bool)
        self._pending_t: float | None = None
        self._last_t: float | None = None
        self._anchor: tuple[float, float] | None = None  # the last T and when it was received
        self._index = 0
        self._layouts: dict[int, list[tuple[PacketLayout, _Plan | None]]] = {}  # size → (layout, its plan)s
        self._learn_wait = self._misses = 0
        self.layout_hits = 0  # datagrams read by a layout (not a counter of the stream: a measure of the fast path)

    def drop_partial(self) -> None:
        """Forget bones received since the last frame (after a silence they belong to no frame)."""
        self._has[:] = False
        self._pending_t = None

    def process(self, dgram: bytes, recv_s: float) -> list[Frame]:
        """Handle one datagram received at `recv_s`; a malformed one is counted and yields nothing."""
        if not self.fast:
            return self._general(dgram, recv_s)
        same_size = self._layouts.get(len(dgram), ())
        for layout, plan in same_size:
            floats = layout.floats(dgram)
            if floats is not None:
                if plan is not None:
                    out = self._fast(plan, floats, recv_s)
                    if out is not None:
                        self.layout_hits += 1
                        self._misses = 0
                        return out
                return self._general(dgram, recv_s)
        self._misses += 1
        if self._misses > self.max_misses:  # the layouts learned do not repeat: learn later, not every time
            self._learn_wait, self._misses = self.learn_pause, 0
        malformed = self.counters["malformed"]
        out = self._general(dgram, recv_s)
        if self.counters["malformed"] == malformed:
            self._learn(dgram)
        return out

    def _learn(self, dgram: bytes) -> None:
        if self._learn_wait > 0:
            self._learn_wait -= 1
            return
        layout = PacketLayout.learn(dgram)
        if layout is None:
            return
        try:
            plan: _Plan | None = _Plan(layout)
        except ValueError:
            plan = None  # valid OSC the fast path does not take: the general path, without learning it again
        if sum(map(len, self._layouts.values())) >= self.max_layouts:
            self._layouts.clear()
        same_size = self._layouts.setdefault(len(dgram), [])
        if len(same_size) >= self.layouts_per_size:
            del same_size[0]
        same_size.append((layout, plan))

    def _fast(self, plan: _Plan, floats: np.ndarray, recv_s: float) -> list[Frame] | None:
        """`_general` for a datagram of a known layout, or None (nothing changed) when the general path must judge."""
        if not np.isfinite(floats).all():
            return None
        v = floats.astype(np.float64)
        rows = plan.rows
        if rows.size:
            if self._has[rows].any():  # a bone again before a delimiter: the general path closes the frame
                return None
            q = v[plan.q_idx]
            n = np.sqrt(q[:, 0] * q[:, 0] + q[:, 1] * q[:, 1] + q[:, 2] * q[:, 2] + q[:, 3] * q[:, 3])
            if not (n > 1e-6).all():
                return None
        root = None
        if plan.root is not None:
            x, y, z, qx, qy, qz, qw = v[plan.root:plan.root + 7].tolist()
            rn = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
            if not rn > 1e-6:
                return None
            root = (x, y, z), (qx / rn, qy / rn, qz / rn, qw / rn)
        if rows.size:
            self._p[rows] = v[plan.p_idx]
            self._q[rows] = q / n[:, None]
            self._has[rows] = True
        if root is not None:
            self._root_p, self._root_q = root
        self.counters["packets"] += 1
        self.counters["ignored"] += plan.ignored
        t_here = None
        if plan.t is not None:
            t_here = self._pending_t = float(v[plan.t])
            self._anchor = (t_here, recv_s)
        if plan.delimited and self._has.any():
            return self._close(recv_s, t_here)
        return []

    def _general(self, dgram: bytes, recv_s: float) -> list[Frame]:
        """Every message decoded and checked on its own (the reference the layouts must equal)."""
        out: list[Frame] = []
        delimited = False
        t_here: float | None = None
        for m in self._messages(dgram):
            address, params = m.address, m.params
            if address == "/VMC/Ext/Bone/Pos":
                pose = self._pose(m)
                if pose is None:
                    continue
                name, p, q = pose
                row = BONE_INDEX.get(name)
                if row is None:
                    self.counters["unknown_bones"] += 1
                    continue
                if self._has[row]:  # no delimiter between two poses of one bone: a new frame began
                    out.extend(self._close(recv_s, None))
                self._p[row] = p
                self._q[row] = q
                self._has[row] = True
            elif address == "/VMC/Ext/Root/Pos":
                pose = self._pose(m)
                if pose is not None:
                    self._root_p, self._root_q = pose[1], pose[2]
            elif address == "/VMC/Ext/T":
                t = numbers(params, 0, 1)
                if t is None:
                    self.counters["bad_messages"] += 1
                    continue
                t_here = self._pending_t = t[0]
                self._anchor = (t[0], recv_s)
                delimited = True
            elif address == "/VMC/Ext/OK":
                delimited = True
            else:
                self.counters["ignored"] += 1
        if delimited and self._has.any():
            out.extend(self._close(recv_s, t_here))
        return out

    def _pose(self, m: OscMessage) -> tuple[str, Vec, Quat] | None:
        params = m.params
        if m.tags.startswith(POSE_TAGS):  # name and 7 float32 (the usual): all finite iff their sum is
            name, x, y, z, qx, qy, qz, qw = params[:8]
            if math.isfinite(x + y + z + qx + qy + qz + qw):
                n = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
                if n > 1e-6:  # as `unit_quaternion`
                    return name, (x, y, z), (qx / n, qy / n, qz / n, qw / n)
        vals = numbers(params, 1, 7)
        q = unit_quaternion(vals[3:]) if vals is not None else None
        if not params or not isinstance(params[0], str) or q is None:
            self.counters["bad_messages"] += 1
            self.last_error = f"vmc: bad pose arguments {params[:8]!r}"
            return None
        return params[0], (vals[0], vals[1], vals[2]), q

    def _close(self, recv_s: float, t_here: float | None) -> list[Frame]:
        present = self._has.copy()
        self._has[:] = False
        t = t_here if t_here is not None else self._pending_t
        self._pending_t = None
        if t is None and self._anchor is not None:  # keep one clock: the sender's, run on by the receive time
            t = self._anchor[0] + (recv_s - self._anchor[1])
        if t is not None and self._last_t is not None and t < self._last_t:
            self.counters["rewinds"] += 1  # the sender's clock went back: it restarted
        if t is not None:
            self._last_t = t
        if (self._known & ~present).any():
            self.counters["incomplete"] += 1
        if (present & ~self._known).any():
            self._known |= present
            self.known = {HUMAN_BONES[i] for i in np.flatnonzero(self._known)}
        world = forward_kinematics_rows(self._root_p, self._root_q, self._p, self._q, present, self._known)
        positions = unity_to_right_handed(world)
        if self.performer not in self.streams:
            self.streams[self.performer] = self.info
        frame = Frame(self._index, float(recv_s if t is None else t), float(recv_s), positions, self.performer)
        self._index += 1
        self.counters["frames"] += 1
        return [frame]
