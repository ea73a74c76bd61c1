"""The Liberty binary fast path (`polhemus_protocol.CycleLayout`, `PolhemusSession.feed`) equals the general
record-by-record path bit for bit: frames, records, counters, held bytes, on emulator output and on generated
streams with garbage, truncations, bit flips, changed headers, non-finite values and frame-count changes."""

from __future__ import annotations

import math
import struct

import pytest
from emulators import PolhemusCore
from hypothesis import given, settings
from hypothesis import strategies as st
from livelaban.drivers import polhemus_protocol as ph
from livelaban.drivers import polhemus_stream as ps
from livelaban.drivers.tracker_sessions import PolhemusSession

from livelaban.errors import ConfigError


class _Counting:
    """Wraps a session's `CycleLayout` to count the cycles the fast path took."""

    def __init__(self, layout: ps.CycleLayout) -> None:
        self.layout, self.cycles = layout, 0
        self.stations, self.cycle_bytes = layout.stations, layout.cycle_bytes

    def read(self, data):
        got = self.layout.read(data)
        self.cycles += len(got)
        return got


def _pair(**kw) -> tuple[PolhemusSession, PolhemusSession]:
    fast, general = PolhemusSession(**kw), PolhemusSession(**kw)
    assert fast._cycles is not None
    fast._cycles = _Counting(fast._cycles)
    general._cycles = None  # the record-by-record path only
    return fast, general


def _key(f) -> tuple:
    return (f.index, f.t_s, f.recv_s, f.positions.dtype, f.positions.shape, f.positions.tobytes(), f.performer,
            f.records)


def _run(session: PolhemusSession, chunks: list[bytes]) -> tuple[list, dict, int, str | None]:
    frames = []
    for k, c in enumerate(chunks):
        frames += session.feed(c, 10.0 + k)
    return [_key(f) for f in frames], session.all_counters(), session.decoder.pending, session.decoder.last_error


def _same(chunks: list[bytes], **kw) -> int:
    fast, general = _pair(**kw)
    a, b = _run(fast, chunks), _run(general, chunks)
    assert a == b
    return fast._cycles.cycles


def _emulated(n_cycles: int, stations: int, items: tuple[int, ...], tag: bytes, centimetres: bool) -> list[bytes]:
    core = PolhemusCore(stations=stations, tag=tag, rate_hz=240.0)
    cmd = b"F1\r" + (b"U1\r" if centimetres else b"U0\r") + b"O*," + ",".join(map(str, items)).encode() + b"\r"
    core.receive(cmd + b"C\r", 0.0)
    return [core.tick((k + 0.5) / 240.0) for k in range(n_cycles)]


@pytest.mark.parametrize("stations,items,tag,cm", [
    (4, (2, 7, 8, 9), b"LY", True), (1, (2, 8), b"PA", False), (3, (3, 4, 9), b"LU", True),
    (2, (2, 6, 7, 10, 11), b"LY", True), (16, (2,), b"LY", False),
])
def test_fast_path_equals_general_path_on_emulator_output(stations, items, tag, cm):
    chunks = _emulated(120, stations, items + (0,), tag, cm)
    assert all(chunks)
    taken = _same(chunks, stations=stations, items=items, centimetres=cm)
    assert taken == 120  # every cycle went the fast way
    data = b"".join(chunks)  # the same bytes in other splits: several cycles per read, cycles cut midway
    for size in (7, 45 * stations - 1, 3 * len(chunks[0]), len(data)):
        _same([data[i:i + size] for i in range(0, len(data), size)], stations=stations, items=items, centimetres=cm)


def test_fast_path_frames_carry_the_device_values():
    chunks = _emulated(10, 2, (2, 7, 8, 9, 0), b"LY", True)
    s = PolhemusSession(stations=2)
    frames = [f for c in chunks for f in s.feed(c, 5.0)]
    assert [f.index for f in frames] == list(range(10))
    assert frames[3].t_s == round(3 * 1000.0 / 240.0) / 1000.0
    rec = frames[3].records[1]
    assert rec == ph.decode_payload(chunks[3][53:98], s.output, station=2, tag=b"LY") and rec.station == 2
    assert frames[3].positions[1].tolist() == pytest.approx(
        [rec.position[0] * 0.01, -rec.position[1] * 0.01, -rec.position[2] * 0.01], rel=1e-6)
    assert hash(rec) == hash(ph.StationRecord(**rec.__dict__))


