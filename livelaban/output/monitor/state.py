"""The monitor's state as JSON: what `GET /state` returns and the page receives, made from a feed snapshot.

Pure functions, no I/O; they run in the server's thread. The layout (``docs/monitor.md``):

- ``seq``, ``wall_s``, ``window_s``, ``paused``, ``paused_frames``;
- ``status``: the loop's latest `Status` (fps, frames, dropped, malformed, skipped, latency_ms = p99,
  performers) plus the driver's ``reconnects``, or null before the first one; ``driver``: every driver counter;
- ``performers``: per performer, ``now_s`` (time of its newest model frame), ``hist`` (the final
  histogram bins of the last `window_s` seconds: ``t_s``, ``votes``, and the dual dynamic threshold's
  ``upper`` and ``lower``, null where the picker has not judged the bin yet or has no thresholds),
  ``boundaries`` (every provisional, final and retracted boundary kept, in the order decided),
  ``segments`` (Effort as ``{space, time, weight, flow}``, null where unrated), ``other`` (later event kinds);
- ``marks``: the cues stamped; ``counts``: events seen per kind; ``feed`` and ``monitor``: the handoff's
  and the server's counters (snapshots dropped, updates sent, updates dropped for slow pages).

Times are source clock seconds, as in the events; NaN is written as null.
"""

from __future__ import annotations

import math
from dataclasses import asdict, is_dataclass

import numpy as np

from livelaban.output.events import FACTORS


def thresholds(first: int, bins: np.ndarray, window: int, min_peak: float) -> tuple[np.ndarray, np.ndarray]:
    """The dual dynamic threshold (`ThresholdPicker`) of `bins`, bin `first` onwards: (upper, lower), NaN
    where the picker cannot have judged a bin yet (its window reaches past the newest bin) or where the
    window reaches before the bins kept (when `first` > 0, the stream's start being kept otherwise)."""
    n, half = bins.size, window // 2
    total = np.concatenate([[0.0], np.cumsum(bins)])
    j = np.arange(n)
    lo, hi = np.maximum(0, j - half), np.minimum(n, j + half + 1)
    mean = (total[hi] - total[lo]) / np.maximum(1, hi - lo)
    unknown = (j + half >= n) | ((j - half < 0) & (first > 0))
    mean[unknown] = np.nan
    return mean + min_peak / 2, mean - min_peak / 2


def _clean(value):
    if isinstance(value, float):
        return None if not math.isfinite(value) else value
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


def _histogram(h: dict, window_s: float) -> tuple[float, dict]:
    rate, origin, first, bins = h["rate_hz"], h["time_origin_s"], h["first"], h["bins"]
    now_s = origin + (h["n_frames"] - 1) / rate if h["n_frames"] else origin
    t = origin + (first + np.arange(bins.size)) / rate
    if h["thresholds"] is not None:
        upper, lower = thresholds(first, bins, *h["thresholds"])
    else:
        upper = lower = np.full(bins.size, np.nan)
    keep = t >= now_s - window_s
    cut = {"t_s": t[keep], "votes": bins[keep], "upper": upper[keep], "lower": lower[keep]}
    return now_s, {k: v.tolist() for k, v in cut.items()}


def _segment(s) -> dict:
    d = asdict(s)
    d["effort"] = dict(zip(FACTORS, s.effort))
    return d


def render(snap: dict | None, *, window_s: float = 20.0) -> dict:
    """The JSON-able state of a feed snapshot (None: before the first, an empty state)."""
    if snap is None:
        return {"seq": 0, "window_s": window_s, "paused": False, "status": None, "performers": [], "marks": []}
    status = None
    if snap["status"] is not None:
        status = asdict(snap["status"]) | {"reconnects": int(snap["driver"].get("reconnects", 0))}
    names = sorted(set(snap["histograms"]) | set(snap["events"]))
    performers = []
    for name in names:
        events = snap["events"].get(name, {"boundaries": (), "segments": (), "other": ()})
        entry: dict = {"id": name, "rate_hz": None, "now_s": None, "hist": None}
        if name in snap["histograms"]:
            entry["rate_hz"] = snap["histograms"][name]["rate_hz"]
            entry["now_s"], entry["hist"] = _histogram(snap["histograms"][name], window_s)
        entry["boundaries"] = [asdict(b) for b in events["boundaries"]]
        entry["segments"] = [_segment(s) for s in events["segments"]]
        entry["other"] = [{"kind": type(e).__name__.lower(), **(asdict(e) if is_dataclass(e) else {"repr": repr(e)})}
                          for e in events["other"]]
        performers.append(entry)
    return _clean({
        "seq": snap["seq"], "wall_s": snap["wall_s"], "window_s": window_s,
        "paused": snap["paused"], "paused_frames": snap["paused_frames"],
        "status": status, "driver": snap["driver"], "control": snap["control"],
        "performers": performers,
        "marks": [asdict(m) for m in snap["marks"]],
        "counts": snap["counts"], "feed": snap["feed"],
    })
