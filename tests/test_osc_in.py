"""osc:// input: VMC bones by forward kinematics and the plain /livelaban/marker form, over real loopback UDP."""

from __future__ import annotations

import math
import shutil
import socket
import subprocess
import time

import numpy as np
import pytest
from drivertools import read_frames, second_host_socket, wait_until
from livelaban.drivers.base import open_driver
from livelaban.drivers.osc_codec import PacketLayout, split_packet
from livelaban.drivers.osc_in import MarkerAssembler, OscInDriver
from livelaban.drivers.vmc import VmcAssembler
from livelaban.drivers.vmc_skeleton import (
    BONE_INDEX,
    HUMAN_BONES,
    PARENTS,
    TOPOLOGICAL,
    forward_kinematics,
    forward_kinematics_rows,
    quat_mul,
    quat_rotate,
    unit_quaternion,
)
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message_builder import OscMessageBuilder
from pythonosc.udp_client import SimpleUDPClient
from scipy.spatial.transform import Rotation

from livelaban.capture.markers import MarkerMap
from livelaban.errors import ConfigError, DriverError, EndOfStream

S = math.sqrt(0.5)
IDENTITY = (0.0, 0.0, 0.0, 1.0)
RAISE_Z90 = (0.0, 0.0, S, S)  # Unity: +90 deg about Z (forward) turns +X (the right arm) to +Y (up)

# A small humanoid in Unity's coordinates (metres, left-handed, Y up, facing +Z, right = +X): LOCAL offsets.
SKELETON = {
    "Hips": (0.0, 1.0, 0.0), "Spine": (0.0, 0.1, 0.0), "Chest": (0.0, 0.15, 0.0), "UpperChest": (0.0, 0.15, 0.0),
    "Neck": (0.0, 0.1, 0.0), "Head": (0.0, 0.1, 0.0),
    "RightShoulder": (0.05, 0.08, 0.0), "RightUpperArm": (0.1, 0.0, 0.0), "RightLowerArm": (0.25, 0.0, 0.0),
    "RightHand": (0.25, 0.0, 0.0), "RightIndexProximal": (0.08, 0.0, 0.0),
    "LeftShoulder": (-0.05, 0.08, 0.0), "LeftUpperArm": (-0.1, 0.0, 0.0), "LeftLowerArm": (-0.25, 0.0, 0.0),
    "LeftHand": (-0.25, 0.0, 0.0), "LeftIndexProximal": (-0.08, 0.0, 0.0),
    "RightUpperLeg": (0.1, -0.05, 0.0), "RightLowerLeg": (0.0, -0.45, 0.0), "RightFoot": (0.0, -0.45, 0.0),
    "RightToes": (0.0, -0.05, 0.1),
    "LeftUpperLeg": (-0.1, -0.05, 0.0), "LeftLowerLeg": (0.0, -0.45, 0.0), "LeftFoot": (0.0, -0.45, 0.0),
    "LeftToes": (0.0, -0.05, 0.1),
}

# Hand-computed world positions, livelaban's frame (Unity's with Z negated), root at Unity (1, 0, 2).
T_POSE = {
    "Hips": (1.0, 1.0, -2.0), "UpperChest": (1.0, 1.4, -2.0), "Neck": (1.0, 1.5, -2.0), "Head": (1.0, 1.6, -2.0),
    "RightShoulder": (1.05, 1.48, -2.0), "RightUpperArm": (1.15, 1.48, -2.0), "RightLowerArm": (1.40, 1.48, -2.0),
    "RightHand": (1.65, 1.48, -2.0), "LeftHand": (0.35, 1.48, -2.0), "RightFoot": (1.1, 0.05, -2.0),
    "RightToes": (1.1, 0.0, -2.1),
}
ARM_UP = dict(T_POSE, RightLowerArm=(1.15, 1.73, -2.0), RightHand=(1.15, 1.98, -2.0),
              RightIndexProximal=(1.15, 2.06, -2.0))


def _msg(address: str, *args):
    b = OscMessageBuilder(address)
    for a in args:
        b.add_arg(a)
    return b.build()


def _bundle(*contents):
    b = OscBundleBuilder(IMMEDIATELY)
    for c in contents:
        b.add_content(c)
    return b.build()


def _bone(name, p, q=IDENTITY):
    return _msg("/VMC/Ext/Bone/Pos", name, *map(float, p), *map(float, q))


def _vmc_datagrams(rotations=None, *, root=(1.0, 0.0, 2.0), root_q=IDENTITY, t=None, layout="vmc"):
    """One frame as Virtual Motion Capture sends it (bundles of 13 bones, then root + rest + OK + T), or as
    one bundle T, Root, bones, OK (layout="single")."""
    rotations = rotations or {}
    bones = [_bone(n, p, rotations.get(n, IDENTITY)) for n, p in SKELETON.items()]
    root_msg = _msg("/VMC/Ext/Root/Pos", "root", *map(float, root), *map(float, root_q))
    if layout == "single":
        head = [_msg("/VMC/Ext/T", float(t))] if t is not None else []
        return [_bundle(*head, root_msg, *bones, _msg("/VMC/Ext/OK", 1)).dgram]
    out = [_bundle(*bones[:13]).dgram]
    tail = [_msg("/VMC/Ext/OK", 1)] + ([_msg("/VMC/Ext/T", float(t))] if t is not None else [])
    out.append(_bundle(root_msg, _bundle(*bones[13:]), *tail).dgram)
    return out


def _check(frame, expected: dict, atol=1e-5):
    for name, xyz in expected.items():
        np.testing.assert_allclose(frame.positions[BONE_INDEX[name]], xyz, atol=atol, err_msg=name)


def _feed(asm, dgrams, recv_s=100.0):
    out = []
    for d in dgrams:
        out.extend(asm.process(d, recv_s))
    return out


# ------------------------------------------------------------------------------------------- kinematics


def test_hierarchy_is_unity_humanoid():
    assert len(HUMAN_BONES) == 55 and HUMAN_BONES[0] == "Hips" and HUMAN_BONES[-1] == "UpperChest"
    assert PARENTS["Neck"] == "UpperChest" and PARENTS["RightShoulder"] == "UpperChest"
    assert PARENTS["RightUpperArm"] == "RightShoulder" and PARENTS["RightHand"] == "RightLowerArm"
    assert PARENTS["RightThumbProximal"] == "RightHand" and PARENTS["LeftToes"] == "LeftFoot"
    assert PARENTS["Jaw"] == "Head" and PARENTS["Hips"] is None
    assert set(PARENTS) == set(HUMAN_BONES)


def test_t_pose_world_positions():
    (frame,) = _feed(VmcAssembler(), _vmc_datagrams(t=3.5))
    _check(frame, T_POSE)
    assert frame.t_s == 3.5 and frame.positions.dtype == np.float32 and frame.positions.shape == (55, 3)
    sent = {BONE_INDEX[n] for n in SKELETON}
    unsent = [i for i in range(55) if i not in sent]
    assert np.isnan(frame.positions[unsent]).all() and not np.isnan(frame.positions[sorted(sent)]).any()


