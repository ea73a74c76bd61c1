"""Segment scalars of the paper's Table 4: series x masks x scalars, by brute force and by fast paths.

A feature is `<series>.<mask>.<scalar>`, for example `wrist.velocity.norm.front.max`. The series are the
`kinematics` columns plus the segment-dependent distances from the segment's start and end; the masks are
front, back, center, even and zc_boundary; the scalars are mean (weighted), max, min and sum of the weighted
series over the segment [s, e] (frames s..e inclusive). Definitions and the count: `docs/features.md`.

Three paths compute the same numbers: `reference_features` (one segment, directly from the definition),
`batch_features` (many segments of a take: prefix sums and accumulated per-end / per-start tables) and
`FeatureStream` (all segments ending at the newest complete frame, O(1) per segment and feature for the
segment-independent series).
"""

from __future__ import annotations

import numpy as np

from livelaban.capture.frame import MODEL_POINTS
from livelaban.capture.ring import RingBuffer
from livelaban.effort import kinematics as kin
from livelaban.errors import BadFrame, LivelabanError

MASKS = ("front", "back", "center", "even", "zc_boundary")
SCALARS = ("mean", "max", "min", "sum")
FRONT, BACK, CENTER, EVEN, ZCB = range(5)
MEAN, MAX, MIN, SUM = range(4)
KIND_SERIES, KIND_START, KIND_END = range(3)  # a kinematics column, distance from start, distance from end

_KNAMES = kin.series_names()
_POS0 = _KNAMES.index(f"{MODEL_POINTS[0]}.position.x")  # positions follow the feature columns
_ZMASK = _KNAMES.index("zero_crossing_boundary")
_N_POINTS = len(MODEL_POINTS)


def _nonneg(name: str) -> bool:
    return name.endswith((".norm", ".zero_crossing", ".curvature")) or ".distance_from_" in name


def _catalog() -> tuple[tuple[str, ...], np.ndarray]:
    """Names and a [n_features, 4] int table (kind, column or point, mask, scalar) in the stable order."""
    names, table = [], []
    series = []  # (name, kind, column-or-point) in Table 4b order, point by point
    for col, name in enumerate(_KNAMES[:_POS0]):
        series.append((name, KIND_SERIES, col))
        if name.endswith(".zero_crossing"):
            point = name.split(".")[0]
            i = MODEL_POINTS.index(point)
            series += [(f"{point}.distance_from_start", KIND_START, i), (f"{point}.distance_from_end", KIND_END, i)]
    for name, kind, col in series:
        for m, mask in enumerate(MASKS):
            for sc, scalar in enumerate(SCALARS):
                # Identically zero, dropped: the min of a non-negative series under a mask that is 0 at an end
                # of the segment, and every min of the distances from start and end (0 at s, resp. e).
                if sc == MIN and _nonneg(name) and (m in (FRONT, BACK, CENTER) or kind != KIND_SERIES):
                    continue
                names.append(f"{name}.{mask}.{scalar}")
                table.append((kind, col, m, sc))
    return tuple(names), np.array(table, dtype=np.int64)


_FEATURE_NAMES, _TABLE = _catalog()
N_FEATURES = len(_FEATURE_NAMES)


def feature_names() -> tuple[str, ...]:
    """The full feature set in its stable order."""
    return _FEATURE_NAMES


def _masks(length: int, z: np.ndarray) -> np.ndarray:
    """The five mask weights over frames s..s+length, [5, length + 1] (z = the zc_boundary indicator)."""
    u = np.arange(length + 1) / length
    return np.stack([1.0 - u, u, 1.0 - np.abs(2.0 * u - 1.0), np.ones(length + 1), z.astype(np.float64)])


def _check_segment(n: int, s: int, e: int) -> None:
    if not (0 <= s < e < n):
        raise LivelabanError(f"segment [{s!r}, {e!r}] must satisfy 0 <= s < e < n_frames = {n}")


def reference_features(points: np.ndarray, s: int, e: int, *, fps: float = 30.0) -> np.ndarray:
    """All features of segment [s, e] of `points` [n, 5, 3], straight from the definition (slow, for tests)."""
    rows = kin.series(points, fps=fps)
    return _reference_rows(rows, int(s), int(e))


def _reference_rows(rows: np.ndarray, s: int, e: int) -> np.ndarray:
    _check_segment(rows.shape[0], s, e)
    seg = rows[s : e + 1]
    if np.isnan(seg).any():
        return np.full(N_FEATURES, np.nan)
    w = _masks(e - s, seg[:, _ZMASK] > 0.5)
    pos = seg[:, _POS0 : _POS0 + 3 * _N_POINTS].reshape(-1, _N_POINTS, 3)
    d_start = kin._norm(pos - pos[0])  # [L + 1, 5]
    d_end = kin._norm(pos - pos[-1])
    out = np.empty(N_FEATURES)
    for f, (kind, col, m, sc) in enumerate(_TABLE):
        x = seg[:, col] if kind == KIND_SERIES else (d_start if kind == KIND_START else d_end)[:, col]
        y = w[m] * x
        if sc == MEAN:
            total = w[m].sum()
            out[f] = y.sum() / total if total > 0 else 0.0
        elif sc == MAX:
            out[f] = y.max()
        elif sc == MIN:
            out[f] = y.min()
        else:
            out[f] = y.sum()
    return out


