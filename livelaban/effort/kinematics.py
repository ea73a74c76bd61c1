"""Per-frame kinematic series of the five model points (paper Table 4b), offline and as a causal stage.

Every column is segment-independent, so it is computed once per frame. Derivatives are Savitzky-Golay
(window 9, cubic) evaluated at the window centre: a causal filter with a fixed lag of 4 frames. The
zero-crossing-boundary mask needs 2 more future frames, so a row is complete `LAG` = 6 frames after its
frame arrives. A row is all-NaN unless frames t - 7 .. t + 6 are all finite (`SUPPORT`). Exact definitions:
`docs/features.md`. Offline and streaming run the same elementwise code, so their rows are bit-identical.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import savgol_coeffs

from livelaban.capture.frame import MODEL_POINTS
from livelaban.errors import BadFrame, LivelabanError

SG_WINDOW = 9  # frames in the Savitzky-Golay window
SG_ORDER = 3  # cubic: the third derivative (jerk, for torsion) is the highest it gives
SG_HALF = SG_WINDOW // 2
ZC_RADIUS = 2  # the zero-crossing-boundary mask marks frames within +-2 of a wrist zero crossing
LAG = SG_HALF + ZC_RADIUS  # 6 frames from the newest input to the row that became complete
BACK = SG_HALF + 1 + ZC_RADIUS + 1  # 8 frames of history a row needs (t - 7 .. t)
SUPPORT = BACK + LAG  # 14 input frames t - 7 .. t + 6 behind one row

V_EPS = 0.05  # speed (units/s) below which curvature and tangential acceleration are damped
ZC_EPS = 0.1  # units/s^2: a sign change of the tangential acceleration smaller than this is noise, not a crossing
C_EPS = 0.1  # |v x a| (units^2/s^3) below which torsion is damped
CURVATURE_MAX = 100.0  # 1/units
TORSION_MAX = 100.0  # 1/units

N_POINTS = len(MODEL_POINTS)
_WRIST, _SHOULDER, _STERNUM = (MODEL_POINTS.index(p) for p in ("wrist", "shoulder", "sternum"))
_AXES = ("x", "y", "z")
_VECTORS = ("displacement", "velocity", "acceleration")


def _names() -> tuple[str, ...]:
    names = []
    for i, point in enumerate(MODEL_POINTS):
        for vec in _VECTORS:
            names += [f"{point}.{vec}.norm"] + [f"{point}.{vec}.{a}" for a in _AXES]
        names.append(f"{point}.zero_crossing")
        if i != _STERNUM:  # the sternum's distance from itself is identically 0: dropped
            names.append(f"{point}.distance_from_sternum")
        if i != _SHOULDER:
            names.append(f"{point}.distance_from_shoulder")
        names += [f"{point}.curvature", f"{point}.torsion"]
    # Raw positions (for the segment-dependent distances from start and end) and the mask: not features.
    names += [f"{point}.position.{a}" for point in MODEL_POINTS for a in _AXES]
    names.append("zero_crossing_boundary")
    return tuple(names)


_SERIES_NAMES = _names()
N_COLS = len(_SERIES_NAMES)
N_SERIES = N_COLS - 3 * N_POINTS - 1  # the feature columns; then positions and the mask


def series_names() -> tuple[str, ...]:
    """Column names of `series()` rows, in order (the last 16 are positions and the mask, not features)."""
    return _SERIES_NAMES


def _coeffs(fps: float) -> np.ndarray:
    """SG dot-product coefficients [tap, derivative 1..3] (oldest tap first), shaped to broadcast on
    [3, m, B, 5, 3]."""
    c = [savgol_coeffs(SG_WINDOW, SG_ORDER, deriv=d, delta=1.0 / fps, pos=SG_HALF, use="dot") for d in (1, 2, 3)]
    return np.array(c).T[:, :, None, None, None, None]


def _norm(v: np.ndarray) -> np.ndarray:
    sq = v * v
    return np.sqrt(sq[..., 0] + sq[..., 1] + sq[..., 2])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aa, bb = np.concatenate((a, a), axis=-1), np.concatenate((b, b), axis=-1)  # [x, y, z, x, y, z]
    return aa[..., 1:4] * bb[..., 2:5] - aa[..., 2:5] * bb[..., 1:4]  # component c: a[c+1] b[c+2] - a[c+2] b[c+1]


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    pr = a * b
    return pr[..., 0] + pr[..., 1] + pr[..., 2]


def _block_columns() -> np.ndarray:
    """Where each series column sits in the per-point block [5, 17] that `_rows` fills (flattened)."""
    names = ["displacement.norm", "displacement.x", "displacement.y", "displacement.z", "velocity.norm",
             "velocity.x", "velocity.y", "velocity.z", "acceleration.norm", "acceleration.x", "acceleration.y",
             "acceleration.z", "zero_crossing", "distance_from_sternum", "distance_from_shoulder", "curvature",
             "torsion"]  # fmt: skip
    at = {f"{point}.{name}": i * len(names) + k for i, point in enumerate(MODEL_POINTS) for k, name in enumerate(names)}
    return np.array([at[name] for name in _SERIES_NAMES[:N_SERIES]])


def _rows(p: np.ndarray, coeffs: np.ndarray) -> np.ndarray:
    """Rows for frames BACK-1 .. m-LAG-1 of a window `p` [m, 5, 3] float64 (m >= SUPPORT), or of several
    limbs' windows at once, `p` [m, B, 5, 3] -> [n, B, N_COLS].

    Elementwise operations only, in a fixed order, so any window gives the same bits for the same frame, and
    a limb's rows are the same bits alone or among others.
    """
    one = p.ndim == 3
    if one:
        p = p[:, None]
    m, n_b = p.shape[0], p.shape[1]
    n_sg = m - SG_WINDOW + 1  # SG outputs for frames SG_HALF .. m - SG_HALF - 1
    acc = coeffs[0] * p[0:n_sg]
    for i in range(1, SG_WINDOW):
        acc = acc + coeffs[i] * p[i : i + n_sg]
    v, a, j = acc  # [n_sg, B, 5, 3] each, frame f = SG_HALF + index
    speed = _norm(v)
    damp = speed * speed + V_EPS * V_EPS
    a_tan = _dot(v, a) / np.sqrt(damp)
    # frame f = SG_HALF + 1 + index: a crossing between f - 1 and f (a step over ZC_EPS, not noise about 0)
    zc = ((a_tan[1:] < 0) != (a_tan[:-1] < 0)) & (np.abs(a_tan[1:] - a_tan[:-1]) > ZC_EPS)
    n_out = m - SUPPORT + 1
    t0 = BACK - 1  # first output frame in window coordinates
    zw = zc[..., _WRIST]
    zmask = np.zeros((n_out, n_b), dtype=bool)
    for d in range(-ZC_RADIUS, ZC_RADIUS + 1):  # the wrist's crossings at t - 2 .. t + 2 of each output frame t
        i0 = t0 + d - (SG_HALF + 1)
        zmask |= zw[i0 : i0 + n_out]

    sl = slice(t0 - SG_HALF, t0 - SG_HALF + n_out)  # SG index of the output frames
    v, a, j, speed, damp = v[sl], a[sl], j[sl], speed[sl], damp[sl]
    va = _cross(v, a)
    va_norm = _norm(va)
    pos = p[t0 : t0 + n_out]
    # Per point: displacement, velocity, acceleration (norm, x, y, z), zero crossing, distances from the
    # sternum and the shoulder, curvature, torsion.
    block = np.empty((n_out, n_b, N_POINTS, 17))
    disp = np.subtract(pos, p[t0 - 1 : t0 - 1 + n_out], out=block[..., 1:4])
    block[..., 0] = _norm(disp)
    block[..., 4] = speed
    block[..., 5:8] = v
    block[..., 8] = _norm(a)
    block[..., 9:12] = a
    block[..., 12] = zc[t0 - (SG_HALF + 1) : t0 - (SG_HALF + 1) + n_out]
    block[..., 13:15] = _norm(pos[..., :, None, :] - pos[..., None, [_STERNUM, _SHOULDER], :])
    np.minimum(va_norm / (damp * np.sqrt(damp)), CURVATURE_MAX, out=block[..., 15])
    torsion = np.maximum(_dot(va, j) / (va_norm * va_norm + C_EPS * C_EPS), -TORSION_MAX, out=block[..., 16])
    np.minimum(torsion, TORSION_MAX, out=torsion)  # a clip, without np.clip's Python overhead
    out = np.empty((n_out, n_b, N_COLS))
    np.take(block.reshape(n_out, n_b, -1), _BLOCK_COLUMNS, axis=2, out=out[..., :N_SERIES])
    out[..., N_SERIES:-1] = pos.reshape(n_out, n_b, 3 * N_POINTS)
    out[..., -1] = zmask
    return out[:, 0] if one else out


_BLOCK_COLUMNS = _block_columns()


def _check_points(points: np.ndarray, shape_tail: tuple[int, ...], what: str) -> np.ndarray:
    if not isinstance(points, np.ndarray) or points.shape[-len(shape_tail) :] != shape_tail:
        raise BadFrame(f"{what} must be an array [..., {N_POINTS}, 3], got {getattr(points, 'shape', type(points))!r}")
    if np.isinf(points).any():
        raise BadFrame(f"{what} hold infinite values")
    return points.astype(np.float64)


def _check_fps(fps: float) -> float:
    if not np.isfinite(fps) or fps <= 0:
        raise LivelabanError(f"fps must be finite and > 0, got {fps!r}")
    return float(fps)


def series(points: np.ndarray, *, fps: float = 30.0) -> np.ndarray:
    """All series of a whole take: `points` [n, 5, 3] (MODEL_POINTS order) -> [n, N_COLS] float64.

    Rows whose frames t - 7 .. t + 6 are not all finite (including the first 7 and last 6) are NaN.
    """
    p = _check_points(points, (N_POINTS, 3), "points")
    if p.ndim != 3:
        raise BadFrame(f"points must be [n, {N_POINTS}, 3], got {points.shape!r}")
    coeffs = _coeffs(_check_fps(fps))
    n = p.shape[0]
    out = np.full((n, N_COLS), np.nan)
    if n < SUPPORT:
        return out
    rows = _rows(p, coeffs)  # frames BACK-1 .. n-LAG-1
    finite = np.isfinite(p).all(axis=(1, 2))
    bad = np.concatenate(([0], np.cumsum(~finite)))
    t = np.arange(BACK - 1, n - LAG)
    ok = bad[t + LAG + 1] - bad[t - BACK + 1] == 0
    rows[~ok] = np.nan
    out[BACK - 1 : n - LAG] = rows
    return out


class Kinematics:
    """Causal per-frame series. Feed one frame of points, get the row of the frame `lag` frames back.

    `limbs`: None takes points [5, 3] and gives rows [N_COLS]; B takes B limbs' points [B, 5, 3] at once and
    gives rows [B, N_COLS], each limb's the bits it has alone (a limb whose window holds a NaN gets a NaN row).

    Examples:
        >>> import numpy as np
        >>> k = Kinematics()
        >>> out = [k.process(np.zeros((5, 3), np.float32)) for _ in range(8)]
        >>> out[5], out[6][0][0], out[7][0][0], bool(np.isnan(out[7][0][1]).all())
        ([], 0, 1, True)
    """

    def __init__(self, *, fps: float = 30.0, limbs: int | None = None) -> None:
        self.fps = _check_fps(fps)
        if limbs is not None and not (isinstance(limbs, (int, np.integer)) and limbs >= 1):
            raise LivelabanError(f"limbs must be None or an integer >= 1, got {limbs!r}")
        self.limbs = limbs
        self._shape = (N_POINTS, 3) if limbs is None else (int(limbs), N_POINTS, 3)
        self.lag = LAG
        self._coeffs = _coeffs(self.fps)
        self.reset()

    def reset(self) -> None:
        n_b = 1 if self.limbs is None else self.limbs
        self._win = np.full((SUPPORT, n_b, N_POINTS, 3), np.nan)  # [oldest .. newest] input frames
        self._n_in = 0
        # per limb, the newest input frame holding a NaN (those before the first count as NaN)
        self._last_bad = np.full(n_b, -1, dtype=np.int64)
        self._nan_row = np.full(self._shape[:-2] + (N_COLS,), np.nan)

    def process(self, points: np.ndarray, /) -> list[tuple[int, np.ndarray]]:
        """The stage: `[self.push(points)]`, or `[]` while the first `lag` frames fill the window."""
        r = self.push(points)
        return [] if r is None else [r]

    def flush(self) -> list[tuple[int, np.ndarray]]:
        """The last `lag` frames need frames after them (central differences): they never come out."""
        return []

    def push(self, points: np.ndarray) -> tuple[int, np.ndarray] | None:
        """Push one frame [5, 3] ([B, 5, 3]); return (frame index, row [N_COLS] ([B, N_COLS])) of frame
        n_in - 1 - lag, or None."""
        if not isinstance(points, np.ndarray) or points.shape != self._shape:
            shape = getattr(points, "shape", None)
            raise BadFrame(f"frame {self._n_in}: points must be {list(self._shape)}, got {shape!r}")
        finite = np.isfinite(points)
        if not finite.all():
            if np.isinf(points).any():
                raise BadFrame(f"frame {self._n_in}: points hold infinite values")
            self._last_bad[~finite.reshape(-1, 3 * N_POINTS).all(axis=1)] = self._n_in
        self._win[:-1] = self._win[1:]
        self._win[-1] = points.reshape(self._win.shape[1:])
        self._n_in += 1
        t = self._n_in - 1 - LAG
        if t < 0:
            return None
        bad = self._n_in - 1 - self._last_bad < SUPPORT  # a NaN among the limb's window's frames
        if bad.all():
            return t, self._nan_row.copy()
        rows = _rows(self._win, self._coeffs)[0]  # [B, N_COLS]
        if bad.any():
            rows[bad] = np.nan
        return t, rows[0] if self.limbs is None else rows

    __call__ = push
