"""osc:// decoders fuzzed: random, structured, mutated and truncated datagrams give frames or counted skips only."""

from __future__ import annotations

import copy
import logging
import math
import struct
from contextlib import nullcontext
from unittest import mock

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from livelaban.drivers.osc_codec import (
    FAST_TAGS,
    MAX_DEPTH,
    TYPE_TAGS,
    MalformedPacket,
    decode_message,
    split_packet,
)
from livelaban.drivers.osc_in import MarkerAssembler
from livelaban.drivers.vmc import VmcAssembler
from livelaban.drivers.vmc_skeleton import HUMAN_BONES
from pythonosc import osc_message
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message_builder import OscMessageBuilder
from pythonosc.parsing import osc_types

FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
SKIPS = ("malformed", "bad_messages", "ignored", "unknown_bones", "new_markers", "empty", "duplicates",
         "other_performers")

ADDRESSES = ["/VMC/Ext/Bone/Pos", "/VMC/Ext/Root/Pos", "/VMC/Ext/OK", "/VMC/Ext/T", "/VMC/Ext/Blend/Val",
             "/livelaban/marker", "/livelaban/frame", "/livelaban/markers", "/x", "/VMC/Ext/Bone/Pos/"]
NAMES = list(HUMAN_BONES[:6]) + ["root", "Tail", "", "RWRA", "p"]

args = st.one_of(
    st.integers(-2**31, 2**31 - 1),
    st.floats(width=32, allow_nan=True, allow_infinity=True),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from(NAMES),
    st.text(st.characters(exclude_categories=("Cs",), exclude_characters="\x00"), max_size=8),
    st.binary(min_size=1, max_size=8),
    st.booleans(),
)


def _build_msg(address, values):
    b = OscMessageBuilder(address)
    for v in values:
        if isinstance(v, float):
            b.add_arg(v, "f" if not abs(v) > 3.4e38 else "d")  # NaN and inf go as float32 too
        else:
            b.add_arg(v)
    return b.build()


coord = st.floats(width=32, allow_nan=False, allow_infinity=False)
valid = st.one_of(  # well-formed poses and markers, so that frames come out too (huge values included)
    st.builds(lambda n, v: _build_msg("/VMC/Ext/Bone/Pos", [n, *v]), st.sampled_from(HUMAN_BONES[:12]),
              st.lists(coord, min_size=7, max_size=7)),
    st.builds(lambda n, v: _build_msg("/livelaban/marker", ["p", n, *v]), st.sampled_from(NAMES),
              st.lists(coord, min_size=3, max_size=3)),
    st.builds(lambda i: _build_msg("/livelaban/frame", ["p", i]), st.integers(-3, 3)),
    st.just(_build_msg("/VMC/Ext/OK", [1])),
)
messages = st.one_of(valid, st.builds(_build_msg, st.sampled_from(ADDRESSES), st.lists(args, max_size=10)))


def _bundle_of(contents):
    b = OscBundleBuilder(IMMEDIATELY)
    for c in contents:
        b.add_content(c)
    return b.build()


packets = st.recursive(messages, lambda inner: st.builds(_bundle_of, st.lists(inner, min_size=1, max_size=6)),
                       max_leaves=30)


def _assemblers():
    return [VmcAssembler(), MarkerAssembler()]


def _check_frames(asm, frames):
    for f in frames:
        info = asm.streams[f.performer]
        f.check(info.n_markers)  # float32 [n, 3], no infinities
        assert isinstance(f.index, int) and np.isfinite(f.t_s)


def _feed_one(asm, dgram):
    before = {k: asm.counters[k] for k in SKIPS if k in asm.counters}
    frames = asm.process(dgram, 1.0)
    _check_frames(asm, frames)
    skipped = any(asm.counters[k] > v for k, v in before.items())
    return frames, skipped


@FUZZ
@given(st.binary(max_size=512))
def test_random_bytes_are_counted_skips(data):
    for asm in _assemblers():
        frames, skipped = _feed_one(asm, data)
        assert frames == [] and asm.counters["packets"] == 1
        if not data.startswith(b"/"):
            assert asm.counters["malformed"] == 1  # not OSC at all
        elif not skipped:  # a valid message the assembler keeps for a frame to come (the contract below)
            m = osc_message.OscMessage(data)
            assert _kept(asm, m.address, list(m.params)), (m.address, m.params)


