"""The recorder's journal: every frame appended to disk as it arrives, so a take survives a stop signal, a kill -9,
a crash or a power cut, and `read_journal` gives it back.

A journal is one file (by default ``OUTPUT.journal``, beside the C3D the recorder writes), little-endian::

    magic      b"LLJOURN1"
    record     u32 payload length, u32 CRC-32 of kind + payload, 1 byte kind, payload
      kind S   the StreamInfo of the performer recorded, UTF-8 JSON (performer, marker_names, rate_hz, up_axis,
               source); written before its first frame
      kind F   i64 frame index, f64 t_s, then n_markers x 3 float32 positions (the StreamInfo's rows; NaN kept)

Each record goes to the file in one ``os.write`` as its frame arrives, so it is in the kernel's page cache at
once (a kill -9 or a crash of the process loses nothing written); `JournalWriter` calls ``fsync`` at least once a
second while frames come (`sync_s`), so a power cut loses at most the last second. A record cut short (the
machine stopped mid-write) or whose CRC does not match ends the journal: everything before it is whole, and
`Journal.torn_bytes` says how much was left over. A write that fails (a full disk) raises `JournalError` naming
the file and the frames kept; the journal is never deleted by an error.
"""

from __future__ import annotations

import json
import os
import struct
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from livelaban.capture.frame import StreamInfo
from livelaban.errors import FormatError, LivelabanError

MAGIC = b"LLJOURN1"
SUFFIX = ".journal"
_HEAD = struct.Struct("<IIc")  # payload length, CRC-32 of kind + payload, kind
_FRAME = struct.Struct("<qd")  # frame index, t_s
STREAM, FRAME = b"S", b"F"
MAX_PAYLOAD = 64 << 20  # far above any frame (a million markers); a longer length is a torn or foreign file


class JournalError(LivelabanError, OSError):
    """The journal cannot be written (a full disk, a vanished directory); what was written before is kept."""


def journal_path(output: str | Path) -> Path:
    """Where the journal of a recording to `output` goes: beside it, ``take.c3d`` -> ``take.c3d.journal``."""
    return Path(str(output) + SUFFIX)


