"""The replay driver: a recorded file played on the wall clock as a live system would deliver it.

URL: ``replay:PATH?speed=1&loop=0&start_s=&end_s=&skeleton=&units=&performer=&up=``.

Pacing: frame k of the played window (k = 0, 1, 2, ... counted from the first frame released, across loops) is
due at ``t_start + (t_k - t_0) / speed`` on `time.monotonic()`, t_k being the frame's file time (``k / rate_hz``
from the start for a regular file; a times column with a pause pauses the replay too), with `t_start` taken at
the first `read()`.
Every due time is computed from the start, never from the previous frame, so lateness never accumulates
(no drift). ``speed=0`` releases frames as fast as they are read. `read(timeout_s)` sleeps until the next frame
is due, or returns None when it is not due within `timeout_s`.

Frames: `Frame.index` is the file's frame number, `Frame.t_s` the file's time of the frame (its times column,
or ``frame_number / rate_hz``), `Frame.recv_s` the `time.monotonic()` of its release. With ``loop=1`` the window
repeats without end and the numbering goes on: pass c (0, 1, ...) of a window of n frames gives frame j the
index ``index_j + c * n`` and the time ``t_j + c * T``, as a live stream that never restarts, T being the
window's duration (``n / rate_hz`` for a regular file).

Performers: C3D labels ``Derrick:LWRA``, ``Anna:LWRA`` become the performers "Derrick" and "Anna", each with
its marker names without the prefix (markers without a prefix, when others have one, go to performer "0").
A file without prefixes is one performer named by ``performer=`` (default "0"); in a file with several,
``performer=NAME`` keeps only that one. All performers of one instant are released at the same due time.
"""

from __future__ import annotations

import math
import time
from collections import deque
from pathlib import Path

import numpy as np
from livelaban.drivers.base import Driver, Option, bad_setting, non_negative, parse_bool

from livelaban.capture.frame import UP_AXES, Frame, Recording, StreamInfo
from livelaban.errors import DriverError, EndOfStream

DEFAULT_PERFORMER = "0"


def _up(text: str) -> str:
    """``x``, ``y`` or ``z``; a leading sign is ignored."""
    axis = text.strip().lower().lstrip("+-")
    if axis not in UP_AXES:
        raise ValueError(f"must be one of {UP_AXES}, got {text!r}")
    return axis


def split_performers(names: tuple[str, ...], default: str = DEFAULT_PERFORMER) -> dict[str, list[int]]:
    """Group marker indices by their ``Subject:`` prefix, in order of first appearance.

    Examples:
        >>> split_performers(("Derrick:LWRA", "Anna:LWRA", "Derrick:RWRA"))
        {'Derrick': [0, 2], 'Anna': [1]}
        >>> split_performers(("LWRA", "RWRA"), default="solo")
        {'solo': [0, 1]}
    """
    groups: dict[str, list[int]] = {}
    prefixed = any(":" in n and n.split(":", 1)[0].strip() for n in names)
    for i, name in enumerate(names):
        prefix = name.split(":", 1)[0].strip() if ":" in name else ""
        who = prefix if (prefixed and prefix) else default
        groups.setdefault(who, []).append(i)
    return groups


def _strip_prefix(name: str) -> str:
    return name.split(":", 1)[1] if ":" in name and name.split(":", 1)[0].strip() else name


