"""The offline path: features of many segments of one take at once (`batch_features`).

The kinematics series once per take; sums from prefix sums; maxima and minima from per-end and per-start
accumulated tables; the distances from the segment's start and end brute force per segment, in chunks. Gives
what `reference_features` gives (`tests/test_features.py`), far faster.
"""

from __future__ import annotations

import numpy as np

from livelaban.effort import kinematics as kin
from livelaban.effort.features.catalogue import (
    _N_POINTS,
    _POS0,
    _ZMASK,
    BACK,
    CENTER,
    EVEN,
    FRONT,
    KIND_END,
    KIND_SERIES,
    KIND_START,
    ZCB,
    _center_sum,
    _center_weights,
    _Plan,
)
from livelaban.errors import BadFrame, LivelabanError


def _check_points(points: np.ndarray) -> None:
    if not isinstance(points, np.ndarray) or points.ndim != 3 or points.shape[1:] != (_N_POINTS, 3):
        raise BadFrame(f"points must be [n, {_N_POINTS}, 3], got {getattr(points, 'shape', type(points))!r}")


def batch_features(
    points: np.ndarray,
    starts: np.ndarray,
    ends: np.ndarray,
    *,
    select: np.ndarray | None = None,
    fps: float = 30.0,
) -> np.ndarray:
    """Features of segments [starts[i], ends[i]] of one take, [m, n_sel] float64 (NaN rows for invalid).

    The fast offline path: the series once, sums from prefix sums, maxima and minima from per-end and
    per-start accumulated tables; `select` = indices into `feature_names()` (default: all).
    """
    _check_points(points)
    rows = kin.series(points, fps=fps)
    starts, ends, plan = np.asarray(starts), np.asarray(ends), _Plan(select)
    if starts.ndim != 1 or starts.shape != ends.shape or starts.size <= _BATCH_CHUNK:
        return _batch_rows(rows, starts, ends, plan)
    # Many segments: in chunks, so the per-segment tables stay a few hundred MB at most.
    return np.concatenate(
        [_batch_rows(rows, starts[i : i + _BATCH_CHUNK], ends[i : i + _BATCH_CHUNK], plan)
         for i in range(0, starts.size, _BATCH_CHUNK)]
    )  # fmt: skip


_BATCH_CHUNK = 16384  # segments per pass of `_batch_rows`


def _batch_rows(rows: np.ndarray, starts: np.ndarray, ends: np.ndarray, plan: _Plan) -> np.ndarray:
    n = rows.shape[0]
    if starts.shape != ends.shape or starts.ndim != 1:
        raise LivelabanError(f"starts and ends must be 1-D of one length, got {starts.shape!r} and {ends.shape!r}")
    s = starts.astype(np.int64)
    e = ends.astype(np.int64)
    if s.size and not ((0 <= s).all() and (s < e).all() and (e < n).all()):
        i = int(np.nonzero(~((0 <= s) & (s < e) & (e < n)))[0][0])
        raise LivelabanError(f"segment {i} [{s[i]}, {e[i]}] must satisfy 0 <= s < e < n_frames = {n}")
    m = s.size
    out = np.empty((m, plan.n_sel), order="F")  # column writes below are contiguous
    if m == 0:
        return out
    length = (e - s).astype(np.float64)
    bad = np.concatenate(([0], np.cumsum(np.isnan(rows).any(axis=1))))
    invalid = bad[e + 1] - bad[s] > 0
    clean = np.where(np.isnan(rows), 0.0, rows)
    z = clean[:, _ZMASK]
    zsum = np.concatenate(([0.0], np.cumsum(z)))
    zcount = zsum[e + 1] - zsum[s]
    wsum = np.stack([(length + 1) / 2, (length + 1) / 2, _center_sum(length), length + 1, zcount])

    def put(kind: int, mask: int, st: int, values: np.ndarray) -> None:
        local, j, is_mean = plan.groups[(kind, mask, st)]
        v = values[:, local]
        if st == 0 and is_mean.any():
            ws = wsum[mask][:, None]
            safe = np.where(ws > 0, ws, 1.0)
            v = np.where(is_mean, np.where(ws > 0, v / safe, 0.0), v)
        out[:, j] = v

    if plan.a_cols.size:
        _batch_series(clean[:, plan.a_cols], z, s, e, length, plan, put)
    if plan.points[KIND_START].size or plan.points[KIND_END].size:
        _batch_distances(clean, z, s, e, length, plan, put)
    out[invalid] = np.nan
    return np.ascontiguousarray(out)


