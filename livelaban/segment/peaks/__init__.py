"""The peak pickers: the paper's two (section 4.2), online and lagged, each with its offline reference.

One module per picker: `threshold` (dual dynamic threshold), `extrema` (pruned extrema), `spaced` (a
minimum gap around any picker); `_base` holds their shared bookkeeping. Every picker keeps
`livelaban.stage.Picker`: `process`, `flush` (drains once, never resets), `reset`, `lag`, `settled`.

Both take the histogram one bin at a time, in frame order (`process(frame, value)`), return the boundaries
that bin decided as ``(frame, height)`` pairs, and `flush()` at the end of the stream returns what the
offline reference also reports at the end. `lag` is the number of bins after a peak's bin before it can be
decided at the earliest; the actual delay of each boundary is data-dependent and is carried by the event
(`Boundary.decided_at`).

Provisional boundaries: a second picker instance fed the partial histogram as it stands when its end votes
are complete (bin f read with `BoundaryHistogram.value(f)` at model frame f + 5: segments [s, f] are all
rated, segments [f, e] not yet) decides end-vote peaks about 100 frames before the final picker. Its
histogram is about half as tall, hence ``peaks.provisional_scale`` (`make_pickers`). For peaks visible
now without any look-ahead, `peaks_in(values, first_frame)` runs the offline reference on a window of
bins, treating the window's edges as the stream's ends; calling it each frame on the newest bins gives
candidates that the final picker later confirms or retracts.

Where a boundary sits (``locate``): "max" is the paper's (the highest bin, the first on ties); "centroid" is
the centre of mass of the peak's bins above its floor (threshold picker: the bins of the excursion above
their dynamic threshold; extrema picker: the run of bins around the maximum above ``maximum − prune``), no
further than `reach` bins from the maximum. A hold between two strokes draws a peak at each stroke edge;
the centroid puts one boundary between them instead of on the taller edge. `SpacedPicker` merges boundaries
closer than a minimum gap (the higher one stays).
"""

from __future__ import annotations

import numpy as np

from livelaban.config import PeaksConfig as _PC  # the one source of the defaults
from livelaban.params import check_choice, check_int, check_number
from livelaban.segment.peaks._base import LOCATES, Peak
from livelaban.segment.peaks.causal import CausalPicker, causal_peaks
from livelaban.segment.peaks.extrema import (
    ExtremaPicker,
    extrema_peaks,
    pruned_extrema,
    turning_points,
)
from livelaban.segment.peaks.spaced import SpacedPicker, spaced_peaks
from livelaban.segment.peaks.threshold import (
    ThresholdPicker,
    dynamic_threshold,
    threshold_peaks,
)
from livelaban.stage import Picker

METHODS = ("threshold", "extrema", "causal")
PAPER_METHODS = ("threshold", "extrema")

__all__ = [
    "LOCATES", "METHODS", "PAPER_METHODS", "CausalPicker", "ExtremaPicker", "causal_peaks", "Peak", "SpacedPicker", "ThresholdPicker", "dynamic_threshold",
    "extrema_peaks", "make_picker", "make_pickers", "offline_peaks", "pruned_extrema", "spaced_peaks",
    "causal_picker", "threshold_peaks", "turning_points",
]


def make_picker(method: str, *, window: int = _PC.window, min_peak: float = _PC.min_peak,
                prune: float = _PC.prune, locate: str = _PC.locate, min_gap: int = _PC.min_gap) -> Picker:
    """The paper's picker named by `peaks.method` in the config: "threshold" or "extrema", located by `locate`
    (the extrema picker's centroid reaches ``window // 2`` bins, as the threshold picker's does), wrapped in
    a `SpacedPicker` when `min_gap` > 0."""
    picker: Picker
    if method == "threshold":
        picker = ThresholdPicker(window=window, min_peak=min_peak, locate=locate)
    elif method == "extrema":
        picker = ExtremaPicker(prune=prune, locate=locate, reach=max(1, window // 2))
    else:
        check_choice("peaks.method", method, PAPER_METHODS)
    if check_int("min_gap", min_gap, low=0) > 0:
        return SpacedPicker(picker=picker, min_gap=min_gap)
    return picker


def offline_peaks(hist: np.ndarray, cfg) -> list[Peak]:
    """The offline reference of the final picker a `PeaksConfig` makes, on a whole histogram."""
    return make_pickers(cfg)[0].peaks_in(np.asarray(hist, dtype=np.float64))  # type: ignore[attr-defined]


def causal_picker(cfg, scale: float = 1.0) -> CausalPicker:
    """The fast picker a `CausalPeaksConfig` describes, `min_peak` and `drop` times `scale`."""
    return CausalPicker(window=cfg.window, min_peak=cfg.min_peak * scale, pre=cfg.pre, fall=cfg.fall,
                        min_gap=cfg.min_gap, locate=cfg.locate, drop=cfg.drop * scale, shift=cfg.shift)


def make_pickers(cfg) -> tuple[Picker, Picker | None]:
    """The final picker and, when ``cfg.provisional``, the provisional one, from a `PeaksConfig`.

    Final: ``method: causal`` is `CausalPicker` on every vote (`peaks.causal`), which the segmenter gives
    bounds on the open bins so that it decides as soon as a peak is final and its fall certain;
    "threshold" and "extrema" are the paper's pickers, located by `locate`, `min_gap` apart.
    Provisional, on the end votes: ``provisional_method: causal`` is `CausalPicker` (`peaks.causal_provisional`,
    lag `fall`); "same" is the final picker's method with the paper's settings, `min_peak` and `prune`
    scaled by ``cfg.provisional_scale`` (see the module docstring; for ``method: causal``, `peaks.causal`
    with `min_peak` and `drop` scaled likewise).
    """
    check_choice("peaks.method", cfg.method, METHODS)
    check_choice("peaks.provisional_method", cfg.provisional_method, ("same", "causal"))
    scale = check_number("peaks.provisional_scale", cfg.provisional_scale, low=0.0, strict_low=True)
    final: Picker
    if cfg.method == "causal":
        final = causal_picker(cfg.causal)
    else:
        kw = {"window": cfg.window, "locate": cfg.locate, "min_gap": cfg.min_gap}
        final = make_picker(cfg.method, min_peak=cfg.min_peak, prune=cfg.prune, **kw)
    if not cfg.provisional:
        return final, None
    if cfg.provisional_method == "causal":
        return final, causal_picker(cfg.causal_provisional)
    if cfg.method == "causal":
        return final, causal_picker(cfg.causal, scale)
    return final, make_picker(cfg.method, min_peak=cfg.min_peak * scale, prune=cfg.prune * scale, **kw)
