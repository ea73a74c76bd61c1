"""Every file reader, fuzzed: truncations, byte flips and inserts, deleted and repeated spans, and spliced headers
of small files cut from the shared recordings.

Each case must either raise one `FormatError` that names the file, or read, and then read what the file holds:
the rows it holds are all accounted for (``n_rows`` plus dropped cut rows), a truncated file gives the seed's
rows up to the cut, a file flipped in its data section gives every untouched row exactly as the seed has it.
Anything else (another exception, a hang past `HANG_S`, a short or shifted read) fails. Cases run on files in
``/dev/shm`` where it exists (a page-cache write costs 0.2 ms there, several ms on this machine's disk).

``LIVELABAN_FUZZ_CASES`` sets the cases per reader (10 000 by default). Hypothesis draws one number per example
and `random.Random` makes `PER_EXAMPLE` cases from it, spreading hypothesis's own cost over ten reads. A failing
case is reported with its seed file, mutation and number. The cases are the same on every run (CI must not fail
on some runs only); ``LIVELABAN_FUZZ_RANDOM=1`` draws new ones, which is how the ezc3d crashes were found.
"""

from __future__ import annotations

import logging
import os
import random
import re
import shutil
import signal
import struct
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from livelaban.drivers.formats import read_recording
from livelaban.drivers.formats._text import decode_text
from livelaban.drivers.formats.asfamc import read_amc, read_asf
from livelaban.drivers.formats.bvh import read_bvh
from livelaban.drivers.formats.c3d import read_c3d, write_c3d
from livelaban.drivers.formats.trc import read_trc
from livelaban.drivers.formats.tsv import read_tsv, write_tsv

from livelaban.capture.frame import Recording
from livelaban.errors import FormatError

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
CASES = int(os.environ.get("LIVELABAN_FUZZ_CASES", "10000"))
PER_EXAMPLE = 10
HANG_S = 10.0
FUZZ = settings(
    max_examples=-(-CASES // PER_EXAMPLE),
    deadline=None,
    database=None,
    derandomize=os.environ.get("LIVELABAN_FUZZ_RANDOM", "") != "1",  # CI: the same cases on every run
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much],
)
TOKENS = [
    b"\n", b"\r\n", b"\r", b"\t", b",", b";", b" ", b"\x0c", b"\x85", b"nan", b"inf", b"-", b"1e308", b"0", b"-1",
    b"99999999999", b"1.5", b"\x00", b"\xff\xfe", b"\xef\xbb\xbf", b"{", b"}", b"#", b"End Site", b"JOINT j", b"ROOT r",
    b"begin", b"end", b":", b"CHANNELS 3 ", b"Frame#", b"MOTION\n", b"Frames: 9", b"root", b"\t\t\t\n", b"\xe9",
]  # fmt: skip


@dataclass(repr=False)
class Seed:
    name: str
    suffix: str
    data: bytes
    rec: Recording
    data_start: int  # byte offset where the rows begin
    spans: list[tuple[int, int]]  # each stored frame's bytes [start, end) (its line end included)
    by_number: bool  # rows are matched by frame number (TRC, TSV, AMC), else by position (BVH, C3D)

    def __repr__(self) -> str:
        return f"<seed {self.name}: {len(self.data)} bytes, rows from byte {self.data_start}>"


class Case:
    """One mutated file: the `kind` of mutation of `seed` made from `number`, at `where`, giving `data`."""

    def __init__(self, seed: Seed, kind: str, number: int, where, data: bytes) -> None:
        self.seed, self.kind, self.number, self.where, self.data = seed, kind, number, where, data

    def __repr__(self) -> str:
        seed, data = self.seed, self.data
        same = next((k for k in range(min(len(data), len(seed.data))) if data[k] != seed.data[k]), None)
        return (
            f"<{self.kind} #{self.number} of {seed!r} at {self.where}: {len(data)} bytes, first change at {same}: "
            f"{data[same or 0 :][:24]!r}>"
        )

    def _repr_pretty_(self, p, cycle) -> None:  # what hypothesis prints for a failing case
        p.text(repr(self))


def _need(path: Path) -> Path:
    if not path.is_file():
        pytest.skip(f"shared data file {path} is absent")
    return path


