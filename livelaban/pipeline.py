"""The live loop: one driver in, one segmenter per performer, event sinks out, clocks and counters.

This is the only module with a clock in it. Policy for bad input, decided here and nowhere else:
- a frame that fails its check (`BadFrame`) is counted in `skipped` and dropped; the loop goes on;
- NaN markers are data, not errors: the resampler bridges short gaps and flags long ones;
- a silent source (`read` times out) keeps the loop alive: status messages go on, with fps 0;
- a sink that fails is counted per sink and never stops the loop (OSC targets never raise anyway);
- a performer's source time going back by more than `REWIND_S` (a restarted server, a new take on the same
  stream) starts a new take for that performer: its chain is flushed (those events go out first), reset, and
  fed the frame; counted in `restarts`. A smaller step back (a reordered datagram) stays a skipped `BadFrame`;
- `EndOfStream` ends the run after flushing every segmenter; any other `DriverError` ends it too.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np

from livelaban.capture.frame import Frame, StreamInfo
from livelaban.errors import BadFrame, EndOfStream, InvariantError, LivelabanError
from livelaban.output.events import Boundary, Event, Phrase, Segment, Status
from livelaban.segment.phrases import PhrasePicker
from livelaban.segment.segmenter import Segmenter
from livelaban.segment.wholebody import BodyDescriptor, CloudSampler
from livelaban.stage import Sink, Stage

LATENCY_WINDOW = 8192  # frames of latency kept for statistics (a minute at 120 Hz)
REWIND_S = 1.0  # a performer's time going back by more than this is a new take (docs/decisions.md)


@dataclass
class Chain:
    """The stages of one performer between a driver's frames and the events: itself a `Stage[Frame, Event]`.

    limbs (`LimbStreams`: per limb the stream has, marker map → resampler (source rate → model rate) →
    normaliser; model frame k of every limb together) → segmenter (a voter per limb); each a
    `livelaban.stage.Stage`. `notes` are said once in the log when the chain is built (fewer voters). The phrase level, when `phrases` is given, sees the whole
    frame: cloud sampler (every marker → model rate) → whole-body descriptor → phrase picker, which hears
    the segmenter's final boundaries and how far it has settled. `Segment` events then wait until the
    phrase picker has settled past their start, and carry their phrase index (`Segment.phrase`).
    """

    info: StreamInfo
    limbs: Stage[tuple[float, np.ndarray], tuple[int, np.ndarray]]
    segmenter: Segmenter
    notes: list = field(default_factory=list)
    phrases: PhrasePicker | None = None
    cloud: CloudSampler | None = None
    body: BodyDescriptor | None = None
    n_model_frames: int = 0
    first_t_s: float | None = None
    _held: list = field(default_factory=list)  # segments waiting for their phrase
    _phrase_frames: list = field(default_factory=list)  # final phrase frames after the last released segment
    _n_phrases_before: int = 0  # final phrase frames already behind every released segment
    last_t_s: float | None = None  # the last frame's time the resampler took

    @property
    def lag(self) -> int:
        """Model frames from a frame's arrival to its final boundary decision at the earliest."""
        return int(self.limbs.lag) + int(self.segmenter.lag)

    def process(self, frame: Frame, /) -> list[Event]:
        frame.check(self.info.n_markers)
        if self.first_t_s is None:  # model frame 0 is the stream's first frame, as the resampler counts
            self.first_t_s = self.segmenter.time_origin_s = frame.t_s
            if self.phrases is not None:
                self.phrases.time_origin_s = frame.t_s
        events = self._model_frames(self.limbs.process((frame.t_s, frame.positions)))
        self.last_t_s = frame.t_s
        if self.cloud is None:
            return events
        return self._phrase_level(events, self.cloud.process((frame.t_s, frame.positions)), end=False)

    def _phrase_level(self, events: list[Event], clouds: list, *, end: bool) -> list[Event]:
        """Tell the phrase picker the gesture level's news, run it on the new clouds, release segments."""
        phrases, body = self.phrases, self.body
        assert phrases is not None and body is not None  # built together with the cloud sampler
        out: list[Event] = []
        for ev in events:
            if isinstance(ev, Boundary) and ev.status == "final":
                phrases.gesture(ev.frame)
            if isinstance(ev, Segment):
                self._held.append(ev)
            else:
                out.append(ev)
        phrases.settle(math.inf if end else self.segmenter.picker.settled)
        for k, cloud in clouds:
            for row in body.process(cloud):
                out += phrases.process((k, row))
        if end:
            out += phrases.flush()
        for ev in out:
            if isinstance(ev, Phrase) and ev.status == "final":
                self._phrase_frames.append(ev.frame)
        settled = math.inf if end else phrases.settled
        while self._held and self._held[0].start < settled:
            seg = self._held.pop(0)
            while self._phrase_frames and self._phrase_frames[0] <= seg.start:
                self._phrase_frames.pop(0)
                self._n_phrases_before += 1
            # sent now, with its phrase: decided now, if the phrase level held it past its own decision
            decided = max(seg.decided_at, self.n_model_frames - 1)
            out.append(dataclasses.replace(seg, phrase=self._n_phrases_before, decided_at=decided))
        return out

    def _model_frames(self, resampled: list[tuple[int, np.ndarray]]) -> list[Event]:
        events: list[Event] = []
        for k, points in resampled:
            events += self.segmenter.process((k, points))
            self.n_model_frames = k + 1
        return events

    def flush(self) -> list[Event]:
        """End of stream: the resamplers' held frames, then what the segmenter still holds."""
        events = self._model_frames(self.limbs.flush()) + self.segmenter.flush()
        if self.cloud is None:
            return events
        return self._phrase_level(events, self.cloud.flush(), end=True)

    def reset(self) -> None:
        """A new take: every stage as built."""
        for stage in (self.limbs, self.segmenter, self.phrases, self.cloud, self.body):
            if stage is not None:
                stage.reset()
        self.n_model_frames, self.first_t_s, self.last_t_s = 0, None, None
        self._held, self._phrase_frames, self._n_phrases_before = [], [], 0


