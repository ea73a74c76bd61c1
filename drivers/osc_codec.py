"""OSC 1.0 datagrams → messages: bundles framed and messages decoded here, with `struct`. No sockets, no clock.

OSC 1.0 (opensoundcontrol.org, spec 1.0): big-endian; a message is an address string, a type tag string
(``,`` then one tag per argument) and the arguments; strings are NUL-terminated and NUL-padded to 4 bytes; a
bundle is ``#bundle\\0``, an 8-byte time tag and elements each prefixed by an int32 size.

`decode_message` decodes what senders send (``i f d s h t T F N``) itself: each type tag string gets a plan,
runs of fixed-size arguments unpacked by one precompiled `struct.Struct`, cached by tag string. Its results
equal python-osc's `OscMessage` (address and arguments, ``t`` as python-osc's ``(datetime, fraction)``), which
is still the judge of everything else: a message with the rarer tags python-osc decodes (``b r m [ ]``) or one
the plan cannot read to the end (too short, a string not UTF-8) goes to python-osc's `OscMessage`, so what is
accepted and what is refused is python-osc's, tag for tag, with two exceptions. A message of those tags whose
arguments run past its end is refused: python-osc 1.10 pads a float cut short at the end with zero bytes and
accepts it (for Reaktor, which trims trailing zero bytes), which makes a truncated datagram a frame with a wrong
coordinate. Tags python-osc skips with a warning (``S c`` and unknown ones, which would shift the arguments after
them) refuse the message.

Malformed input raises `MalformedPacket`: a datagram that is not OSC, is truncated, nests bundles deeper than
`MAX_DEPTH`, or has an element size that is negative, unaligned or past its end (python-osc's own `OscBundle`
loops forever on a negative element size, so bundles are framed here).

`PacketLayout` serves senders that send the same datagram shape again and again (a VMC avatar every frame):
learned from one datagram, it reads the float arguments of every later datagram of that shape in one numpy
gather, and says None for any other datagram (which then goes through `split_packet`).
"""

from __future__ import annotations

import math
import struct
from datetime import datetime, timedelta
from typing import Any

import numpy as np
from pythonosc import osc_message
from pythonosc.parsing import ntp

from livelaban.errors import DriverError

MAX_DEPTH = 8  # bundles nested deeper than this are refused (python-osc would recurse without bound)
BUNDLE_TAG = b"#bundle\x00"
TYPE_TAGS = frozenset("ifsbhdtTFNrm[]")  # what python-osc's OscMessage decodes; other tags are refused
FAST_TAGS = frozenset("ifdshtTFN")  # decoded here; the others of TYPE_TAGS by python-osc
MAX_PLANS = 512  # cached type tag strings and headers (a sender uses a handful; garbage must not grow memory)

_INT32 = struct.Struct(">i")
_NTP_EPOCH = datetime.combine(ntp._NTP_EPOCH, datetime.min.time())  # python-osc's epoch of "t" arguments
_UINT64 = struct.Struct(">Q")
_FIXED = {"i": "i", "f": "f", "d": "d", "h": "q"}  # OSC tag → struct format (big-endian, standard sizes)
_CONSTANTS = {"T": True, "F": False, "N": None}
_STRING, _RUN, _CONSTANT, _TIMETAG = 0, 1, 2, 3  # plan step kinds
_PLANS: dict[bytes, tuple[str, tuple | None, tuple | None]] = {}  # type tag string → (tags, segments, steps)
_HEADERS: dict[bytes, tuple[str, str, tuple | None, tuple | None]] = {}  # address + tags → (address, *plan)
_ARG_WORDS = {"i": 1, "f": 1, "d": 2, "h": 2, "t": 2, "T": 0, "F": 0, "N": 0}  # 4-byte words per argument


class MalformedPacket(DriverError):
    """An OSC datagram is truncated, not OSC, or framed impossibly."""


class OscMessage:
    """One decoded OSC message: `address`, `tags` (the type tags without the comma) and `params`."""

    __slots__ = ("address", "params", "tags")

    def __init__(self, address: str, tags: str, params: list[Any]) -> None:
        self.address, self.tags, self.params = address, tags, params

    def __repr__(self) -> str:
        return f"OscMessage({self.address!r}, {self.tags!r}, {self.params!r})"