def _line_spans(data: bytes) -> list[tuple[int, int]]:
    """[start, end) of every line, its line end included."""
    return [(m.start(), m.end()) for m in re.finditer(rb"[^\r\n]*(?:\r\n|\r|\n|$)", data) if m.end() > m.start()]


def _row_spans(data: bytes, first_row_line: int, blank: bytes = b" \t\r\n") -> list[tuple[int, int]]:
    return [(a, b) for a, b in _line_spans(data)[first_row_line:] if data[a:b].strip(blank)]


@pytest.fixture(scope="module")
def scratch():
    shm = Path("/dev/shm")
    base = Path(tempfile.mkdtemp(prefix="livelaban-fuzz-", dir=shm if os.access(shm, os.W_OK) else None))
    logging.getLogger("livelaban.drivers.formats").disabled = True  # the header warnings of 10 000 cases
    yield base
    logging.getLogger("livelaban.drivers.formats").disabled = False
    shutil.rmtree(base, ignore_errors=True)


def _seed(scratch: Path, name: str, suffix: str, data: bytes, read, first_row_line: int, by_number: bool, **kw):
    path = scratch / f"seed_{name}{suffix}"
    path.write_bytes(data)
    rec = read(path)
    spans = kw.get("spans") or _row_spans(data, first_row_line)
    assert len(spans) == rec.n_frames, name
    return Seed(name, suffix, data, rec, spans[0][0], spans, by_number)


# --- seeds: small files cut from the shared recordings ---------------------------------------------------------


def _trc_seeds(scratch):
    lines = _need(DATA / "trc" / "pyomeca_markers.trc").read_text().splitlines()
    small = [",".join(line.split(",")[: 2 + 3 * 4]) for line in lines[:5]] + [
        ",".join(line.split(",")[: 2 + 3 * 4]) for line in lines[5:] if line.strip(",")
    ][:6]
    comma = ("\n".join(small) + "\n").encode()
    tab = ("\ufeff" + "\r\n".join(c.replace(",", "\t") for c in small[:5]) + "\r\n\r\n").encode()
    tab += "".join(r.replace(",", "\t").replace(".", ",") + "\r\n" for r in small[5:]).encode() + b"\t\t\t\r\n"
    return [
        _seed(scratch, "trc_comma", ".trc", comma, read_recording, 5, True),
        _seed(scratch, "trc_tab_quirks", ".trc", tab, read_recording, 5, True),
    ]


def _small(rec: Recording, n_markers: int, n_frames: int) -> Recording:
    return Recording(rec.marker_names[:n_markers], rec.positions[:n_frames, :n_markers], rec.rate_hz,
                     rec.first_frame, rec.up_axis)  # fmt: skip


def _tsv_seeds(scratch):
    out = []
    for name, file, m in (("tsv_tennis", "ktk_kinematics_tennis_serve.c3d", 4), ("tsv_bts", "ktk_c3d_sample_BTS.c3d", 3)):
        rec = read_c3d(_need(DATA / "c3d" / file))
        start = int(np.flatnonzero(np.isnan(rec.positions[:, :m]).any(axis=(1, 2)))[0]) if name == "tsv_bts" else 0
        part = Recording(rec.marker_names[:m], rec.positions[start : start + 5, :m], rec.rate_hz, 1, "z")
        path = scratch / f"{name}.tsv"
        write_tsv(path, part, n_cameras=8)
        out.append(_seed(scratch, name, ".tsv", path.read_bytes(), read_recording, 12, True))
    text = out[0].data.decode().replace(".", ",").replace("\n", "\r\n")
    out.append(_seed(scratch, "tsv_comma_crlf", ".tsv", text.encode(), read_recording, 12, True))
    return out


