"""Hypothesis against the tracker decoders: random, truncated and bit-flipped records give counted skips only."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from livelaban.drivers import fob_protocol as fob
from livelaban.drivers import polhemus_protocol as ph
from livelaban.drivers import polhemus_stream as ps
from livelaban.drivers.tracker_sessions import FobSession, PolhemusSession

FUZZ = settings(max_examples=150, deadline=None)

FOB_MODES = ("position", "position_angles", "position_quaternion")


def _flock_records(mode: str, group: bool, n: int) -> list[bytes]:
    fmt = fob.FORMATS[mode]
    out = []
    for k in range(n):
        a = 1 + k % 3
        pos = (20.0 * math.sin(0.3 * k), -15.0 * math.cos(0.2 * k), 10.0 * math.sin(0.1 * k + 1))
        out.append(fob.encode_record(fmt, position_in=pos, angles_deg=(k % 180, -(k % 90), 3.0),
                                     quaternion=(0.5, 0.5, -0.5, 0.5), address=a if group else None))
    return out


def _liberty_records(n: int, out: ph.OutputList, tag: bytes = b"LY") -> list[bytes]:
    recs = []
    for k in range(n):
        r = ph.StationRecord(1 + k % 4, position=(30 * math.sin(k), -20 * math.cos(0.7 * k), 5.0 + k / 7),
                             euler_deg=(k % 360 - 180.0, 12.5, -3.25), quaternion=(0.6, 0.0, 0.8, 0.0),
                             timestamp_ms=1000 + 4 * k, frame_count=k, tag=tag)
        recs.append((ph.encode_binary if out.binary else ph.encode_ascii)(r, out))
    return recs


def _feed_split(decoder, data: bytes, cuts: list[int]) -> list:
    got = []
    last = 0
    for c in sorted(set(min(len(data), c) for c in cuts)) + [len(data)]:
        got += decoder.feed(data[last:c])
        last = c
    return got


def _mutate(records: list[bytes], ops, *, flips: bool) -> tuple[bytes, set[int]]:
    """Apply (index, kind, amount) ops to the records; returns the stream and the indices left intact."""
    recs = [bytearray(r) for r in records]
    hurt = set()
    extra: dict[int, bytes] = {}
    for idx, kind, amount in ops:
        i = idx % len(recs)
        if kind == "truncate":
            recs[i] = recs[i][: amount % max(1, len(recs[i]))]
            hurt.add(i)
        elif flips and kind == "flip" and recs[i]:
            bit = amount % (8 * len(recs[i]))
            recs[i][bit // 8] ^= 1 << (bit % 8)
            hurt.add(i)
        elif flips and kind == "garbage":
            extra[i] = bytes((amount * 37 + j * 101) % 256 for j in range(amount % 40 + 1))
            hurt.add(i)
    data = b"".join(bytes(extra.get(i, b"")) + bytes(r) for i, r in enumerate(recs))
    intact = {i for i in range(len(recs)) if not {i - 1, i, i + 1} & hurt and i + 1 < len(recs)}
    return data, intact


OPS = st.lists(st.tuples(st.integers(0, 10_000), st.sampled_from(["truncate", "flip", "garbage"]),
                         st.integers(0, 10_000)), max_size=8)
CUTS = st.lists(st.integers(0, 4000), max_size=12)


def _check_fob_conservation(d: fob.FobDecoder, n_bytes: int) -> None:
    c = d.counters
    assert c["records"] * d.size + c["garbage_bytes"] + d.pending == n_bytes
    assert c["resyncs"] <= c["malformed"] + 1


def _check_fob_records(recs, range_in: float = 36.0) -> None:
    for r in recs:
        assert all(math.isfinite(v) and abs(v) <= range_in for v in r.position_in)


# ------------------------------------------------------------------------------------------------- Flock


@FUZZ
@given(data=st.binary(max_size=2000), cuts=CUTS, mode=st.sampled_from(FOB_MODES), group=st.booleans())
def test_flock_random_bytes_are_counted_skips(data, cuts, mode, group):
    d = fob.FobDecoder(record=mode, group=group)
    recs = _feed_split(d, data, cuts)
    _check_fob_conservation(d, len(data))
    _check_fob_records(recs)
    if group:
        assert all(1 <= r.address <= fob.MAX_ADDRESS for r in recs)


@FUZZ
@given(ops=OPS, cuts=CUTS, mode=st.sampled_from(FOB_MODES), group=st.booleans())
def test_flock_truncated_records_never_invent_data(ops, cuts, mode, group):
    records = _flock_records(mode, group, 40)
    data, intact = _mutate(records, ops, flips=False)
    d = fob.FobDecoder(record=mode, group=group)
    got = _feed_split(d, data, cuts)
    truth = [fob.decode_record(r, fob.FORMATS[mode], group=group) for r in records]
    assert all(r in truth for r in got)  # a cut record is skipped, never glued to the next
    for i in intact:
        assert truth[i] in got
    _check_fob_conservation(d, len(data))
    whole = fob.FobDecoder(record=mode, group=group)
    assert whole.feed(data) == got  # the same records whatever the read sizes
    assert whole.counters == d.counters


@FUZZ
@given(ops=OPS, cuts=CUTS, mode=st.sampled_from(FOB_MODES), group=st.booleans())
def test_flock_bit_flips_and_garbage_are_counted_skips(ops, cuts, mode, group):
    records = _flock_records(mode, group, 40)
    data, intact = _mutate(records, ops, flips=True)
    d = fob.FobDecoder(record=mode, group=group, addresses=(1, 2, 3) if group else None)
    got = _feed_split(d, data, cuts)
    _check_fob_conservation(d, len(data))
    _check_fob_records(got)
    truth = [fob.decode_record(r, fob.FORMATS[mode], group=group) for r in records]
    for i in intact:
        assert truth[i] in got


@FUZZ
@given(data=st.binary(max_size=1500), cuts=CUTS, birds=st.integers(1, 4))
def test_flock_session_turns_any_bytes_into_frames_or_counts(data, cuts, birds):
    s = FobSession(birds=birds, record="position_quaternion")
    frames = []
    last = 0
    for c in sorted(set(min(len(data), c) for c in cuts)) + [len(data)]:
        frames += s.feed(data[last:c], 1.0)
        last = c
    for f in frames:
        assert f.positions.shape == (birds, 3) and f.positions.dtype == np.float32
        assert not np.isinf(f.positions).any()
    assert s.all_counters()["records"] >= len(frames)


# ----------------------------------------------------------------------------------------------- Polhemus


LIB_OUT = ph.OutputList.make((2, 7, 8, 9, 0))
FASTRAK_OUT = ph.OutputList.make((2, 11, 0), model="fastrak")


def _check_ph_conservation(d: ps.PolhemusDecoder, n_bytes: int) -> None:
    c = d.counters
    per = ph.HEADER_BYTES[d.output.model] + d.output.payload_bytes
    assert c["records"] * per + c["garbage_bytes"] + c["other_bytes"] + d.pending == n_bytes


def _check_ph_records(recs) -> None:
    for r in recs:
        assert all(math.isfinite(v) for v in r.position)
        assert 1 <= r.station <= 16


@FUZZ
@given(data=st.binary(max_size=2000), cuts=CUTS, out=st.sampled_from([LIB_OUT, FASTRAK_OUT]),
       tagged=st.booleans())
def test_polhemus_random_bytes_are_counted_skips(data, cuts, out, tagged):
    if tagged:  # random bytes behind real headers reach the payload checks, not just the tag search
        data = b"".join(b"LY\x01C\x00\x00\x25\x00" + data[i : i + 40] for i in range(0, len(data), 40))
    d = ps.PolhemusDecoder(out)
    recs = _feed_split(d, data, cuts)
    _check_ph_conservation(d, len(data))
    _check_ph_records(recs)


@FUZZ
@given(ops=OPS, cuts=CUTS, out=st.sampled_from([LIB_OUT, FASTRAK_OUT]), tag=st.sampled_from(ph.TAGS))
def test_polhemus_truncated_records_recover_every_intact_one(ops, cuts, out, tag):
    records = _liberty_records(40, out, tag)
    data, intact = _mutate(records, ops, flips=False)
    d = ps.PolhemusDecoder(out)
    got = _feed_split(d, data, cuts)
    truth = [ph.decode_payload(r[ph.HEADER_BYTES[out.model]:], out, station=r[2] if out.model == "liberty"
                               else r[1] - 0x30, tag=tag if out.model == "liberty" else b"") for r in records]
    for i in intact:
        assert truth[i] in got
    assert len(got) <= len(records)
    _check_ph_conservation(d, len(data))
    whole = ps.PolhemusDecoder(out)
    assert whole.feed(data) == got and whole.counters == d.counters


@FUZZ
@given(ops=OPS, cuts=CUTS, out=st.sampled_from([LIB_OUT, FASTRAK_OUT]))
def test_polhemus_bit_flips_and_garbage_are_counted_skips(ops, cuts, out):
    records = _liberty_records(40, out)
    data, _ = _mutate(records, ops, flips=True)
    d = ps.PolhemusDecoder(out)
    got = _feed_split(d, data, cuts)
    _check_ph_conservation(d, len(data))
    _check_ph_records(got)


ASCII_OUT = ph.OutputList.make((2, 7, 8, 9, 1), binary=False)
FASTRAK_ASCII = ph.OutputList.make((2, 11, 1), model="fastrak", binary=False)


@FUZZ
@given(ops=OPS, cuts=CUTS, out=st.sampled_from([ASCII_OUT, FASTRAK_ASCII]))
def test_polhemus_ascii_lines_mutated(ops, cuts, out):
    records = _liberty_records(30, out)
    data, intact = _mutate(records, ops, flips=True)
    d = ps.PolhemusDecoder(out)
    got = _feed_split(d, data, cuts)
    _check_ph_records(got)
    truth = [ph.decode_ascii_line(r[:-2], out) for r in records]
    for i in intact:
        assert truth[i] in got
    assert d.counters["records"] == len(got)


@FUZZ
@given(data=st.binary(max_size=1500), cuts=CUTS, stations=st.integers(1, 4), binary=st.booleans())
def test_polhemus_session_turns_any_bytes_into_frames_or_counts(data, cuts, stations, binary):
    s = PolhemusSession(stations=stations, binary=binary)
    frames = []
    last = 0
    for c in sorted(set(min(len(data), c) for c in cuts)) + [len(data)]:
        frames += s.feed(data[last:c], 2.0)
        last = c
    for f in frames:
        assert f.positions.shape == (stations, 3) and not np.isinf(f.positions).any()
        assert math.isfinite(f.t_s)
