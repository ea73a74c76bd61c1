"""What the segmenter tells the world: boundaries (provisional, final, retracted), segments, phrases, status.

Frames here are model frames (30 Hz) counted from the stream's first frame; `t_s` is the source clock time
of that frame. Every event says which frame it describes and at which frame it was decided, so that its
latency is stated, not hidden (aubio's onset delay, in frames).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

FACTORS = ("space", "time", "weight", "flow")
BoundaryStatus = Literal["provisional", "final", "retracted"]


@dataclass(frozen=True)
class Boundary:
    """A segment boundary at model frame `frame`.

    `status` is "provisional" (from the partial histogram, early), "final" (from the complete histogram),
    or "retracted" (a provisional boundary that the final histogram did not confirm). `strength` is the
    histogram height at the peak; `decided_at` the model frame whose arrival decided it.
    """

    frame: int
    t_s: float
    strength: float
    decided_at: int
    status: BoundaryStatus = "final"
    performer: str = "0"

    @property
    def lag(self) -> int:
        """Frames between the boundary and its decision."""
        return self.decided_at - self.frame


@dataclass(frozen=True)
class Segment:
    """The span between two consecutive final boundaries, with its mean Effort per factor.

    `effort` holds one value per factor of `FACTORS`, in [-1, 1]: the mean over the rated candidate
    segments inside the span of (condensing − indulging) rating; NaN where none was rated.
    """

    start: int
    end: int
    t_start_s: float
    t_end_s: float
    effort: tuple[float, float, float, float]
    decided_at: int
    performer: str = "0"
    phrase: int = 0
    """The phrase this segment belongs to: the number of final phrase boundaries at or before its start
    (0 before the first; always 0 when the phrase level is off)."""


PhraseStatus = Literal["provisional", "final"]


@dataclass(frozen=True)
class Phrase:
    """A phrase boundary at model frame `frame` (`livelaban.segment.phrases`), above the gesture boundaries.

    "provisional" is the two-window test's own frame, decided `PhrasePicker.lag` frames after it; "final"
    sits on the nearest final gesture boundary (within `phrases.snap` frames), decided once the gesture level
    has settled there. Every provisional one is followed by exactly one final one. `strength` is the
    two-window novelty; `index` (final only) counts the final phrase boundaries so far, 1 for the first:
    the segments from here on carry it as their `phrase`.
    """

    frame: int
    t_s: float
    strength: float
    decided_at: int
    status: PhraseStatus = "final"
    performer: str = "0"
    index: int = 0

    @property
    def lag(self) -> int:
        """Frames between the phrase boundary and its decision."""
        return self.decided_at - self.frame


@dataclass(frozen=True)
class Status:
    """Once a second: how the loop keeps up."""

    fps: float
    frames: int
    dropped: int
    malformed: int
    skipped: int
    latency_ms: float
    performers: int


@dataclass(frozen=True)
class Mark:
    """A cue the operator stamped into the stream (`/livelaban/control/mark`, `livelaban/control.py`).

    `t_s` is the source clock time of the newest frame read when the cue arrived (NaN before the first
    frame); `frames` the frames the loop had read by then.
    """

    name: str
    t_s: float
    frames: int


Event = Boundary | Segment | Phrase | Status | Mark
"""Everything a segmenter or the loop sends to the sinks."""