# ------------------------------------------------------------------ nothing is silently lost (the contract)
#
# A datagram that yields no frame and raises no skip counter is legitimate only if every message in it is one
# the assembler keeps for a frame still to come:
# - markers form: a valid /livelaban/marker (performer, name, three finite numbers) waits for its /frame;
# - VMC: a valid Bone/Pos of a humanoid bone waits for a delimiter; a valid Root/Pos or T is kept for the next
#   frame; /VMC/Ext/OK with nothing waiting closes nothing.
# Every other message (a /frame, a whole /markers frame, a bad or unknown one) yields a frame or a count. And
# what is kept is really kept: closing the frame right after (on a copy of the assembler) shows each marker or
# bone of the datagram, at its value (NaN only where the value is beyond float32; for VMC, or where a known
# parent bone is missing, counted as incomplete, or the stream carried positions too large to compose).

HUGE = 1e18  # positions up to this compose to finite float32 world positions


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(float(v))


def _valid_pose(params) -> bool:
    if len(params) < 8 or not isinstance(params[0], str) or not all(_is_number(v) for v in params[1:8]):
        return False
    n = math.sqrt(sum(float(v) * float(v) for v in params[4:8]))
    return n > 1e-6 and math.isfinite(n)


def _kept(asm, address: str, params: list) -> bool:
    """True if `asm` keeps this message for a frame to come (see above), by the protocol's rules alone."""
    if isinstance(asm, MarkerAssembler):
        return (address == "/livelaban/marker" and len(params) >= 5 and isinstance(params[0], str)
                and params[0] != "" and isinstance(params[1], str) and all(_is_number(v) for v in params[2:5]))
    if address == "/VMC/Ext/Bone/Pos":
        return _valid_pose(params) and params[0] in HUMAN_BONES
    if address == "/VMC/Ext/Root/Pos":
        return _valid_pose(params)
    if address == "/VMC/Ext/T":
        return len(params) >= 1 and _is_number(params[0])
    return address == "/VMC/Ext/OK"


def _flatten(content) -> list[tuple[str, list]]:
    """(address, params) of the messages of a built python-osc message or bundle, in order."""
    if isinstance(content, osc_message.OscMessage):
        return [(content.address, list(content.params))]
    return [m for c in content for m in _flatten(c)]


def _f32_row(xyz) -> np.ndarray:
    with np.errstate(over="ignore"):
        row = np.array([float(v) for v in xyz], dtype=np.float32)
    return row if np.isfinite(row).all() else np.full(3, np.nan, np.float32)


def _check_kept_markers(asm: MarkerAssembler, messages) -> None:
    last: dict[str, dict[str, np.ndarray]] = {}
    for _, params in messages:
        last.setdefault(params[0], {})[params[1]] = _f32_row(params[2:5])
    clone = copy.deepcopy(asm)
    for performer, markers in last.items():
        for index in (2**53, 2**53 - 1):  # a number the stream has not used (not a duplicate)
            frames = clone.process(_build_msg("/livelaban/frame", [performer, index]).dgram, 1.0)
            if frames:
                break
        assert len(frames) == 1, f"the markers of {performer!r} kept were not closed into a frame"
        names = clone.streams[performer].marker_names
        for name, row in markers.items():
            assert name in names, f"kept marker {name!r} of {performer!r} lost"
            np.testing.assert_array_equal(frames[0].positions[names.index(name)], row, err_msg=name)


def _check_kept_bones(asm: VmcAssembler, messages, huge: bool) -> None:
    bones = {params[0] for address, params in messages if address == "/VMC/Ext/Bone/Pos"}
    if not bones:
        return
    clone = copy.deepcopy(asm)
    incomplete = clone.counters["incomplete"]
    frames = clone.process(_build_msg("/VMC/Ext/OK", [1]).dgram, 1.0)
    assert len(frames) == 1, f"the bones kept ({sorted(bones)}) were not closed into a frame"
    if clone.counters["incomplete"] == incomplete and not huge:
        for name in bones:
            assert np.isfinite(frames[0].positions[HUMAN_BONES.index(name)]).all(), f"kept bone {name} lost"


