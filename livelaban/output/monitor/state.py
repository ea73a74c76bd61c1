"""The monitor's state as JSON: what `GET /state` returns and the page receives, made from a feed snapshot.

Pure functions, no I/O; they run in the server's thread. The layout (``docs/monitor.md``):

- ``seq``, ``wall_s``, ``window_s``, ``paused``, ``paused_frames``;
- ``status``: the loop's latest `Status` (fps, frames, dropped, malformed, skipped, latency_ms = p99,
  performers) plus the driver's ``reconnects``, or null before the first one; ``driver``: every driver counter;
- ``performers``: per performer, ``now_s`` (time of its newest model frame), ``hist`` (the final
  histogram bins of the last `window_s` seconds, bin k at ``t0_s + k * dt_s``, ``n`` of them: ``votes``,
  and the dual dynamic threshold's ``upper`` and ``lower``, NaN where the picker has not judged the bin yet
  or has no thresholds; each array float32 in base64, `decode_bins`),
  ``boundaries`` (every provisional, final and retracted boundary kept, in the order decided),
  ``segments`` (Effort as ``{space, time, weight, flow}``, null where unrated), ``other`` (later event kinds);
- ``marks``: the cues stamped; ``counts``: events seen per kind; ``feed`` and ``monitor``: the handoff's
  and the server's counters (snapshots dropped, updates sent, updates dropped for slow pages).

Times are source clock seconds, as in the events; NaN is written as null.
"""

from __future__ import annotations

import base64
import json
import math
from dataclasses import asdict, is_dataclass

import numpy as np

from livelaban.output.events import FACTORS


