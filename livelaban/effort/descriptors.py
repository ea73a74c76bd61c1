"""Computable Effort descriptors of an arm movement (Larboulette & Gibet 2015, "A review of computable
expressive descriptors of human motion", MOCO'15; formulas as in `../shared/reference/effort-notes.md` 2).

Each descriptor reads the wrist and the elbow of `points` (`[n, >=2, 3]`, `MODEL_POINTS` order, metres) over
the frames s..e inclusive and weights them with alpha = (2/3, 1/3): the wrist is the end effector and carries
the forearm and hand, the elbow moves about half as far. Positions are first low-passed (4th-order Butterworth,
6 Hz, zero phase, the usual cut-off for arm kinematics) over the segment and up to 15 frames either side, since
raw marker noise (1.5 mm) would dominate acceleration and jerk at 30 Hz; derivatives are central differences.

| descriptor | formula | LMA reading |
|---|---|---|
| `space_path_ratio` | sum_k a_k path_k / sum_k a_k chord_k | indirect high, direct ~1 |
| `weight_peak_kinetic` | max_t sum_k a_k abs(v_k)^2 | strong high |
| `time_mean_acceleration` | mean_t sum_k a_k abs(a_k) | sudden high |
| `flow_log_dimensionless_jerk` | sum_k a_k -ln(D^3 / v_peak,k^2 int abs(j_k)^2 dt) | bound low (less smooth) |
| `flow_speed_minima_hz` | wrist speed minima per second | bound high (stop-and-go) |

Space departs from L&G's sum of per-part ratios: the ratio of weighted sums keeps a nearly still elbow (a tiny
chord) from dominating. The log dimensionless jerk is Hogan & Sternad 2009 / Balasubramanian 2015; the speed
minima count is the stop-and-go measure the notes suggest (a minimum counts when its prominence is at least 5 %
of the peak speed).
"""

from __future__ import annotations

import numpy as np
from scipy.signal import butter, filtfilt, find_peaks

from livelaban.errors import LivelabanError

ALPHA = (2.0 / 3.0, 1.0 / 3.0)  # wrist, elbow
CUTOFF_HZ = 6.0
MARGIN = 15


def _window(points, s: int, e: int, fps: float) -> tuple[np.ndarray, int]:
    """Low-passed wrist and elbow, [m, 2, 3] float64, over s..e plus margins; returns it and s's offset."""
    p = np.asarray(points)
    if p.ndim != 3 or p.shape[1] < 2 or p.shape[2] != 3:
        raise LivelabanError(f"points must be [n, >=2, 3] (wrist, elbow, ...), got shape {p.shape}")
    if not 0 <= s < e < p.shape[0]:
        raise LivelabanError(f"segment [{s}, {e}] must satisfy 0 <= s < e < {p.shape[0]}")
    if e - s < 4:
        raise LivelabanError(f"segment [{s}, {e}] is too short for jerk (needs e - s >= 4)")
    lo, hi = max(0, s - MARGIN), min(p.shape[0], e + 1 + MARGIN)
    x = p[lo:hi, :2].astype(np.float64)
    if not np.isfinite(x).all():
        raise LivelabanError(f"segment [{s}, {e}] has occluded (NaN) wrist or elbow samples")
    if CUTOFF_HZ < fps / 2:
        b, a = butter(4, CUTOFF_HZ / (fps / 2))
        x = filtfilt(b, a, x, axis=0, padlen=min(15, len(x) - 1))
    return x, s - lo


def _derivatives(points, s, e, fps, order=3) -> tuple[np.ndarray, ...]:
    """Position and its first `order` time derivatives over s..e, each [N, 2, 3]."""
    x, off = _window(points, s, e, fps)
    out = [x]
    for _ in range(order):
        out.append(np.gradient(out[-1], axis=0) * fps)
    n = e - s + 1
    return tuple(d[off : off + n] for d in out)


def _space(x, v, a, j, fps):
    path = np.linalg.norm(np.diff(x, axis=0), axis=2).sum(axis=0)
    chord = np.linalg.norm(x[-1] - x[0], axis=1)
    return float(np.dot(ALPHA, path) / max(np.dot(ALPHA, chord), 1e-9))


def _weight(x, v, a, j, fps):
    return float((np.einsum("k,tkc->t", ALPHA, v * v)).max())


def _time(x, v, a, j, fps):
    return float((np.linalg.norm(a, axis=2) @ np.asarray(ALPHA)).mean())


def _flow(x, v, a, j, fps):
    dur = (len(x) - 1) / fps
    v_peak = np.linalg.norm(v, axis=2).max(axis=0)
    jj = (j * j).sum(axis=2).sum(axis=0) / fps
    ldj = -np.log(dur**3 / np.maximum(v_peak, 1e-9) ** 2 * np.maximum(jj, 1e-12))
    return float(np.dot(ALPHA, ldj))


def _minima(x, v, a, j, fps):
    speed = np.linalg.norm(v[:, 0], axis=1)
    minima, _ = find_peaks(-speed, prominence=0.05 * speed.max())
    return float(len(minima) / ((len(x) - 1) / fps))


def space_path_ratio(points, s: int, e: int, fps: float = 30.0) -> float:
    """Path length over straight-line distance (>= 1; indirect high)."""
    x, v, a, j = _derivatives(points, s, e, fps)
    return _space(x, v, a, j, fps)


def weight_peak_kinetic(points, s: int, e: int, fps: float = 30.0) -> float:
    """Peak of the weighted squared speed (twice the kinetic energy per unit mass), m^2/s^2; strong high."""
    x, v, a, j = _derivatives(points, s, e, fps)
    return _weight(x, v, a, j, fps)


def time_mean_acceleration(points, s: int, e: int, fps: float = 30.0) -> float:
    """Mean weighted acceleration magnitude, m/s^2; sudden high."""
    x, v, a, j = _derivatives(points, s, e, fps)
    return _time(x, v, a, j, fps)


def flow_log_dimensionless_jerk(points, s: int, e: int, fps: float = 30.0) -> float:
    """Weighted log dimensionless jerk, -ln(D^3 / v_peak^2 * int |j|^2 dt); lower is less smooth (bound)."""
    x, v, a, j = _derivatives(points, s, e, fps)
    return _flow(x, v, a, j, fps)


def flow_speed_minima_hz(points, s: int, e: int, fps: float = 30.0) -> float:
    """Wrist speed minima per second (stop-and-go); bound high."""
    x, v, a, j = _derivatives(points, s, e, fps)
    return _minima(x, v, a, j, fps)


_ALL = {
    "space_path_ratio": _space,
    "weight_peak_kinetic": _weight,
    "time_mean_acceleration": _time,
    "flow_log_dimensionless_jerk": _flow,
    "flow_speed_minima_hz": _minima,
}


def descriptors(points, s: int, e: int, fps: float = 30.0) -> dict[str, float]:
    """All descriptors of frames s..e (filtered and differentiated once), keyed by function name."""
    kin = _derivatives(points, s, e, fps)
    x, v, a, j = kin
    return {name: f(x, v, a, j, fps) for name, f in _ALL.items()}