def test_arm_raised_90_degrees():
    (frame,) = _feed(VmcAssembler(), _vmc_datagrams({"RightUpperArm": RAISE_Z90}, t=1.0))
    _check(frame, ARM_UP)
    shoulder, elbow = frame.positions[BONE_INDEX["RightUpperArm"]], frame.positions[BONE_INDEX["RightLowerArm"]]
    assert elbow[1] - shoulder[1] == pytest.approx(0.25, abs=1e-6)  # straight up: Y is up after conversion


def test_turned_root_raised_arm_bent_elbow():
    """Root turned +90 deg about Y, upper arm raised, forearm bent -90 deg about Y: worked out by hand."""
    q = {"RightUpperArm": RAISE_Z90, "RightLowerArm": (0.0, -S, 0.0, S)}
    (frame,) = _feed(VmcAssembler(), _vmc_datagrams(q, root=(0.0, 0.0, 0.0), root_q=(0.0, S, 0.0, S)))
    # Unity: Ry(90) maps +X to -Z; shoulder (0, 1.48, -0.15), elbow straight above, hand 0.25 along Ry(90)(+Z) = +X.
    _check(frame, {"RightUpperArm": (0.0, 1.48, 0.15), "RightLowerArm": (0.0, 1.73, 0.15),
                   "RightHand": (0.25, 1.73, 0.15), "LeftHand": (0.0, 1.48, -0.65)})


def test_fk_equals_scipy_composition_on_random_poses():
    rng = np.random.default_rng(1234567890)
    for _ in range(20):
        quats = {n: Rotation.random(random_state=rng).as_quat() for n in SKELETON}
        local = {n: (np.array(p), quats[n]) for n, p in SKELETON.items()}
        root_p, root_r = rng.normal(size=3), Rotation.random(random_state=rng)
        got = forward_kinematics(root_p, root_r.as_quat(), local)
        world = {}
        for name in sorted(SKELETON, key=lambda b: len([1 for _ in _ancestors(b)])):
            parent = PARENTS[name]
            base_p, base_r = (root_p, root_r) if parent is None else world[parent]
            world[name] = (base_p + base_r.apply(SKELETON[name]), base_r * Rotation.from_quat(quats[name]))
            np.testing.assert_allclose(got[BONE_INDEX[name]], world[name][0], atol=1e-9)


def test_fk_equals_quat_helpers_composition_bit_for_bit():
    """The inlined kinematics give exactly `quat_rotate` / `quat_mul` applied down the tree, bones missing."""
    rng = np.random.default_rng(77)
    for k in range(30):
        local = {n: (tuple(rng.normal(size=3)), unit_quaternion(rng.normal(size=4)))
                 for n in HUMAN_BONES if rng.random() > 0.15}
        known = set(HUMAN_BONES) if k % 2 else set(local)
        root = (tuple(rng.normal(size=3)), unit_quaternion(rng.normal(size=4)))
        world, expected = {}, np.full((len(HUMAN_BONES), 3), np.nan)
        for name in TOPOLOGICAL:
            parent = PARENTS[name]
            while parent is not None and parent not in known:
                parent = PARENTS[parent]
            base = root if parent is None else world.get(parent)
            if name not in local or base is None:
                continue
            d = quat_rotate(base[1], local[name][0])
            world[name] = ((base[0][0] + d[0], base[0][1] + d[1], base[0][2] + d[2]),
                           quat_mul(base[1], local[name][1]))
            expected[BONE_INDEX[name]] = world[name][0]
        got = forward_kinematics(*root, local, known)
        np.testing.assert_array_equal(got, expected)
        n_placed = int(np.isfinite(got).all(axis=1).sum())
        assert n_placed == len(local) if k % 2 == 0 else n_placed < len(local)  # lost parents cut chains


def test_array_kinematics_equal_the_reference_on_random_poses():
    """`forward_kinematics_rows` (the assembler's, by matrix products) equals the per-bone `forward_kinematics`,
    with bones missing, bones never sent, and known bones lost from the frame (their chains NaN)."""
    rng = np.random.default_rng(2024)
    n_lost = 0
    for k in range(200):
        local = {n: (tuple(rng.normal(0.0, 0.3, size=3)), unit_quaternion(rng.normal(size=4)))
                 for n in HUMAN_BONES if rng.random() > (0.0 if k % 4 == 0 else 0.2)}
        known = (set(HUMAN_BONES) if k % 3 == 0 else set(local) if k % 3 == 1
                 else set(local) | {n for n in HUMAN_BONES if rng.random() > 0.5})
        root = (tuple(rng.normal(size=3)), unit_quaternion(rng.normal(size=4)))
        positions, rotations = rng.normal(size=(55, 3)), rng.normal(size=(55, 4))  # rows not present: junk
        present = np.zeros(55, dtype=bool)
        for name, (p, q) in local.items():
            positions[BONE_INDEX[name]], rotations[BONE_INDEX[name]] = p, q
            present[BONE_INDEX[name]] = True
        known_rows = np.array([n in known for n in HUMAN_BONES])
        expected = forward_kinematics(*root, local, known)
        got = forward_kinematics_rows(*root, positions, rotations, present, known_rows)
        np.testing.assert_array_equal(np.isnan(got), np.isnan(expected))
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9)
        n_lost += int(np.isnan(expected).any(axis=1).sum() > (~present).sum())
    assert n_lost > 20  # lost parents really cut chains in many of the poses


def _ancestors(bone):
    while PARENTS[bone] is not None:
        bone = PARENTS[bone]
        yield bone


def test_missing_optional_bones_hang_on_the_nearest_ancestor():
    """An avatar without UpperChest and shoulders: Neck and the upper arms hang from Chest."""
    local = {n: (np.array(p), np.array(IDENTITY)) for n, p in SKELETON.items()
             if n not in ("UpperChest", "RightShoulder", "LeftShoulder")}
    pos = forward_kinematics(np.zeros(3), np.array(IDENTITY), local)
    np.testing.assert_allclose(pos[BONE_INDEX["Neck"]], (0.0, 1.35, 0.0), atol=1e-12)
    np.testing.assert_allclose(pos[BONE_INDEX["RightUpperArm"]], (0.1, 1.25, 0.0), atol=1e-12)


def test_known_bone_lost_from_a_frame_makes_its_chain_nan():
    vmc = VmcAssembler()
    _feed(vmc, _vmc_datagrams(t=0.0))
    dgrams = _vmc_datagrams(t=0.1)
    (frame,) = _feed(vmc, dgrams[1:])  # the first bundle (13 bones, Hips ... LeftShoulder) was lost
    assert vmc.counters["incomplete"] == 1
    for name in ("LeftHand", "LeftFoot", "Hips"):  # LeftUpperArm and Hips came in the lost bundle
        assert np.isnan(frame.positions[BONE_INDEX[name]]).all(), name


# ----------------------------------------------------------------------------------------------- framing


def test_vmc_layouts_frame_alike_and_take_the_sender_time():
    a = _feed(VmcAssembler(), _vmc_datagrams(t=7.25) + _vmc_datagrams({"RightUpperArm": RAISE_Z90}, t=7.5))
    b = _feed(VmcAssembler(), _vmc_datagrams(t=7.25, layout="single")
              + _vmc_datagrams({"RightUpperArm": RAISE_Z90}, t=7.5, layout="single"))
    assert [f.index for f in a] == [f.index for f in b] == [0, 1]
    assert [f.t_s for f in a] == [f.t_s for f in b] == [7.25, 7.5]
    for fa, fb in zip(a, b):
        np.testing.assert_array_equal(fa.positions, fb.positions)
    _check(a[1], ARM_UP)


