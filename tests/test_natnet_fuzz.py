"""NatNet decoder and session under random, truncated and bit-flipped input: only counted skips come out."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from livelaban.drivers import natnet_decode as nd
from livelaban.drivers import natnet_encode as ne
from livelaban.drivers import natnet_messages as nm
from livelaban.drivers.natnet_session import NatNetSession, layouts_from

from livelaban.errors import DriverError

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "natnet" / "test_data"
VERSIONS = tuple(nm.Version(*v) for v in ((3, 0), (3, 1), (4, 0), (4, 1), (4, 2), (4, 3)))  # 4.3: newer than known
FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _real_packets() -> list[bytes]:
    if not DATA.is_dir():
        return []
    packets = [p.read_bytes() for p in sorted(DATA.glob("*.bin"))]
    # the frames and definitions also in the 4.0 and 4.1 layouts, so that the sized sections get fuzzed too
    for name in ("mocapframe_packet_v3.bin", "mocapframe_packet_occluded_v3.bin"):
        frame = nd.decode((DATA / name).read_bytes(), nm.Version(3))
        packets += [ne.encode_frame(frame, v) for v in (nm.Version(4, 0), nm.Version(4, 1))]
    defs = nd.decode((DATA / "modeldef_packet_v3.bin").read_bytes(), nm.Version(3))
    packets += [ne.encode_model_definitions(defs, v) for v in (nm.Version(4, 0), nm.Version(4, 1), nm.Version(4, 2))]
    return packets


REAL = _real_packets()
needs_data = pytest.mark.skipif(not REAL, reason=f"real NatNet packets not found at {DATA}")


def _decode_all_ways(packet: bytes) -> None:
    """Every public decoding entry point, every version: a message or a DriverError, nothing else."""
    for version in VERSIONS:
        try:
            nd.decode(packet, version)
        except DriverError:
            pass
    for fn in (nd.detect_frame_version, nd.decode_model_definitions):
        try:
            fn(packet)
        except DriverError:
            pass


def _with_header(payload: bytes, message_id: int) -> bytes:
    return message_id.to_bytes(2, "little") + len(payload).to_bytes(2, "little") + payload


@FUZZ
@given(st.binary(max_size=600))
def test_random_bytes(data):
    _decode_all_ways(data)


@FUZZ
@given(st.sampled_from([0, 1, 3, 5, 7, 12, 13, 14, 100]), st.binary(max_size=600))
def test_random_payloads_behind_a_consistent_header(message_id, payload):
    _decode_all_ways(_with_header(payload, message_id))


@needs_data
@FUZZ
@given(st.data())
def test_truncated_real_packets(data):
    packet = data.draw(st.sampled_from(REAL))
    n = data.draw(st.integers(0, len(packet)))
    _decode_all_ways(packet[:n])
    if n >= 4:  # the header's size made consistent with the cut: the payload itself ends early
        _decode_all_ways(_with_header(packet[4:n], int.from_bytes(packet[:2], "little")))


@needs_data
@FUZZ
@given(st.data())
def test_bit_flipped_real_packets(data):
    packet = bytearray(data.draw(st.sampled_from(REAL)))
    for _ in range(data.draw(st.integers(1, 8))):
        bit = data.draw(st.integers(0, 8 * len(packet) - 1))
        packet[bit // 8] ^= 1 << (bit % 8)
    _decode_all_ways(bytes(packet))


class _Expected:
    """How many frames the session owes for one frame of data, from its public state (names wait 0).

    With definitions: one per labeled performer of `layouts_from(definitions)` plus one per marker set section
    of the frame that names a marker set performer. Before them (the fallback): one per model id seen so far
    with a marker id >= 1 in an accepted frame (the fallback's `modelID` performers).
    """

    def __init__(self) -> None:
        self.fallback_models: set[int] = set()

    def count(self, session: NatNetSession, frame: nm.FrameOfData) -> int:
        if session.definitions is not None:
            layouts = layouts_from(session.definitions)
            labeled = sum(lay.asset_id is not None for lay in layouts.values())
            sets = sum(1 for ms in frame.marker_sets
                       if ms.name in layouts and layouts[ms.name].asset_id is None)
            return labeled + sets
        lm = frame.labeled_markers
        for model in set(lm.model_ids.tolist()) - {0}:
            if int(lm.marker_ids[lm.model_ids == model].max()) >= 1:
                self.fallback_models.add(model)
        return len(self.fallback_models)


def _message_id(packet: bytes) -> int | None:
    """The id of a datagram whose header is consistent with its length, else None."""
    if len(packet) < 4 or int.from_bytes(packet[2:4], "little") != len(packet) - 4:
        return None
    return int.from_bytes(packet[:2], "little")


_SKIPS = ("malformed", "duplicates")


@needs_data
@FUZZ
@given(st.lists(st.tuples(st.sampled_from(range(len(REAL) or 1)), st.none() | st.integers(0, 700),
                          st.binary(max_size=3)), min_size=1, max_size=30))
def test_session_every_packet_yields_its_frames_or_a_counted_skip(steps):
    """A session fed mangled traffic (names wait 0: nothing is held). Each packet is exactly one of: a counted
    skip (malformed, duplicate) with no frame; a frame of data giving exactly the frames its performers are owed
    (none only when no performer exists yet); an accepted other message (server info, definitions, response,
    or one counted as `other`) giving no frame. Nothing is lost without a count."""
    session = NatNetSession(names_wait_s=0.0, max_held=8)
    expected = _Expected()
    for i, (k, cut, noise) in enumerate(steps):
        packet = bytearray(REAL[k][:cut])  # cut None: the whole packet
        if noise and len(packet) > 4:
            packet[4 + noise[0] % (len(packet) - 4)] ^= 0xFF
        packet = bytes(packet)
        before = dict(session.counters)
        frames = session.feed(packet, float(i))
        assert session.expire(float(i)) == []  # with no wait, nothing is ever left held
        delta = {key: session.counters[key] - before[key] for key in session.counters}
        assert delta["packets"] == 1
        assert all(v >= 0 for v in delta.values()) and delta["overflow"] == 0
        skipped = [key for key in _SKIPS if delta[key]]
        if skipped:
            assert len(skipped) == 1 and delta[skipped[0]] == 1 and frames == []
            if skipped[0] == "duplicates":  # a duplicate changes nothing else
                assert {key for key, v in delta.items() if v} == {"packets", "duplicates"}
            continue
        mid = _message_id(packet)
        assert mid is not None  # a packet whose header does not fit its length is malformed
        if mid == nm.MessageId.FRAME_OF_DATA:
            assert delta["frames_of_data"] == 1 and delta["other"] == 0
            frame = nd.decode(packet, session.version)
            owed = expected.count(session, frame)
            event(f"frame of data owing {min(owed, 2)}+ frames, {'with' if session.definitions else 'without'} names")
            assert len(frames) == owed, f"packet {i}: {len(frames)} frames for {owed} performers"
            assert {f.index for f in frames} <= {frame.frame_number}
            assert len({f.performer for f in frames}) == len(frames) or frame.marker_sets
        else:
            assert frames == [] and delta["frames_of_data"] == 0
            event(f"message {mid}")
            assert delta["other"] == (0 if mid in (1, 3, 5, 100) else 1)
            if mid == nm.MessageId.MODELDEF:
                assert session.definitions is not None
        for f in frames:
            info = session.streams[f.performer]
            f.check(info.n_markers)  # float32 [n, 3], no infinities
    assert session.counters["packets"] == len(steps)


@needs_data
@FUZZ
@given(st.lists(st.tuples(st.sampled_from(["frame", "repeat", "inf", "cut", "garbage", "defs", "info"]),
                          st.integers(0, 10_000), st.floats(0.0, 1.5)), min_size=1, max_size=40))
def test_session_with_a_names_wait_accounts_for_every_frame_of_data(steps):
    """Frames wait for the names (held, at most 3, the oldest dropped as overflow) among bad packets and late
    definitions: every frame of data accepted comes out (its decoded packet in the output) or is counted as
    overflow, or (an infinite position, found when it is named) as malformed; every other packet is a counted
    skip or a message."""
    # one NatNet version, as from one server: the real 3.0 packets
    frames_real = [(DATA / n).read_bytes() for n in ("mocapframe_packet_v3.bin", "mocapframe_packet_occluded_v3.bin")]
    defs_real = [(DATA / "modeldef_packet_v3.bin").read_bytes()]
    info = (DATA / "serverinfo_packet_v3.bin").read_bytes()
    frame = nd.decode(frames_real[0], nm.Version(3))
    lm = frame.labeled_markers.records.copy()
    lm["pos"][1, 0] = np.inf
    infinite = ne.encode_frame(nm.FrameOfData(**{**frame.__dict__, "labeled_markers": nm.Markers(lm)}), nm.Version(3))
    session = NatNetSession(names_wait_s=1.0, max_held=3)
    out, t, infinite_fed = [], 0.0, False
    for kind, r, dt in steps:
        t += dt
        if kind in ("frame", "repeat", "inf"):
            base = infinite if kind == "inf" else frames_real[r % len(frames_real)]
            number = int.from_bytes(base[4:8], "little") + (0 if kind == "repeat" else r)
            packet = base[:4] + number.to_bytes(4, "little") + base[8:]
        elif kind == "cut":
            base = frames_real[r % len(frames_real)]
            packet = base[: 4 + r % (len(base) - 4)]
        elif kind == "garbage":
            packet = bytes([7, 0, 3, 0, 1, 2, r % 256])
        else:
            packet = defs_real[r % len(defs_real)] if kind == "defs" else info
        before = dict(session.counters)
        got = session.feed(packet, t)
        delta = {key: session.counters[key] - before[key] for key in session.counters}
        out += got + session.expire(t)
        # a release (by this packet or the wait running out) may find an infinite frame held since: malformed
        releasing = delta["malformed"] == 0 or infinite_fed
        if kind in ("cut", "garbage"):
            assert delta["malformed"] == 1 and delta["frames_of_data"] == 0 and got == []
        elif kind in ("frame", "repeat", "inf"):
            assert delta["frames_of_data"] + delta["duplicates"] == 1
            assert releasing or kind == "inf"
            infinite_fed = infinite_fed or kind == "inf"
        else:
            assert delta["frames_of_data"] == 0 and releasing
    out += session.expire(t + 10.0)  # the wait runs out for whatever is still held
    c = session.counters
    delivered = len({id(f.data) for f in out})  # one decoded packet per frame of data turned into frames
    bad_packets = sum(kind in ("cut", "garbage") for kind, _, _ in steps)
    assert delivered + c["overflow"] + (c["malformed"] - bad_packets) == c["frames_of_data"]
    assert bad_packets <= c["malformed"] <= bad_packets + sum(kind == "inf" for kind, _, _ in steps)
    assert c["packets"] == len(steps)
    for f in out:
        f.check(session.streams[f.performer].n_markers)


def test_fuzz_finds_malformed_counts_as_such():
    """The skip is counted: a frame cut in half is malformed, not silently lost."""
    if not REAL:
        pytest.skip(f"real NatNet packets not found at {DATA}")
    frame = (DATA / "mocapframe_packet_v3.bin").read_bytes()
    session = NatNetSession(names_wait_s=0.0)
    assert session.feed(frame[:100], 0.0) == []
    assert session.counters["malformed"] == 1
    assert len(session.feed(frame, 0.1)) == 1
    assert session.feed(frame, 0.2) == []  # a duplicate: skipped, counted
    assert session.counters["duplicates"] == 1