@dataclass
class _Window:
    """Counts over the current status interval."""

    frames: int = 0
    latencies_ms: list = field(default_factory=list)


class Pipeline:
    """Reads `driver`, builds a `Chain` per performer with `make_chain(info)`, sends events to `sinks`.

    `sinks` are objects with `send(event)`; status goes to them every `status_interval_s`.
    `clock` is `time.monotonic` (tests may pass another). With `strict`, a performer whose chain cannot be
    built (its markers fit no preset) ends the run with that error (offline work); otherwise it is counted
    and its frames are skipped while the other performers go on (a live rig).
    """

    def __init__(self, driver, make_chain: Callable[[StreamInfo], Chain], sinks: list[Sink], *,
                 status_interval_s: float = 1.0, read_timeout_s: float = 0.1,
                 clock: Callable[[], float] = time.monotonic, strict: bool = False) -> None:
        self.strict = strict
        self.driver, self.make_chain, self.sinks = driver, make_chain, list(sinks)
        self.status_interval_s, self.read_timeout_s, self.clock = status_interval_s, read_timeout_s, clock
        self.chains: dict[str, Chain] = {}
        self.counters = {"frames": 0, "skipped": 0, "events": 0, "sink_errors": 0, "chain_errors": 0,
                         "restarts": 0}
        # receive-to-done time of the latest frames, a fixed window (a run of days keeps constant memory)
        self.latencies_ms: deque[float] = deque(maxlen=LATENCY_WINDOW)
        self.errors: list[str] = []  # first messages of each kind of skip, for the log
        self.notes: list[str] = []  # what the log says once: the chains' notes (fewer voters), as they are built
        self.stopped = False

    def _emit(self, events: list[Event]) -> None:
        for ev in events:
            self.counters["events"] += 1
            for sink in self.sinks:
                try:
                    sink.send(ev)
                except Exception as exc:  # noqa: BLE001 — a sink must never stop the loop
                    self.counters["sink_errors"] += 1
                    self._note(f"sink {sink!r}: {exc}")

    def emit(self, events: list[Event]) -> None:
        """Send events made outside the chains (a control cue's `Mark`) to every sink, as the loop's own."""
        self._emit(events)

    def _note(self, message: str) -> None:
        if len(self.errors) < 100:
            self.errors.append(message)

    def _chain(self, performer: str) -> Chain | None:
        chain = self.chains.get(performer)
        if chain is None:
            info = self.driver.streams.get(performer)
            if info is None:
                return None
            chain = self.chains[performer] = self.make_chain(info)
            self.notes.extend(chain.notes)
        return chain

    def step(self, frame: Frame) -> list[Event]:
        """Process one driver frame; return its events (already sent to the sinks)."""
        self.counters["frames"] += 1
        tail: list[Event] = []  # the events of the take a rewind ended, sent before this frame's
        try:
            chain = self._chain(frame.performer)
            if chain is None:
                raise BadFrame(f"frame {frame.index}: unknown performer {frame.performer!r}")
            if chain.last_t_s is not None and frame.t_s < chain.last_t_s - REWIND_S:  # a new take
                self._note(f"performer {frame.performer!r}: time went back from {chain.last_t_s:.3f} s to "
                           f"{frame.t_s:.3f} s: a new take")
                tail = chain.flush()
                chain.reset()
                self.counters["restarts"] += 1
                self._emit(tail)
            events = chain.process(frame)
        except InvariantError:
            raise  # a bug, not bad input: never counted as a skipped frame
        except BadFrame as exc:
            self.counters["skipped"] += 1
            self._note(str(exc))
            return tail
        except LivelabanError as exc:  # e.g. a marker map that cannot be built for a new performer
            if self.strict:
                raise
            self.counters["chain_errors"] += 1
            self._note(str(exc))
            return tail
        self._emit(events)
        return tail + events

    def status(self, window: _Window, elapsed_s: float) -> Status:
        c = self.driver.counters
        lat = float(np.percentile(window.latencies_ms, 99)) if window.latencies_ms else 0.0
        return Status(
            fps=window.frames / elapsed_s if elapsed_s > 0 else 0.0,
            frames=self.counters["frames"],
            dropped=int(c.get("dropped", 0)),
            malformed=int(c.get("malformed", 0)),
            skipped=self.counters["skipped"],
            latency_ms=lat,
            performers=len(self.chains),
        )

    def run(self, *, max_frames: int | None = None, duration_s: float | None = None,
            on_status: Callable[[Status], None] | None = None) -> Iterator[Event]:
        """Run until the stream ends (or `max_frames`, `duration_s`, or `stop()`), yielding each event as it is
        decided (after the sinks have it; status events go to the sinks and `on_status` only). Nothing is
        kept: a run of days holds only the chains' bounded state."""
        start = last_status = self.clock()
        window = _Window()
        n = 0
        while not self.stopped:
            try:
                frame = self.driver.read(self.read_timeout_s)
            except EndOfStream:
                break
            now = self.clock()
            events: list[Event] = []
            if frame is not None:
                events = self.step(frame)
                done = self.clock()  # before the caller sees the events: their handling is not the loop's
                lat = (done - frame.recv_s) * 1e3
                window.frames += 1
                window.latencies_ms.append(lat)
                self.latencies_ms.append(lat)
                n += 1
                now = done
            if now - last_status >= self.status_interval_s:
                st = self.status(window, now - last_status)
                self._emit([st])
                if on_status is not None:
                    on_status(st)
                window, last_status = _Window(), now
            yield from events
            if (max_frames is not None and n >= max_frames) or (
                duration_s is not None and now - start >= duration_s
            ):
                break
        for chain in self.chains.values():
            tail = chain.flush()
            self._emit(tail)
            yield from tail

    def stop(self) -> None:
        """Ask `run` to return after the current frame (from a signal handler or another thread)."""
        self.stopped = True