def _bvh_cut(data: bytes, n_joints: int | None, n_frames: int) -> bytes:
    """The shared file's hierarchy, cut after its `n_joints`-th CHANNELS line (braces closed), and its first
    `n_frames` rows, cut to the channels kept."""
    text = data.decode()
    head, motion = text[: text.index("MOTION")], text[text.index("MOTION") :]
    rows = [r for r in motion.splitlines()[3:] if r.strip()][:n_frames]
    if n_joints is not None:
        ends = [m.end() for m in re.finditer(r"CHANNELS[^\n]*\n", head)]
        head = head[: ends[n_joints - 1]]
        head += "}\n" * (head.count("{") - head.count("}"))
        n_channels = sum(int(m.group(1)) for m in re.finditer(r"CHANNELS\s+(\d+)", head))
        rows = [" ".join(r.split()[:n_channels]) for r in rows]
    frame_time = re.search(r"Frame Time:[^\r\n]*", motion).group(0)
    return (head + f"MOTION\nFrames: {n_frames}\n{frame_time}\n" + "\n".join(rows) + "\n").encode()


def _bvh_seeds(scratch):
    mocapbank = _need(DATA / "bvh" / "bvhpython_test_mocapbank.bvh").read_bytes()
    meredith = _need(DATA / "bvh" / "pymo_AV_8Walk_Meredith_HVHA_Rep1.bvh").read_bytes()

    def seed(name, data):
        lines = _line_spans(data)
        motion = next(k for k, (a, b) in enumerate(lines) if data[a:b].strip().startswith(b"Frame Time"))
        return _seed(scratch, name, ".bvh", data, read_recording, motion + 1, False)

    return [
        seed("bvh_mocapbank_3", _bvh_cut(mocapbank, 3, 4)),
        seed("bvh_meredith_4", _bvh_cut(meredith, 4, 3)),
        seed("bvh_mocapbank_full", _bvh_cut(mocapbank, None, 2)),
    ]


_ASF_KEEP = ("lhipjoint", "lfemur", "ltibia", "lowerback")


def _asf_cut(text: str, keep) -> str:
    """The shared ASF with only the bones in `keep` (their blocks and :hierarchy entries)."""
    head, bones = text.split(":bonedata", 1)
    bones, hierarchy = bones.split(":hierarchy", 1)
    blocks = re.findall(r"\s*begin\b.*?\bend\b", bones, re.S)
    kept = [b for b in blocks if re.search(r"\bname\s+(\S+)", b).group(1) in keep]
    lines = []
    for line in hierarchy.splitlines():
        words = line.split()
        if words and words[0] not in ("begin", "end"):
            words = [words[0]] + [w for w in words[1:] if w in keep]
            if words[0] not in ("root", *keep) or len(words) == 1:
                continue
            line = "    " + " ".join(words)
        lines.append(line)
    return head + ":bonedata" + "".join(kept) + "\n:hierarchy" + "\n".join(lines) + "\n"


def _amc_cut(text: str, keep, n_frames: int) -> str:
    out, frames = [], 0
    for line in text.splitlines():
        word = line.split()[0] if line.split() else ""
        if word.isdigit():
            frames += 1
            if frames > n_frames:
                break
        if word.isdigit() or word.startswith((":", "#")) or word in ("root", *keep):
            out.append(line)
    return "\r\n".join(out) + "\r\n"


@pytest.fixture(scope="module")
def asf_text():
    return _need(DATA / "cmu86" / "86.asf").read_text()


def _amc_spans(data: bytes) -> list[tuple[int, int]]:
    starts = [a for a, b in _line_spans(data) if data[a:b].strip().isdigit()]
    return list(zip(starts, starts[1:] + [len(data)]))


# --- the oracle ------------------------------------------------------------------------------------------------


def _on_alarm(signum, frame):
    raise TimeoutError(f"a reader ran for more than {HANG_S} s (a hang)")


def _run(path: Path, data: bytes, read):
    path.write_bytes(data)
    old = signal.signal(signal.SIGALRM, _on_alarm)
    signal.setitimer(signal.ITIMER_REAL, HANG_S)
    try:
        return read(path)
    except FormatError as exc:
        message = str(exc)
        assert str(path) in message, f"the error does not name the file: {message!r}"
        assert len(message) < 1500 and "\n" not in message, f"not one clear line: {message!r}"
        return None
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and bool(np.array_equal(a, b, equal_nan=True))