def check_nothing_lost(asm, packet, state: dict) -> None:
    """Feed one built packet; if it gives no frame and no skip counter rose, every message in it must be kept
    (and is: see above). `state` carries, per assembler, whether positions beyond `HUGE` were sent."""
    messages = _flatten(packet)
    for address, params in messages:
        if address in ("/VMC/Ext/Bone/Pos", "/VMC/Ext/Root/Pos") and _valid_pose(params):
            state["huge"] = state.get("huge", False) or max(abs(float(v)) for v in params[1:4]) > HUGE
    frames, skipped = _feed_one(asm, packet.dgram)
    if frames or skipped:
        return
    lost = [(a, p[:4]) for a, p in messages if not _kept(asm, a, p)]
    assert not lost, f"{type(asm).__name__}: no frame, no count, yet these were not kept: {lost}"
    if isinstance(asm, MarkerAssembler):
        _check_kept_markers(asm, [(a, p) for a, p in messages if a == "/livelaban/marker"])
    else:
        _check_kept_bones(asm, messages, state.get("huge", False))


@settings(FUZZ, max_examples=150)
@given(st.lists(packets, min_size=1, max_size=6))
def test_structured_packets_give_valid_frames_or_counted_skips(stream):
    """Every packet gives frames (that pass `Frame.check`), or raises a skip counter, or is wholly kept for a
    frame to come, and then really kept (the contract above)."""
    for asm in _assemblers():
        state: dict = {}
        for p in stream:
            check_nothing_lost(asm, p, state)
        assert asm.counters["packets"] == len(stream) and asm.counters["malformed"] == 0


class _Forgetful(MarkerAssembler):
    """A MarkerAssembler that silently forgets every marker named "B": what the contract must catch."""

    def _put(self, performer, name, xyz):
        if name != "B":
            super()._put(performer, name, xyz)


def test_the_contract_catches_a_message_silently_lost():
    two = _bundle_of([_build_msg("/livelaban/marker", ["p", n, 1.0, 2.0, 3.0]) for n in ("A", "B")])
    check_nothing_lost(MarkerAssembler(), two, {})  # both kept: fine
    with pytest.raises(AssertionError, match="kept marker 'B'"):
        check_nothing_lost(_Forgetful(), two, {})
    frame = _build_msg("/livelaban/frame", ["p", 1.5])  # not a whole number: must be counted
    check_nothing_lost(MarkerAssembler(), frame, {})
    silent = MarkerAssembler()
    silent._bad = lambda params: None  # a bad message no longer counted
    with pytest.raises(AssertionError, match="not kept"):
        check_nothing_lost(silent, frame, {})
    bone = _build_msg("/VMC/Ext/Bone/Pos", ["Hips", 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0])
    check_nothing_lost(VmcAssembler(), bone, {})
    forgetful = VmcAssembler(fast=False)
    forgetful._pose = lambda m: None  # every pose dropped, uncounted
    with pytest.raises(AssertionError, match="were not closed"):
        check_nothing_lost(forgetful, bone, {})


@FUZZ
@given(packets, st.data())
def test_mutated_and_truncated_packets_never_raise(packet, data):
    dgram = bytearray(packet.dgram)
    for _ in range(data.draw(st.integers(0, 4))):
        i = data.draw(st.integers(0, len(dgram) - 1))
        dgram[i] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(0, len(dgram)))
    for asm in _assemblers():
        _feed_one(asm, bytes(dgram[:cut]))
        assert asm.counters["packets"] == 1


def _vmc_bundle():
    bones = []
    for k, name in enumerate(HUMAN_BONES[:20]):
        b = OscMessageBuilder("/VMC/Ext/Bone/Pos")
        for v in (name, 0.01 * k, 0.1, 0.0, 0.0, 0.0, 0.0, 1.0):
            b.add_arg(v)
        bones.append(b.build())
    ok = OscMessageBuilder("/VMC/Ext/OK")
    ok.add_arg(1)
    return _bundle_of(bones + [ok.build()])


