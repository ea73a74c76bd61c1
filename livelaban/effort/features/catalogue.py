"""The segment features of the paper's Table 4: their names, their definition, and the plan of a selection.

A feature is `<series>.<mask>.<scalar>`, for example `wrist.velocity.norm.front.max`. The series are the
`kinematics` columns plus the segment-dependent distances from the segment's start and end; the masks are
front, back, center, even and zc_boundary; the scalars are mean (weighted), max, min and sum of the weighted
series over the segment [s, e] (frames s..e inclusive). Definitions and the count: `docs/features.md`.

`reference_features` computes one segment straight from the definition (slow, for tests); `batch` and
`stream` compute the same numbers fast, planned by `_Plan` for the selected features only.
"""

from __future__ import annotations

import numpy as np

from livelaban.capture.frame import MODEL_POINTS
from livelaban.effort import kinematics as kin
from livelaban.errors import LivelabanError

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


def _center_weights(k: np.ndarray, length: np.ndarray) -> np.ndarray:
    """Center-mask weight at k frames before the end of segments of `length` (0 outside the segment)."""
    w = 1.0 - np.abs(1.0 - 2.0 * k / length)
    return np.where(k <= length, w, 0.0)


def _center_sum(length: np.ndarray) -> np.ndarray:
    """Sum of the center-mask weights over a segment of each length."""
    h = np.floor(length / 2)
    # sum_{k<=h} 2k/L + sum_{k=h+1..L} 2(L-k)/L
    return (h * (h + 1) + (length - h) * (length - h - 1)) / length


def block_scales(rows: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """What `FeatureStream` multiplies each selected feature by at the end, per segment length `[L, n_sel]`,
    for the selected catalogue `rows` (kind, column, mask, statistic): means (but those under zc_boundary,
    divided by a per-frame count) by 1 / the mask's weight sum, extrema that its block keeps unscaled by
    1/L (2/L for the center), and the rest by 1."""
    kind, mask, stat = rows[:, 0], rows[:, 2], rows[:, 3]
    length = lengths.astype(np.float64)
    lf = length[:, None]
    wsum = np.stack([(length + 1) / 2, (length + 1) / 2, _center_sum(length), length + 1], axis=1)
    scale = np.ones((length.size, rows.shape[0]))
    fixed = (stat == MEAN) & (mask != ZCB)
    scale[:, fixed] = 1.0 / wsum[:, mask[fixed]]
    ext = (kind == KIND_SERIES) & ((stat == MAX) | (stat == MIN))
    for m, factor in ((FRONT, 1.0), (BACK, 1.0), (CENTER, 2.0)):
        scale[:, ext & (mask == m)] = factor / lf
    at_one = (stat == MAX) & (((kind == KIND_START) & (mask == BACK)) | ((kind == KIND_END) & (mask == FRONT)))
    scale[:, at_one] = 1.0 / lf
    return scale
