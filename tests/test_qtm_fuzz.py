"""QTM RT decoder fuzzing: random, truncated and bit-flipped packets give a counted `DriverError`, nothing else."""

from __future__ import annotations

import struct

import numpy as np
import pytest
import qtm_server as srv
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from livelaban.drivers import qtm_protocol as qp
from livelaban.drivers.qtm_session import QtmSession

from livelaban.errors import DriverError

QRTPacket = pytest.importorskip("qtm_rt.packet").QRTPacket

SCRIPT = srv.make_script(n_frames=8, n_markers=5)
LABELS = qp.Parameters("1.22", 200.0, "+Z", SCRIPT.labels)
FAST = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _valid(kind: int, k: int) -> bytes:
    comps = [srv.component_3d(kind, SCRIPT.positions_mm[k], SCRIPT.residuals_mm[k], drop=k, oos=1)]
    return srv.data_packet(SCRIPT.numbers[k], SCRIPT.timestamps_us[k], comps)


VALID = [_valid(kind, k) for kind in (1, 2, 9, 10) for k in range(len(SCRIPT.numbers))]


def _session(kind: int = 1) -> QtmSession:
    session = QtmSession(component=qp.ComponentType(kind))
    session.set_parameters(LABELS)
    return session


def _decode_or_driver_error(payload: bytes) -> qp.DataPacket | None:
    try:
        return qp.decode_data(payload)
    except DriverError:
        return None


@FAST
@given(st.binary(max_size=400))
def test_random_bytes_only_malformed(data):
    _decode_or_driver_error(data)
    try:
        qp.decode_datagram(data)
    except DriverError:
        pass
    try:
        qp.decode_parameters(data)
    except DriverError:
        pass


@FAST
@given(st.sampled_from(range(len(VALID))), st.data())
def test_truncated_packets_are_malformed(i, data):
    wire = VALID[i]
    cut = data.draw(st.integers(0, len(wire) - 1))
    try:
        qp.decode_datagram(wire[:cut])
    except qp.MalformedPacket:
        pass
    else:
        raise AssertionError(f"a datagram cut to {cut} of {len(wire)} bytes decoded")
    if cut >= 8:
        assert _decode_or_driver_error(wire[8:cut]) is None


@FAST
@given(st.sampled_from(range(len(VALID))), st.lists(st.integers(0, 10_000), min_size=1, max_size=8))
def test_bit_flipped_packets_decode_or_count(i, flips):
    wire = bytearray(VALID[i])
    for f in flips:
        bit = f % (8 * len(wire))
        wire[bit // 8] ^= 1 << (bit % 8)
    kind = (1, 2, 9, 10)[i // len(SCRIPT.numbers)]
    session = _session(kind)
    try:
        packets = qp.decode_datagram(bytes(wire))
    except qp.MalformedPacket:
        return
    for p in packets:
        frames = session.feed(p, 0.0)  # never raises: a bad packet is counted
        for f in frames:
            assert f.positions.dtype == np.float32 and f.positions.shape[1] == 3
            assert not np.isinf(f.positions).any()
    c = session.counters
    assert c["packets"] == len(packets)
    n_data = sum(p.type == qp.PacketType.DATA for p in packets)
    assert c["data_packets"] + c["other"] + c["malformed"] >= n_data  # each data packet lands in one count
    if len(packets) == 1 and n_data == 1:
        assert c["data_packets"] + c["other"] + c["malformed"] == 1


@FAST
@given(st.integers(0, 12), st.binary(max_size=300))
def test_session_feed_of_any_packet_never_raises(kind, data):
    for component in (1, 2):
        session = _session(component)
        session.feed(qp.Packet(kind, data), 1.0)
        assert session.counters["packets"] == 1


@FAST
@given(st.lists(st.binary(max_size=120), max_size=12), st.booleans())
def test_stream_reader_on_random_chunks_only_malformed(chunks, lead_with_valid):
    reader = qp.PacketReader()
    stream = ([VALID[0]] if lead_with_valid else []) + chunks
    session = _session()
    for chunk in stream:
        try:
            packets = reader.feed(chunk)
        except qp.MalformedPacket:
            break
        for p in packets:
            session.feed(p, 0.0)


@FAST
@given(st.lists(st.sampled_from(range(len(VALID))), min_size=1, max_size=6), st.data())
def test_stream_reader_reassembles_any_split(order, data):
    stream = b"".join(VALID[i] for i in order)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=10)))
    reader = qp.PacketReader()
    got: list[qp.Packet] = []
    prev = 0
    for c in cuts + [len(stream)]:
        got += reader.feed(stream[prev:c])
        prev = c
    assert [encode(p) for p in got] == [VALID[i] for i in order]