def _element_ends(dgram):
    """Offsets at which the top-level bundle's elements end (a cut there leaves a valid shorter bundle)."""
    ends, i = {16}, 16
    while i < len(dgram):
        (size,) = struct.unpack_from(">i", dgram, i)
        i += 4 + size
        ends.add(i)
    return ends


def test_every_truncation_of_a_vmc_bundle_is_malformed_or_a_shorter_bundle():
    dgram = _vmc_bundle().dgram
    ends = _element_ends(dgram)
    vmc = VmcAssembler()
    for cut in range(len(dgram)):
        before = vmc.counters["malformed"]
        frames = vmc.process(dgram[:cut], 1.0)
        if cut in ends:
            assert vmc.counters["malformed"] == before, cut
        else:
            assert vmc.counters["malformed"] == before + 1 and frames == [], cut
    assert vmc.counters["malformed"] == len(dgram) - len(ends - {len(dgram)})


def test_hostile_framing_is_refused_fast():
    header = b"#bundle\x00" + b"\x00" * 7 + b"\x01"
    for size in (-4, -1, 0, 3, 1 << 30):  # python-osc's OscBundle loops forever on -4
        with pytest.raises(MalformedPacket):
            split_packet(header + struct.pack(">i", size) + b"/a\x00\x00")
    deep = b"/a\x00\x00"
    for _ in range(MAX_DEPTH + 1):
        deep = header + struct.pack(">i", len(deep)) + deep
    with pytest.raises(MalformedPacket, match="nested deeper"):
        split_packet(deep)
    for _ in range(2000):  # far beyond the recursion limit: refused, no RecursionError
        deep = header + struct.pack(">i", len(deep)) + deep
    with pytest.raises(MalformedPacket):
        split_packet(deep)
    with pytest.raises(MalformedPacket, match="type tags"):
        split_packet(b"/a\x00\x00,iS\x00" + b"\x00" * 8)  # S (symbol): python-osc would skip it silently
    with pytest.raises(MalformedPacket):
        split_packet(b"/a\x00\x00,s\x00\x00\xff\xfe\x00\x00")  # a string that is not UTF-8


def test_positions_beyond_float32_are_nan_not_inf():
    b = [_build_msg("/VMC/Ext/Bone/Pos", [n, 3e38, 3e38, 0.0, 0.0, 0.0, 0.0, 1.0]) for n in ("Hips", "Spine")]
    vmc = VmcAssembler()
    (frame,) = vmc.process(_bundle_of([*b, _build_msg("/VMC/Ext/OK", [1])]).dgram, 0.0)
    frame.check(len(HUMAN_BONES))
    assert np.isfinite(frame.positions[0]).all() and np.isnan(frame.positions[7]).all()  # Hips, Spine
    ma = MarkerAssembler(scale=1000.0)
    ma.process(_build_msg("/livelaban/marker", ["p", "A", 3e38, 0.0, 0.0]).dgram, 0.0)
    (frame,) = ma.process(_build_msg("/livelaban/frame", ["p", 0]).dgram, 0.0)
    assert np.isnan(frame.positions).all()


def test_no_warnings_leak_from_the_parser(caplog):
    rng = np.random.default_rng(99)
    base = _vmc_bundle().dgram
    with caplog.at_level(logging.WARNING):
        for _ in range(300):
            d = bytearray(base)
            for i in rng.integers(0, len(d), size=3):
                d[i] = int(rng.integers(0, 256))
            VmcAssembler().process(bytes(d), 0.0)
    assert caplog.records == []


# ------------------------------------------------------------------------- our message decoder vs python-osc's

typed_args = st.one_of(  # (value, OSC type tag) as OscMessageBuilder writes them
    st.tuples(st.integers(-2**31, 2**31 - 1), st.just("i")),
    st.tuples(st.integers(-2**63, 2**63 - 1), st.just("h")),
    st.tuples(st.floats(width=32), st.just("f")),
    st.tuples(st.floats(), st.just("d")),
    st.tuples(st.text(st.characters(exclude_categories=("Cs",), exclude_characters="\x00"), max_size=9),
              st.just("s")),
    st.tuples(st.booleans(), st.sampled_from(["T", "F"])).map(lambda vt: (vt[1] == "T", vt[1])),
    st.tuples(st.none(), st.just("N")),
    st.tuples(st.binary(min_size=1, max_size=9), st.just("b")),
    st.tuples(st.integers(0, 2**32 - 1), st.just("r")),
    st.tuples(st.tuples(*[st.integers(0, 255)] * 4), st.just("m")),
)
addresses = st.text(st.characters(exclude_categories=("Cs",), exclude_characters="\x00"), max_size=12).map(
    lambda s: "/" + s)