def test_without_time_the_receive_time_and_without_delimiters_a_repeated_bone():
    vmc = VmcAssembler()
    (frame,) = _feed(vmc, _vmc_datagrams(t=None), recv_s=42.0)
    assert frame.t_s == 42.0 and frame.recv_s == 42.0
    bare = [_bone(n, p).dgram for n, p in SKELETON.items()]  # a sender with neither OK nor T
    assert _feed(vmc, bare) == []
    (frame,) = _feed(vmc, bare[:1])  # Hips again: the previous frame is complete
    _check(frame, T_POSE)  # the root of the first frame is held
    assert frame.t_s == 100.0


def test_frames_without_their_own_time_run_the_sender_clock_on():
    """A sender that sends T only every few frames: the frames between stay on the sender's clock."""
    vmc = VmcAssembler()
    (f0,) = _feed(vmc, _vmc_datagrams(t=50.0), recv_s=1000.0)
    (f1,) = _feed(vmc, _vmc_datagrams(t=None), recv_s=1000.25)
    assert (f0.t_s, f1.t_s) == (50.0, 50.25) and f1.recv_s == 1000.25


def test_root_pose_is_held_and_a_clock_going_back_is_a_rewind():
    vmc = VmcAssembler()
    _feed(vmc, _vmc_datagrams(t=5.0))
    bones = _bundle(*[_bone(n, p) for n, p in SKELETON.items()], _msg("/VMC/Ext/OK", 1), _msg("/VMC/Ext/T", 0.5))
    (frame,) = vmc.process(bones.dgram, 0.0)  # no Root/Pos: the last root, (1, 0, 2)
    _check(frame, T_POSE)
    assert vmc.counters["rewinds"] == 1 and frame.t_s == 0.5


def test_vmc_bad_messages_are_counted_and_skipped():
    vmc = VmcAssembler()
    bad = _bundle(
        _msg("/VMC/Ext/Bone/Pos", "Hips", 0.0, 1.0, 0.0),  # too few arguments
        _msg("/VMC/Ext/Bone/Pos", 3, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0),  # name not a string
        _msg("/VMC/Ext/Bone/Pos", "Hips", 0.0, float("nan"), 0.0, 0.0, 0.0, 0.0, 1.0),  # NaN
        _msg("/VMC/Ext/Bone/Pos", "Hips", 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0),  # zero quaternion
        _msg("/VMC/Ext/Bone/Pos", "Tail", 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0),  # not a humanoid bone
        _msg("/VMC/Ext/T", "soon"),
        _msg("/VMC/Ext/Blend/Val", "Joy", 1.0),  # valid VMC we do not use
        _msg("/VMC/Ext/OK", 1),
    )
    assert vmc.process(bad.dgram, 0.0) == []
    c = vmc.counters
    assert (c["bad_messages"], c["unknown_bones"], c["ignored"], c["malformed"]) == (5, 1, 1, 0)
    extra = _msg("/VMC/Ext/Bone/Pos", "Hips", 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 2.0, "extra", 9)  # extras ignored
    (frame,) = _feed(vmc, [extra.dgram, _msg("/VMC/Ext/OK", 1).dgram])
    np.testing.assert_allclose(frame.positions[0], (0.0, 1.0, 0.0))


def _random_vmc_stream(rng, n_frames):
    """Datagrams of both layouts with what a real stream brings: moving bones, lost datagrams, a bone with a NaN
    or a zero quaternion, blend shapes in the bundle, a T of its own, a bone sent twice without a delimiter."""
    out = []
    for k in range(n_frames):
        rot = {n: tuple(Rotation.random(random_state=rng).as_quat()) for n in SKELETON if rng.random() < 0.5}
        layout = "single" if k % 2 else "vmc"
        dgrams = _vmc_datagrams(rot, root=tuple(rng.normal(size=3)), t=0.1 * k if k % 5 else None, layout=layout)
        if k % 7 == 3:
            dgrams = dgrams[1:]  # the first bundle was lost
        if k % 11 == 4:
            dgrams.append(_bundle(_bone("Hips", (0.0, 1.0, 0.0), (0.0, 0.0, 0.0, 0.0)), _msg("/VMC/Ext/OK", 1)).dgram)
        if k % 13 == 5:
            dgrams.append(_bundle(_bone("Spine", (0.0, float("nan"), 0.0)), _msg("/VMC/Ext/OK", 1)).dgram)
        if k % 9 == 2:
            dgrams.insert(0, _bundle(_msg("/VMC/Ext/Blend/Val", "Joy", float(rng.random())),
                                     _msg("/VMC/Ext/Blend/Apply")).dgram)
        if k % 17 == 6:
            dgrams += [_bone("Hips", (0.0, 1.0, 0.0)).dgram, _bone("Hips", (0.0, 1.1, 0.0)).dgram,
                       _msg("/VMC/Ext/T", 0.1 * k + 0.05).dgram]
        out += dgrams
    return out


def test_repeated_layouts_give_exactly_what_the_general_path_gives():
    """The fast path (a learned `PacketLayout`, floats in one gather) equals message-by-message decoding: the same
    frames bit for bit and the same counters, on a stream with every irregularity the assembler handles."""
    dgrams = _random_vmc_stream(np.random.default_rng(99), 120)
    fast, general = VmcAssembler(), VmcAssembler(fast=False)
    for i, d in enumerate(dgrams):
        a, b = fast.process(d, 10.0 + i), general.process(d, 10.0 + i)
        assert [(f.index, f.t_s, f.recv_s) for f in a] == [(f.index, f.t_s, f.recv_s) for f in b], i
        for fa, fb in zip(a, b):
            np.testing.assert_array_equal(fa.positions, fb.positions)
    assert fast.counters == general.counters and fast.known == general.known
    assert general.counters["frames"] > 100 and general.counters["bad_messages"] > 5
    assert fast.layout_hits > len(dgrams) // 2  # most datagrams did take the fast path


def test_layouts_of_one_size_are_told_apart_and_all_taken_fast():
    """Two bundles of the same size with different bones (Left/RightUpperLeg pad to the same length), sent in
    turn: both layouts are kept, both read fast, frames (each missing the other leg) unchanged."""
    rng = np.random.default_rng(5)

    def half(side, k):
        q = tuple(Rotation.random(random_state=rng).as_quat())
        return _bundle(_bone(f"{side}UpperLeg", (0.1, -0.05, 0.0), q), _bone(f"{side}LowerLeg", (0.0, -0.45, 0.0)),
                       _msg("/VMC/Ext/T", 0.1 * k), _msg("/VMC/Ext/OK", 1)).dgram

    dgrams = [half(side, k) for k in range(60) for side in ("Left", "Right")]
    assert len({len(d) for d in dgrams}) == 1
    fast, general = VmcAssembler(), VmcAssembler(fast=False)
    a = [f for d in dgrams for f in fast.process(d, 1.0)]
    b = [f for d in dgrams for f in general.process(d, 1.0)]
    assert len(a) == len(b) == 120 and fast.counters == general.counters
    for fa, fb in zip(a, b):
        np.testing.assert_array_equal(fa.positions, fb.positions)
    assert fast.layout_hits == len(dgrams) - 2  # all but the first of each layout