def split_packet(dgram: bytes) -> list[OscMessage]:
    """The messages of one OSC datagram (a message or nested bundles), in the order they were written.

    Bundle time tags are ignored (every message is taken as it arrives). Raises `MalformedPacket`.
    """
    out: list[OscMessage] = []
    _walk(bytes(dgram), 0, out)
    return out


def _walk(dgram: bytes, depth: int, out: list) -> None:
    if dgram.startswith(BUNDLE_TAG):
        if depth >= MAX_DEPTH:
            raise MalformedPacket(f"OSC bundles nested deeper than {MAX_DEPTH}")
        n = len(dgram)
        if n < 16:
            raise MalformedPacket(f"OSC bundle of {n} bytes, shorter than its 16-byte header")
        i = 16
        unpack = _INT32.unpack_from
        while i < n:
            if n - i < 4:
                raise MalformedPacket(f"OSC bundle element size cut off at byte {i} of {n}")
            (size,) = unpack(dgram, i)
            i += 4
            if size <= 0 or size % 4 or i + size > n:
                raise MalformedPacket(f"OSC bundle element of size {size} at byte {i - 4} of a {n}-byte bundle")
            if dgram[i] == 0x2F:  # "/": a message, decoded without recursing
                out.append(decode_message(dgram[i:i + size]))
            else:
                _walk(dgram[i:i + size], depth + 1, out)
            i += size
        return
    if not dgram.startswith(b"/"):
        raise MalformedPacket(f"not an OSC message or bundle: {dgram[:16]!r}")
    out.append(decode_message(dgram))


def decode_message(dgram: bytes) -> OscMessage:
    """One OSC message (`dgram` starts with "/"), as python-osc's `OscMessage` decodes it. Raises `MalformedPacket`."""
    n = len(dgram)
    end = dgram.find(0)
    if end < 0:
        raise MalformedPacket(f"OSC address without its NUL terminator: {dgram[:32]!r}")
    start = (end + 4) & ~3
    if start >= n:  # no type tag string: a message without arguments (or an address cut short)
        if start == n:
            try:
                return OscMessage(dgram[:end].decode(), "", [])
            except UnicodeDecodeError:
                pass
        return _python_osc(dgram, "")
    stop = dgram.find(0, start)
    if stop < 0:
        raise MalformedPacket(f"OSC type tag string without its NUL terminator: {dgram[:32]!r}")
    header = dgram[:stop]  # address and type tags: senders repeat a few, so they are decoded once
    plan = _HEADERS.get(header)
    if plan is None:
        plan = _header(header, end, start)
    address, tags, segments, steps = plan
    i = (stop + 4) & ~3
    params: list[Any] = []
    try:
        if segments is not None:  # strings and fixed-size runs only: one string then one `struct` run each
            for has_string, unpack, size in segments:
                if has_string:
                    z = dgram.index(0, i)  # ValueError: no NUL before the end
                    params.append(dgram[i:z].decode())
                    i = (z + 4) & ~3  # i is a multiple of 4, so is the padded end
                if unpack is not None:
                    params.extend(unpack(dgram, i))  # struct.error past the end
                    i += size
        elif steps is not None:
            for kind, step in steps:
                if kind == _STRING:
                    z = dgram.index(0, i)
                    params.append(dgram[i:z].decode())
                    i = (z + 4) & ~3
                elif kind == _RUN:
                    params.extend(step.unpack_from(dgram, i))
                    i += step.size
                elif kind == _CONSTANT:
                    params.append(step)
                else:  # _TIMETAG
                    (stamp,) = _UINT64.unpack_from(dgram, i)
                    params.append((_NTP_EPOCH + timedelta(seconds=stamp >> 32), stamp & 0xFFFFFFFF))
                    i += 8
        else:
            return _python_osc(dgram, tags)
        if i > n:  # a string's padding ran past the end (i only grows: one check covers them all)
            return _python_osc(dgram, tags)
    except struct.error:  # arguments past the end: truncated (python-osc would pad a float cut short: not here)
        raise MalformedPacket(f"OSC message {dgram[:32]!r}: {n} bytes, too few for its arguments {tags!r}") from None
    except (ValueError, OverflowError):  # UnicodeDecodeError is a ValueError
        return _python_osc(dgram, tags)
    return OscMessage(address, tags, params)


