"""The loop's side of the monitor: what it keeps of the events, and the snapshot it hands to the server.

`MonitorFeed` is a `Sink` (the loop sends it every event, as it sends OSC) and a `LoopTap` hook: `tick()`
runs in the loop's thread before every read and, `rate_hz` times a second, copies what the page shows into
a snapshot (plain values and copies: nothing the loop goes on changing). The handoff to the server's thread
is a one-slot mailbox: the newest snapshot replaces one not yet taken, which is counted in ``dropped``, so
the loop never waits for the server; a snapshot holds the whole state, so a dropped one loses nothing that
the next does not carry.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable

from livelaban.output.events import Boundary, Mark, Segment, Status


def picker_thresholds(picker) -> tuple[int, float, bool] | None:
    """(window, min_peak, centred) of a picker with a dynamic threshold, looking through a `SpacedPicker`:
    centred for the paper's dual threshold, past bins only for the fast picker (`CausalPicker`, which has a
    `fall`); None for others."""
    inner = getattr(picker, "picker", picker)
    window, min_peak = getattr(inner, "window", None), getattr(inner, "min_peak", None)
    if isinstance(window, int) and isinstance(min_peak, (int, float)):
        return window, float(min_peak), not hasattr(inner, "fall")
    return None


class _Performer:
    """The recent events of one performer."""

    def __init__(self, keep: int) -> None:
        self.boundaries: deque = deque(maxlen=keep)
        self.segments: deque = deque(maxlen=keep)
        self.other: deque = deque(maxlen=keep)  # later kinds of event (phrases): drawn if they span time


class MonitorFeed:
    """Keeps the last `keep` events of each kind per performer; `tick` publishes snapshots at `rate_hz`."""

    def __init__(self, *, rate_hz: float = 5.0, keep: int = 500,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not rate_hz > 0:
            raise ValueError(f"monitor rate must be > 0 Hz, got {rate_hz!r}")
        self.period_s, self.keep, self.clock = 1.0 / rate_hz, keep, clock
        self.pipeline = self.tap = self.control = None
        self.performers: dict[str, _Performer] = {}
        self.marks: deque = deque(maxlen=keep)
        self.status: Status | None = None
        self.counts = {"boundary": 0, "segment": 0, "mark": 0, "status": 0, "other": 0}
        self.counters = {"snapshots": 0, "dropped": 0}
        self._slot: deque = deque(maxlen=1)  # the mailbox; deque append/popleft are thread-safe
        self._next_s = -float("inf")
        self._seq = 0

    def attach(self, pipeline, tap, control=None) -> None:
        """Read the chains of `pipeline`, the driver counters and pause of `tap` (a `LoopTap`), `control`'s
        counters; tick before every read."""
        self.pipeline, self.tap, self.control = pipeline, tap, control
        tap.hooks.append(self.tick)

    def _of(self, performer: str) -> _Performer:
        p = self.performers.get(performer)
        if p is None:
            p = self.performers[performer] = _Performer(self.keep)
        return p

    def send(self, event) -> None:
        if isinstance(event, Boundary):
            self._of(event.performer).boundaries.append(event)
            self.counts["boundary"] += 1
        elif isinstance(event, Segment):
            self._of(event.performer).segments.append(event)
            self.counts["segment"] += 1
        elif isinstance(event, Mark):
            self.marks.append(event)
            self.counts["mark"] += 1
        elif isinstance(event, Status):
            self.status = event
            self.counts["status"] += 1
        else:
            self._of(str(getattr(event, "performer", "0"))).other.append(event)
            self.counts["other"] += 1

    def close(self) -> None:
        pass

    def tick(self, *, force: bool = False) -> None:
        """Publish a snapshot if one is due (or `force`); the loop's thread only."""
        now = self.clock()
        if not force and now < self._next_s:
            return
        self._next_s = now + self.period_s
        if self._slot:
            self.counters["dropped"] += 1
        self._slot.append(self.snapshot())
        self.counters["snapshots"] += 1

    def take(self) -> dict | None:
        """The newest snapshot not yet taken, or None (the server's thread)."""
        try:
            return self._slot.popleft()
        except IndexError:
            return None

    def snapshot(self) -> dict:
        """Everything the page shows, copied out of the loop's state (the loop's thread only)."""
        self._seq += 1
        chains: dict = dict(self.pipeline.chains) if self.pipeline is not None else {}
        hist = {}
        for performer, chain in chains.items():
            seg = chain.segmenter
            first, bins = seg.recent_bins()
            hist[performer] = {
                "rate_hz": seg.rate_hz, "time_origin_s": seg.time_origin_s, "first": first, "bins": bins,
                "n_frames": chain.n_model_frames, "thresholds": picker_thresholds(seg.picker),
            }
        events = {
            performer: {"boundaries": tuple(p.boundaries), "segments": tuple(p.segments), "other": tuple(p.other)}
            for performer, p in self.performers.items()
        }
        tap = self.tap
        return {
            "seq": self._seq,
            "wall_s": time.time(),
            "status": self.status,
            "driver": dict(tap.counters) if tap is not None else {},
            "paused": bool(tap is not None and tap.paused),
            "paused_frames": tap.tap_counters["paused_frames"] if tap is not None else 0,
            "control": dict(self.control.counters) if self.control is not None else None,
            "histograms": hist,
            "events": events,
            "marks": tuple(self.marks),
            "counts": dict(self.counts),
            "feed": dict(self.counters),
        }