class JournalWriter:
    """Appends a performer's `StreamInfo` and frames to a new journal file, fsync'd at least every `sync_s`.

    Examples:
        >>> import tempfile
        >>> path = Path(tempfile.mkdtemp()) / "take.c3d.journal"
        >>> with JournalWriter(path) as j:
        ...     j.stream(StreamInfo("anna", ("a", "b"), 120.0, "y", "demo"))
        ...     j.frame(7, 0.5, np.array([[1, 2, 3], [np.nan] * 3], np.float32))
        >>> back = read_journal(path)
        >>> back.info.marker_names, sorted(back.rows), back.rows[7].tolist(), back.torn_bytes
        (('a', 'b'), [7], [[1.0, 2.0, 3.0], [nan, nan, nan]], 0)
    """

    def __init__(self, path: str | Path, *, sync_s: float = 1.0, clock: Callable[[], float] = time.monotonic) -> None:
        self.path = Path(path)
        self.sync_s, self._clock = float(sync_s), clock
        self.frames = 0
        self.syncs = 0
        self._dirty = False
        try:
            self._fd: int | None = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND, 0o644)
        except FileExistsError:
            raise JournalError(
                f"record: a journal of an earlier take is at {str(self.path)!r}: write it to a C3D with "
                f"`livelaban record --recover {self.path}`, or delete it, before recording to the same file"
            ) from None
        except OSError as exc:
            raise JournalError(f"record: cannot create the journal {str(self.path)!r}: {exc.strerror or exc}") from None
        self._last_sync = self._clock()
        self._write(MAGIC)
        self.sync()

    def stream(self, info: StreamInfo) -> None:
        """Record the performer's stream description (before its first frame)."""
        text = json.dumps({"performer": info.performer, "marker_names": list(info.marker_names),
                           "rate_hz": info.rate_hz, "up_axis": info.up_axis, "source": info.source})
        self._record(STREAM, text.encode("utf-8"))

    def frame(self, index: int, t_s: float, positions: np.ndarray) -> None:
        """Append one frame; fsync when `sync_s` has passed since the last one."""
        self._record(FRAME, _FRAME.pack(int(index), float(t_s)) + np.ascontiguousarray(positions, "<f4").tobytes())
        self.frames += 1
        self.tick()

    def tick(self) -> None:
        """fsync what was written if `sync_s` has passed since the last fsync (the recorder calls it while idle)."""
        if self._dirty and self._clock() - self._last_sync >= self.sync_s:
            self.sync()

    def sync(self) -> None:
        """Flush the journal to the disk now."""
        if self._fd is None:
            return
        try:
            os.fsync(self._fd)
        except OSError as exc:
            raise self._error(exc) from None
        self._dirty = False
        self._last_sync = self._clock()
        self.syncs += 1

    def close(self) -> None:
        """fsync what is pending and close; safe to call twice."""
        if self._fd is None:
            return
        try:
            if self._dirty:
                self.sync()
        finally:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> JournalWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _record(self, kind: bytes, payload: bytes) -> None:
        self._write(_HEAD.pack(len(payload), zlib.crc32(kind + payload), kind) + payload)

    def _write(self, data: bytes) -> None:
        if self._fd is None:
            raise JournalError(f"record: the journal {str(self.path)!r} is closed")
        view = memoryview(data)
        while view:
            try:
                n = os.write(self._fd, view)
            except InterruptedError:
                continue
            except OSError as exc:
                raise self._error(exc) from None
            view = view[n:]
        self._dirty = True

    def _error(self, exc: OSError) -> JournalError:
        return JournalError(
            f"record: cannot write the journal {str(self.path)!r}: {exc.strerror or exc}; the {self.frames} frames "
            f"written before are kept there (`livelaban record --recover {self.path}` writes them to a C3D)"
        )


@dataclass
class Journal:
    """What a journal holds: the stream description and the frames by index (with their times)."""

    path: Path
    info: StreamInfo | None
    rows: dict[int, np.ndarray] = field(default_factory=dict)
    times: dict[int, float] = field(default_factory=dict)
    torn_bytes: int = 0


def read_journal(path: str | Path) -> Journal:
    """Read a journal back, up to its first record cut short or damaged; raises `FormatError` if it is not a
    journal or holds no stream description before a frame."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise FormatError(f"cannot read the journal {str(path)!r}: {exc.strerror or exc}") from None
    if not raw.startswith(MAGIC):
        raise FormatError(f"{str(path)!r} is not a livelaban journal (no {MAGIC!r} at its start)")
    out = Journal(path, None)
    pos, n_rows = len(MAGIC), 0
    while pos < len(raw):
        if pos + _HEAD.size > len(raw):
            break
        size, crc, kind = _HEAD.unpack_from(raw, pos)
        start, end = pos + _HEAD.size, pos + _HEAD.size + size
        if size > MAX_PAYLOAD or end > len(raw) or zlib.crc32(kind + raw[start:end]) != crc:
            break
        payload = raw[start:end]
        if kind == STREAM:
            d = json.loads(payload.decode("utf-8"))
            out.info = StreamInfo(d["performer"], tuple(d["marker_names"]), float(d["rate_hz"]), d["up_axis"],
                                  d["source"])
            n_rows = len(out.info.marker_names)
        elif kind == FRAME:
            if out.info is None:
                raise FormatError(f"journal {str(path)!r}: a frame at byte {pos} before any stream description")
            if size != _FRAME.size + 12 * n_rows:
                break
            index, t_s = _FRAME.unpack_from(payload, 0)
            out.rows[index] = np.frombuffer(payload, "<f4", 3 * n_rows, _FRAME.size).reshape(n_rows, 3).copy()
            out.times[index] = t_s
        pos = end
    out.torn_bytes = len(raw) - pos
    return out