def _plan(tag_bytes: bytes) -> tuple[str, tuple | None, tuple | None]:
    """(tags, segments, steps) for a type tag string, cached in `_PLANS`; segments when it has only strings and
    fixed-size tags, else steps when it has only `FAST_TAGS`, else neither (python-osc decodes it)."""
    if not tag_bytes.startswith(b","):
        raise MalformedPacket(f"OSC type tag string must start with ',': {tag_bytes[:16]!r}")
    try:
        tags = tag_bytes[1:].decode("ascii")
    except UnicodeDecodeError:
        raise MalformedPacket(f"OSC type tags are not ASCII: {tag_bytes[:16]!r}") from None
    bad = set(tags) - TYPE_TAGS
    if bad:  # python-osc would skip them with a warning and shift the arguments after them
        raise MalformedPacket(f"OSC type tags {sorted(bad)} are not supported: {tag_bytes[:16]!r}")
    segments = steps = None
    if not set(tags) - FAST_TAGS:
        steps, run = [], ""
        for tag in tags + "\x00":
            if tag in _FIXED:
                run += tag
                continue
            if run:
                steps.append((_RUN, struct.Struct(">" + "".join(_FIXED[t] for t in run))))
                run = ""
            if tag == "s":
                steps.append((_STRING, None))
            elif tag in _CONSTANTS:
                steps.append((_CONSTANT, _CONSTANTS[tag]))
            elif tag == "t":
                steps.append((_TIMETAG, None))
        if all(kind in (_STRING, _RUN) for kind, _ in steps):
            segments = []
            for kind, step in steps:
                if kind == _STRING:
                    segments.append([True, None, 0])
                elif segments and segments[-1][1] is None:
                    segments[-1][1:] = [step.unpack_from, step.size]
                else:
                    segments.append([False, step.unpack_from, step.size])
            segments, steps = tuple(map(tuple, segments)), None
        else:
            steps = tuple(steps)
    if len(_PLANS) >= MAX_PLANS:
        _PLANS.clear()
    plan = _PLANS[tag_bytes] = (tags, segments, steps)
    return plan


def _header(header: bytes, end: int, start: int) -> tuple[str, str, tuple | None, tuple | None]:
    """(address, tags, segments, steps) of a message's address and type tag string, cached in `_HEADERS`."""
    plan = _PLANS.get(header[start:])
    if plan is None:
        plan = _plan(header[start:])
    try:
        address = header[:end].decode()
    except UnicodeDecodeError:
        return ("", *plan[:1], None, None)  # not cached: python-osc refuses it
    if len(_HEADERS) >= MAX_PLANS:
        _HEADERS.clear()
    out = _HEADERS[header] = (address, *plan)
    return out


def _python_osc(dgram: bytes, tags: str) -> OscMessage:
    """python-osc's `OscMessage` decoding `dgram` (the rare tags, and anything the plan could not read)."""
    try:
        m = osc_message.OscMessage(dgram)
    except (osc_message.ParseError, UnicodeDecodeError, ValueError, IndexError, OverflowError) as exc:
        raise MalformedPacket(f"bad OSC message {dgram[:32]!r}: {exc}") from None
    return OscMessage(m.address, tags, m.params)


