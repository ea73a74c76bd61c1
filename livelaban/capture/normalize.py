"""Per-frame, causal normalisation of the model points (paper section 4.1).

Each frame is translated so that the sternum is the origin, rotated about the vertical axis so that the
performer's sagittal plane is the model's, and scaled to a body-size-free unit. Output axes:
x = the performer's right (lateral), y = up, z = forward; note that this frame is left-handed (the
EMOTE-style corpus uses it, `reference/effort-notes.md` 1.3), so a right-handed source comes out mirrored
in handedness, never in left/right.

Estimates, from the frames seen so far only (causal; the current frame included):
- heading: the horizontal direction from the sternum to the shoulder, averaged (as unit vectors) over the
  last `scale_frames` valid frames, is +x; z = up × x (the performer faces +z). The frame is thus defined
  by the arm's own shoulder: with Plug-in-Gait, where the acromion sits behind the sternum markers, the
  model's sagittal plane is the plane perpendicular to sternum→shoulder, as in the training corpus.
- scale: the unit is the arm length, upper arm + forearm (|shoulder - elbow| + |elbow - wrist|), averaged
  over the same last `scale_frames` valid frames; both segments are rigid, so the mean is steady. A
  typical adult arm is about 0.55-0.6 m, so 1 unit is roughly 0.57 m.
- a frame is valid for the estimates when wrist, elbow, shoulder and sternum are all finite (and the
  shoulder is not straight above the sternum). Other frames pass through with their NaN points NaN (all
  NaN when the sternum is missing, or before the first valid frame) and do not touch the estimates.
- `mirror=True` (the left arm): the sternum→shoulder direction points to the performer's left; the output
  x is still along it, so the left arm lands where the right arm would (x negated after alignment).
"""

from __future__ import annotations

import math

import numpy as np

from livelaban.capture.frame import UP_AXES
from livelaban.config import NormalizeConfig  # the one source of the defaults
from livelaban.errors import BadFrame
from livelaban.params import check_choice, check_int

_MIN_LATERAL_M = 1e-6  # a shoulder closer to the vertical through the sternum gives no heading


def _check(up_axis: str, scale_frames: int) -> int:
    check_choice("up_axis", up_axis, UP_AXES)  # 'auto' is resolved from the stream before
    check_int("scale_frames", scale_frames, low=1)
    return UP_AXES.index(up_axis)


def _basis(lat: tuple[float, float, float], up: int, mirror: bool, scale: float) -> np.ndarray:
    """`M` with ``out = d @ M``: columns x (along `lat`), y (up) and z (forward), divided by `scale`."""
    u = [0.0, 0.0, 0.0]
    u[up] = 1.0
    r = [-c for c in lat] if mirror else list(lat)  # the performer's right
    f = [u[1] * r[2] - u[2] * r[1], u[2] * r[0] - u[0] * r[2], u[0] * r[1] - u[1] * r[0]]  # up x right
    inv = 1.0 / scale
    return np.array([[lat[i] * inv, u[i] * inv, f[i] * inv] for i in range(3)])


def _frame_estimates(d: np.ndarray, up: int) -> tuple[tuple[float, float, float], float] | None:
    """(horizontal unit sternum→shoulder vector, arm length) of one frame, or None if it is not valid."""
    rows = d[:3].tolist()
    w, e, s = rows
    if math.isnan(w[0] + w[1] + w[2] + e[0] + e[1] + e[2] + s[0] + s[1] + s[2]):
        return None
    h = list(s)
    h[up] = 0.0
    n = math.sqrt(h[0] * h[0] + h[1] * h[1] + h[2] * h[2])
    if n < _MIN_LATERAL_M:
        return None
    return (h[0] / n, h[1] / n, h[2] / n), math.dist(s, e) + math.dist(e, w)