def _check_read(rec: Recording, seed: Seed, kind: str, where, data: bytes, holds) -> None:
    """A mutated file read: it must read what it holds (see the module docstring)."""
    assert isinstance(rec, Recording) and rec.positions.dtype == np.float32
    assert rec.n_frames >= 1 and rec.positions.shape == (rec.n_frames, len(rec.marker_names), 3)
    assert not np.isinf(rec.positions).any() and np.isfinite(rec.rate_hz) and rec.rate_hz > 0
    assert len(set(rec.marker_names)) == len(rec.marker_names)
    holds(rec, data)
    if kind == "truncate":
        whole = sum(end <= where for _, end in seed.spans)
        assert rec.n_frames in (whole, whole + 1), (rec.n_frames, whole)
        assert _same(rec.positions[:whole], seed.rec.positions[:whole])
    elif kind == "flip" and where[0] >= seed.data_start:
        assert rec.marker_names == seed.rec.marker_names
        for k, (a, b) in enumerate(seed.spans):
            if any(a <= t < b for t in where):
                continue
            idx = seed.rec.first_frame + k - rec.first_frame if seed.by_number else k
            assert 0 <= idx < rec.n_frames, f"seed frame {k} (untouched) is missing"
            assert _same(rec.positions[idx], seed.rec.positions[k]), f"seed frame {k} (untouched) reads otherwise"


KINDS = ("truncate", "flip", "insert", "delete", "repeat", "splice")


def _mutate(seed: Seed, kind: str, number: int, seeds: list[Seed]) -> Case:
    rng = random.Random(number)
    data, n = seed.data, len(seed.data)
    if kind == "truncate":
        at = rng.randrange(n)
        return Case(seed, kind, number, at, data[:at])
    if kind == "flip":  # one to three bytes replaced, within 8 bytes of each other
        at = rng.randrange(n)
        touched = sorted({at, *(min(n - 1, at + rng.randint(1, 8)) for _ in range(rng.randint(0, 2)))})
        out = bytearray(data)
        for k in touched:
            out[k] = rng.randrange(256)
        return Case(seed, kind, number, tuple(touched), bytes(out))
    at = rng.randint(0, n)
    if kind == "insert":
        token = rng.choice(TOKENS) if rng.random() < 0.7 else rng.randbytes(rng.randint(1, 8))
        return Case(seed, kind, number, at, data[:at] + token + data[at:])
    if kind in ("delete", "repeat"):
        span = rng.randint(1, 64)
        tail = (data[at : at + span] if kind == "repeat" else b"") + data[at + span :]
        return Case(seed, kind, number, at, data[:at] + tail)
    other = rng.choice(seeds)  # splice: one file's head on another's body, mostly near their data starts
    if rng.random() < 0.5:
        at = max(0, min(n, seed.data_start + rng.randint(-64, 64)))
        cut = max(0, min(len(other.data), other.data_start + rng.randint(-64, 64)))
    else:
        cut = rng.randint(0, len(other.data))
    return Case(seed, kind, number, at, data[:at] + other.data[cut:])


def _fuzz(scratch: Path, seeds: list[Seed], read, holds) -> None:
    """`CASES` mutations of `seeds` through `read(path, seed)`, each checked; the count is asserted."""
    done = []

    @FUZZ
    @given(st.integers(0, 2**32 - 1))
    def run(number):
        rng = random.Random(number)
        for _ in range(PER_EXAMPLE):
            case = _mutate(rng.choice(seeds), rng.choice(KINDS), rng.getrandbits(32), seeds)
            try:
                rec = _run(scratch / f"case{case.seed.suffix}", case.data, lambda path: read(path, case.seed))
                if rec is not None:
                    _check_read(rec, case.seed, case.kind, case.where, case.data, holds)
            except Exception as exc:
                raise AssertionError(f"{case!r}: {type(exc).__name__}: {exc}") from exc
            done.append(case.kind)

    run()
    assert len(done) >= CASES and set(done) == set(KINDS), (len(done), sorted(set(done)))


# --- what a file holds, counted from its bytes -----------------------------------------------------------------


def _text(data: bytes) -> str:
    return decode_text(data, "", "")  # the readers' decoding (tested in test_formats_quirks.py)