def encode(p: qp.Packet) -> bytes:
    return qp.encode_packet(p.type, p.data)


# ------------------------------------------------------------- our decoder against qtm-rt's QRTPacket

_RECORD = {1: "<3f", 9: "<4f", 2: "<3fI", 10: "<3fIf"}  # per marker, as client/index.md lays out each 3D type
_OTHER_TYPES = [3, 4, 5, 6, 7, 8, 11, 12, 13, 14, 15, 16, 17, 18, 19]  # components qtm-rt indexes but we skip
_f32 = st.integers(0, 2**32 - 1).map(lambda bits: struct.unpack("<f", struct.pack("<I", bits))[0])  # any bits


@st.composite
def _component(draw, kind):
    if kind not in _RECORD:
        body = draw(st.binary(max_size=40))
        return struct.pack("<Ii", 8 + len(body), kind) + body, None
    n = draw(st.integers(0, 24))
    xyz = draw(st.lists(st.tuples(_f32, _f32, _f32), min_size=n, max_size=n))
    ids = draw(st.lists(st.integers(0, 2**31 - 1), min_size=n, max_size=n))  # qtm-rt reads ids as int32
    res = draw(st.lists(_f32, min_size=n, max_size=n))
    drop, oos = draw(st.integers(0, 1000)), draw(st.integers(0, 1000))  # per thousand (qtm-rt: int16)
    records = []
    for j in range(n):
        values = [*xyz[j]] + ([ids[j]] if kind in (2, 10) else []) + ([res[j]] if kind in (9, 10) else [])
        records.append(struct.pack(_RECORD[kind], *values))
    body = struct.pack("<IHH", n, drop, oos) + b"".join(records)
    return struct.pack("<Ii", 8 + len(body), kind) + body, (n, drop, oos)


@st.composite
def _data_packet(draw):
    kinds = draw(st.lists(st.sampled_from([1, 2, 9, 10] + _OTHER_TYPES), min_size=1, max_size=5, unique=True))
    comps = [draw(_component(k)) for k in kinds]
    stamp, number = draw(st.integers(-2**63, 2**63 - 1)), draw(st.integers(0, 2**32 - 1))
    payload = struct.pack("<qII", stamp, number, len(comps)) + b"".join(c for c, _ in comps)
    return struct.pack("<ii", 8 + len(payload), 3) + payload, dict(zip(kinds, (i for _, i in comps)))


@FAST
@given(_data_packet())
def test_decoder_equals_qtm_rt_on_generated_packets(generated):
    """Packets of 1-5 components (the four 3D types with any float bits, ids, residuals and rates, and others
    stepped over): `decode_data` reads the same time, number, marker counts, rates, positions (NaN where qtm-rt
    reads NaN, bit patterns aside), ids and residuals as qtm-rt's `QRTPacket`."""
    wire, infos = generated
    (packet,) = qp.decode_datagram(wire)
    ours = qp.decode_data(packet.data)
    theirs = QRTPacket(wire[8:])
    assert (ours.timestamp_us, ours.frame_number) == (theirs.timestamp, theirs.framenumber)
    assert [c.type for c in ours.components] == list(infos)
    getters = {1: theirs.get_3d_markers, 9: theirs.get_3d_markers_residual, 2: theirs.get_3d_markers_no_label,
               10: theirs.get_3d_markers_no_label_residual}
    for kind, getter in getters.items():
        m = ours.markers(qp.ComponentType(kind))
        got = getter()
        if kind not in infos:
            assert m is None and got is None
            continue
        info, markers = got
        assert (m.n_markers, m.drop_rate, m.out_of_sync_rate) == infos[kind] == tuple(info)
        xyz = np.array([[p.x, p.y, p.z] for p in markers], np.float32).reshape(-1, 3)
        np.testing.assert_array_equal(m.positions, xyz)  # NaN equal to NaN, inf to inf, -0.0 to 0.0
        assert np.array_equal(np.signbit(m.positions), np.signbit(xyz))
        if kind in (2, 10):
            assert m.ids.tolist() == [p.id for p in markers]
        if kind in (9, 10):
            np.testing.assert_array_equal(m.residuals, np.array([p.residual for p in markers], np.float32))