def _built(address, typed):
    b = OscMessageBuilder(address)
    for value, tag in typed:
        b.add_arg(value, tag)
    return b.build().dgram


def _same(a, b) -> bool:
    """Equal values of equal types, NaN equal to NaN (bit for bit: float32 NaN payloads survive as doubles)."""
    if type(a) is not type(b):
        return False
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float):
        return struct.pack(">d", a) == struct.pack(">d", b)
    return a == b


def _strict_float(dgram: bytes, start: int):
    """python-osc's `get_float`, refusing a float cut short instead of padding it with zero bytes."""
    if len(dgram) - start < 4:
        raise osc_message.ParseError(f"float at byte {start} of {len(dgram)} cut short")
    return _PYTHON_OSC_FLOAT(dgram, start)


_PYTHON_OSC_FLOAT = osc_types.get_float


def _reference(dgram: bytes):
    """The acceptance policy: python-osc's OscMessage, with tags it would skip refused and, for messages of the tags
    senders use (FAST_TAGS, which our decoder reads itself), a float cut short at the end refused (python-osc
    pads it with zeros: a truncated datagram would give a wrong coordinate)."""
    end = dgram.find(b"\x00")
    if end < 0:
        return None
    start = (end + 4) & ~3
    tags = ""
    if start < len(dgram):
        stop = dgram.find(b"\x00", start)
        if stop < 0 or not dgram[start:stop].startswith(b","):
            return None
        try:
            tags = dgram[start + 1:stop].decode("ascii")
        except UnicodeDecodeError:
            return None
        if set(tags) - TYPE_TAGS:
            return None
    strict = mock.patch.object(osc_types, "get_float", _strict_float) if not set(tags) - FAST_TAGS else nullcontext()
    try:
        with strict:
            m = osc_message.OscMessage(dgram)
    except (osc_message.ParseError, UnicodeDecodeError, ValueError, IndexError, OverflowError):
        return None
    return m.address, m.params


def _ours(dgram: bytes):
    try:
        m = decode_message(dgram)
    except MalformedPacket:
        return None
    return m.address, m.params


@settings(FUZZ, max_examples=400)
@given(addresses, st.lists(typed_args, max_size=12))
def test_decoder_equals_python_osc_on_well_formed_messages(address, typed):
    dgram = _built(address, typed)
    ref = osc_message.OscMessage(dgram)
    ours = decode_message(dgram)
    assert ours.address == ref.address and ours.tags == "".join(t for _, t in typed)
    assert _same(ours.params, ref.params), (ours.params, ref.params)


@settings(FUZZ, max_examples=400)
@given(addresses, st.lists(typed_args, max_size=8), st.data())
def test_decoder_accepts_and_refuses_what_python_osc_did_on_mutated_messages(address, typed, data):
    dgram = bytearray(_built(address, typed))
    for _ in range(data.draw(st.integers(0, 3))):
        i = data.draw(st.integers(0, len(dgram) - 1))
        dgram[i] = data.draw(st.sampled_from([0, 1, 0x2C, 0x53, 0x63, 0x66, 0x73, 0x69, 0xFF, 0x7F, 0x80]))
    cut = data.draw(st.one_of(st.integers(1, len(dgram)), st.integers(max(1, len(dgram) - 4), len(dgram))))
    d = bytes(dgram[:cut])  # cut anywhere, and often in the last argument
    ref, ours = _reference(d), _ours(d)
    assert (ref is None) == (ours is None), (d, ref, ours)
    if ref is not None:
        assert _same(ours, ref), (d, ref, ours)