def _lines(data: bytes) -> list[str]:
    lines = re.split(r"\r\n|\r|\n", _text(data))
    return lines[:-1] if lines and lines[-1] == "" else lines


def _holds_rows(rec: Recording, n_rows: int) -> None:
    assert rec.meta["n_rows"] + rec.meta["dropped_partial_rows"] == n_rows, (rec.meta["n_rows"], n_rows)


def _holds_trc(rec, data):
    lines = _lines(data)
    sep = next((d for d in ("\t", ";") if d in lines[0]), ",")
    _holds_rows(rec, sum(1 for line in lines[5:] if line.strip(" \t\r\n" + sep)))
    names = [c.strip() for c in lines[3].split(sep)[2:] if c.strip()]
    assert list(rec.marker_names) == names


def _holds_tsv(rec, data):
    lines = _lines(data)
    k = 0
    while k < len(lines) and _is_key(lines[k].split("\t")[0].strip()):
        k += 1
    k += k < len(lines) and lines[k].split("\t")[0].strip().lower() == "frame"
    _holds_rows(rec, sum(1 for line in lines[k:] if line.strip()))


def _is_key(cell: str) -> bool:
    return cell.isupper() and cell.replace("_", "").isalpha()


def _holds_bvh(rec, data):
    lines = [line for line in _lines(data) if line.strip()]
    motion = min(k for k, line in enumerate(lines) if line.strip() == "MOTION")
    _holds_rows(rec, len(lines) - motion - 3)


def _holds_amc(rec, data):
    numbers = [line for line in _lines(data) if len(line.split()) == 1 and line.split()[0].isdigit()]
    assert rec.n_frames - rec.meta["n_missing_frames"] == len(numbers)


def _holds_c3d(rec, data):
    param = (data[0] - 1) * 512
    order = ">" if data[param + 3] == 86 else "<"
    words = struct.unpack(order + "5H", data[:10])
    assert len(rec.marker_names) == words[1], (len(rec.marker_names), words[1])
    assert rec.n_frames == words[4] - words[3] + 1, (rec.n_frames, words[3], words[4])


# --- one test per reader ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def trc_seeds(scratch):
    return _trc_seeds(scratch)


def test_seeds_are_what_they_were_cut_from(scratch, trc_seeds, asf_text):
    comma, tab = trc_seeds
    assert comma.rec.n_frames == 6 and comma.rec.marker_names == ("ASISl", "ASISr", "PSISl", "PSISr")
    assert _same(tab.rec.positions, comma.rec.positions) and tab.rec.meta["decimal_comma"]
    full = read_recording(DATA / "trc" / "pyomeca_markers.trc")
    assert _same(comma.rec.positions, full.positions[:6, :4])
    bvh = _bvh_seeds(scratch)
    assert bvh[0].rec.marker_names == ("Hips", "Chest", "Chest2") and bvh[0].rec.n_frames == 4
    whole = read_recording(DATA / "bvh" / "bvhpython_test_mocapbank.bvh", units="cm")
    np.testing.assert_allclose(read_recording(scratch / "seed_bvh_mocapbank_3.bvh", units="cm").positions,
                               whole.positions[:4, :3], atol=1e-6)  # fmt: skip
    skel = read_asf(_write(scratch, "cut.asf", _asf_cut(asf_text, _ASF_KEEP).encode()))
    assert tuple(skel.bones) == _ASF_KEEP and skel.parents["lfemur"] == "lhipjoint" and skel.length == 0.45


def _write(scratch: Path, name: str, data: bytes) -> Path:
    path = scratch / name
    path.write_bytes(data)
    return path


def test_fuzz_trc(scratch, trc_seeds):
    _fuzz(scratch, trc_seeds, lambda path, seed: read_trc(path), _holds_trc)


def test_fuzz_tsv(scratch):
    seeds = _tsv_seeds(scratch)

    _fuzz(scratch, seeds, lambda path, seed: read_tsv(path), _holds_tsv)


def test_fuzz_bvh(scratch):
    seeds = _bvh_seeds(scratch)

    _fuzz(scratch, seeds, lambda path, seed: read_bvh(path), _holds_bvh)