def test_cycle_layout_refuses_what_it_cannot_read():
    with pytest.raises(ConfigError, match="ASCII"):
        ps.CycleLayout(ph.OutputList.make((2, 1), binary=False), (1,))
    with pytest.raises(ConfigError, match="fastrak"):
        ps.CycleLayout(ph.OutputList.make((2, 0), model="fastrak"), (1,))
    with pytest.raises(ConfigError, match="17"):
        ps.CycleLayout(ph.OutputList.make((2, 0)), (1, 17))
    assert PolhemusSession(stations=2, binary=False)._cycles is None


OUT = ph.OutputList.make((2, 7, 8, 9, 0))


def _record(k: int, station: int, command: int, error: int, tag: bytes, count: int, pos) -> bytes:
    rec = ph.StationRecord(station, command=command, error=error, position=pos, quaternion=(0.6, 0.0, 0.8, 0.0),
                           timestamp_ms=1000 + 4 * k, frame_count=count, tag=tag)
    return ph.encode_binary(rec, OUT)


FLOAT = st.one_of(st.floats(-300, 300, width=32), st.sampled_from([math.inf, -math.inf, math.nan, 3.4e38]))
RECORD = st.fixed_dictionaries({
    "station": st.sampled_from([1, 1, 2, 3, 5]), "command": st.sampled_from([67, 67, 67, 80, 81]),
    "error": st.sampled_from([0, 0, 0x20, 69]), "tag": st.sampled_from([b"LY", b"LY", b"PA", b"LU"]),
    "count_step": st.sampled_from([0, 0, 0, 1]), "pos": st.tuples(FLOAT, FLOAT, FLOAT),
    "damage": st.sampled_from(["none"] * 6 + ["truncate", "flip", "garbage", "space", "reserved", "size"]),
    "amount": st.integers(0, 200), "same": st.booleans(),
})


def _stream(records: list[dict], stations: int) -> bytes:
    """Mostly clean cycles of `stations` stations (each dict either a clean record in order or as drawn)."""
    out, count = bytearray(), 0
    for k, r in enumerate(records):
        station = 1 + k % stations
        if station == 1:
            count += 1
        count += r["count_step"]
        if r["same"]:
            data = bytearray(_record(k, station, 67, 0, b"LY", count, (1.5 * k, -2.0, 30.0 + station)))
        else:
            data = bytearray(_record(k, r["station"], r["command"], r["error"], r["tag"], count, r["pos"]))
        a = r["amount"]
        if r["damage"] == "truncate":
            data = data[: a % len(data)]
        elif r["damage"] == "flip":
            data[a % len(data)] ^= 1 << (a % 8)
        elif r["damage"] == "garbage":
            data[a % (len(data) + 1):a % (len(data) + 1)] = bytes([a % 256]) * (1 + a % 5)
        elif r["damage"] == "space":
            data[-1] = a % 256
        elif r["damage"] == "reserved":
            data[5] = a % 256
        elif r["damage"] == "size":
            struct.pack_into("<H", data, 6, a)
        out += data
    return bytes(out)


def _split(data: bytes, cuts) -> list[bytes]:
    """`data` cut at the offsets `cuts` (clipped to its length), as reads might deliver it."""
    bounds = sorted(set(min(len(data), c) for c in cuts)) + [len(data)]
    chunks, last = [], 0
    for c in bounds:
        chunks.append(data[last:c])
        last = c
    return chunks


@settings(max_examples=200, deadline=None)
@given(records=st.lists(RECORD, min_size=1, max_size=40), stations=st.integers(1, 3),
       cuts=st.lists(st.integers(0, 2500), max_size=12))
def test_fast_path_equals_general_path_on_damaged_streams(records, stations, cuts):
    data = _stream(records, stations)
    _same(_split(data, cuts), stations=stations)
    _same([data], stations=stations)


@settings(max_examples=100, deadline=None)
@given(data=st.binary(max_size=1200), stations=st.integers(1, 4), cuts=st.lists(st.integers(0, 1200), max_size=8))
def test_fast_path_equals_general_path_on_random_bytes(data, stations, cuts):
    clean = b"".join(_emulated(3, stations, (2, 7, 8, 9, 0), b"LY", True))
    for stream in (data, clean + data + clean, clean + data[:45] + clean):
        _same(_split(stream, cuts), stations=stations)
