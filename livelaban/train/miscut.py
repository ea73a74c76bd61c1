"""Training segments cut from back-to-back sessions: whole gestures with their Effort levels, and mis-cut
candidates, labelled `MISCUT`, that the variant nets learn to leave unclassified (all three outputs 0).

The paper's voting rests on segments with wrong boundaries being classified badly; nets trained on whole
strokes alone need not do that (on the demo, the least-factor confidence of candidates within 3 frames of two
true boundaries did not exceed that of the rest: AUC 0.50, docs/decisions.md item 10). So the variant nets
also see what a live stream shows them: sessions made by `livelaban.train.session` (other seeds than the demo
and the tuning sessions), where a gesture runs from one transition (`session.transitions`) to the next, and
where a candidate with an end more than `gap` frames from every transition is mis-cut.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import rankdata

from livelaban.train.corpus import effort_level
from livelaban.train.segments import segment_features

MISCUT = -1  # the label of a mis-cut segment, for every factor


def stroke_levels(strokes: list[dict]) -> np.ndarray:
    """Effort level per stroke and factor `[n, 4]`, as the corpus labels a take (`corpus.effort_level`)."""
    eff = np.array([s["efforts"] for s in strokes], dtype=np.float64).reshape(-1, 4)
    return effort_level(eff).astype(np.int64)


def distance_to(frames: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Frames from each of `frames` to the nearest of the sorted `truth`."""
    frames, truth = np.asarray(frames), np.asarray(truth)
    i = np.clip(np.searchsorted(truth, frames), 1, len(truth) - 1)
    return np.minimum(np.abs(frames - truth[i - 1]), np.abs(frames - truth[i]))


def gestures(transitions: list[int], strokes: list[dict], *, min_len: int, max_len: int):
    """(starts, ends, levels [n, 4]) of the gestures between consecutive transitions that a candidate can be."""
    t = np.asarray(transitions)
    lv = stroke_levels(strokes)
    keep = (np.diff(t) >= min_len) & (np.diff(t) <= max_len)
    return t[:-1][keep], t[1:][keep], lv[keep]


def session_samples(
    points: np.ndarray,
    transitions: list[int],
    strokes: list[dict],
    *,
    shifts: np.ndarray,
    select: np.ndarray,
    rng: np.random.Generator,
    boundary_error: int,
    n_miscut: int,
    gap: int,
    min_len: int = 20,
    max_len: int = 100,
) -> tuple[np.ndarray, np.ndarray]:
    """Variant-net training rows of one session: `x [N, m, F]` (net k's row i: the features of sample i moved
    by shift k) and labels `y [m, 4]` (levels, or `MISCUT` in every column).

    The gestures come first, each end moved by an error drawn in ±`boundary_error` per (gesture, net) as for
    the corpus's strokes; then `n_miscut` candidates per net, drawn uniformly over start and length, that
    have an end more than `gap` frames from every transition.
    """
    shifts = np.asarray(shifts)
    t = np.asarray(transitions)
    g_s, g_e, levels = gestures(transitions, strokes, min_len=min_len, max_len=max_len)
    n_nets, n_g = len(shifts), len(g_s)
    m = int(np.abs(shifts).max())
    err = rng.integers(-boundary_error, boundary_error + 1, size=(n_nets, n_g, 2))
    lo, hi = m + boundary_error + 8, len(points) - m - boundary_error - 8  # whole kinematics for every row
    bad_s = np.empty((n_nets, n_miscut), np.int64)
    bad_e = np.empty((n_nets, n_miscut), np.int64)
    if hi - min_len <= lo:
        raise ValueError(f"a session of {len(points)} frames is too short for candidates of {min_len}+ frames")
    for k in range(n_nets):
        got, rounds = 0, 0
        while got < n_miscut:
            rounds += 1
            if rounds > 100:  # every candidate has both ends near a transition: nothing mis-cut to draw
                raise ValueError(f"no mis-cut candidate (an end > {gap} frames from every transition) found")
            s = rng.integers(lo, hi - min_len, size=4 * n_miscut)
            e = s + rng.integers(min_len, max_len + 1, size=s.size)
            ok = (e <= hi) & ((distance_to(s, t) > gap) | (distance_to(e, t) > gap))
            take = min(n_miscut - got, int(ok.sum()))
            bad_s[k, got : got + take], bad_e[k, got : got + take] = s[ok][:take], e[ok][:take]
            got += take
    x = np.stack([
        segment_features(
            points,
            np.concatenate([g_s + err[k, :, 0], bad_s[k]]) + shifts[k, 0],
            np.concatenate([g_e + err[k, :, 1], bad_e[k]]) + shifts[k, 1],
            select,
        )
        for k in range(n_nets)
    ])
    y = np.concatenate([levels, np.full((n_miscut, 4), MISCUT, np.int64)])
    return x, y


def check_candidates(transitions: list[int], strokes: list[dict], n_frames: int, *, rng: np.random.Generator,
                     per_gesture: int, n_random: int, first: int) -> tuple[np.ndarray, np.ndarray]:
    """(starts, ends) to measure `candidate_auc` on: `per_gesture` well-cut candidates per gesture (each end
    within ±3 frames of its transition), then `n_random` drawn uniformly (start from `first` to 130 frames
    before the end, length 20..100)."""
    g_s, g_e, _ = gestures(transitions, strokes, min_len=20, max_len=100)
    near = rng.integers(-3, 4, size=(2, per_gesture, len(g_s)))
    starts = np.concatenate([(g_s + near[0]).ravel(), rng.integers(first, n_frames - 130, n_random)])
    ends = np.concatenate([(g_e + near[1]).ravel(), starts[near[0].size:] + rng.integers(20, 101, n_random)])
    return starts, ends


def targets(labels: np.ndarray) -> np.ndarray:
    """Sigmoid targets `[m, 3]` of one factor's labels: one-hot for a level, all zeros for `MISCUT`."""
    out = np.zeros((len(labels), 3))
    ok = labels != MISCUT
    out[np.flatnonzero(ok), labels[ok]] = 1.0
    return out


def candidate_auc(least: np.ndarray, starts: np.ndarray, ends: np.ndarray, transitions: list[int], *,
                  near: int = 3, gap: int = 8) -> float:
    """How well the least-factor confidence `least` singles out well-cut candidates: the probability that a
    candidate with both ends within `near` frames of consecutive transitions outranks one with an end more
    than `gap` frames from every transition (ties count half; 0.5 = no better than chance)."""
    t = np.asarray(transitions)
    i = np.clip(np.searchsorted(t, starts - near), 0, len(t) - 2)
    good = (np.abs(starts - t[i]) <= near) & (np.abs(ends - t[i + 1]) <= near)
    bad = (distance_to(starts, t) > gap) | (distance_to(ends, t) > gap)
    if not good.any() or not bad.any():
        return float("nan")
    r = rankdata(np.concatenate([least[good], least[bad]]))
    n1, n2 = int(good.sum()), int(bad.sum())
    return float((r[:n1].sum() - n1 * (n1 + 1) / 2) / (n1 * n2))