def test_packet_layout_reads_the_floats_of_its_shape_only():
    frame = _vmc_datagrams(t=1.5, layout="single")[0]
    layout = PacketLayout.learn(frame)
    moved = _vmc_datagrams({"RightUpperArm": RAISE_Z90}, root=(3.0, 0.0, -1.0), t=9.25, layout="single")[0]
    floats = layout.floats(moved)
    expected = [p for m in split_packet(moved) for p in m.params if isinstance(p, float)]
    assert floats is not None and floats.astype(float).tolist() == expected
    stamped = moved[:8] + bytes([0, 0, 0, 1, 2, 3, 4, 5]) + moved[16:]  # another bundle time tag: still its shape
    assert layout.floats(stamped) is not None
    renamed = moved.replace(b"RightUpperArm", b"RightUpperLeg")  # same size, another bone: not this layout
    assert len(renamed) == len(moved) and layout.floats(renamed) is None
    assert layout.floats(moved[:-4]) is None and PacketLayout.learn(moved[:-4]) is None  # truncated
    assert PacketLayout.learn(_msg("/blob", b"abc").dgram) is None  # a blob has no fixed place


def test_split_packet_keeps_order_through_nested_bundles():
    inner = _bundle(_msg("/b", 2), _bundle(_msg("/c", 3)))
    msgs = split_packet(_bundle(_msg("/a", 1), inner, _msg("/d", 4)).dgram)
    assert [(m.address, m.params) for m in msgs] == [("/a", [1]), ("/b", [2]), ("/c", [3]), ("/d", [4])]


# -------------------------------------------------------------------------------------------- markers form


def _marker(performer, name, x, y, z):
    return _msg("/livelaban/marker", performer, name, float(x), float(y), float(z)).dgram


def _close(performer, index, t_s=None):
    args = (performer, index) if t_s is None else (performer, index, float(t_s))
    return _msg("/livelaban/frame", *args).dgram


def test_markers_set_fixed_by_the_first_frame():
    ma = MarkerAssembler()
    (f0,) = _feed(ma, [_marker("anna", "RWRA", 1, 2, 3), _marker("anna", "RELB", 4, 5, 6), _close("anna", 10, 0.5)])
    assert ma.streams["anna"].marker_names == ("RWRA", "RELB") and f0.index == 10 and f0.t_s == 0.5
    np.testing.assert_array_equal(f0.positions, [[1, 2, 3], [4, 5, 6]])
    (f1,) = _feed(ma, [_marker("anna", "RELB", 7, 8, 9), _marker("anna", "RSHO", 0, 0, 0), _close("anna", 11)],
                  recv_s=9.0)
    assert ma.counters["new_markers"] == 1 and f1.t_s == 9.0  # RSHO came too late; no time: receive time
    assert np.isnan(f1.positions[0]).all()  # RWRA not sent: occluded
    np.testing.assert_array_equal(f1.positions[1], [7, 8, 9])


def test_markers_numbering_gaps_duplicates_rewinds_and_performers():
    ma = MarkerAssembler(performer="anna")
    frames = _feed(ma, [
        _marker("anna", "A", 1, 1, 1), _close("anna", 1),
        _marker("anna", "A", 1, 1, 1), _close("anna", 4),  # 2 and 3 lost
        _marker("anna", "A", 1, 1, 1), _close("anna", 4),  # duplicate
        _marker("anna", "A", 1, 1, 1), _close("anna", 0),  # the sender restarted
        _marker("bob", "A", 1, 1, 1), _close("bob", 0),  # another performer, filtered out
        _close("anna", 1.0, 0.25),  # Pd sends numbers as floats: a whole float is an index
    ])
    assert [f.index for f in frames] == [1, 4, 0, 1]
    c = ma.counters
    assert (c["dropped"], c["duplicates"], c["rewinds"], c["other_performers"]) == (2, 1, 1, 2)
    assert np.isnan(frames[-1].positions).all() and frames[-1].t_s == 0.25


def test_markers_bad_arguments_units_and_empty_frames():
    ma = MarkerAssembler(scale=0.001)
    dgrams = [
        _msg("/livelaban/marker", "p", "A", 1.0, 2.0).dgram,  # too few
        _msg("/livelaban/marker", "p", "A", "x", 2.0, 3.0).dgram,  # not a number
        _msg("/livelaban/frame", "p", 1.5).dgram,  # not a whole index
        _close("q", 3),  # nothing was sent for q
        _msg("/livelaban/other", 1).dgram,
        _marker("p", "A", 1000, 2000, -3000), _close("p", 1),
    ]
    (frame,) = _feed(ma, dgrams)
    np.testing.assert_allclose(frame.positions, [[1.0, 2.0, -3.0]])
    c = ma.counters
    assert (c["bad_messages"], c["empty"], c["ignored"]) == (3, 1, 1)


def test_whole_frame_message_equals_the_per_marker_form():
    per_marker, whole = MarkerAssembler(), MarkerAssembler()
    a = _feed(per_marker, [_marker("p", "A", 1, 2, 3), _marker("p", "B", 4, 5, 6), _close("p", 0, 0.5),
                           _marker("p", "B", 7, 8, 9), _close("p", 1)], recv_s=2.0)
    b = _feed(whole, [_msg("/livelaban/markers", "p", 0, 0.5, "A", 1.0, 2.0, 3.0, "B", 4.0, 5.0, 6.0).dgram,
                      _msg("/livelaban/markers", "p", 1, "B", 7.0, 8.0, 9.0).dgram], recv_s=2.0)  # no t_s
    assert [(f.index, f.t_s) for f in a] == [(f.index, f.t_s) for f in b] == [(0, 0.5), (1, 2.0)]
    for fa, fb in zip(a, b):
        np.testing.assert_array_equal(fa.positions, fb.positions)
    assert whole.streams["p"].marker_names == ("A", "B")
    for bad in (("p", 2, 0.5, "A", 1.0, 2.0), ("p", 2.5, "A", 1.0, 2.0, 3.0), ("p", 2, "A", "x", 2.0, 3.0), ()):
        assert whole.process(_msg("/livelaban/markers", *bad).dgram, 3.0) == []
    assert whole.counters["bad_messages"] == 4 and whole.counters["frames"] == 2
    (f,) = whole.process(_msg("/livelaban/markers", "p", 2, "A", 1.0, 1.0, 1.0).dgram, 3.0)
    assert f.index == 2 and np.isnan(f.positions[1]).all()  # nothing of the bad messages leaked in


def _typed(address, args, float_tag):
    """A message with every float argument sent as `float_tag` ("f" float32, "d" float64)."""
    b = OscMessageBuilder(address)
    for a in args:
        b.add_arg(a, float_tag if isinstance(a, float) else None)
    return b.build().dgram


def _same_frames(a, b):
    assert [(f.index, f.t_s, f.recv_s, f.performer) for f in a] == [(f.index, f.t_s, f.recv_s, f.performer)
                                                                     for f in b]
    for fa, fb in zip(a, b):
        np.testing.assert_array_equal(fa.positions, fb.positions)