class _Plan:
    """Which columns each (kind, mask, statistic) group needs for a selection, and where results go."""

    STATS = ("sum", "max", "min")  # mean and sum both come from "sum"

    def __init__(self, select: np.ndarray | None) -> None:
        if select is None:
            sel = np.arange(N_FEATURES)
        else:
            sel = np.asarray(select)
            if sel.size == 0:
                sel = sel.reshape(0).astype(np.int64)
            if sel.ndim != 1 or sel.dtype.kind not in "iu" or (sel.size and (sel.min() < 0 or sel.max() >= N_FEATURES)):
                raise LivelabanError(f"select must be a 1-D array of indices in [0, {N_FEATURES}), got {select!r}")
        self.select = sel.astype(np.int64)
        self.n_sel = sel.size
        t = _TABLE[self.select]
        kinds, cols = t[:, 0], t[:, 1]
        self.a_cols = np.unique(cols[kinds == KIND_SERIES])  # kinematics columns needed
        self.points = {k: np.unique(cols[kinds == k]) for k in (KIND_START, KIND_END)}
        # groups[(kind, mask, stat)] = (local column index per output, output positions, divide-by-weight flags)
        self.groups: dict[tuple[int, int, int], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        stat = np.where(t[:, 3] == MAX, 1, np.where(t[:, 3] == MIN, 2, 0))
        for kind in (KIND_SERIES, KIND_START, KIND_END):
            universe = self.a_cols if kind == KIND_SERIES else self.points[kind]
            for m in range(len(MASKS)):
                for st in range(3):
                    j = np.nonzero((kinds == kind) & (t[:, 2] == m) & (stat == st))[0]
                    if j.size:
                        local = np.searchsorted(universe, cols[j])
                        self.groups[(kind, m, st)] = (local, j, t[j, 3] == MEAN)


def _check_points(points: np.ndarray) -> None:
    if not isinstance(points, np.ndarray) or points.ndim != 3 or points.shape[1:] != (_N_POINTS, 3):
        raise BadFrame(f"points must be [n, {_N_POINTS}, 3], got {getattr(points, 'shape', type(points))!r}")


def _center_weights(k: np.ndarray, length: np.ndarray) -> np.ndarray:
    """Center-mask weight at k frames before the end of segments of `length` (0 outside the segment)."""
    w = 1.0 - np.abs(1.0 - 2.0 * k / length)
    return np.where(k <= length, w, 0.0)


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


def _center_sum(length: np.ndarray) -> np.ndarray:
    """Sum of the center-mask weights over a segment of each length."""
    h = np.floor(length / 2)
    # sum_{k<=h} 2k/L + sum_{k=h+1..L} 2(L-k)/L
    return (h * (h + 1) + (length - h) * (length - h - 1)) / length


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


class FeatureStream:
    """Features of every segment [e - L, e], L = min_len..max_len, each time frame e becomes complete.

    Feed normalised points [5, 3] one frame at a time; `lag` frames after frame e arrived, `process` returns
    (e, [max_len - min_len + 1, n_sel] float32), row L - min_len, NaN where e - L < 0 or the segment holds a
    frame whose kinematics row is NaN. History lives in `RingBuffer`s of the last max_len + 1 rows and in
    preallocated per-start tables (running sums and extrema of each segment start), so each frame costs
    O(max_len) per series plus O(1) per segment and feature; only the front and center maxima of the distances
    from the start and the back and center maxima of the distances from the end are brute force over the window.
    Planned by selection: each quantity is computed only for the columns (or points) some selected feature needs.

    Examples:
        >>> import numpy as np
        >>> fs = FeatureStream(select=np.array([0, 1]), min_len=10, max_len=20)
        >>> out = [fs.push(np.ones((5, 3), np.float32)) for _ in range(30)]
        >>> out[5] is None, out[6][0], out[29][0], out[29][1].shape, int(np.isnan(out[29][1][:, 0]).sum())
        (True, 0, 23, (11, 2), 4)
    """

    REBASE = 4096  # frames between moves of the running sums' origin

    def __init__(self, *, select: np.ndarray | None, min_len: int = 10, max_len: int = 110, fps: float = 30.0) -> None:
        if not (isinstance(min_len, (int, np.integer)) and isinstance(max_len, (int, np.integer))) or not (
            1 <= min_len <= max_len
        ):
            raise LivelabanError(f"need integers 1 <= min_len <= max_len, got {min_len!r}, {max_len!r}")
        self.min_len, self.max_len = int(min_len), int(max_len)
        self.plan = _Plan(select)
        self.kinematics = kin.Kinematics(fps=fps)
        self.fps = self.kinematics.fps
        self.lag = self.kinematics.lag
        self.n_features = self.plan.n_sel
        n_win = max_len + 1
        self._lengths = lengths = np.arange(min_len, max_len + 1)
        self._half = half = lengths // 2
        lf = lengths.astype(np.float64)[:, None]
        self._lf, self._inv, self._two_inv = lf, 1.0 / lf, 2.0 / lf
        self._kk = np.arange(n_win, dtype=np.float64)[:, None]
        j = np.arange(n_win)[None, :]
        # (L - j) / L inside the segment: the back weight at k = j frames before the end, and the front weight
        # at i = j frames after the start; `_w_half` keeps only j >= L - L//2 (the center's half at that end).
        self._w = np.where(j <= lf, (lf - j) / lf, 0.0)
        self._w_half = np.where(j >= lf - half[:, None], self._w, 0.0)
        # The same weights as [j, L] for the brute-force maxima (with L the contiguous axis, a max over j is
        # whole-row operations); for the distance from the start with L descending, the order of the start slots.
        self._w_t, self._w_half_t = (np.ascontiguousarray(w.T) for w in (self._w, self._w_half))
        self._w_t_desc, self._w_half_t_desc = (np.ascontiguousarray(w[::-1].T) for w in (self._w, self._w_half))
        # Index tables by r = e % n_win (the ring slot of the newest frame e), so that no index is computed
        # per frame. Per-start tables are [frame slot, start slot]: frame e updates the contiguous row r.
        r = np.arange(n_win)[:, None]
        self._jrot = ((r - np.arange(n_win)[None, :]) % n_win).astype(np.float64)[:, :, None]  # e - start
        self._i_back = (r - lengths) % n_win  # start slots of [e - L, e]
        self._i_mid = ((r - lengths + half) % n_win) * n_win + (r - lengths) % n_win  # at frame e - L + L//2
        self._i_rot = (r - np.arange(n_win)[None, :]) % n_win
        # d(s, s + i) in a [point, i, start slot] table whose start axis holds each start twice (slots
        # s % n_win and s % n_win + n_win), so that the starts e - max_len .. e - min_len are one slice.
        jj = np.arange(n_win)
        slot = (r - jj) % n_win
        self._i_d2 = np.concatenate((jj * 2 * n_win + slot, jj * 2 * n_win + slot + n_win), axis=1)
        self._jj2 = np.concatenate((jj, jj))
        rc = np.arange(n_win + 1)[:, None]  # the prefix sums' ring has n_win + 1 rows
        self._i_cl, self._i_ch = (rc - lengths - 1) % (n_win + 1), (rc - half - 1) % (n_win + 1)
        self._layout()
        self.reset()

    def _layout(self) -> None:
        """Plan by selection: which columns each quantity needs, and where it sits in the per-frame block.

        The block `_big` [n_win, width] holds every computed quantity in column slots (rows = frames back from
        the end, or segment lengths from row min_len); one gather `_perm` then picks the selected features.
        """
        t = _TABLE[self.plan.select]
        kind, col, mask = t[:, 0], t[:, 1], t[:, 2]
        stat = np.where(t[:, 3] == MAX, 1, np.where(t[:, 3] == MIN, 2, 0))

        def need(k: int, m: int, st: int) -> np.ndarray:
            return np.unique(col[(kind == k) & (mask == m) & (stat == st)])

        def first(a: np.ndarray, b: np.ndarray) -> np.ndarray:  # a, then the rest of b
            return np.concatenate((a, np.setdiff1d(b, a))).astype(np.int64)

        slots: dict[tuple[int, int, int], tuple[int, np.ndarray]] = {}
        width = 0

        def alloc(cols: np.ndarray, *keys: tuple[int, int, int]) -> int:
            nonlocal width
            for key in keys:
                slots[key] = (width, cols)
            width += cols.size
            return width - cols.size

        S, ST, EN = KIND_SERIES, KIND_START, KIND_END
        # Kinematics columns. Sums from running prefix sums: C0 over u, C1 over fbc (the front, back and center
        # sums), Cz over uz; the block holds the differences `dl` (even and zc_boundary sums) and f, b, c sums.
        fbc = np.union1d(np.union1d(need(S, FRONT, 0), need(S, BACK, 0)), need(S, CENTER, 0)).astype(np.int64)
        u, uz = first(fbc, need(S, EVEN, 0)), need(S, ZCB, 0)
        self._nu, self._nf, self._nz = u.size, fbc.size, uz.size
        self._o_dl = alloc(u, (S, EVEN, 0))
        alloc(fbc)
        alloc(uz, (S, ZCB, 0))
        self._o_fbc = alloc(fbc, (S, FRONT, 0))
        alloc(fbc, (S, BACK, 0))
        alloc(fbc, (S, CENTER, 0))
        self._want_mid = bool(need(S, CENTER, 0).size)
        # Front and center-second-half extrema: max/min accumulation of k x(e - k) over the window (all rows).
        cm, cn = need(S, CENTER, 1), need(S, CENTER, 2)
        gp, gn = first(cm, need(S, FRONT, 1)), first(cn, need(S, FRONT, 2))
        self._ngp, self._ngn, self._ncm, self._ncn = gp.size, gn.size, cm.size, cn.size
        self._o_g = alloc(gp, (S, FRONT, 1))
        alloc(gn, (S, FRONT, 2))
        # Back and center-first-half extrema: per-start running max/min of i x(s + i), then the center.
        hp, hn = first(cm, need(S, BACK, 1)), first(cn, need(S, BACK, 2))
        self._nhp, self._nhn = hp.size, hn.size
        # Distances from the start: per-start running [sum d, sum i d, sum z d, max d, max i d, max z d].
        ps = np.unique(col[kind == ST])
        self._ns = ps.size
        self._o_h = alloc(hp, (S, BACK, 1))
        alloc(hn, (S, BACK, 2))
        self._o_ts = alloc(ps, (ST, EVEN, 0))
        alloc(ps)
        alloc(ps, (ST, ZCB, 0))
        alloc(ps, (ST, EVEN, 1))
        alloc(ps, (ST, BACK, 1))  # max i d, times 1/L in `_scale`
        alloc(ps, (ST, ZCB, 1))
        self._o_c = alloc(cm, (S, CENTER, 1))
        alloc(cn, (S, CENTER, 2))
        # Even and zc_boundary extrema: per-start running extrema [x over em | z x over zm | x over en | z x over zn].
        em, zm, en, zn = (need(S, m, st) for st in (1, 2) for m in (EVEN, ZCB))
        self._nsp_max, self._nsp = em.size + zm.size, em.size + zm.size + en.size + zn.size
        self._o_sp = alloc(em, (S, EVEN, 1))
        alloc(zm, (S, ZCB, 1))
        alloc(en, (S, EVEN, 2))
        alloc(zn, (S, ZCB, 2))
        zpart = np.zeros(self._nsp, dtype=bool)
        zpart[em.size : em.size + zm.size] = True
        zpart[self._nsp_max + en.size :] = True
        self._sp_z = np.nonzero(zpart)[0]
        self._o_ss = alloc(ps, (ST, FRONT, 0))
        alloc(ps, (ST, BACK, 0))
        alloc(ps, (ST, CENTER, 0))
        # Brute-force maxima of d(s, s + i) over the window, only for the points they are selected for:
        # table points pb = [front only, both, center only], so each is one contiguous run.
        pf, pc = need(ST, FRONT, 1), need(ST, CENTER, 1)
        pb = np.concatenate((np.setdiff1d(pf, pc), np.intersect1d(pf, pc), np.setdiff1d(pc, pf))).astype(np.int64)
        self._pb_f = slice(0, pf.size)
        self._pb_c = slice(pf.size - np.intersect1d(pf, pc).size, pb.size)
        self._o_sf = alloc(pb[self._pb_f], (ST, FRONT, 1))
        self._o_sc = alloc(pb[self._pb_c], (ST, CENTER, 1))
        # Distances from the end: cumulative sums and maxima of [d, k d, z d] over the window (all rows).
        pe = np.unique(col[kind == EN])
        self._ne = pe.size
        self._o_ec = alloc(pe, (EN, EVEN, 0))
        alloc(pe)
        alloc(pe, (EN, ZCB, 0))
        self._o_eg = alloc(pe, (EN, EVEN, 1))
        alloc(pe, (EN, FRONT, 1))  # max k d, times 1/L in `_scale`
        alloc(pe, (EN, ZCB, 1))
        self._o_es = alloc(pe, (EN, FRONT, 0))
        alloc(pe, (EN, BACK, 0))
        alloc(pe, (EN, CENTER, 0))
        pbk, pcc = need(EN, BACK, 1), need(EN, CENTER, 1)
        self._o_eb = alloc(pbk, (EN, BACK, 1))
        self._o_eb2 = alloc(pcc, (EN, CENTER, 1))
        # The points the distances need, and where the start, brute-force and end points sit among them.
        pts = np.union1d(ps, pe).astype(np.int64)
        self._pts = pts
        self._ps_i, self._pe_i = np.searchsorted(pts, ps), np.searchsorted(pts, pe)
        self._pb_i = np.searchsorted(pts, pb)
        self._pc_s = np.searchsorted(ps, pb[self._pb_c])  # the center points among the start points
        self._pbk_i, self._pcc_i = np.searchsorted(pts, pbk), np.searchsorted(pts, pcc)
        self._pcc_e = np.searchsorted(pe, pcc)
        # Per frame, one gather of the kinematics row: the increments of the prefix sums, the ring columns, the
        # per-start and sparse-table columns.
        self._frame_cols = np.concatenate((u, fbc, uz, gp, gn, hp, hn, em, zm, en, zn)).astype(np.int64)
        c = np.cumsum([0, u.size + fbc.size + uz.size, gp.size + gn.size, hp.size + hn.size, self._nsp])
        self._f_inc, self._f_ring, self._f_h, self._f_sp = (slice(c[k], c[k + 1]) for k in range(4))
        # The selected features: positions in the block, and the scale each is multiplied by at the end.
        self._perm = np.empty(self.plan.n_sel, dtype=np.int64)
        for f in range(self.plan.n_sel):
            off, cols = slots[(int(kind[f]), int(mask[f]), int(stat[f]))]
            self._perm[f] = off + int(np.nonzero(cols == col[f])[0][0])
        # Means under zc_boundary divide by a per-frame count: their sums are copied to a slot of their own,
        # divided there, and the scale stays 1.
        zc_mean = np.nonzero((t[:, 3] == MEAN) & (mask == ZCB))[0]
        self._zc_src = self._perm[zc_mean].copy()
        self._o_zm = alloc(zc_mean)
        self._perm[zc_mean] = self._o_zm + np.arange(zc_mean.size)
        self._width = width
        lengths = self._lengths.astype(np.float64)
        lf = self._lf
        wsum = np.stack([(lengths + 1) / 2, (lengths + 1) / 2, _center_sum(lengths), lengths + 1], axis=1)
        is_mean = t[:, 3] == MEAN
        self._scale = np.ones((lengths.size, self.plan.n_sel))
        fixed = is_mean & (mask != ZCB)
        self._scale[:, fixed] = 1.0 / wsum[:, mask[fixed]]
        # Extrema that come unscaled from the block: 1/L or 2/L here.
        ext = (kind == S) & (stat > 0)
        for m, factor in ((FRONT, 1.0), (BACK, 1.0), (CENTER, 2.0)):
            on = ext & (mask == m)
            self._scale[:, on] = factor / lf
        on = ((kind == ST) & (mask == BACK) & (stat == 1)) | ((kind == EN) & (mask == FRONT) & (stat == 1))
        self._scale[:, on] = 1.0 / lf

    def reset(self) -> None:
        """Forget all history (a fresh stream)."""
        self.kinematics.reset()
        n_win = self.max_len + 1
        n_l = self._lengths.size
        # The last n_win frames by frame index, each window one contiguous view; frames before the first read as 0.
        self._x = RingBuffer(capacity=n_win, shape=(self._ngp + self._ngn,), dtype=np.float64, fill=0.0)
        self._pos = RingBuffer(capacity=n_win, shape=(self._pts.size, 3), dtype=np.float64, fill=0.0)
        self._z = RingBuffer(capacity=n_win, shape=(), dtype=np.float64, fill=0.0)
        self._last_bad = -1  # the newest frame whose row is NaN (frames before the first count as invalid)
        # Per-start tables [frame slot, start slot, ...] of start s at frame f: [max, min] over i' <= f - s of
        # i' x(s + i') for the back and center columns, then the distance-from-start sums and maxima.
        self._ha = np.zeros((n_win, n_win, self._nhp + self._nhn + 6 * self._ns))
        # Per start slot: [max, min] of x and z x over frames s..e (the even and zc_boundary extrema).
        self._rx = np.zeros((n_win, self._nsp))
        # Running prefix sums [C0 | C1 | Cz], row t % (max_len + 2) for frame t; read by gathers, never as a window,
        # and shifted in place by `_rebase`: a plain array, not a `RingBuffer`.
        self._cring = np.zeros((n_win + 1, self._nu + self._nf + self._nz))
        self._base = 0
        self._d2 = np.zeros((self._pb_i.size, n_win * 2 * n_win))  # d(s, s + i) for the brute-force points
        # The per-frame block and scratch, filled in place (temporaries this size would be mapped and faulted
        # in afresh on every frame).
        nh = self._ha.shape[2]
        shapes = {
            "big": (n_win, self._width), "frame": (self._frame_cols.size,), "kx": (n_win, self._ngp + self._ngn),
            "new": (n_win, self._nhp + self._nhn), "mid": (n_l, nh), "gmid": (n_l, self._ngp + self._ngn),
            "dh": (n_l, self._nu + self._nf + self._nz),
            "k1": (n_l, self._nf), "k1h": (n_l, self._nf), "tmp": (n_l, self._nf), "v3": (n_win, 3 * self._ns),
            "ys": (self._pb_i.size, n_win, n_l), "dkz": (n_win, 3 * self._ne),
            "ye": (self._pbk_i.size + self._pcc_i.size, n_win, n_l), "sel": (n_l, self.plan.n_sel), "zs": (n_l,),
            "zc": (n_l, self._zc_src.size),
            "ts": (n_l, self._ns), "te": (n_l, self._ne),
        }  # fmt: skip
        self._buf = {k: np.zeros(v) for k, v in shapes.items()}

    def process(self, points: np.ndarray, /) -> list[tuple[int, np.ndarray]]:
        """The stage: `[self.push(points)]`, or `[]` while the kinematics window fills."""
        r = self.push(points)
        return [] if r is None else [r]

    def flush(self) -> list[tuple[int, np.ndarray]]:
        """The kinematics' last `lag` frames never come out (they need frames after them)."""
        return []

    def push(self, points: np.ndarray) -> tuple[int, np.ndarray] | None:
        """Push one frame [5, 3]; return (e, features [n_lengths, n_sel] float32) or None while filling."""
        r = self.kinematics.push(points)
        if r is None:
            return None
        return r[0], self._push(*r)

    __call__ = push

    def _push(self, e: int, row: np.ndarray) -> np.ndarray:
        n_win = self.max_len + 1
        r, prv = e % n_win, (e - 1) % n_win
        buf = self._buf
        big = buf["big"]
        blk = big[self.min_len :]  # row L - min_len: segment [e - L, e]
        fr = np.take(row, self._frame_cols, out=buf["frame"])
        pos = row[_POS0 : _POS0 + 3 * _N_POINTS].reshape(_N_POINTS, 3)[self._pts]
        z0 = row[_ZMASK]
        if np.isnan(row).any():  # frames of NaN rows count as 0 and mark every segment that holds them
            self._last_bad = e
            fr[:] = 0.0
            pos[:] = 0.0
            z0 = 0.0
        self._x.push(e, fr[self._f_ring])
        self._pos.push(e, pos)
        self._z.push(e, z0)
        lo = e - self.max_len  # windows of frames e - max_len .. e, reversed: newest first, [k] at frame e - k
        z = self._z.window(lo, e + 1)[::-1]
        ha = self._ha
        if self._nu + self._nz:
            self._prefix_sums(e, fr, z0, blk)
        if self._ngp + self._ngn:
            kx = np.multiply(self._kk, self._x.window(lo, e + 1)[::-1], out=buf["kx"])
            o, ngp, ngn = self._o_g, self._ngp, self._ngn
            np.maximum.accumulate(kx[:, :ngp], axis=0, out=big[:, o : o + ngp])
            np.minimum.accumulate(kx[:, ngp:], axis=0, out=big[:, o + ngp : o + ngp + ngn])
        nhp, nhs = self._nhp, self._nhp + self._nhn
        if nhs:  # per-start [max, min] of i x(s + i), i = e - s: row r from row r - 1
            new = np.multiply(self._jrot[r], fr[self._f_h], out=buf["new"])
            np.maximum(ha[prv, :, :nhp], new[:, :nhp], out=ha[r, :, :nhp])
            np.minimum(ha[prv, :, nhp:nhs], new[:, nhp:], out=ha[r, :, nhp:nhs])
        d = None
        if self._pts.size:
            pr = self._pos.window(lo, e + 1)[::-1]
            d = kin._norm(pr - pr[0])  # d[k] = |p(e - k) - p(e)|, [n_win, n_points]
        ns = self._ns
        if ns:  # per-start sums and maxima of d(s, e) = d[e - s]: [sum d, sum i d, sum z d, max d, max i d, max z d]
            v3 = buf["v3"]
            v = np.take(d[:, self._ps_i], self._i_rot[r], axis=0, out=v3[:, :ns])
            np.multiply(self._jrot[r], v, out=v3[:, ns : 2 * ns])
            np.multiply(z0, v, out=v3[:, 2 * ns :])
            np.add(ha[prv, :, nhs : nhs + 3 * ns], v3, out=ha[r, :, nhs : nhs + 3 * ns])
            np.maximum(ha[prv, :, nhs + 3 * ns :], v3, out=ha[r, :, nhs + 3 * ns :])
        if ha.shape[2]:
            ha[r, r] = 0.0  # the start e itself
            np.take(ha[r], self._i_back[r], axis=0, out=blk[:, self._o_h : self._o_h + ha.shape[2]])
            mid = None
            if self._ncm + self._ncn or ns:
                mid = np.take(ha.reshape(n_win * n_win, -1), self._i_mid[r], axis=0, out=buf["mid"])
            if self._ncm + self._ncn:
                o, ngp, ncm, ncn = self._o_c, self._ngp, self._ncm, self._ncn
                g = np.take(big[:, self._o_g : self._o_g + ngp + self._ngn], self._half, axis=0, out=buf["gmid"])
                np.maximum(g[:, :ncm], mid[:, :ncm], out=blk[:, o : o + ncm])
                np.minimum(g[:, ngp : ngp + ncn], mid[:, nhp : nhp + ncn], out=blk[:, o + ncm : o + ncm + ncn])
            if ns:
                self._start_block(e, d, blk, mid[:, nhs:])
        if self._nsp:
            self._running_extrema(r, fr[self._f_sp], z0, blk)
        if self._ne:
            self._end_block(d, z, big, blk)
        if self._zc_src.size:
            zs = np.cumsum(z)[self._lengths]  # frames of the segment in the zc_boundary mask
            inv = np.divide(1.0, zs, out=buf["zs"], where=zs > 0)
            inv[zs == 0] = 0.0  # the mean of an empty mask is 0
            zsum = np.take(blk, self._zc_src, axis=1, out=buf["zc"])
            np.multiply(zsum, inv[:, None], out=blk[:, self._o_zm :])
        res = np.take(blk, self._perm, axis=1, out=buf["sel"], mode="wrap")
        out = np.empty(res.shape, dtype=np.float32)
        np.multiply(res, self._scale, out=out)
        first_bad = e - self._last_bad - self.min_len  # rows L >= e - last_bad hold a NaN row
        if first_bad < out.shape[0]:
            out[max(first_bad, 0) :] = np.nan
        return out

    def _prefix_sums(self, e, fr, z0, blk) -> None:
        """Sums of the kinematics columns: running prefix sums C(t) = [sum x, sum (tau - base) x, sum z x]."""
        nu, nf, nz = self._nu, self._nf, self._nz
        n_c = self.max_len + 2
        if e - self._base >= self.REBASE:
            self._rebase(e)
        inc = fr[self._f_inc]
        inc[nu : nu + nf] *= e - self._base
        inc[nu + nf :] *= z0
        cr = self._cring
        rc = e % n_c
        cur = np.add(cr[(e - 1) % n_c], inc, out=cr[rc])
        dl = blk[:, self._o_dl : self._o_dl + nu + nf + nz]
        np.take(cr, self._i_cl[rc], axis=0, out=dl)
        np.subtract(cur, dl, out=dl)
        if not nf:
            return
        buf = self._buf
        t = float(e - self._base)
        c0l, c1l = dl[:, :nf], dl[:, nu : nu + nf]
        o = self._o_fbc
        front, back, center = blk[:, o : o + nf], blk[:, o + nf : o + 2 * nf], blk[:, o + 2 * nf : o + 3 * nf]
        k1l = np.multiply(t, c0l, out=buf["k1"])
        np.subtract(k1l, c1l, out=k1l)  # sum over k <= L of k x(e - k)
        np.multiply(k1l, self._inv, out=front)
        np.subtract(c0l, front, out=back)
        if not self._want_mid:
            return
        dh = np.take(cr, self._i_ch[rc], axis=0, out=buf["dh"])
        np.subtract(cur, dh, out=dh)
        c0h = dh[:, :nf]
        k1h = np.multiply(t, c0h, out=buf["k1h"])
        np.subtract(k1h, dh[:, nu : nu + nf], out=k1h)
        self._center(c0l, k1l, c0h, k1h, center)

    def _center(self, c0l, k1l, c0h, k1h, out) -> None:
        """two_inv (k1h + L (c0l - c0h) - (k1l - k1h)), in this order of operations (k1h is overwritten)."""
        tmp = self._buf["tmp"][:, : out.shape[1]]
        np.subtract(c0l, c0h, out=tmp)
        np.multiply(self._lf, tmp, out=tmp)
        np.add(k1h, tmp, out=tmp)
        np.subtract(k1l, k1h, out=k1h)
        np.subtract(tmp, k1h, out=tmp)
        np.multiply(self._two_inv, tmp, out=out)

    def _rebase(self, e: int) -> None:
        """Move the origin of the running sums to frame e - 1 so that they stay small on endless streams."""
        nu, nf = self._nu, self._nf
        n_c = self.max_len + 2
        cr = self._cring
        new_base = e - 1
        cr[:, nu : nu + nf] -= (new_base - self._base) * cr[:, :nf]
        cr -= cr[(e - 1) % n_c].copy()
        self._base = new_base

    def _running_extrema(self, r, vals, z0, blk) -> None:
        """Even and zc_boundary extrema: per start, the running max and min of x and z x over frames s..e."""
        nmax, nsp = self._nsp_max, self._nsp
        vals[self._sp_z] *= z0
        rx = self._rx
        np.maximum(rx[:, :nmax], vals[:nmax], out=rx[:, :nmax])
        np.minimum(rx[:, nmax:], vals[nmax:], out=rx[:, nmax:])
        rx[r] = vals  # the start e itself
        np.take(rx, self._i_back[r], axis=0, out=blk[:, self._o_sp : self._o_sp + nsp])

    def _start_block(self, e, d, blk, mid) -> None:
        """Distances from the start: sums from the per-start table, front and center maxima brute force."""
        n_win = self.max_len + 1
        r = e % n_win
        ns = self._ns
        o = self._o_ts
        a0l, a1l = blk[:, o : o + ns], blk[:, o + ns : o + 2 * ns]
        a0h, a1h, mbh = mid[:, :ns], mid[:, ns : 2 * ns], mid[:, 4 * ns : 5 * ns]
        o = self._o_ss
        front, back, center = blk[:, o : o + ns], blk[:, o + ns : o + 2 * ns], blk[:, o + 2 * ns : o + 3 * ns]
        np.multiply(a1l, self._inv, out=back)
        np.subtract(a0l, back, out=front)
        tmp = self._buf["ts"]
        np.subtract(a0l, a0h, out=tmp)
        np.multiply(self._lf, tmp, out=tmp)
        np.add(a1h, tmp, out=tmp)
        np.subtract(tmp, a1l - a1h, out=tmp)
        np.multiply(self._two_inv, tmp, out=center)
        nb = self._pb_i.size
        if not nb:
            return
        self._d2[:, self._i_d2[r]] = d[self._jj2][:, self._pb_i].T  # d(e - i, e), i = 0..max_len (d[0] = 0)
        a = (e - self.max_len) % n_win
        dg = self._d2.reshape(nb, n_win, 2 * n_win)[:, :, a : a + self._lengths.size]  # [point, i, L descending]
        y = self._buf["ys"]
        f, c = self._pb_f, self._pb_c
        if f.stop > f.start:
            yf = np.multiply(self._w_t_desc, dg[f], out=y[f])
            blk[::-1, self._o_sf : self._o_sf + f.stop] = yf.max(axis=1).T  # (a strided `out=` is slower)
        if c.stop > c.start:
            second = 2.0 * np.multiply(self._w_half_t_desc, dg[c], out=y[c]).max(axis=1)  # [point, L descending]
            o, n = self._o_sc, c.stop - c.start
            np.maximum(self._two_inv * mbh[:, self._pc_s], second.T[::-1], out=blk[:, o : o + n])

    def _end_block(self, d, z, big, blk) -> None:
        """Distances from the end: cumulative sums and maxima over the window, back and center maxima brute force."""
        ne = self._ne
        dkz = self._buf["dkz"]
        de = np.take(d, self._pe_i, axis=1, out=dkz[:, :ne])  # d[k] = |p(e - k) - p(e)|
        np.multiply(self._kk, de, out=dkz[:, ne : 2 * ne])
        np.multiply(z[:, None], de, out=dkz[:, 2 * ne :])
        oc, og = self._o_ec, self._o_eg
        c = np.cumsum(dkz, axis=0, out=big[:, oc : oc + 3 * ne])
        gmax = np.maximum.accumulate(dkz, axis=0, out=big[:, og : og + 3 * ne])
        cl = c[self.min_len :]
        ch = c[self._half]
        o = self._o_es
        front, back, center = blk[:, o : o + ne], blk[:, o + ne : o + 2 * ne], blk[:, o + 2 * ne : o + 3 * ne]
        np.multiply(cl[:, ne : 2 * ne], self._inv, out=front)
        np.subtract(cl[:, :ne], front, out=back)
        tmp = self._buf["te"]
        np.subtract(cl[:, :ne], ch[:, :ne], out=tmp)
        np.multiply(self._lf, tmp, out=tmp)
        np.add(ch[:, ne : 2 * ne], tmp, out=tmp)
        np.subtract(tmp, cl[:, ne : 2 * ne] - ch[:, ne : 2 * ne], out=tmp)
        np.multiply(self._two_inv, tmp, out=center)
        nb, nc = self._pbk_i.size, self._pcc_i.size
        if not nb + nc:
            return
        y = self._buf["ye"]
        if nb:  # [point, k, L]
            y = np.multiply(self._w_t, d[:, self._pbk_i].T[:, :, None], out=y[:nb])
            blk[:, self._o_eb : self._o_eb + nb] = y.max(axis=1).T
        if nc:
            y = np.multiply(self._w_half_t, d[:, self._pcc_i].T[:, :, None], out=self._buf["ye"][nb:])
            first = 2.0 * y.max(axis=1).T
            gmh = gmax[self._half, ne : 2 * ne]
            np.maximum(self._two_inv * gmh[:, self._pcc_e], first, out=blk[:, self._o_eb2 : self._o_eb2 + nc])
