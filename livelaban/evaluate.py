"""Boundary evaluation shared by every method, ours and the peers: matching, F1, Table 5, latency.

A predicted boundary p and a true boundary t match when ``|p − t| <= tol`` frames (inclusive). Each true
boundary is matched at most once and each prediction at most once; among all such matchings `match` takes
one with the most pairs and, among those, the smallest total ``|p − t|`` (a min-cost assignment, solved per
cluster of nearby boundaries with scipy's `linear_sum_assignment`). Frames are model frames (30 Hz);
seconds are worked out once, from `fps`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

from livelaban.errors import LivelabanError
from livelaban.output.events import Boundary, Phrase

TOLERANCES_S = (0.25, 0.5, 1.0)


class EvaluationError(LivelabanError, ValueError):
    """Boundaries or settings that cannot be scored (NaN frames, negative tolerance)."""


def _frames(xs: Iterable) -> np.ndarray:
    """Frames from numbers or from objects with a `.frame` (Boundary), as float64."""
    vals = [x.frame if hasattr(x, "frame") else x for x in xs]
    arr = np.asarray(vals, dtype=np.float64).ravel()
    if not np.isfinite(arr).all():
        raise EvaluationError(f"boundary frames must be finite, got {arr[~np.isfinite(arr)][:3].tolist()!r}")
    return arr


def _check_tol(tol: float) -> float:
    if not (isinstance(tol, (int, float)) and math.isfinite(tol) and tol >= 0):
        raise EvaluationError(f"tolerance must be a finite number >= 0 frames, got {tol!r}")
    return float(tol)


def _match_indices(pred: np.ndarray, true: np.ndarray, tol: float) -> list[tuple[int, int]]:
    """Index pairs (i_pred, i_true) of an optimal matching (see the module docstring)."""
    if pred.size == 0 or true.size == 0:
        return []
    # Clusters: cut the merged sorted boundaries wherever two neighbours are more than tol apart; no pair
    # within tol spans such a gap, so each cluster is solved on its own.
    allv = np.r_[pred, true]
    is_true = np.r_[np.zeros(pred.size, bool), np.ones(true.size, bool)]
    idx = np.r_[np.arange(pred.size), np.arange(true.size)]
    order = np.argsort(allv, kind="stable")
    cuts = np.flatnonzero(np.diff(allv[order]) > tol) + 1
    pairs: list[tuple[int, int]] = []
    for block in np.split(order, cuts):
        pi = idx[block[~is_true[block]]]
        ti = idx[block[is_true[block]]]
        if pi.size == 0 or ti.size == 0:
            continue
        dist = np.abs(pred[pi][:, None] - true[ti][None, :])
        # an infeasible pair costs more than any set of feasible ones: the most pairs first, then least error
        big = (tol + 1.0) * (min(pi.size, ti.size) + 1)
        cost = np.where(dist <= tol, dist, big)
        rows, cols = linear_sum_assignment(cost)
        pairs += [(int(pi[r]), int(ti[c])) for r, c in zip(rows, cols) if dist[r, c] <= tol]
    return sorted(pairs, key=lambda rc: (true[rc[1]], rc[1]))


def match(pred_frames: Iterable, true_frames: Iterable, tol: float) -> list[tuple[float, float]]:
    """Optimal one-to-one matching within `tol` frames: pairs (p, t), in the order of t.

    Examples:
        >>> match([10, 12, 50], [11, 40], tol=5)
        [(10.0, 11.0)]
    """
    pred, true = _frames(pred_frames), _frames(true_frames)
    tol = _check_tol(tol)
    return [(float(pred[i]), float(true[j])) for i, j in _match_indices(pred, true, tol)]


def _ratio(num: int, den: int, *, empty: float) -> float:
    return num / den if den else empty


def boundary_scores(
    pred: Iterable,
    truth: Iterable,
    *,
    fps: float = 30.0,
    tolerances_s: Sequence[float] = TOLERANCES_S,
    n_frames: int | None = None,
) -> dict:
    """Precision, recall and F1 at each tolerance, the mean error of matched pairs, boundaries per minute.

    `pred`, `truth`: frames (numbers or Boundary objects; pass only the final ones, provisional and
    retracted boundaries are scored by `latency_stats`). `n_frames`: the recording's length, for the
    rates; by default the last boundary + 1. With no predictions precision is 0 (1 if there is no truth
    either), with no truth recall is 0 (1 if nothing was predicted); `mae_frames` is NaN without pairs.

    Returns ``{"n_pred", "n_true", "duration_s", "pred_per_min", "true_per_min", "tolerances": {tol_s:
    {"tol_frames", "n_matched", "precision", "recall", "f1", "mae_frames"}}}``.

    Examples:
        >>> s = boundary_scores([82, 162, 400], [91, 170, 298], fps=30.0, n_frames=900)
        >>> s["tolerances"][0.5]["f1"], s["tolerances"][0.25]["n_matched"], s["pred_per_min"]
        (0.6666666666666666, 0, 6.0)
    """
    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise EvaluationError(f"fps must be a finite number > 0, got {fps!r}")
    p, t = _frames(pred), _frames(truth)
    if n_frames is None:
        n_frames = int(max(p.max(initial=-1), t.max(initial=-1))) + 1
    duration_s = n_frames / fps
    per_min = (lambda n: n / (duration_s / 60.0)) if duration_s > 0 else (lambda n: math.nan)
    out: dict = {
        "n_pred": int(p.size),
        "n_true": int(t.size),
        "duration_s": duration_s,
        "pred_per_min": per_min(p.size),
        "true_per_min": per_min(t.size),
        "tolerances": {},
    }
    for tol_s in tolerances_s:
        tol = _check_tol(tol_s * fps)
        pairs = _match_indices(p, t, tol)
        k = len(pairs)
        prec = _ratio(k, p.size, empty=1.0 if t.size == 0 else 0.0)
        rec = _ratio(k, t.size, empty=1.0 if p.size == 0 else 0.0)
        f1 = 2 * prec * rec / (prec + rec) if prec + rec > 0 else 0.0
        err = [abs(p[i] - t[j]) for i, j in pairs]
        out["tolerances"][tol_s] = {
            "tol_frames": tol,
            "n_matched": k,
            "precision": prec,
            "recall": rec,
            "f1": f1,
            "mae_frames": float(np.mean(err)) if err else math.nan,
        }
    return out


def flat_scores(scores: dict) -> dict[str, float]:
    """One flat row of a `boundary_scores` result for a table: ``F1@0.5s``, ``P@0.5s``, ``MAE@0.5s`` …"""
    row = {k: scores[k] for k in ("n_pred", "n_true", "pred_per_min", "true_per_min")}
    for tol_s, s in scores["tolerances"].items():
        row[f"P@{tol_s:g}s"] = s["precision"]
        row[f"R@{tol_s:g}s"] = s["recall"]
        row[f"F1@{tol_s:g}s"] = s["f1"]
        row[f"MAE@{tol_s:g}s"] = s["mae_frames"]
    return row


def table5(pred: Iterable, truth: Iterable, *, tol_s: float = 1.0, fps: float = 30.0) -> dict:
    """The paper's Table 5: per true (manual) boundary, the matched automatic one and their difference.

    Returns ``{"boundary": [1, 2, ...], "manual": [...], "automatic": [p or None], "difference": [|p − t|
    or None], "offset": [p − t or None], "mean_difference": mean over matched (NaN if none),
    "unmatched": [predictions matched to no true boundary], "tol_frames"}``.

    Examples:
        >>> t = table5([82, 162, 295], [91, 170, 298])
        >>> t["difference"], t["mean_difference"]
        ([9.0, 8.0, 3.0], 6.666666666666667)
    """
    p, t = _frames(pred), _frames(truth)
    tol = _check_tol(tol_s * fps)
    order = np.argsort(t, kind="stable")
    by_true = {j: i for i, j in _match_indices(p, t, tol)}
    auto = [float(p[by_true[j]]) if j in by_true else None for j in order]
    manual = [float(t[j]) for j in order]
    diff = [abs(a - m) if a is not None else None for a, m in zip(auto, manual)]
    matched = set(by_true.values())
    got = [d for d in diff if d is not None]
    return {
        "boundary": list(range(1, t.size + 1)),
        "manual": manual,
        "automatic": auto,
        "difference": diff,
        "offset": [a - m if a is not None else None for a, m in zip(auto, manual)],
        "mean_difference": float(np.mean(got)) if got else math.nan,
        "unmatched": sorted(float(p[i]) for i in range(p.size) if i not in matched),
        "tol_frames": tol,
    }


def format_table5(table: dict, *, label: str = "Automatic") -> str:
    """A `table5` result as a Markdown table in the paper's layout (one column per boundary)."""

    def cell(x: float | None) -> str:
        return "–" if x is None else f"{x:g}"

    rows = [
        ["Boundary Number", *[str(b) for b in table["boundary"]]],
        ["Manual Boundaries", *[cell(x) for x in table["manual"]]],
        [f"{label} Boundaries", *[cell(x) for x in table["automatic"]]],
        [f"{label} Difference", *[cell(x) for x in table["difference"]]],
    ]
    lines = ["| " + " | ".join(rows[0]) + " |", "|" + "---|" * len(rows[0])]
    lines += ["| " + " | ".join(r) + " |" for r in rows[1:]]
    lines += ["", f"Mean difference {table['mean_difference']:.2f} frames; unmatched predictions "
              f"{len(table['unmatched'])} (tolerance {table['tol_frames']:g} frames)."]
    return "\n".join(lines)