def _batch_series(x, z, s, e, length, plan, put) -> None:
    """Kinematics-column features: prefix sums for sums, accumulated tables for maxima and minima."""
    n = x.shape[0]
    tau = np.arange(n, dtype=np.float64)[:, None]
    p0 = np.concatenate((np.zeros((1, x.shape[1])), np.cumsum(x, axis=0)))
    p1 = np.concatenate((np.zeros((1, x.shape[1])), np.cumsum(tau * x, axis=0)))
    pz = np.concatenate((np.zeros((1, x.shape[1])), np.cumsum(z[:, None] * x, axis=0)))
    sc, ec, lc = s[:, None], e[:, None], length[:, None]

    def s0(a, b):  # sum over a..b inclusive
        return p0[b + 1] - p0[a]

    def s1(a, b):
        return p1[b + 1] - p1[a]

    even = s0(s, e)
    back = (s1(s, e) - sc * even) / lc
    mid = (s + e) // 2
    sums = {
        EVEN: even,
        BACK: back,
        FRONT: even - back,
        CENTER: 2.0 / lc * ((s1(s, mid) - sc * s0(s, mid)) + (ec * s0(mid + 1, e) - s1(mid + 1, e))),
        ZCB: pz[e + 1] - pz[s],
    }
    for mask, v in sums.items():
        if (KIND_SERIES, mask, 0) in plan.groups:
            put(KIND_SERIES, mask, 0, v)

    need = [(mask, st) for kind, mask, st in plan.groups if kind == KIND_SERIES and st > 0]
    if not need:
        return
    m, n_cols = s.size, x.shape[1]
    res = {key: np.empty((m, n_cols)) for key in need}
    width = int((e - s).max()) + 1
    ends_u, e_inv = np.unique(e, return_inverse=True)
    starts_u, s_inv = np.unique(s, return_inverse=True)
    k = np.arange(width)
    back_idx = np.maximum(ends_u[:, None] - k, 0)  # [n_ends, width]: frame e - k
    fwd_idx = np.minimum(starts_u[:, None] + k, n - 1)  # [n_starts, width]: frame s + j
    li = e - s
    hi = li // 2
    kf = k[None, :, None].astype(np.float64)
    inv_len = 1.0 / lc
    chunk = max(1, 2_000_000 // (width * max(len(ends_u), len(starts_u))))
    for c0 in range(0, n_cols, chunk):
        cs = slice(c0, c0 + chunk)
        xe = x[back_idx, cs]  # [n_ends, width, c], newest first: per-end tables
        xs = x[fwd_idx, cs]  # [n_starts, width, c], oldest first: per-start tables
        for st, acc, both in ((1, np.maximum.accumulate, np.maximum), (2, np.minimum.accumulate, np.minimum)):
            masks = {mask for mask, t in need if t == st}
            if not masks:
                continue
            if EVEN in masks:
                res[(EVEN, st)][:, cs] = acc(xe, axis=1)[e_inv, li]
            if ZCB in masks:
                res[(ZCB, st)][:, cs] = acc(z[back_idx][:, :, None] * xe, axis=1)[e_inv, li]
            if masks & {FRONT, CENTER}:
                g = acc(kf * xe, axis=1)  # max over k' <= k of k' x(e - k')
                if FRONT in masks:
                    res[(FRONT, st)][:, cs] = g[e_inv, li] * inv_len
            if masks & {BACK, CENTER}:
                h = acc(kf * xs, axis=1)  # max over j' <= j of j' x(s + j')
                if BACK in masks:
                    res[(BACK, st)][:, cs] = h[s_inv, li] * inv_len
                if CENTER in masks:
                    res[(CENTER, st)][:, cs] = 2.0 * inv_len * both(g[e_inv, hi], h[s_inv, hi])
    for (mask, st), v in res.items():
        put(KIND_SERIES, mask, st, v)


def _batch_distances(clean, z, s, e, length, plan, put) -> None:
    """Distances from the segment's start and end: brute force per segment, in chunks of segments."""
    n = clean.shape[0]
    pos = clean[:, _POS0 : _POS0 + 3 * _N_POINTS].reshape(n, _N_POINTS, 3)
    width = int((e - s).max()) + 1
    k = np.arange(width, dtype=np.float64)
    m = s.size
    res: dict[tuple[int, int, int], np.ndarray] = {}
    for key in plan.groups:
        if key[0] != KIND_SERIES:
            res[key] = np.empty((m, plan.points[key[0]].size))
    step = max(1, 200_000 // (width * _N_POINTS))
    for c0 in range(0, m, step):
        c = slice(c0, c0 + step)
        lc = length[c][:, None]
        idx = np.maximum(e[c][:, None] - np.arange(width), 0)  # [mc, width]: frame e - k
        inside = k[None, :] <= lc
        weights = [
            np.where(inside, k / lc, 0.0),
            np.where(inside, (lc - k) / lc, 0.0),
            _center_weights(k[None, :], lc),
            inside.astype(np.float64),
            np.where(inside, z[idx], 0.0),
        ]
        pw = pos[idx]  # [mc, width, 5, 3]
        for kind, ref_frame in ((KIND_START, s[c]), (KIND_END, e[c])):
            pts = plan.points[kind]
            if not pts.size:
                continue
            d = kin._norm(pw[:, :, pts] - pos[ref_frame][:, None, pts])  # [mc, width, n_pts]
            for mask, w in enumerate(weights):
                y = None
                for st in (0, 1):
                    if (kind, mask, st) in res:
                        y = w[:, :, None] * d if y is None else y
                        res[(kind, mask, st)][c] = y.sum(axis=1) if st == 0 else y.max(axis=1)
    for (kind, mask, st), v in res.items():
        put(kind, mask, st, v)
