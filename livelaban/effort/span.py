"""The Effort of a chosen span of a take: the mean over the candidate segments inside it, each rated by the
model that rates the live loop's `Segment` Effort (`livelaban effort` passes the arms' rating model under
`model.rating: separate`, decision 37, else the vote model), as the live loop rates it.

A `Segment` event's Effort is the mean, over the rated candidate segments [s, e] inside it, of the
(condensing − indulging) rating (`livelaban.segment.segmenter`); a span is rated the same way, so the Effort of
a span between two final boundaries is that segment's Effort. `CandidateRatings.of(points, model)` runs the
take's normalised model frames through `FeatureStream` and `IncrementalScorer` once (the live path, which
equals the offline scorer `score_offline`) and keeps every rated candidate; `span(start, end)` then rates
any span from them, so many windows of one take cost one pass.

Which candidates rate a span [start, end] (model frames; docs/decisions.md, "the Effort of a span"):
- every rated candidate with start <= s and e <= end (lengths min_len..max_len, 20..100 frames for the
  shipped model), each the mean of its boundary variants' ratings, weighing the same;
- if there is none, because the span is shorter than min_len frames (but at least 0.5 s) or lies where the
  boundary variants and the kinematics filters lack frames (the take's first and last ~0.4 s), the rated
  candidate of min_len frames whose centre is nearest the span's centre among those that overlap it.
A candidate holding an occluded frame is never rated (its features are NaN); `valid_fraction` is the share
of the span's frames whose points are all finite. A span that is out of the take, reversed, shorter than
0.5 s, wholly occluded, or with no rated candidate at all is a `SpanError`.

Every limb (`LimbCandidates`, `rate_span_limbs`): each limb of the take (right_arm, left_arm, right_leg,
left_leg; `livelaban.capture.limbs`) rates the span as above with its kind's model, and the performer's
Effort is per factor the mean over the limbs that rate it, each weighing the same (a `Segment`'s Effort
pools the rated candidates of its rating limbs: the same mean while they rate as many candidates). A limb
is left out of the span, with its reason, when it cannot rate it (occluded throughout, no candidate) or
when its distal point (wrist, ankle) spans less than `min_extent` limb lengths over the span's frames: the
segmenter's rest rule (`segment.segmenter.at_rest`, decision 31), applied to the span rather than to the
3.5 s that the segments ending at one frame read. A span that no limb rates is a `SpanError`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from livelaban.capture.limbs import split_limb
from livelaban.capture.markers import KIND_POINTS
from livelaban.config import ScorerConfig
from livelaban.effort.features import FeatureStream
from livelaban.effort.kinematics import SUPPORT
from livelaban.effort.model import EffortModel
from livelaban.errors import ConfigError, LivelabanError
from livelaban.output.events import FACTORS
from livelaban.segment.scorer import IncrementalScorer
from livelaban.segment.segmenter import at_rest, distal_extent

CLASSES = ("indulging", "neutral", "condensing")
MIN_SPAN_S = 0.5  # the shortest span rated


class SpanError(LivelabanError, ValueError):
    """A span that cannot be rated: outside the take, reversed, too short, occluded."""


@dataclass(frozen=True)
class SpanEffort:
    """The Effort of the span [start, end] (model frames at `rate_hz`).

    `effort[f]` is the mean (condensing − indulging) rating of factor f, in [-1, 1]; `ratings[f][c]` the mean
    rating of class c (each in [0, 1]); `n_segments` the candidates averaged, which cover the frames
    `rated_start..rated_end`; `valid_fraction` the share of the span's frames with every point finite.
    """

    start: int
    end: int
    rate_hz: float
    effort: dict[str, float]
    ratings: dict[str, dict[str, float]]
    valid_fraction: float
    n_segments: int
    rated_start: int
    rated_end: int

    def as_dict(self) -> dict:
        """The JSON layout of `livelaban effort` (seconds from the take's first model frame)."""
        return {
            "effort": dict(self.effort),
            "ratings": {f: dict(r) for f, r in self.ratings.items()},
            "start_s": self.start / self.rate_hz,
            "end_s": self.end / self.rate_hz,
            "valid_fraction": self.valid_fraction,
            "n_segments": self.n_segments,
            "rated_start_s": self.rated_start / self.rate_hz,
            "rated_end_s": self.rated_end / self.rate_hz,
        }


@dataclass(frozen=True)
class CandidateRatings:
    """Every rated candidate segment of one take: `starts`, `ends` [n] and mean variant `ratings` [n, 4, 3]."""

    starts: np.ndarray
    ends: np.ndarray
    ratings: np.ndarray
    valid: np.ndarray  # [n_frames] bool: the frame's points are all finite
    rate_hz: float
    min_len: int
    first: int  # the spans this serves lie in frames first..last (`of`'s start and end)
    last: int

    @classmethod
    def of(cls, points: np.ndarray, model, *, min_len: int = 20, max_len: int = 100, start: int | None = None,
           end: int | None = None) -> CandidateRatings:
        """Rate the candidates of normalised model frames `points` [n, 5, 3] (at `model.rate_hz`) with `model`.

        With `start` and `end` (model frames), only the frames that spans inside [start, end] need are run:
        a feature row depends on 14 frames around it (`kinematics.SUPPORT`), so those candidates are rated
        as on the whole take (up to the float rounding of the feature stream's running sums).
        """
        pts = np.asarray(points, dtype=np.float32)
        if pts.ndim != 3 or pts.shape[1:] != (5, 3):
            raise SpanError(f"points must be [n, 5, 3] model frames, got shape {pts.shape}")
        scorer = IncrementalScorer(model=model, min_len=min_len, max_len=max_len)
        stream = FeatureStream(select=model.feature_index, min_len=scorer.feature_min_len,
                               max_len=scorer.feature_max_len, fps=float(model.rate_hz))
        pad = min_len + scorer.max_shift + SUPPORT  # the frames the nearest shortest candidate may need
        lo = 0 if start is None else max(0, int(start) - pad)
        hi = len(pts) if end is None else min(len(pts), int(end) + pad + 1)
        starts, ends, ratings = [], [], []
        for scored in _scored(stream, scorer, pts[lo:hi]):
            if len(scored.starts):
                starts.append(scored.starts + lo)
                ends.append(np.full(len(scored.starts), scored.end + lo, np.int64))
                ratings.append(scored.ratings)
        return cls(
            starts=np.concatenate(starts) if starts else np.empty(0, np.int64),
            ends=np.concatenate(ends) if ends else np.empty(0, np.int64),
            ratings=np.concatenate(ratings) if ratings else np.empty((0, len(FACTORS), 3), np.float32),
            valid=np.asarray(np.isfinite(pts).all(axis=(1, 2))),
            rate_hz=float(model.rate_hz),
            min_len=int(min_len),
            first=0 if start is None else int(start),
            last=len(pts) - 1 if end is None else int(end),
        )

    @property
    def n_frames(self) -> int:
        return int(self.valid.size)

    def span(self, start: int, end: int) -> SpanEffort:
        """The Effort of frames start..end (see the module's docstring for which candidates rate it)."""
        start, end = self.check_span(start, end)
        valid_fraction = float(self.valid[start : end + 1].mean())
        if valid_fraction == 0.0:
            raise SpanError(f"span [{start / self.rate_hz:.3f}, {end / self.rate_hz:.3f}] s is occluded throughout")
        pick = np.flatnonzero((self.starts >= start) & (self.ends <= end))
        if pick.size == 0:
            pick = self._nearest_shortest(start, end)
        if pick.size == 0:
            raise SpanError(f"no candidate segment near [{start / self.rate_hz:.3f}, {end / self.rate_hz:.3f}] s "
                            f"could be rated (valid fraction {valid_fraction:.2f}: occluded or at the take's edge)")
        mean = self.ratings[pick].astype(np.float64).mean(axis=0)  # [4, 3]
        diff = (self.ratings[pick, :, 2].astype(np.float64) - self.ratings[pick, :, 0]).mean(axis=0)
        return SpanEffort(
            start=start,
            end=end,
            rate_hz=self.rate_hz,
            effort={f: float(diff[g]) for g, f in enumerate(FACTORS)},
            ratings={f: {c: float(mean[g, k]) for k, c in enumerate(CLASSES)} for g, f in enumerate(FACTORS)},
            valid_fraction=valid_fraction,
            n_segments=int(pick.size),
            rated_start=int(self.starts[pick].min()),
            rated_end=int(self.ends[pick].max()),
        )

    def check_span(self, start: int, end: int) -> tuple[int, int]:
        """(start, end) as ints, or the `SpanError` of a span that is reversed, outside the take or the frames
        rated, or shorter than 0.5 s: what makes a span unratable whatever its limb."""
        start, end = int(start), int(end)
        last = self.n_frames - 1
        if end <= start:
            raise SpanError(f"span [{start}, {end}] (frames) is reversed or empty: its end must follow its start")
        if start < 0 or end > last:
            raise SpanError(f"span [{start}, {end}] (frames) is outside the take [0, {last}]")
        if start < self.first or end > self.last:
            raise SpanError(f"span [{start}, {end}] (frames) is outside the frames {self.first}..{self.last} whose "
                            f"candidates were rated: CandidateRatings.of(..., start=, end=) must cover it")
        if (end - start) / self.rate_hz < MIN_SPAN_S - 1e-9:
            raise SpanError(f"span of {(end - start) / self.rate_hz:.3f} s is shorter than {MIN_SPAN_S} s")
        return start, end

    def _nearest_shortest(self, start: int, end: int) -> np.ndarray:
        """The rated min_len candidate overlapping [start, end] whose centre is nearest the span's ([] if none)."""
        ok = np.flatnonzero((self.ends - self.starts == self.min_len) & (self.starts < end) & (self.ends > start))
        if ok.size == 0:
            return ok
        off = np.abs((self.starts[ok] + self.ends[ok]) - (start + end))  # twice the distance between centres
        return ok[np.argmin(off)][None]  # the earliest on a tie

    def windows(self, start: int, end: int, window: int) -> list[tuple[int, int]]:
        """[start, end] cut into spans of `window` frames; a last piece shorter than 0.5 s joins the one before."""
        if window < 1 or window / self.rate_hz < MIN_SPAN_S - 1e-9:
            raise SpanError(f"window of {window / self.rate_hz:.3f} s is shorter than {MIN_SPAN_S} s")
        edges = list(range(start, end, window)) + [end]
        if len(edges) > 2 and (edges[-1] - edges[-2]) / self.rate_hz < MIN_SPAN_S - 1e-9:
            del edges[-2]
        return list(zip(edges[:-1], edges[1:]))


def span_frames(n_frames: int, rate_hz: float, start_s: float | None, end_s: float | None) -> tuple[int, int]:
    """The model frames of a span given in seconds from the first frame (None: the take's first / last frame)."""
    for v in (start_s, end_s):
        if v is not None and not np.isfinite(v):
            raise SpanError(f"span [{start_s}, {end_s}] s: times must be finite")
    last = n_frames - 1
    a = 0 if start_s is None else int(round(float(start_s) * rate_hz))
    b = last if end_s is None else int(round(float(end_s) * rate_hz))
    if min(a, b) < 0 or max(a, b) > last:
        raise SpanError(f"span [{a / rate_hz:.3f}, {b / rate_hz:.3f}] s is outside the take [0, {last / rate_hz:.3f}] s")
    if b <= a:
        raise SpanError(f"span [{a / rate_hz:.3f}, {b / rate_hz:.3f}] s is reversed or empty: its end must follow its start")
    return a, b


def _scored(stream: FeatureStream, scorer: IncrementalScorer, points: np.ndarray):
    """The scorer's output over a whole take, frame by frame as the live loop feeds it, then both flushed."""
    for p in points:
        for item in stream.process(p):
            yield from scorer.process(item)
    for item in stream.flush():
        yield from scorer.process(item)
    yield from scorer.flush()


def rate_span(points: np.ndarray, start: int, end: int, *, model=None, min_len: int = 20,
              max_len: int = 100) -> SpanEffort:
    """The Effort of model frames start..end of normalised `points` [n, 5, 3]; `model` defaults to the shipped
    `EffortModel`. Rates the frames around the span only; for many spans of one take use `CandidateRatings`."""
    model = EffortModel.load() if model is None else model
    cands = CandidateRatings.of(points, model, min_len=min_len, max_len=max_len, start=start, end=end)
    return cands.span(start, end)


@dataclass(frozen=True)
class LimbsSpanEffort:
    """The Effort of the span [start, end] (model frames at `rate_hz`) from every limb that rated it.

    `limbs` holds each rating limb's own `SpanEffort`, `left_out` why each other limb did not rate (at rest
    over the span, occluded throughout, no candidate rated), `extents` every limb's distal extent over the
    span (limb lengths). The performer's `effort` and `ratings` are per factor the mean over the rating
    limbs, each weighing the same; so is `valid_fraction`.
    """

    start: int
    end: int
    rate_hz: float
    limbs: dict[str, SpanEffort]
    left_out: dict[str, str]
    extents: dict[str, float]

    def _mean(self, value) -> float:
        return float(np.mean([value(s) for s in self.limbs.values()]))

    @property
    def effort(self) -> dict[str, float]:
        return {f: self._mean(lambda s, f=f: s.effort[f]) for f in FACTORS}

    @property
    def ratings(self) -> dict[str, dict[str, float]]:
        return {f: {c: self._mean(lambda s, f=f, c=c: s.ratings[f][c]) for c in CLASSES} for f in FACTORS}

    @property
    def valid_fraction(self) -> float:
        return self._mean(lambda s: s.valid_fraction)

    @property
    def n_segments(self) -> int:
        """The candidates averaged, summed over the rating limbs."""
        return sum(s.n_segments for s in self.limbs.values())

    def as_dict(self) -> dict:
        """The JSON layout of `livelaban effort --limb all`: `SpanEffort.as_dict`'s keys for the performer
        (`n_segments` summed, `rated_start_s`..`rated_end_s` the union over the limbs), then `limbs` (each
        rating limb's own, and its `extent`) and `limbs_left_out` (limb → reason)."""
        per = {limb: s.as_dict() for limb, s in self.limbs.items()}
        return {
            "effort": self.effort,
            "ratings": self.ratings,
            "start_s": self.start / self.rate_hz,
            "end_s": self.end / self.rate_hz,
            "valid_fraction": self.valid_fraction,
            "n_segments": self.n_segments,
            "rated_start_s": min(d["rated_start_s"] for d in per.values()),
            "rated_end_s": max(d["rated_end_s"] for d in per.values()),
            "limbs": {limb: {"effort": d["effort"], "ratings": d["ratings"], "valid_fraction": d["valid_fraction"],
                             "n_segments": d["n_segments"], "rated_start_s": d["rated_start_s"],
                             "rated_end_s": d["rated_end_s"], "extent": self.extents[limb]}
                      for limb, d in per.items()},
            "limbs_left_out": dict(self.left_out),
        }


@dataclass(frozen=True)
class LimbCandidates:
    """`CandidateRatings` of every limb of one take (limb name → its candidates, each rated by its kind's
    model), and each limb's distal point [n, 3] for the rest rule (`min_extent`, limb lengths)."""

    limbs: dict[str, CandidateRatings]
    distal: dict[str, np.ndarray]
    min_extent: float

    @classmethod
    def of(cls, points_by_limb: Mapping[str, np.ndarray], models: Mapping[str, object], *,
           min_extent: float = ScorerConfig.min_extent, min_len: int = 20, max_len: int = 100,
           start: int | None = None, end: int | None = None) -> LimbCandidates:
        """Rate the candidates of each limb's normalised model frames `points_by_limb[limb]` [n, 5, 3] (every
        limb the same n, aligned by model frame) with `models[kind]` (kind "arm" or "leg" of the limb's name,
        `livelaban.capture.limbs.LIMBS`); `start`, `end` as `CandidateRatings.of`."""
        if not points_by_limb:
            raise SpanError("no limb to rate: points_by_limb is empty")
        lengths = {limb: len(p) for limb, p in points_by_limb.items()}
        if len(set(lengths.values())) != 1:
            raise SpanError(f"the limbs' model frames differ in length: {lengths}")
        rated, distal = {}, {}
        for limb, points in points_by_limb.items():
            kind = split_limb(limb)[1]
            if kind not in models:
                raise ConfigError(f"no model for {kind}s to rate {limb} (models: {', '.join(sorted(models)) or 'none'})")
            rated[limb] = CandidateRatings.of(points, models[kind], min_len=min_len, max_len=max_len, start=start,
                                              end=end)
            distal[limb] = np.asarray(points, dtype=np.float64)[:, 0]
        return cls(limbs=rated, distal=distal, min_extent=float(min_extent))

    @property
    def rate_hz(self) -> float:
        return next(iter(self.limbs.values())).rate_hz

    def span(self, start: int, end: int) -> LimbsSpanEffort:
        """The Effort of frames start..end from every limb that rates it. A limb is left out when
        `CandidateRatings.span` cannot rate it (occluded throughout, no candidate) or when its distal point
        spans less than `min_extent` over the span's frames (the segmenter's rest rule, `at_rest`); a span
        no limb rates, or one no limb could (reversed, outside the take, under 0.5 s), is a `SpanError`."""
        first = next(iter(self.limbs.values()))
        start, end = first.check_span(start, end)
        rated: dict[str, SpanEffort] = {}
        left_out: dict[str, str] = {}
        extents: dict[str, float] = {}
        for limb, cands in self.limbs.items():
            extents[limb] = extent = distal_extent(self.distal[limb][start : end + 1])
            if at_rest(extent, self.min_extent):  # not rated at all: the rest rule comes first
                point = KIND_POINTS[split_limb(limb)[1]][0]
                left_out[limb] = (f"at rest: its {point} spans {extent:.3f} limb lengths over the span, under "
                                  f"min_extent {self.min_extent:g}")
                continue
            try:
                rated[limb] = cands.span(start, end)
            except SpanError as exc:
                left_out[limb] = str(exc)
        if not rated:
            why = "; ".join(f"{limb}: {reason}" for limb, reason in left_out.items())
            raise SpanError(f"no limb rates the span [{start / self.rate_hz:.3f}, {end / self.rate_hz:.3f}] s "
                            f"({why})")
        return LimbsSpanEffort(start=start, end=end, rate_hz=self.rate_hz, limbs=rated, left_out=left_out,
                               extents=extents)

    def windows(self, start: int, end: int, window: int) -> list[tuple[int, int]]:
        """`CandidateRatings.windows` (the same for every limb)."""
        return next(iter(self.limbs.values())).windows(start, end, window)


def rate_span_limbs(points_by_limb: Mapping[str, np.ndarray], start: int, end: int, *,
                    models: Mapping[str, object] | None = None, min_extent: float = ScorerConfig.min_extent,
                    min_len: int = 20, max_len: int = 100) -> LimbsSpanEffort:
    """The Effort of model frames start..end from every limb of `points_by_limb` (limb name → normalised
    model frames [n, 5, 3], aligned): the mean over the limbs that rate it (`LimbCandidates.span`). `models`
    (kind → model) defaults to the shipped arm and leg models, loaded for the kinds the limbs need."""
    if models is None:
        kinds = {split_limb(limb)[1] for limb in points_by_limb}
        models = {kind: EffortModel.load(limb=kind) for kind in sorted(kinds)}
    cands = LimbCandidates.of(points_by_limb, models, min_extent=min_extent, min_len=min_len, max_len=max_len,
                              start=start, end=end)
    return cands.span(start, end)