class ReplayDriver(Driver):
    """Plays a C3D, TRC, QTM TSV, BVH or ASF/AMC file as a live stream paced on the monotonic clock.

    Examples:
        >>> import pathlib, tempfile, numpy as np
        >>> from livelaban.drivers.formats.c3d import write_c3d
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "take.c3d"
        >>> write_c3d(path, Recording(("A:x", "A:y"), np.zeros((10, 2, 3)) + 1.0, 30.0, first_frame=1))
        >>> with ReplayDriver(str(path), speed=0) as drv:
        ...     frames = list(drv)
        >>> len(frames), frames[0].performer, drv.streams["A"].marker_names, frames[-1].index
        (10, 'A', ('x', 'y'), 10)
    """

    scheme = "replay"
    summary = "replay a recorded C3D/TRC/TSV/BVH/AMC file on the wall clock, as if live"
    options = {
        "speed": Option(non_negative, 1.0, "playback speed factor; 0 = as fast as possible"),
        "loop": Option(parse_bool, False, "repeat the window without end, frame numbers and times going on"),
        "start_s": Option(non_negative, None, "start of the window, seconds from the file's first frame"),
        "end_s": Option(non_negative, None, "end of the window (exclusive), seconds from the first frame"),
        "skeleton": Option(str, None, "ASF skeleton for an .amc file (default: the .asf beside it)"),
        "units": Option(str, None, "length unit overriding the file's: mm, cm, m or in"),
        "performer": Option(str, None, "name of a file's only performer, or the one performer to keep"),
        "up": Option(_up, None, "vertical axis overriding the file's (x, y or z)"),
    }

    def __init__(
        self,
        target: str,
        *,
        speed: float = 1.0,
        loop: bool = False,
        start_s: float | None = None,
        end_s: float | None = None,
        skeleton: str | None = None,
        units: str | None = None,
        performer: str | None = None,
        up: str | None = None,
        recording: Recording | None = None,
    ) -> None:
        super().__init__()
        if not speed >= 0 or math.isinf(speed):
            raise bad_setting('replay', f"speed must be a finite number >= 0, got {speed!r}")
        if start_s is not None and end_s is not None and end_s <= start_s:
            raise bad_setting('replay', f"end_s={end_s!r} must be after start_s={start_s!r}")
        if recording is None:
            if not target:
                raise bad_setting('replay', "no file given; use replay:PATH, e.g. replay:take.c3d")
            from livelaban.drivers.formats import read_recording

            recording = read_recording(Path(target), skeleton=skeleton, units=units)
        self.recording = recording
        self.speed, self.loop = float(speed), bool(loop)
        self.counters["loops"] = 0
        rec = recording
        if rec.n_frames == 0 or len(rec.marker_names) == 0:
            raise DriverError(
                f"replay: {rec.source or target!r} holds no data ({rec.n_frames} frames, {len(rec.marker_names)} markers)"
            )
        up_axis = up or rec.up_axis

        # the window [start_s, end_s), in seconds from the file's first frame
        rel = np.array([rec.time_of(k) for k in range(rec.n_frames)]) - rec.time_of(0)
        lo = 0 if start_s is None else int(np.searchsorted(rel, start_s - 1e-9, side="left"))
        hi = rec.n_frames if end_s is None else int(np.searchsorted(rel, end_s - 1e-9, side="left"))
        if hi <= lo:
            raise DriverError(
                f"replay: window start_s={start_s!r} end_s={end_s!r} holds no frame of {rec.source!r} "
                f"({rec.n_frames} frames, {rel[-1]:.3f} s)"
            )
        self._lo, self._n = lo, hi - lo
        self._times = rel[lo:hi] + rec.time_of(0)
        self._rel = self._times - self._times[0]  # due offsets of one pass, in file seconds
        self._cycle_s = max(self._n / rec.rate_hz, float(self._rel[-1]) + 1.0 / rec.rate_hz)

        groups = split_performers(rec.marker_names, performer or DEFAULT_PERFORMER)
        if performer is not None:
            if performer not in groups:
                raise bad_setting('replay', f"no performer {performer!r} in {rec.source!r}; it has {sorted(groups)}")
            groups = {performer: groups[performer]}
        self._groups: list[tuple[str, np.ndarray | None, int]] = []
        for who, idx in groups.items():
            names = tuple(_strip_prefix(rec.marker_names[i]) for i in idx)
            self.streams[who] = StreamInfo(who, names, rec.rate_hz, up_axis, rec.source or str(target))
            full = len(idx) == len(rec.marker_names)
            self._groups.append((who, None if full else np.asarray(idx), len(idx)))
        self._pending: deque[Frame] = deque()
        self._k = 0  # instants released so far
        self._t_start: float | None = None

    def due_s(self, k: int) -> float:
        """Monotonic time at which instant k (counted from the first release) is due."""
        if self._t_start is None or self.speed == 0:
            return self._t_start or 0.0
        cycle, j = divmod(k, self._n)
        return self._t_start + (cycle * self._cycle_s + float(self._rel[j])) / self.speed

    def read(self, timeout_s: float | None = None) -> Frame | None:
        if self._closed:
            raise DriverError("replay: read() on a closed driver")
        if self._pending:
            return self._release(self._pending.popleft())
        k = self._k
        cycle, j = divmod(k, self._n)
        if cycle > 0 and not self.loop:
            raise EndOfStream(f"replay: end of {self.recording.source!r} after {k} frames")
        now = time.monotonic()
        if self._t_start is None:
            self._t_start = now
        if self.speed > 0:
            wait = self.due_s(k) - now
            if wait > 0:
                if timeout_s is not None and wait > timeout_s:
                    if timeout_s > 0:
                        time.sleep(timeout_s)
                    return None
                time.sleep(wait)
        if j == 0 and cycle > 0:
            self.counters["loops"] += 1
        self._k = k + 1
        rec = self.recording
        row = self._lo + j
        index = rec.first_frame + row + cycle * self._n
        t_s = float(self._times[j]) + cycle * self._cycle_s
        recv_s = time.monotonic()
        for who, idx, n in self._groups:
            pos = rec.positions[row] if idx is None else rec.positions[row, idx]
            frame = Frame(index, t_s, recv_s, np.array(pos, dtype=np.float32), who).check(n)
            self._pending.append(frame)
        return self._release(self._pending.popleft())

    def _release(self, frame: Frame) -> Frame:
        self.counters["frames"] += 1
        return frame
