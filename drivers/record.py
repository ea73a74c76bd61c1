"""Recording: one performer's frames from any driver into a `Recording` (the inverse of replay), journaled as they
arrive (`drivers/journal.py`) so that a stop signal, a kill or a crash loses nothing received; `recover` turns a
journal left behind into the same `Recording`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from livelaban.drivers.base import Driver, bad_setting
from livelaban.drivers.journal import SUFFIX, JournalWriter, journal_path, read_journal
from livelaban.drivers.replay import DEFAULT_PERFORMER

from livelaban.capture.frame import Recording, StreamInfo
from livelaban.errors import DriverError, EndOfStream, FormatError


def record_stream(
    driver: Driver,
    *,
    performer: str | None = None,
    duration_s: float | None = None,
    n_frames: int | None = None,
    poll_s: float = 0.1,
    journal: JournalWriter | None = None,
    stop: Callable[[], bool] | None = None,
) -> Recording:
    """Collect one performer's frames from any driver into a `Recording`.

    Frames are placed at their own index, so frames the source dropped stay as NaN rows between first and last.
    Stops at the end of the stream, after `duration_s` of wall clock, after `n_frames` frames of the performer,
    when `stop()` says so (checked at least every `poll_s`: the CLI's signal handlers set it), or at Ctrl-C
    (KeyboardInterrupt while waiting for a frame), keeping what was collected. With a `journal`, the performer's
    `StreamInfo` and every frame kept are appended to it as they arrive. Marker names carry the performer as a C3D
    subject prefix (``Derrick:LWRA``) unless it is the default "0".

    Raises:
        ConfigError: a duration or frame count out of range.
        DriverError: several performers and none chosen, the chosen one never appears, or no frame arrived.
        JournalError: the journal cannot be written (a full disk); what it holds is kept.
    """
    if duration_s is not None and not duration_s > 0:
        raise bad_setting("record", f"duration_s must be > 0, got {duration_s!r}")
    if n_frames is not None and n_frames < 1:
        raise bad_setting("record", f"n_frames must be >= 1, got {n_frames!r}")
    t0 = time.monotonic()
    rows: dict[int, np.ndarray] = {}
    times: dict[int, float] = {}
    who = performer
    journaled = False
    while n_frames is None or len(rows) < n_frames:
        if stop is not None and stop():
            break
        timeout = poll_s
        if duration_s is not None:
            left = duration_s - (time.monotonic() - t0)
            if left <= 0:
                break
            timeout = min(poll_s, left)
        try:
            frame = driver.read(timeout)
        except (EndOfStream, KeyboardInterrupt):  # Ctrl-C ends a recording and keeps what was collected
            break
        if frame is None:
            if journal is not None:
                journal.tick()
            continue
        if who is None:
            if len(driver.streams) > 1:
                raise DriverError(f"record: the stream has performers {sorted(driver.streams)}; choose one")
            who = frame.performer
        if frame.performer != who:
            continue
        row = np.array(frame.positions, dtype=np.float32)
        if journal is not None:
            if not journaled:
                journal.stream(driver.streams[who])
                journaled = True
            journal.frame(frame.index, frame.t_s, row)
        rows[frame.index] = row
        times[frame.index] = frame.t_s
    if not rows:
        known = sorted(driver.streams)
        what = f"performer {who!r}" if who is not None else "any performer"
        raise DriverError(f"record: no frame of {what} arrived (the stream has {known})")
    return assemble(driver.streams[who], rows, times)


def assemble(info: StreamInfo, rows: dict[int, np.ndarray], times: dict[int, float]) -> Recording:
    """The `Recording` of one performer's frames by index (gaps NaN), its rate the stream's or, for a source
    that states none, the frames' own."""
    who = info.performer
    first, last = min(rows), max(rows)
    positions = np.full((last - first + 1, info.n_markers, 3), np.nan, dtype=np.float32)
    for index, pos in rows.items():
        positions[index - first] = pos
    rate_hz = info.rate_hz
    if not rate_hz > 0:  # a source without a nominal rate: take it from the frames' own times
        idx = np.array(sorted(times))
        t = np.array([times[i] for i in idx])
        steps = np.diff(t) / np.diff(idx) if len(idx) > 1 else np.array([])
        steps = steps[steps > 0]
        if not len(steps):
            raise DriverError(f"record: the source states no rate and its frame times give none ({len(rows)} frames)")
        # The mean period of the ordinary steps: a median would take the most common step, which for times in
        # whole milliseconds is not the period (240 Hz: 4 ms steps with every sixth 5 ms, the median 250 Hz).
        # Steps more than twice or under half the median (a pause, a clock jump) are left out.
        median = np.median(steps)
        rate_hz = float(1.0 / steps[(steps >= 0.5 * median) & (steps <= 2.0 * median)].mean())
    names = info.marker_names if who == DEFAULT_PERFORMER else tuple(f"{who}:{n}" for n in info.marker_names)
    meta = {"performer": who, "n_recorded": len(rows), "n_gaps": positions.shape[0] - len(rows)}
    return Recording(names, positions, rate_hz, first, info.up_axis, info.source, None, meta)


def recover_paths(path: str | Path, output: str | Path | None = None) -> tuple[Path, Path]:
    """(journal, C3D) for ``record --recover PATH [OUTPUT]``: PATH is the journal or the output it was kept for.

    Examples:
        >>> [str(p) for p in recover_paths("take.c3d")], [str(p) for p in recover_paths("take.c3d.journal", "x.c3d")]
        (['take.c3d.journal', 'take.c3d'], ['take.c3d.journal', 'x.c3d'])
    """
    path = Path(path)
    if path.name.endswith(SUFFIX):
        journal, default = path, Path(str(path)[: -len(SUFFIX)])
    else:
        journal, default = journal_path(path), path
    return journal, Path(output) if output is not None else default


def recover(journal: str | Path) -> Recording:
    """The `Recording` a journal holds (every frame up to its first damaged record); `meta["torn_bytes"]` says what
    was left over. Raises `FormatError` for a file that is not a journal or holds no frame."""
    j = read_journal(journal)
    if j.info is None or not j.rows:
        raise FormatError(f"journal {str(j.path)!r} holds no frame to recover")
    rec = assemble(j.info, j.rows, j.times)
    rec.meta["torn_bytes"] = j.torn_bytes
    return rec