def test_decoder_time_tags_arrays_and_well_formed_vmc_and_markers_messages():
    stamp = (3_900_000_000 << 32) | 123456
    dgram = b"/t\x00\x00,tTNi\x00\x00\x00" + struct.pack(">Qi", stamp, -7)
    assert _same(decode_message(dgram).params, osc_message.OscMessage(dgram).params)
    assert decode_message(dgram).params[1:] == [True, None, -7]
    b = OscMessageBuilder("/a")
    b.add_arg([1, [2.5, "x"]])
    assert decode_message(b.build().dgram).params == [[1, [2.5, "x"]]]  # arrays: python-osc's reading
    m = decode_message(b"/VMC/Ext/OK\x00")  # no type tag string at all
    assert (m.address, m.tags, m.params) == ("/VMC/Ext/OK", "", [])
    assert osc_message.OscMessage(b"/VMC/Ext/OK\x00").params == []
    with pytest.raises(MalformedPacket):
        decode_message(b"/\xff\x00\x00")
    m = decode_message(_build_msg("/livelaban/markers", ["anna", 3, 0.25, "M00", 1.0, 2.0, 3.0]).dgram)
    assert (m.address, m.tags, m.params) == ("/livelaban/markers", "sifsfff", ["anna", 3, 0.25, "M00", 1.0, 2.0, 3.0])


def test_decoder_refuses_malformed_messages():
    good = _build_msg("/VMC/Ext/Bone/Pos", ["Hips", 1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0]).dgram
    names = _build_msg("/a", ["abcdefg", 2**40, 1.5e300]).dgram  # s, h, d
    cases = {
        "address without NUL": b"/VMC/Ext",
        "tags without NUL": b"/a\x00\x00,fff",
        "tags without comma": b"/a\x00\x00fff\x00" + b"\x00" * 12,
        "symbol tag": b"/a\x00\x00,iS\x00" + b"\x00" * 8,
        "char tag": b"/a\x00\x00,c\x00\x00" + b"\x00" * 4,
        "unknown tag": b"/a\x00\x00,iq\x00" + b"\x00" * 8,
        "non-ASCII tag": b"/a\x00\x00,\xe9\x00\x00" + b"\x00" * 4,
        "string not UTF-8": b"/a\x00\x00,s\x00\x00\xff\xfe\x00\x00",
        "address not UTF-8": b"/\xff\x00\x00,i\x00\x00" + b"\x00" * 4,
        "string cut in its padding": names[:len(b"/a\x00\x00,shd\x00\x00\x00\x00") + 6],
        "int64 cut short": names[:-12],
        "double cut short": names[:-4],
        "type tags cut in their padding": good[:len(b"/VMC/Ext/Bone/Pos\x00\x00\x00") + 9],
        "string with no NUL": good[:len(b"/VMC/Ext/Bone/Pos\x00\x00\x00,sfffffff\x00\x00\x00") + 3],
        "float run cut short": good[:-9],
        "last float cut short": good[:-1],
        "last float cut to one byte": good[:-3],
        "last float missing": good[:-4],
        "unclosed array": b"/a\x00\x00,[i\x00" + b"\x00" * 4,
    }
    for cut, qw in ((1, 1.0), (3, 0.5), (4, 0.0)):  # python-osc pads these with zero bytes and accepts them
        assert osc_message.OscMessage(good[:-cut]).params[-1] == qw  # qw was 1.0
    for why, dgram in cases.items():
        assert _reference(dgram) is None, why  # refused by the policy
        with pytest.raises(MalformedPacket):
            decode_message(dgram)
        with pytest.raises(MalformedPacket):
            split_packet(dgram)


def test_decoder_caches_stay_bounded_under_many_distinct_headers():
    from livelaban.drivers import osc_codec

    for k in range(3 * osc_codec.MAX_PLANS):
        tags = "".join("if"[int(b)] for b in f"{k:b}")  # distinct type tag strings
        m = decode_message(_built(f"/a{k}", [(1, t) if t == "i" else (0.5, t) for t in tags]))
        assert m.tags == tags and len(m.params) == len(tags)
    assert 0 < len(osc_codec._PLANS) <= osc_codec.MAX_PLANS and 0 < len(osc_codec._HEADERS) <= osc_codec.MAX_PLANS