def test_fuzz_asf(scratch, asf_text):
    cut = _asf_cut(asf_text, _ASF_KEEP).encode()
    wide = _asf_cut(asf_text, (*_ASF_KEEP, "rhipjoint", "rfemur", "upperback", "thorax")).replace("\n", "\r\n")
    seeds = []
    for name, data in (("asf_cut", cut), ("asf_wide_crlf", wide.encode())):
        skel = read_asf(_write(scratch, f"seed_{name}.asf", data))
        rec = Recording(("root", *skel.bones), np.zeros((1, 1 + len(skel.bones), 3)), 120.0)
        start = data.index(b":bonedata")
        seeds.append(Seed(name, ".asf", data, rec, start, [(start, len(data))], False))

    def holds(rec, data):  # every begin/end block of :bonedata is a bone
        section, begins = "", 0
        for line in _lines(data):
            words = line.split("#", 1)[0].split()
            if words and words[0].startswith(":"):
                section, words = words[0].lower(), words[1:]
            begins += section == ":bonedata" and words[:1] == ["begin"]
        assert len(rec.marker_names) - 1 == begins

    def read(path):
        skel = read_asf(path)
        return Recording(("root", *skel.bones), np.zeros((1, 1 + len(skel.bones), 3)), 120.0)

    _fuzz(scratch, seeds, lambda path, seed: read(path), holds)


def test_fuzz_amc(scratch, asf_text):
    amc = (_need(DATA / "cmu86" / "86_01.amc")).read_text()
    skel = read_asf(_write(scratch, "cut.asf", _asf_cut(asf_text, _ASF_KEEP).encode()))
    full = read_asf(DATA / "cmu86" / "86.asf")
    seeds, skeletons = [], {}
    for name, sk, keep, n in (("amc_cut", skel, _ASF_KEEP, 4), ("amc_full", full, tuple(full.bones), 2)):
        data = _amc_cut(amc, keep, n).encode()
        skeletons[name] = sk
        seeds.append(
            _seed(scratch, name, ".amc", data, lambda p, sk=sk: read_amc(p, skeleton=sk), 0, True,
                  spans=_amc_spans(data))
        )  # fmt: skip

    _fuzz(scratch, seeds, lambda path, seed: read_amc(path, skeleton=skeletons[seed.name]), _holds_amc)


def _c3d_cut(path: Path, n_frames: int) -> bytes:
    """A shared C3D's header and parameter section as they are, its first `n_frames` frames, the header's last
    frame word set to match."""
    raw = _need(path).read_bytes()
    words = struct.unpack("<12H", raw[:24])
    frame_bytes = (4 * words[1] + words[2]) * (4 if raw[15] & 0x80 else 2)
    out = bytearray(raw[: (words[8] - 1) * 512 + n_frames * frame_bytes])
    out[8:10] = struct.pack("<H", words[3] + n_frames - 1)
    return bytes(out)


def test_fuzz_c3d(scratch):
    seeds = []
    for name in ("c3dorg_Sample01_Eb015pi", "c3dorg_Sample01_Eb015pr", "ktk_kinematics_tennis_serve"):
        data = _c3d_cut(DATA / "c3d" / f"{name}.c3d", 3)
        seeds.append((name, data))
    bts = read_c3d(_need(DATA / "c3d" / "ktk_c3d_sample_BTS.c3d"))
    write_c3d(scratch / "bts_small.c3d", _small(bts, 3, 4))
    seeds.append(("bts_written", (scratch / "bts_small.c3d").read_bytes()))
    built = []
    for name, data in seeds:
        path = _write(scratch, f"seed_{name}.c3d", data)
        rec = read_c3d(path)
        words = struct.unpack("<12H", data[:24])
        start, frame_bytes = (words[8] - 1) * 512, (4 * words[1] + words[2]) * (4 if data[15] & 0x80 else 2)
        spans = [(start + k * frame_bytes, start + (k + 1) * frame_bytes) for k in range(rec.n_frames)]
        spans[-1] = (spans[-1][0], len(data))  # a cut past the last frame (its block's padding) loses nothing
        built.append(Seed(name, ".c3d", data, rec, start, spans, False))

    _fuzz(scratch, built, lambda path, seed: read_c3d(path), _holds_c3d)