class PacketLayout:
    """The shape of one OSC datagram: its size, its messages, and which 4-byte words hold float32 arguments.

    A datagram of the same size whose other words are all equal (bundle time tags aside, which `split_packet`
    ignores) splits into the same messages, with the same addresses, tags, strings, ints and offsets: only the
    floats can differ. `floats(dgram)` checks that and reads them; `messages` describes them in datagram order as
    (address, tags, strings, first, count): the string arguments, and the message's floats `first` to
    `first + count` of what `floats` returns (in argument order).
    """

    __slots__ = ("_expect", "_floats", "_mask", "messages", "size")

    def __init__(self, dgram: bytes, messages: tuple, float_words: list[int], free_words: list[int]) -> None:
        self.size, self.messages = len(dgram), messages
        words = np.frombuffer(dgram, dtype=np.uint32)
        self._mask = np.full(len(words), 0xFFFFFFFF, dtype=np.uint32)
        self._mask[float_words + free_words] = 0
        self._expect = words & self._mask
        self._floats = np.array(float_words, dtype=np.intp)

    @classmethod
    def learn(cls, dgram: bytes) -> PacketLayout | None:
        """The layout of `dgram`, or None when it holds something beyond strings and fixed-size arguments (or
        is not valid OSC: `split_packet` is the judge of that)."""
        if len(dgram) % 4:
            return None
        messages: list = []
        float_words: list[int] = []
        free_words: list[int] = []
        try:
            _learn(bytes(dgram), 0, len(dgram), 0, messages, float_words, free_words)
        except (MalformedPacket, ValueError, UnicodeDecodeError):
            return None
        return cls(dgram, tuple(messages), float_words, free_words)

    def floats(self, dgram: bytes) -> np.ndarray | None:
        """The float32 arguments of `dgram` in message order, or None if `dgram` does not have this layout."""
        if len(dgram) != self.size:
            return None
        words = np.frombuffer(dgram, dtype=np.uint32)
        if not np.array_equal(words & self._mask, self._expect):
            return None
        return words[self._floats].view(">f4")


def _learn(dgram: bytes, start: int, end: int, depth: int, messages: list, floats: list, free: list) -> None:
    """`_walk` over `dgram[start:end]`, noting each message and where its arguments are (word indices)."""
    if dgram.startswith(BUNDLE_TAG, start):
        if depth >= MAX_DEPTH or end - start < 16:
            raise MalformedPacket("bundle")
        free += [start // 4 + 2, start // 4 + 3]  # the time tag
        i = start + 16
        while i < end:
            if end - i < 4:
                raise MalformedPacket("bundle")
            (size,) = _INT32.unpack_from(dgram, i)
            i += 4
            if size <= 0 or size % 4 or i + size > end:
                raise MalformedPacket("bundle")
            _learn(dgram, i, i + size, depth + 1, messages, floats, free)
            i += size
        return
    m = decode_message(dgram[start:end])  # the general decoder's verdict and values
    name_end = dgram.index(0, start, end)
    tag_start = start + ((name_end - start + 4) & ~3)
    if tag_start >= end:
        tags, i = "", tag_start
    else:
        tag_end = dgram.index(0, tag_start, end)
        tags, i = dgram[tag_start + 1:tag_end].decode("ascii"), start + ((tag_end - start + 4) & ~3)
    if tags != m.tags:
        raise ValueError("tags")
    strings, first = [], len(floats)
    for tag in tags:
        if tag == "s":
            z = dgram.index(0, i, end)
            strings.append(dgram[i:z].decode())
            i = start + ((z - start + 4) & ~3)
        elif tag in _ARG_WORDS:
            if tag == "f":
                floats.append(i // 4)
            i += 4 * _ARG_WORDS[tag]
        else:
            raise ValueError("tag")  # blobs, arrays, ...: no fixed place
    if i > end:
        raise ValueError("short")
    messages.append((m.address, tags, tuple(strings), first, len(floats) - first))


# ----------------------------------------------------------------------------------------- message helpers


def numbers(params: list, start: int, count: int) -> list[float] | None:
    """`count` finite numbers (OSC i, f, d or h) from `params[start:]`, or None if absent or not numbers."""
    vals = params[start:start + count]
    if len(vals) < count:
        return None
    out = []
    for v in vals:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            return None
        f = float(v)
        if not math.isfinite(f):
            return None
        out.append(f)
    return out


class OscAssembler:
    """What the OSC assemblers (`VmcAssembler`, `osc_in.MarkerAssembler`) share: datagrams split into messages,
    each counted in ``counters["packets"]``, a malformed one in ``counters["malformed"]`` with `last_error`."""

    counters: dict[str, int]
    last_error: str | None

    def _messages(self, dgram: bytes) -> list[OscMessage]:
        """The messages of one datagram; none for a malformed one (counted, its error kept)."""
        self.counters["packets"] += 1
        try:
            return split_packet(dgram)
        except MalformedPacket as exc:
            self.counters["malformed"] += 1
            self.last_error = str(exc)
            return []