def latency_stats(events: Iterable, *, fps: float = 30.0) -> dict:
    """Decision latency (``decided_at − frame``) of the Boundary (or Phrase) events, per status.

    Other events are ignored. Returns ``{status: {"n", "p50_frames", "p95_frames", "max_frames", "p50_s",
    "p95_s", "max_s"}}`` for "provisional" and "final" always, and "retracted" when there are any;
    statistics are NaN for a status without events.
    """
    by_status: dict[str, list[int]] = {"provisional": [], "final": []}
    for ev in events:
        if isinstance(ev, (Boundary, Phrase)):
            by_status.setdefault(ev.status, []).append(ev.decided_at - ev.frame)
    out = {}
    for status, lags in by_status.items():
        a = np.asarray(lags, dtype=np.float64)
        if a.size:
            p50, p95, mx = (float(np.percentile(a, 50)), float(np.percentile(a, 95)), float(a.max()))
        else:
            p50 = p95 = mx = math.nan
        out[status] = {
            "n": int(a.size),
            "p50_frames": p50,
            "p95_frames": p95,
            "max_frames": mx,
            "p50_s": p50 / fps,
            "p95_s": p95 / fps,
            "max_s": mx / fps,
        }
    return out


def by_status(events: Iterable, truth: Iterable, *, fps: float = 30.0, n_frames: int | None = None) -> dict:
    """Provisional and final boundaries, each scored on its own against `truth` (`boundary_scores`), with their
    decision latency (`latency_stats`) and the share of provisional boundaries later retracted.

    Returns ``{"provisional": {"scores", "latency"}, "final": {...}, "retracted": {"latency"},
    "retracted_share": retracted / provisional (NaN without provisional boundaries)}``.

    Examples:
        >>> evs = [Boundary(10, 0.3, 5.0, 20, "provisional"), Boundary(40, 1.3, 5.0, 50, "provisional"),
        ...        Boundary(11, 0.4, 6.0, 125, "final"), Boundary(40, 1.3, 5.0, 150, "retracted")]
        >>> r = by_status(evs, [12], n_frames=300)
        >>> r["provisional"]["scores"]["tolerances"][0.5]["f1"], r["final"]["scores"]["tolerances"][0.5]["f1"]
        (0.6666666666666666, 1.0)
        >>> r["retracted_share"], r["provisional"]["latency"]["p50_frames"], r["final"]["latency"]["p50_frames"]
        (0.5, 10.0, 114.0)
    """
    boundaries = [e for e in events if isinstance(e, Boundary)]
    truth = list(truth)
    lat = latency_stats(boundaries, fps=fps)
    out: dict = {}
    for status in ("provisional", "final"):
        pred = [e.frame for e in boundaries if e.status == status]
        out[status] = {"scores": boundary_scores(pred, truth, fps=fps, n_frames=n_frames), "latency": lat[status]}
    out["retracted"] = {"latency": lat.get("retracted", latency_stats([], fps=fps)["final"])}
    n_prov = out["provisional"]["latency"]["n"]
    n_gone = out["retracted"]["latency"]["n"]
    out["retracted_share"] = n_gone / n_prov if n_prov else math.nan
    return out