class Normalizer:
    """Sternum at the origin, sagittal plane aligned, arm length 1: `[5, 3]` points in, `[5, 3]` float32 out.

    Args:
        up_axis: the source's vertical axis, "x", "y" or "z" (C3D mostly z, BVH and ASF/AMC y).
        scale_frames: valid frames in the running means of heading and arm length.
        mirror: the points are a left arm; mirror them onto the right-arm model.

    Examples:
        >>> pts = np.array([[0.3, 0.0, 1.0], [0.3, 0.0, 1.3], [0.3, 0.0, 1.6], [0.0, 0.0, 1.5],
        ...                 [0.3, 0.0, 1.3]], dtype=np.float32)  # arm hanging, Z-up, facing +y
        >>> [round(float(v), 3) for v in Normalizer(up_axis="z").apply(pts)[0]]  # wrist: right, below
        [0.5, -0.833, 0.0]
    """

    def __init__(self, *, up_axis: str = "z", scale_frames: int = NormalizeConfig.scale_frames, mirror: bool = False) -> None:
        self._up = _check(up_axis, scale_frames)
        self.up_axis, self.scale_frames, self.mirror = up_axis, scale_frames, bool(mirror)
        self.reset()

    def reset(self) -> None:
        n = self.scale_frames
        self._lat = [(0.0, 0.0, 0.0)] * n  # ring of the last n valid frames' heading vectors
        self._len = [0.0] * n  # ... and arm lengths
        self._slot = 0
        self._n = 0  # valid frames seen, up to n
        self._sum = [0.0, 0.0, 0.0, 0.0]  # running sums of the ring: lateral x, y, z and arm length
        self._m: np.ndarray | None = None  # the current `_basis`, None before the first valid frame

    @property
    def scale_m(self) -> float:
        """The current unit in source metres (the mean arm length), NaN before the first valid frame."""
        return self._sum[3] / self._n if self._n else math.nan

    lag = 0  # causal: a frame is normalised with the estimates up to and including it

    def process(self, points: np.ndarray, /) -> list[np.ndarray]:
        """The stage: `[self.apply(points)]`."""
        return [self.apply(points)]

    def flush(self) -> list[np.ndarray]:
        """Nothing is held: every frame comes out as it goes in."""
        return []

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Normalise one frame of `[5, 3]` model points (MODEL_POINTS order) with the estimates so far."""
        if getattr(points, "shape", None) != (5, 3):
            raise BadFrame(f"normalizer: points must be [5, 3], got {getattr(points, 'shape', type(points))}")
        p = points.astype(np.float64)
        d = p - p[3]
        est = _frame_estimates(d, self._up)
        if est is not None:
            self._update(*est)
        if self._m is None:
            return np.full((5, 3), np.nan, dtype=np.float32)
        return (d @ self._m).astype(np.float32)

    def _update(self, lat: tuple[float, float, float], length: float) -> None:
        i, n = self._slot, self.scale_frames
        old_lat, old_len = self._lat[i], self._len[i]
        self._lat[i], self._len[i] = lat, length
        self._slot = (i + 1) % n
        self._n = min(self._n + 1, n)
        if self._slot == 0:  # once per lap, sum afresh so rounding never accumulates
            s = [sum(v[0] for v in self._lat), sum(v[1] for v in self._lat), sum(v[2] for v in self._lat)]
            self._sum = [s[0], s[1], s[2], sum(self._len)]
        else:
            t = self._sum
            self._sum = [t[0] + lat[0] - old_lat[0], t[1] + lat[1] - old_lat[1], t[2] + lat[2] - old_lat[2],
                         t[3] + length - old_len]
        self._m = _basis_from_sums(self._sum, self._n, lat, self._up, self.mirror)


def _basis_from_sums(
    sums: list[float], n: int, latest: tuple[float, float, float], up: int, mirror: bool
) -> np.ndarray:
    sx, sy, sz, sl = sums
    norm = math.sqrt(sx * sx + sy * sy + sz * sz)
    lat = (sx / norm, sy / norm, sz / norm) if norm > 1e-9 * n else latest  # opposite headings cancel
    return _basis(lat, up, mirror, sl / n)


def normalize_offline(
    points: np.ndarray, *, up_axis: str = "z", scale_frames: int = NormalizeConfig.scale_frames, mirror: bool = False
) -> np.ndarray:
    """Whole-take reference of `Normalizer`: `[n, 5, 3]` → `[n, 5, 3]` float32, windows taken directly."""
    up = _check(up_axis, scale_frames)
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 3 or pts.shape[1:] != (5, 3):
        raise BadFrame(f"normalize_offline: points must be [n, 5, 3], got {pts.shape}")
    d = pts - pts[:, 3:4]
    arm = d[:, :3]
    h = arm[:, 2].copy()
    h[:, up] = 0.0
    hn = np.linalg.norm(h, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        valid = ~np.isnan(arm).any(axis=(1, 2)) & (hn >= _MIN_LATERAL_M)
        lat = h / hn[:, None]
    length = np.linalg.norm(arm[:, 2] - arm[:, 1], axis=1) + np.linalg.norm(arm[:, 1] - arm[:, 0], axis=1)
    out = np.full(pts.shape, np.nan, dtype=np.float32)
    seen: list[int] = []  # indices of the valid frames so far
    m = None
    for k in range(pts.shape[0]):
        if valid[k]:
            seen.append(k)
            win = seen[-scale_frames:]
            s = lat[win].sum(axis=0)
            m = _basis_from_sums([s[0], s[1], s[2], length[win].sum()], len(win), tuple(lat[k]), up, mirror)
        if m is not None:
            out[k] = d[k] @ m
    return out
