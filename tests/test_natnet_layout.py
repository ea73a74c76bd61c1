"""NatNet's fast path (`natnet_layout.FrameLayout`, the session's kept placement) gives, bit for bit, what the
general decoder and conversion give: on the real captured packets and on generated streams whose layouts,
ids, occlusions and sizes change, with truncated and corrupted packets among them."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from livelaban.drivers import natnet_decode as nd
from livelaban.drivers import natnet_encode as ne
from livelaban.drivers import natnet_layout as nl
from livelaban.drivers import natnet_messages as nm
from livelaban.drivers.natnet_session import NatNetSession

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "natnet" / "test_data"
V3, V40, V41 = nm.Version(3), nm.Version(4, 0), nm.Version(4, 1)


def _same(a, b, where: str = "frame") -> None:
    """Equal to the bit: arrays by dtype, shape and bytes; dataclasses field by field; tuples item by item."""
    if isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape, where
        assert a.tobytes() == b.tobytes(), where
    elif dataclasses.is_dataclass(a):
        assert type(a) is type(b), where
        for f in dataclasses.fields(a):
            _same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    elif isinstance(a, tuple):
        assert isinstance(b, tuple) and len(a) == len(b), where
        for k, (x, y) in enumerate(zip(a, b)):
            _same(x, y, f"{where}[{k}]")
    else:
        assert type(a) is type(b) and (a == b or (a != a and b != b)), f"{where}: {a!r} != {b!r}"


def _general_session(**kw) -> NatNetSession:
    """A session that never learns a layout: every frame through `decode_frame` and the general placement."""
    session = NatNetSession(**kw)
    session._frame_layouts = _NeverKept()
    return session


class _NeverKept(dict):
    def __setitem__(self, key, value) -> None:
        pass


def _feed_both(packets: list[tuple[bytes, float]], **kw) -> tuple[NatNetSession, NatNetSession]:
    fast, slow = NatNetSession(**kw), _general_session(**kw)
    for k, (packet, recv_s) in enumerate(packets):
        a, b = fast.feed(packet, recv_s), slow.feed(packet, recv_s)
        _same(tuple(a), tuple(b), f"packet {k}")
        for f in a:
            assert f.positions.flags.writeable
        assert fast.counters == slow.counters, f"packet {k}"
        assert fast.need_definitions == slow.need_definitions, f"packet {k}"
        assert fast.streams == slow.streams, f"packet {k}"
    return fast, slow


# ------------------------------------------------------------------------------------------- real packets


@pytest.fixture(scope="module")
def capture_frames() -> tuple[bytes, bytes, list[bytes]]:
    if not DATA.is_dir():
        pytest.skip(f"real NatNet traffic not found at {DATA}")
    pytest.importorskip("dpkt")
    from livelaban.drivers.pcap import read_udp

    cap = read_udp(DATA / "raw" / "traffic.pcapng")
    info = next(d.payload for d in cap.datagrams if d.src[1] == 1510 and d.payload[:2] == b"\x01\x00")
    defs = next(d.payload for d in cap.datagrams if d.payload[:2] == b"\x05\x00")
    return info, defs, [d.payload for d in cap.to_port(1511)]


def test_layout_decodes_every_captured_frame_as_the_decoder(capture_frames):
    _, _, frames = capture_frames
    occluded = (DATA / "mocapframe_packet_occluded_v3.bin").read_bytes()
    for version in (V3, V40, V41):
        packets = [ne.encode_frame(nd.decode_frame(p, V3), version) for p in frames + [occluded]]
        if version == V3:
            assert packets[:-1] == frames  # the capture re-encodes to itself
        layout = nl.FrameLayout.learn(packets[0], version)
        assert layout is not None
        hits = 0
        for p in packets:
            general = nd.decode_frame(p, version)
            _same(nl.FrameLayout.learn(p, version).decode(p), general)
            fast = layout.decode(p)
            if fast is not None:
                hits += 1
                _same(fast, general)
        assert hits == len(frames)  # one layout throughout the capture (the occluded packet is another take)


def test_session_fast_path_equals_general_on_the_capture(capture_frames):
    info, defs, frames = capture_frames
    packets = [(p, float(k)) for k, p in enumerate(frames[:4])] + [(info, 4.0), (defs, 4.0)]
    packets += [(p, float(k)) for k, p in enumerate(frames[4:], 4)]
    fast, _ = _feed_both(packets, names_wait_s=10.0)
    assert fast._frame_layouts and fast._gather is not None  # the fast path did run
    assert fast.counters["frames_of_data"] == len(frames)


def test_layout_refuses_what_it_does_not_know(capture_frames):
    _, _, frames = capture_frames
    frame = nd.decode_frame(frames[0], V3)
    layout = nl.FrameLayout.learn(frames[0], V3)
    bone = frame.rigid_bodies
    with_skeleton = dataclasses.replace(frame, skeletons=(nm.Skeleton(7, bone),))
    assert nl.FrameLayout.learn(ne.encode_frame(with_skeleton, V3), V3) is None
    assert nl.FrameLayout.learn(frames[0][:-3], V3) is None  # truncated: not a frame
    assert layout.decode(frames[0][:-1] + b"\x00") is not None  # the end tag is not structure
    more = dataclasses.replace(frame, labeled_markers=nm.Markers(np.concatenate([frame.labeled_markers.records] * 2)))
    assert layout.decode(ne.encode_frame(more, V3)) is None  # other length
    bad = bytearray(frames[0])
    bad[8] += 1  # the marker set count
    assert layout.decode(bytes(bad)) is None
    bad = bytearray(frames[0])
    bad[2] += 1  # the header's size
    assert layout.decode(bytes(bad)) is None


# ---------------------------------------------------------------------------------------- generated frames


def _frame(number: int, ids: list[int], occluded: list[bool], n_sets: int, n_bodies: int, rng) -> nm.FrameOfData:
    lm = np.zeros(len(ids), nm.MARKER_DTYPE)
    lm["id"] = ids
    lm["pos"] = rng.normal(0.0, 1.0, (len(ids), 3))
    lm["params"] = [nm.OCCLUDED | nm.HAS_MODEL if o else nm.HAS_MODEL for o in occluded]
    rb = np.zeros(n_bodies, nm.RIGID_BODY_DTYPE)
    rb["id"] = np.arange(1, n_bodies + 1)
    sets = tuple(nm.MarkerSet(name, rng.normal(0.0, 1.0, (k, 3)).astype(np.float32))
                 for name, k in (("Body", 3), ("Loose", 2), ("all", 5))[:n_sets])
    return nm.FrameOfData(number, sets, np.zeros((0, 3), np.float32), nm.RigidBodies(rb), (), (), nm.Markers(lm),
                          (), (), 0, 0, number / 360.0, number, number + 1, number + 2)


DEFS = nm.ModelDefinitions((
    nm.MarkerSetDescription("Body", ("a", "b", "c")), nm.MarkerSetDescription("Loose", ("p", "q")),
    nm.RigidBodyDescription("Body", 1, -1, (0.0, 0.0, 0.0), np.zeros((3, 3), np.float32), (0, 0, 0x0A0B)),
))
# labeled marker ids: Body's markers 1..3 (and 4: beyond its rows), the active id 0x0A0B, an unlabeled
# marker (model 0) and a model the definitions do not name (9)
IDS = [(1 << 16) | 1, (1 << 16) | 2, (1 << 16) | 3, (1 << 16) | 4, 0x0A0B, 5, (9 << 16) | 1]


@st.composite
def _streams(draw):
    version = draw(st.sampled_from([V3, V40, V41]))
    seed = draw(st.integers(0, 2**16))
    rng = np.random.default_rng(seed)
    steps = draw(st.lists(st.tuples(
        st.lists(st.sampled_from(range(len(IDS))), max_size=6),  # which ids (repeats allowed)
        st.integers(0, 63),  # occlusion bits
        st.integers(0, 3), st.integers(0, 2),  # marker sets, rigid bodies
        st.integers(1, 4),  # how many frames keep this layout and these ids
        st.sampled_from(["ok", "ok", "ok", "truncate", "flip", "inf", "repeat", "back"]),
        st.integers(0, 10_000),
    ), min_size=1, max_size=8))
    packets, number = [], 100
    for picks, bits, n_sets, n_bodies, times, damage, where in steps:
        ids = [IDS[i] for i in picks]
        occluded = [bool(bits >> (k % 6) & 1) for k in range(len(ids))]
        for _ in range(times):
            number += 1
            frame = _frame(number, ids, occluded, n_sets, n_bodies, rng)
            packet = ne.encode_frame(frame, version)
            packets.append(packet)
        if damage == "truncate":
            packets.append(packet[: where % len(packet)])
        elif damage == "flip":
            bad = bytearray(packet)
            bad[where % len(bad)] ^= 1 << (where % 8)
            packets.append(bytes(bad))
        elif damage == "inf" and ids:
            lm = frame.labeled_markers.records.copy()
            lm["pos"][where % len(ids), where % 3] = np.inf if where % 2 else -np.inf
            number += 1
            packets.append(ne.encode_frame(dataclasses.replace(frame, frame_number=number,
                                                               labeled_markers=nm.Markers(lm)), version))
        elif damage == "repeat":
            packets.append(packet)
        elif damage == "back":
            number -= 3
    defs_at = draw(st.integers(0, len(packets)))
    return version, packets, defs_at


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_streams())
def test_session_fast_path_equals_general_on_generated_streams(stream):
    version, packets, defs_at = stream
    defs = ne.encode_model_definitions(DEFS, version)
    seq = [(p, k / 360.0) for k, p in enumerate(packets)]
    seq.insert(defs_at, (defs, defs_at / 360.0))
    _feed_both(seq, version=version, names_wait_s=0.5 / 360.0)


def test_generated_stream_takes_the_fast_path():
    rng = np.random.default_rng(1)
    ids = [(1 << 16) | 1, (1 << 16) | 2, 0x0A0B, 5]
    packets = [(ne.encode_frame(_frame(n, ids, [False, True, False, False], 2, 1, rng), V41), n / 360.0)
               for n in range(1, 20)]
    packets.insert(0, (ne.encode_model_definitions(DEFS, V41), 0.0))
    fast, _ = _feed_both(packets, version=V41)
    assert fast._gather is not None and fast._decoded_by is not None
    assert fast.counters["unnamed"] == 0 and fast.counters["frames_of_data"] == 19


@pytest.mark.parametrize("first", ["with end tag", "without end tag"])
def test_kept_placement_survives_a_frame_of_another_length(first):
    """Frames alike up to their labeled markers but of two lengths (Motive's optional 4-byte end tag here; a 4.0
    frame with or without its precision stamp is another case) share one kept placement. Rows that no marker
    fills (marker 1 of the occluded take is absent) must stay NaN in both: the placement once read them past the
    end of the packet it was made for (IndexError from a shorter packet, other bytes of a longer one)."""
    if not DATA.is_dir():
        pytest.skip(f"real NatNet traffic not found at {DATA}")
    frame = nd.decode((DATA / "mocapframe_packet_occluded_v3.bin").read_bytes(), V3)
    tags = [True, True, True, False, False, True, False] if first == "with end tag" else \
        [False, False, False, True, True, False, True]
    packets = [(ne.encode_frame(dataclasses.replace(frame, frame_number=frame.frame_number + k), V3, end_tag=tag),
                k / 120.0) for k, tag in enumerate(tags)]
    fast, _ = _feed_both(packets, version=V3, names_wait_s=0.0)
    assert fast._gather is not None  # the kept placement ran
    assert fast.counters["frames_of_data"] == len(tags) and fast.counters["malformed"] == 0