def test_float32_fast_paths_equal_the_general_checks():
    """Poses and markers sent as float32 take the assemblers' type-tag fast paths; the same float32 values sent
    as float64 take the general per-argument checks: same frames, same counters, on good and bad values."""
    rng = np.random.default_rng(5)
    special = [float("nan"), float("inf"), -float("inf"), 0.0, 3e38]
    streams = {"f": [], "d": []}
    for k in range(60):
        vals = rng.normal(0.0, 1.0, (6, 3)).astype(np.float32).astype(float).tolist()
        if k % 7 == 3:
            vals[k % 6][k % 3] = special[k % 5]
        names = ["A", "B", "C", "D", "E" if k > 5 else "C", "F" if k % 11 == 0 else "A"]
        flat = [v for n, xyz in zip(names, vals) for v in (n, *xyz)]
        for tag, out in streams.items():
            if k % 2:
                out.append(_typed("/livelaban/markers", ["p" if k % 13 else "", k // 2, k / 4, *flat], tag))
            else:
                out.extend(_typed("/livelaban/marker", ["p" if k % 9 else "", n, *xyz], tag)
                           for n, xyz in zip(names, vals))
                out.append(_typed("/livelaban/frame", ["p", k // 2, k / 4], tag))
    fast, general = MarkerAssembler(), MarkerAssembler()
    _same_frames(_feed(fast, streams["f"], 1.5), _feed(general, streams["d"], 1.5))
    assert fast.counters == general.counters and fast.counters["bad_messages"] > 0
    assert fast.counters["new_markers"] > 0 and fast.counters["frames"] > 20
    vmc_streams = {"f": [], "d": []}
    for k in range(40):
        poses = []
        for j, name in enumerate(SKELETON):
            p = rng.normal(0.0, 0.2, 3).astype(np.float32).astype(float).tolist()
            q = rng.normal(0.0, 1.0, 4).astype(np.float32).astype(float).tolist()
            if (k + j) % 17 == 0:
                q = [0.0, 0.0, 0.0, 0.0] if k % 2 else [float("nan"), 0.0, 0.0, 1.0]
            if (k + j) % 23 == 0:
                p[1] = float("inf")
            poses.append([name, *p, *q, *([1.0, "x"] if j % 5 == 0 else [])])  # extra arguments are ignored
        poses.append(["root", 0.5, 0.0, 0.25, 0.0, 0.0, 0.0, 1.0 if k % 3 else 0.0])
        for tag, out in vmc_streams.items():
            dgrams = [_typed("/VMC/Ext/Bone/Pos", pose, tag) for pose in poses[:-1]]
            dgrams += [_typed("/VMC/Ext/Root/Pos", poses[-1], tag), _msg("/VMC/Ext/OK", 1).dgram]
            out.append(b"#bundle\x00" + bytes(8) + b"".join(len(d).to_bytes(4, "big") + d for d in dgrams))
    fast, general = VmcAssembler(), VmcAssembler()
    _same_frames(_feed(fast, vmc_streams["f"]), _feed(general, vmc_streams["d"]))
    assert fast.counters == general.counters and fast.counters["bad_messages"] > 0
    assert fast.counters["frames"] == 40


def test_whole_frames_placed_by_rows_equal_the_general_checks():
    """`/livelaban/markers` frames of known, distinct markers (the usual stream) are placed by their rows at
    once; frames, counters equal the general per-argument checks (float64), with reorderings,
    omitted and new markers, markers sent one by one before a whole frame, two performers, duplicate and
    skipped frame numbers, and values that overflow float32 once scaled."""
    rng = np.random.default_rng(8)
    names = [f"M{i:02d}" for i in range(12)]
    streams = {"f": [], "d": []}
    for k in range(150):
        performer = "p" if k % 10 else "q"
        these = list(names)
        if k % 17 == 5:
            these = these[::-1]
        if k % 13 == 7:
            del these[k % 12]
        if k % 29 == 11:
            these.append("late")
        vals = rng.normal(0.0, 1.0, (len(these), 3)).astype(np.float32).astype(float).tolist()
        if k % 31 == 3:
            vals[0][1] = 3e38
        number = k // 2 if k % 23 == 9 else k
        flat = [v for n, xyz in zip(these, vals) for v in (n, *xyz)]
        for tag, out in streams.items():
            if k % 19 == 4:
                out.append(_typed("/livelaban/marker", [performer, these[0], *vals[0]], tag))
            out.append(_typed("/livelaban/markers", [performer, number, k / 8, *flat], tag))
    fast, general = MarkerAssembler(scale=10.0), MarkerAssembler(scale=10.0)
    a, b = _feed(fast, streams["f"], 2.0), _feed(general, streams["d"], 2.0)
    _same_frames(a, b)
    assert fast.counters == general.counters and fast.counters["frames"] > 100
    assert fast.counters["new_markers"] > 0 and fast.counters["duplicates"] + fast.counters["rewinds"] > 0
    assert np.isnan(np.stack([f.positions for f in a if f.performer == "p"])).any()


def test_marker_map_takes_unity_bones_with_the_bvh_preset():
    """No vmc preset is needed: the bvh preset finds RightHand, RightLowerArm, RightUpperArm and Neck."""
    right = MarkerMap.from_names(HUMAN_BONES, preset="auto")
    assert right.preset == "bvh"
    assert {p: right.sources[p] for p in ("wrist", "elbow", "shoulder", "sternum")} == {
        "wrist": ("RightHand",), "elbow": ("RightLowerArm",), "shoulder": ("RightUpperArm",), "sternum": ("Neck",)}
    left = MarkerMap.from_names(HUMAN_BONES, preset="auto", side="left")
    assert left.sources["wrist"] == ("LeftHand",) and left.sources["shoulder"] == ("LeftUpperArm",)
    (frame,) = _feed(VmcAssembler(), _vmc_datagrams({"RightUpperArm": RAISE_Z90}))
    points = right.apply(frame.positions)
    np.testing.assert_allclose(points[:4], [ARM_UP["RightHand"], ARM_UP["RightLowerArm"],
                                            ARM_UP["RightUpperArm"], T_POSE["Neck"]], atol=1e-5)


# ------------------------------------------------------------------------------------- the driver, loopback


@pytest.fixture
def vmc_driver():
    drv = open_driver("osc://127.0.0.1:0?format=vmc&performer=avatar&watchdog_ms=300&queue=64")
    yield drv
    drv.close()


@pytest.fixture
def markers_driver():
    drv = open_driver("osc://127.0.0.1:0?format=markers&watchdog_ms=300")
    yield drv
    drv.close()


def _client(drv):
    return SimpleUDPClient("127.0.0.1", drv.address[1])


def _send_raw(drv, dgrams, sock=None):
    own = sock is None
    sock = sock or socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for d in dgrams:
        sock.sendto(d, ("127.0.0.1", drv.address[1]))
    if own:
        sock.close()


def test_python_osc_sender_vmc_t_pose_then_arm_raised(vmc_driver):
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # one sender port for the whole stream
    for t, rot in ((0.0, None), (1 / 60, {"RightUpperArm": RAISE_Z90})):
        _send_raw(vmc_driver, _vmc_datagrams(rot, t=t), sock)
    sock.close()
    frames = read_frames(vmc_driver, 2)
    assert [f.index for f in frames] == [0, 1] and [f.performer for f in frames] == ["avatar", "avatar"]
    assert frames[1].t_s == pytest.approx(1 / 60)
    _check(frames[0], T_POSE)
    _check(frames[1], ARM_UP)
    info = vmc_driver.streams["avatar"]
    assert info.marker_names == HUMAN_BONES and info.up_axis == "y"
    assert vmc_driver.counters["frames"] == 2 and vmc_driver.counters["malformed"] == 0


def test_python_osc_bundle_builder_message_objects(vmc_driver):
    """SimpleUDPClient.send with built OscBundle objects (not raw bytes): the single-bundle layout."""
    client = _client(vmc_driver)
    rot = {"RightUpperArm": RAISE_Z90}
    bones = [_bone(n, p, rot.get(n, IDENTITY)) for n, p in SKELETON.items()]
    client.send(_bundle(_msg("/VMC/Ext/T", 2.0), _msg("/VMC/Ext/Root/Pos", "root", 1.0, 0.0, 2.0, *IDENTITY),
                        *bones, _msg("/VMC/Ext/OK", 1, 3, 0)))
    (frame,) = read_frames(vmc_driver, 1)
    _check(frame, ARM_UP)
    assert frame.t_s == 2.0


needs_liblo = pytest.mark.skipif(shutil.which("oscsend") is None,
                                 reason="liblo's oscsend is not installed (apt-get install liblo-tools)")


def _oscsend(port, address, types, *values):
    subprocess.run(["oscsend", "127.0.0.1", str(port), address, types, *map(str, values)], check=True,
                   timeout=5, capture_output=True)


@needs_liblo
def test_liblo_oscsend_vmc_unbundled(vmc_driver):
    """liblo's oscsend, one message per datagram, as an unbundled VMC sender: the right-arm chain then OK."""
    port = vmc_driver.address[1]
    _oscsend(port, "/VMC/Ext/Root/Pos", "sfffffff", "root", 1, 0, 2, 0, 0, 0, 1)
    chain = ("Hips", "Spine", "Chest", "UpperChest", "RightShoulder", "RightUpperArm", "RightLowerArm", "RightHand")
    for name in chain:
        q = RAISE_Z90 if name == "RightUpperArm" else IDENTITY
        _oscsend(port, "/VMC/Ext/Bone/Pos", "sfffffff", name, *SKELETON[name], *q)
    _oscsend(port, "/VMC/Ext/OK", "i", 1)
    (frame,) = read_frames(vmc_driver, 1)
    _check(frame, {n: ARM_UP[n] for n in ("Hips", "UpperChest", "RightUpperArm", "RightLowerArm", "RightHand")})
    assert np.isnan(frame.positions[BONE_INDEX["LeftHand"]]).all()


@needs_liblo
def test_liblo_oscsend_markers(markers_driver):
    port = markers_driver.address[1]
    _oscsend(port, "/livelaban/marker", "ssfff", "p1", "RWRA", 0.5, 1.25, -2)
    _oscsend(port, "/livelaban/marker", "ssfff", "p1", "RELB", 0.25, 1.5, -2)
    _oscsend(port, "/livelaban/frame", "sif", "p1", 3, 0.125)
    _oscsend(port, "/livelaban/marker", "ssfff", "p1", "RELB", 1, 1, 1)
    _oscsend(port, "/livelaban/frame", "sff", "p1", 4, 0.25)  # index as a float, as Pd would send it
    frames = read_frames(markers_driver, 2)
    assert [f.index for f in frames] == [3, 4] and [f.t_s for f in frames] == [0.125, 0.25]
    np.testing.assert_array_equal(frames[0].positions, [[0.5, 1.25, -2], [0.25, 1.5, -2]])
    assert np.isnan(frames[1].positions[0]).all() and markers_driver.streams["p1"].marker_names == ("RWRA", "RELB")


_PD_PATCH = """#N canvas 0 0 600 400 12;
#X obj 10 10 loadbang;
#X obj 10 40 t b b b b;
#X msg 300 70 connect 127.0.0.1 PORT;
#X msg 200 100 list p1 RWRA 0.5 1.25 -2;
#X obj 200 130 oscformat livelaban marker;
#X msg 100 160 list p1 7 0.25;
#X obj 100 190 oscformat livelaban frame;
#X obj 200 220 list prepend send;
#X obj 200 250 list trim;
#X obj 200 280 netsend -u -b;
#X obj 10 100 delay 200;
#X msg 10 130 \\; pd quit;
#X connect 0 0 1 0;
#X connect 1 3 2 0;
#X connect 1 2 3 0;
#X connect 1 1 5 0;
#X connect 1 0 10 0;
#X connect 2 0 9 0;
#X connect 3 0 4 0;
#X connect 4 0 7 0;
#X connect 5 0 6 0;
#X connect 6 0 7 0;
#X connect 7 0 8 0;
#X connect 8 0 9 0;
#X connect 10 0 11 0;
"""


@pytest.mark.skipif(shutil.which("pd") is None, reason="Pure Data is not installed (apt-get install puredata-core)")
def test_pure_data_sends_the_markers_form(markers_driver, tmp_path):
    """A real Pd patch: [oscformat] of a list, then [netsend -u -b]; Pd sends the index as a float."""
    patch = tmp_path / "send.pd"
    patch.write_text(_PD_PATCH.replace("PORT", str(markers_driver.address[1])))
    subprocess.run(["pd", "-nogui", "-noaudio", "-nomidi", "-stderr", str(patch)], check=True, timeout=20,
                   capture_output=True)
    (frame,) = read_frames(markers_driver, 1)
    assert (frame.performer, frame.index, frame.t_s) == ("p1", 7, 0.25)
    np.testing.assert_array_equal(frame.positions, [[0.5, 1.25, -2.0]])
    assert markers_driver.streams["p1"].marker_names == ("RWRA",)


def test_python_osc_markers_several_performers(markers_driver):
    client = _client(markers_driver)
    for k in range(5):
        for who, x in (("anna", 1.0), ("bob", 2.0)):
            client.send_message("/livelaban/marker", [who, "wrist", x, float(k), 0.0])
            client.send_message("/livelaban/frame", [who, k, k / 30])
    frames = read_frames(markers_driver, 10)
    assert len(frames) == 10 and sorted(markers_driver.streams) == ["anna", "bob"]
    anna = [f for f in frames if f.performer == "anna"]
    assert [f.index for f in anna] == [0, 1, 2, 3, 4] and [f.positions[0, 1] for f in anna] == [0, 1, 2, 3, 4]


# ------------------------------------------------------------------------------------------------ faults
#
# The fault tests run on each message form: VMC bundles, the markers form as a bundle of /livelaban/marker
# messages closed by /livelaban/frame, and the whole-frame /livelaban/markers message (sent bare, unbundled).

MARKER_NAMES = ("RWRA", "RELB", "RSHO")
MARKER_POSES = (np.array([[0.5, 1.25, -2.0], [0.25, 1.5, -2.0], [0.0, 1.5, -2.0]], np.float32),
                np.array([[0.5, 2.0, -2.0], [0.25, 1.75, -2.0], [0.0, 1.5, -2.0]], np.float32))  # the arm raised


def _markers_datagrams(k, pose=0, *, whole=False, names=MARKER_NAMES, performer="p1", close=True):
    """Frame `k` of the markers form in `pose` (the markers `names` only): one bundle of /livelaban/marker
    messages and its /livelaban/frame (none if not `close`), or one bare /livelaban/markers message."""
    xyz = MARKER_POSES[pose] if isinstance(pose, int) else pose
    picked = [(n, [float(v) for v in xyz[MARKER_NAMES.index(n)]]) for n in names]
    if whole:
        return [_msg("/livelaban/markers", performer, k, k / 60, *[v for n, p in picked for v in (n, *p)]).dgram]
    closing = [_msg("/livelaban/frame", performer, k, k / 60)] if close else []
    return [_bundle(*[_msg("/livelaban/marker", performer, n, *p) for n, p in picked], *closing).dgram]


class _Form:
    """One message form for the fault tests: the driver fixture, frame k in pose 0 (rest) or 1 (arm raised),
    the check of a frame's positions, and a frame cut in two (head, tail) with the check of what the tail
    gives after a silence swallowed the head."""

    def __init__(self, fixture, frame, check, split, check_split):
        self.fixture, self.frame, self.check, self.split, self.check_split = fixture, frame, check, split, check_split


def _check_markers(frame, pose):
    np.testing.assert_array_equal(frame.positions, MARKER_POSES[pose])


def _check_markers_after_silence(frame, drv):
    """RWRA and RELB came before the silence: dropped with the partial frame, NaN; RSHO after it."""
    assert np.isnan(frame.positions[:2]).all()
    np.testing.assert_array_equal(frame.positions[2], MARKER_POSES[1][2])


def _check_vmc_after_silence(frame, drv):
    """The first bundle (Hips ... LeftShoulder) came before the silence: dropped, so the frame is incomplete."""
    assert np.isnan(frame.positions[BONE_INDEX["Hips"]]).all() and drv.counters["incomplete"] == 1


FORMS = {
    "vmc": _Form("vmc_driver", lambda k, pose: _vmc_datagrams({"RightUpperArm": RAISE_Z90} if pose else None,
                                                              t=k / 60),
                 lambda f, pose: _check(f, ARM_UP if pose else T_POSE),
                 lambda k: (_vmc_datagrams(t=k / 60)[:1], _vmc_datagrams(t=k / 60)[1:]), _check_vmc_after_silence),
    "markers": _Form("markers_driver", lambda k, pose: _markers_datagrams(k, pose), _check_markers,
                     lambda k: (_markers_datagrams(k, 1, names=MARKER_NAMES[:2], close=False),
                                _markers_datagrams(k, 1, names=MARKER_NAMES[2:])), _check_markers_after_silence),
    "markers_whole": _Form("markers_driver", lambda k, pose: _markers_datagrams(k, pose, whole=True), _check_markers,
                           lambda k: ([], _markers_datagrams(k, 1, whole=True)), lambda f, drv: _check_markers(f, 1)),
}
forms = pytest.mark.parametrize("form", list(FORMS))


def _top_level_ends(dgram):
    """Offsets where a bundle's top-level elements end (a cut there leaves a valid shorter bundle); none for a
    message, every cut of which is a truncation."""
    if not dgram.startswith(b"#bundle\x00"):
        return set()
    ends, i = {16}, 16
    while i < len(dgram):
        i += 4 + int.from_bytes(dgram[i:i + 4], "big")
        ends.add(i)
    return ends


@forms
def test_fault_garbage_datagrams_are_counted_and_skipped(request, form):
    f = FORMS[form]
    drv = request.getfixturevalue(f.fixture)
    rng = np.random.default_rng(7)
    garbage = [rng.bytes(int(n)) for n in rng.integers(1, 600, size=40)]
    garbage += [b"", b"#bundle\x00", b"#bundle\x00" + b"\x00" * 8 + b"\xff\xff\xff\xfc", b"/VMC/Ext/OK\x00,i",
                b"/livelaban/marker\x00\x00\x00,ssfff\x00\x00p1\x00\x00", b"/livelaban/frame\x00\x00\x00\x00,si"]
    good = f.frame(1, 1)
    _send_raw(drv, garbage + good)
    (frame,) = read_frames(drv, 1)
    f.check(frame, 1)
    assert wait_until(lambda: drv.counters["packets"] == len(garbage) + len(good))
    c = drv.counters
    assert c["malformed"] + c["ignored"] == len(garbage)  # a random "/..." may parse as an unknown address
    assert c["malformed"] >= len(garbage) - 3 and c["frames"] == 1 and c["bad_messages"] == 0


@forms
def test_fault_truncated_packets_are_counted_and_skipped(request, form):
    f = FORMS[form]
    drv = request.getfixturevalue(f.fixture)
    _send_raw(drv, f.frame(0, 0))
    (first,) = read_frames(drv, 1)
    sent = len(f.frame(0, 0))
    cut = []
    for d in f.frame(1, 1):  # the raised arm, cut short in every way but at a bundle's element boundary
        ends = _top_level_ends(d)
        cut += [d[:k] for k in sorted({4, 12, 17, 20, 100, len(d) // 2, len(d) - 8, len(d) - 4, len(d) - 3,
                                       len(d) - 1}) if 0 < k < len(d) and k not in ends]
    _send_raw(drv, cut)
    assert wait_until(lambda: drv.counters["packets"] == sent + len(cut))
    # the bare message cut right after its padded address is a valid OSC message without arguments: a bad one
    arg_less = 1 if form == "markers_whole" else 0
    c = drv.counters
    assert (c["malformed"], c["bad_messages"]) == (len(cut) - arg_less, arg_less) and drv.read(0.1) is None
    _send_raw(drv, f.frame(2, 0))
    (frame,) = read_frames(drv, 1)
    f.check(first, 0)
    f.check(frame, 0)  # nothing of the truncated arm leaked in
    assert c["frames"] == 2
    assert c["incomplete"] == 0 if form == "vmc" else (frame.index, c["dropped"]) == (2, 1)  # frame 1 was lost


@forms
def test_fault_silent_sender_watchdog_fires_read_returns_none_no_hang(request, form):
    f = FORMS[form]
    drv = request.getfixturevalue(f.fixture)
    _send_raw(drv, f.frame(1, 0))
    assert len(read_frames(drv, 1)) == 1
    head, tail = f.split(2)
    _send_raw(drv, head)  # half a frame (nothing in the whole-frame form), then silence
    t0 = time.monotonic()
    assert drv.read(0.5) is None
    assert 0.45 <= time.monotonic() - t0 < 1.0
    assert wait_until(lambda: drv.counters["watchdog"] == 1) and drv.silent
    _send_raw(drv, tail)  # the rest after the silence: the half frame was dropped
    (frame,) = read_frames(drv, 1)
    f.check_split(frame, drv)
    assert not drv.silent and drv.counters["frames"] == 2 and drv.counters["malformed"] == 0


@pytest.mark.parametrize("whole", [False, True], ids=["marker_frame", "markers_whole"])
def test_fault_markers_frame_number_gap_is_counted_as_dropped(markers_driver, whole):
    """Frames 3, 4 and 7-9 never arrive (lost datagrams): the frames around them are delivered, the gap counted."""
    indices = [0, 1, 2, 5, 6, 10, 11]
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for k in indices:
        _send_raw(markers_driver, _markers_datagrams(k, k % 2, whole=whole), sock)
    sock.close()
    frames = read_frames(markers_driver, len(indices))
    assert [f.index for f in frames] == indices
    assert [f.t_s for f in frames] == [float(np.float32(k / 60)) for k in indices]  # t_s sent as float32
    for f in frames:
        _check_markers(f, f.index % 2)
    c = markers_driver.counters
    assert c["dropped"] == 2 + 3 and c["frames"] == len(indices)
    assert c["duplicates"] == c["rewinds"] == c["malformed"] == c["bad_messages"] == 0


def test_fault_sender_restarts_and_frames_resume(vmc_driver, markers_driver):
    for k in range(3):
        _send_raw(vmc_driver, _vmc_datagrams(t=10.0 + k / 60))
    assert len(read_frames(vmc_driver, 3)) == 3
    time.sleep(0.4)  # the sender is gone (watchdog)
    assert vmc_driver.counters["watchdog"] == 1
    for k in range(3):  # a new process: another source port, its clock from zero
        _send_raw(vmc_driver, _vmc_datagrams({"RightUpperArm": RAISE_Z90}, t=k / 60))
    frames = read_frames(vmc_driver, 3)
    assert [f.index for f in frames] == [3, 4, 5] and frames[0].t_s == 0.0
    _check(frames[2], ARM_UP)
    assert vmc_driver.counters["rewinds"] == 1 and vmc_driver.counters["reconnects"] == 0

    client = _client(markers_driver)
    for k in (0, 1, 2, 0, 1):  # restarted after frame 2
        client.send_message("/livelaban/marker", ["p", "A", 1.0, 2.0, 3.0])
        client.send_message("/livelaban/frame", ["p", k, k / 30])
    assert [f.index for f in read_frames(markers_driver, 5)] == [0, 1, 2, 0, 1]
    assert markers_driver.counters["rewinds"] == 1 and markers_driver.counters["dropped"] == 0


def test_slow_consumer_overflow_drops_oldest(vmc_driver):
    for k in range(80):
        _send_raw(vmc_driver, _vmc_datagrams(t=k / 100))
    assert wait_until(lambda: vmc_driver.counters["frames"] == 80)
    assert vmc_driver.counters["overflow"] == 16
    assert vmc_driver.read(0.1).index == 16


def test_options_and_url_errors():
    with pytest.raises(ConfigError, match="unknown option 'rate'"):
        open_driver("osc://127.0.0.1:0?rate=30")
    with pytest.raises(ConfigError, match="format"):
        open_driver("osc://127.0.0.1:0?format=json")
    with pytest.raises(ConfigError, match="bad port"):
        open_driver("osc://127.0.0.1:70000")
    with pytest.raises(ConfigError, match="units= applies to format=markers only"):
        open_driver("osc://127.0.0.1:0?units=mm")
    with pytest.raises(ConfigError, match="queue"):
        open_driver("osc://127.0.0.1:0?queue=0")
    with pytest.raises(DriverError, match="cannot open"):
        with open_driver("osc://127.0.0.1:0") as taken:
            open_driver(f"osc://127.0.0.1:{taken.address[1]}")
    drv = OscInDriver("127.0.0.1:0", format="markers", units="mm", up="z", performer="p")
    assert drv.session.scale == 0.001 and drv.session.up_axis == "z" and drv.session.performer == "p"
    drv.close()
    drv.close()
    with pytest.raises(EndOfStream):
        drv.read(0.01)
    assert list(drv) == []


def _record_cli(tmp_path, fmt: str, datagrams, first_k: int = 0):
    """`livelaban record osc://127.0.0.1:<port>?format=<fmt> out.c3d --frames 20` while a sender thread sends
    `datagrams(k)` for k = first_k, first_k + 1, ... at 60 Hz; the C3D read back."""
    import threading

    from livelaban.drivers.formats.c3d import read_c3d

    from livelaban.cli import main

    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    stop = threading.Event()

    def sender():
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        k = first_k
        while not stop.is_set():
            for d in datagrams(k):
                sock.sendto(d, ("127.0.0.1", port))
            k += 1
            time.sleep(1 / 60)
        sock.close()

    thread = threading.Thread(target=sender, daemon=True)
    out = tmp_path / f"{fmt}.c3d"
    thread.start()
    try:
        assert main(["record", f"osc://127.0.0.1:{port}?format={fmt}", str(out), "--frames", "20"]) == 0
    finally:
        stop.set()
        thread.join()
    return read_c3d(out)


def test_record_writes_a_vmc_stream_to_c3d(tmp_path):
    """`livelaban record osc://...`: frames from a sender at 60 Hz; the C3D holds the world positions."""
    rec = _record_cli(tmp_path, "vmc", lambda k: _vmc_datagrams({"RightUpperArm": RAISE_Z90}, t=k / 60))
    assert rec.n_frames == 20 and rec.marker_names == HUMAN_BONES
    assert rec.rate_hz == pytest.approx(60.0, rel=1e-3)
    np.testing.assert_allclose(rec.positions[5, BONE_INDEX["RightHand"]], ARM_UP["RightHand"], atol=1e-4)


def _moving_pose(k: int) -> np.ndarray:
    """The markers' positions in frame k: the rest pose moved 1 cm per frame along x, as float32."""
    return (MARKER_POSES[0] + np.float32(0.01) * np.float32(k % 50)).astype(np.float32)


def test_record_writes_a_markers_form_stream_to_c3d(tmp_path):
    """`livelaban record osc://...?format=markers`: a sender at 60 Hz, odd frames as one /livelaban/markers
    message, even ones as a bundle of /livelaban/marker and /livelaban/frame; the C3D holds every row sent."""
    rec = _record_cli(tmp_path, "markers", lambda k: _markers_datagrams(k, _moving_pose(k), whole=bool(k % 2)),
                      first_k=1000)
    assert rec.n_frames == 20 and rec.marker_names == tuple(f"p1:{n}" for n in MARKER_NAMES)
    assert rec.rate_hz == pytest.approx(60.0, rel=1e-3) and rec.first_frame >= 1000
    for i in range(rec.n_frames):
        np.testing.assert_allclose(rec.positions[i], _moving_pose(rec.first_frame + i), rtol=0, atol=1e-6)


@pytest.mark.parametrize("form", ["vmc", "markers"])
def test_allow_takes_datagrams_from_the_named_hosts_only(form):
    """Frames from 127.0.0.1 and from another host (127.0.0.2); allow=127.0.0.1 counts the other's as foreign."""
    other = second_host_socket()
    ours = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    with other, ours, open_driver(f"osc://127.0.0.1:0?format={form}&allow=127.0.0.1&performer=p") as drv:
        for k in range(10):
            if form == "vmc":
                dgrams = _vmc_datagrams(t=k / 60)
            else:
                dgrams = [_marker("p", "A", k, 0, 0), _close("p", k)]
            _send_raw(drv, dgrams, other if k % 2 else ours)  # odd frames from the other host
        frames = read_frames(drv, 10, timeout_s=1.0)
        assert len(frames) == 5 and drv.counters["malformed"] == 0
        if form == "markers":
            assert [f.index for f in frames] == [0, 2, 4, 6, 8]
        else:
            assert [f.t_s for f in frames] == [float(np.float32(k / 60)) for k in (0, 2, 4, 6, 8)]  # OSC float32
        assert drv.counters["foreign"] == 5 * len(dgrams)
    with pytest.raises(ConfigError, match="allow="):
        open_driver("osc://127.0.0.1:0?allow=10.0.0.0/33")