def thresholds(first: int, bins: np.ndarray, window: int, min_peak: float,
               centred: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The dynamic threshold of `bins`, bin `first` onwards: (upper, lower), NaN where the picker cannot
    have judged a bin yet (its window reaches past the newest bin) or where the window reaches before the
    bins kept (when `first` > 0, the stream's start being kept otherwise).

    `centred`: the paper's dual threshold (`ThresholdPicker`), the mean of the bin and `window // 2` on
    either side, ± min_peak / 2. Otherwise the fast picker's (`CausalPicker`): the mean of the last
    `window` bins up to the bin, + min_peak / 2, a peak rising above it; it has no lower one (NaN)."""
    n = bins.size
    behind, ahead = (window // 2, window // 2) if centred else (window - 1, 0)
    total = np.concatenate([[0.0], np.cumsum(bins)])
    j = np.arange(n)
    lo, hi = np.maximum(0, j - behind), np.minimum(n, j + ahead + 1)
    mean = (total[hi] - total[lo]) / np.maximum(1, hi - lo)
    unknown = (j + ahead >= n) | ((j - behind < 0) & (first > 0))
    mean[unknown] = np.nan
    if not centred:
        return mean + min_peak / 2, np.full(n, np.nan)
    return mean + min_peak / 2, mean - min_peak / 2


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


def _fields(event) -> dict:
    """An event's fields (flat frozen dataclasses: their __dict__ is their fields; asdict's deep copy is 30x
    slower), non-finite floats as None."""
    fields = vars(event) if hasattr(event, "__dict__") else asdict(event)
    return {k: (_finite(v) if isinstance(v, float) else v) for k, v in fields.items()}


def _f32(values: np.ndarray) -> str:
    return base64.b64encode(np.asarray(values, dtype="<f4").tobytes()).decode("ascii")


def decode_bins(text: str) -> np.ndarray:
    """A histogram array of the state (base64 of little-endian float32) as float32 values, NaN where unknown."""
    return np.frombuffer(base64.b64decode(text), dtype="<f4")


def _histogram(h: dict, window_s: float) -> tuple[float, dict]:
    """The bins of the last `window_s` seconds: bin k of ``votes``, ``upper``, ``lower`` is at source time
    ``t0_s + k * dt_s``. The arrays are float32 in base64 (`decode_bins`): 600 bins as JSON numbers cost
    the server's thread milliseconds of float formatting with the GIL held, as bytes some microseconds."""
    rate, origin, first, bins = h["rate_hz"], h["time_origin_s"], h["first"], h["bins"]
    now_s = origin + (h["n_frames"] - 1) / rate if h["n_frames"] else origin
    start = max(first, int(math.ceil((now_s - window_s - origin) * rate - 1e-9)))
    if h["thresholds"] is not None:
        upper, lower = thresholds(first, bins, *h["thresholds"])
    else:
        upper = lower = np.full(bins.size, np.nan)
    cut = slice(start - first, None)
    return now_s, {"t0_s": origin + start / rate, "dt_s": 1.0 / rate, "n": int(bins[cut].size),
                   "votes": _f32(bins[cut]), "upper": _f32(upper[cut]), "lower": _f32(lower[cut])}


def _segment(s) -> dict:
    d = _fields(s)
    d["effort"] = {k: _finite(v) for k, v in zip(FACTORS, s.effort)}
    return d


_EVENT_LISTS = ("boundaries", "segments", "other")


def _other(e) -> dict:
    return {"kind": type(e).__name__.lower(), **(_fields(e) if is_dataclass(e) else {"repr": repr(e)})}


class StateText:
    """`render` as JSON text, each event encoded once: events are immutable, so an event's text is kept (by
    identity, for as long as snapshots hold it) and only the histogram and the counters are encoded anew.
    Encoding runs in the server's thread while holding the GIL; this keeps that time small (about a
    millisecond per update for 20 s of histogram), so that the loop's thread is seldom kept waiting."""

    def __init__(self, *, window_s: float = 20.0) -> None:
        self.window_s = window_s
        self._texts: dict[int, tuple[object, str]] = {}

    def _encode(self, event, make) -> str:
        kept = self._texts.get(id(event))
        if kept is not None and kept[0] is event:
            return kept[1]
        text = json.dumps(make(event), allow_nan=False)
        self._texts[id(event)] = (event, text)
        return text

    def text(self, snap: dict | None, **extra) -> str:
        """The JSON text of ``render(snap) | extra``."""
        state = render(snap, window_s=self.window_s, events=False) | extra
        performers = state.pop("performers")
        lists = [] if snap is None else [snap["events"].get(p["id"], {}) for p in performers]
        parts = []
        used: set[int] = set()
        for entry, events in zip(performers, lists):
            inner = json.dumps(entry, allow_nan=False)[:-1]
            for key, make in zip(_EVENT_LISTS, (_fields, _segment, _other)):
                items = events.get(key, ())
                used.update(map(id, items))
                inner += f', "{key}": [' + ", ".join(self._encode(e, make) for e in items) + "]"
            parts.append(inner + "}")
        self._texts = {k: v for k, v in self._texts.items() if k in used}
        return json.dumps(state, allow_nan=False)[:-1] + ', "performers": [' + ", ".join(parts) + "]}"


def render(snap: dict | None, *, window_s: float = 20.0, events: bool = True) -> dict:
    """The JSON-able state of a feed snapshot (None: before the first, an empty state)."""
    if snap is None:
        return {"seq": 0, "window_s": window_s, "paused": False, "status": None, "performers": [], "marks": []}
    status = None
    if snap["status"] is not None:
        status = _fields(snap["status"]) | {"reconnects": int(snap["driver"].get("reconnects", 0))}
    names = sorted(set(snap["histograms"]) | set(snap["events"]))
    performers = []
    for name in names:
        evs = snap["events"].get(name, {"boundaries": (), "segments": (), "other": ()})
        entry: dict = {"id": name, "rate_hz": None, "now_s": None, "hist": None}
        if name in snap["histograms"]:
            entry["rate_hz"] = snap["histograms"][name]["rate_hz"]
            entry["now_s"], entry["hist"] = _histogram(snap["histograms"][name], window_s)
        if events:
            entry["boundaries"] = [_fields(b) for b in evs["boundaries"]]
            entry["segments"] = [_segment(s) for s in evs["segments"]]
            entry["other"] = [_other(e) for e in evs["other"]]
        performers.append(entry)
    return {
        "seq": snap["seq"], "wall_s": snap["wall_s"], "window_s": window_s,
        "paused": snap["paused"], "paused_frames": snap["paused_frames"],
        "status": status, "driver": snap["driver"], "control": snap["control"],
        "performers": performers,
        "marks": [_fields(m) for m in snap["marks"]],
        "counts": snap["counts"], "feed": snap["feed"],
    }
