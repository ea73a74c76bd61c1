"""Real recordings at training time: every arm of the shared recordings as the live chain sees it, the
movement pieces cut from them (base motions to stylise), and the Effort model checked against the
computable descriptors on them (issue #17, item 3).

The arms are the model frames the live chain would rate: `read_recording`, then `wiring.model_points` with
the default `Config` (preset "auto": marker map, resample to 30 Hz, normalise to the body frame x right,
y up, z forward, sternum at the origin, units of arm length; NaN where occluded). A recording's file is read
here, and only here; the cutting and the check are functions of arrays.

A movement piece runs from one clear minimum of the wrist's speed to the next (the speed low-passed at 3 Hz;
a minimum is clear when it dips 30 % below the lower of the peaks around it and by 0.05 arm lengths/s at
least), within a run of finite frames whose edges also cut. A piece shorter than `min_frames` is merged with
the neighbour across its less clear end; one longer than `max_frames` is split at its slowest inner minimum
(else its slowest frame) leaving both halves `min_frames` long; a piece whose wrist travels less than
`min_path` arm lengths is dropped. Neighbouring pieces share their cut frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.signal import butter, filtfilt, find_peaks
from scipy.stats import spearmanr

from livelaban.config import Config
from livelaban.drivers.formats import READERS, read_recording
from livelaban.effort.descriptors import descriptors
from livelaban.effort.span import CandidateRatings, SpanError
from livelaban.errors import LivelabanError, MarkerMapError
from livelaban.wiring import model_points

SIDES = ("left", "right")
SPEED_CUTOFF_HZ = 3.0  # the wrist speed is low-passed before its minima are looked for
MIN_DIP = 0.3  # a clear minimum lies this fraction below the lower of its flanking peaks...
MIN_DIP_SPEED = 0.05  # ...and this many arm lengths per second below it

# The Effort factor (condensing +) against the descriptor that should rise with it: (factor, descriptor, sign).
CHECKS = {
    "space": ("space", "space_path_ratio", -1.0),  # direct: a path ratio near 1
    "time": ("time", "time_mean_acceleration", 1.0),  # sudden: high acceleration
    "weight": ("weight", "weight_peak_kinetic", 1.0),  # strong: high peak kinetic energy
    "flow": ("flow", "flow_log_dimensionless_jerk", -1.0),  # bound: less smooth
    "flow_minima": ("flow", "flow_speed_minima_hz", 1.0),  # bound: stop-and-go
}


@dataclass(frozen=True)
class RealArm:
    """One arm of one recording: `points` [n, 5, 3] float32 normalised model frames at 30 Hz (`MODEL_POINTS`)."""

    name: str  # the file's path under the data folder, e.g. "c3d/ktk_kinematics_tennis_serve.c3d"
    side: str
    points: np.ndarray


@dataclass(frozen=True)
class Base:
    """A real movement piece to stylise: `points` [m, 4, 3] float64 (wrist, elbow, shoulder, sternum), no NaN."""

    name: str  # "<recording>:<side>:<first frame>-<last frame>"
    points: np.ndarray


def scan_arms(data_dir: str | Path, *, exclude: tuple[str, ...] = ("cmu86",)
              ) -> tuple[list[RealArm], list[tuple[str, str]]]:
    """Every arm of every recording under `data_dir` (but its subfolders named in `exclude`), sorted by name
    and side, and the (name, reason) of each recording or side that maps no arm."""
    root = Path(data_dir)
    if not root.is_dir():
        raise LivelabanError(f"no data folder {str(root)!r}")
    files = sorted(p for p in root.rglob("*") if p.is_file() and p.suffix.lower() in READERS
                   and p.relative_to(root).parts[0] not in exclude)
    cfg = Config()
    arms: list[RealArm] = []
    skipped: list[tuple[str, str]] = []
    for path in files:
        name = path.relative_to(root).as_posix()
        rec = read_recording(path)
        found, missing = [], []
        for side in SIDES:
            try:
                found.append(RealArm(name, side, np.asarray(model_points(rec, cfg, side=side), np.float32)))
            except MarkerMapError:
                missing.append(side)
        if not found:
            skipped.append((name, "its marker names map no arm"))
        skipped += [(f"{name}:{side}", f"its marker names map no {side} arm") for side in missing if found]
        arms += found
    return arms, skipped


def real_arms(data_dir: str | Path, *, exclude: tuple[str, ...] = ("cmu86",)) -> list[RealArm]:
    """Every arm of every recording under `data_dir` (`scan_arms` without what it skipped). By default CMU
    86_01 is left out: it is the project's held-out check take for segmentation."""
    return scan_arms(data_dir, exclude=exclude)[0]


def wrist_speed(wrist: np.ndarray, fps: float = 30.0) -> np.ndarray:
    """The low-passed speed [n] of a finite wrist track [n, 3] (units per second)."""
    v = np.linalg.norm(np.gradient(np.asarray(wrist, np.float64), axis=0), axis=1) * fps
    if len(v) < 4 or SPEED_CUTOFF_HZ >= fps / 2:
        return v
    b, a = butter(2, SPEED_CUTOFF_HZ / (fps / 2))
    return filtfilt(b, a, v, padlen=min(15, len(v) - 1))


def movement_pieces(wrist: np.ndarray, *, min_frames: int = 24, max_frames: int = 96, min_path: float = 0.3,
                    fps: float = 30.0) -> list[tuple[int, int]]:
    """The movement pieces (first, last frame, inclusive) of a wrist track [n, 3] with NaN where occluded; each
    is `min_frames..max_frames` frames long, finite, and its wrist travels `min_path` or more.

    Examples:
        >>> t = np.arange(120) / 30.0
        >>> x = t - np.sin(2 * np.pi * t) / (2 * np.pi)  # four reaches of one arm length, stopping in between
        >>> movement_pieces(np.stack([x, 0 * t, 0 * t], axis=1))
        [(0, 30), (30, 60), (60, 90), (90, 119)]
    """
    if min_frames < 5 or max_frames < 2 * min_frames - 1:
        raise ValueError(f"need 5 <= min_frames and 2 * min_frames - 1 <= max_frames, got {min_frames!r}, "
                         f"{max_frames!r}")
    w = np.asarray(wrist, np.float64)
    ok = np.isfinite(w).all(axis=1)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(np.int8), [0]])))
    pieces = []
    for lo, hi in zip(edges[::2], edges[1::2]):  # finite runs [lo, hi)
        if hi - lo < min_frames:
            continue
        speed = wrist_speed(w[lo:hi], fps)
        for s, e in _cut(speed, min_frames, max_frames):
            path = np.linalg.norm(np.diff(w[lo + s : lo + e + 1], axis=0), axis=1).sum()
            if path >= min_path:
                pieces.append((int(lo + s), int(lo + e)))
    return pieces


def _cut(speed: np.ndarray, min_frames: int, max_frames: int) -> list[tuple[int, int]]:
    """The pieces of one finite run from its speed: cut at clear minima, short ones merged, long ones split."""
    minima, props = find_peaks(-speed, prominence=0.0)
    dip = props["prominences"]
    clear = minima[(dip >= MIN_DIP * (speed[minima] + dip)) & (dip >= MIN_DIP_SPEED)]
    cuts = [0, *clear.tolist(), len(speed) - 1]
    while len(cuts) > 2:
        lengths = np.diff(cuts) + 1
        k = int(np.argmin(lengths))
        if lengths[k] >= min_frames:
            break
        inner = [c for c in (k, k + 1) if 0 < c < len(cuts) - 1]  # the piece's ends that are minima
        del cuts[max(inner, key=lambda c: speed[cuts[c]])]  # the less clear one (the faster) goes
    if cuts[-1] + 1 < min_frames:
        return []
    out: list[tuple[int, int]] = []
    for s, e in zip(cuts[:-1], cuts[1:]):
        out += _split(speed, s, e, min_frames, max_frames)
    return out


def _split(speed: np.ndarray, s: int, e: int, min_frames: int, max_frames: int) -> list[tuple[int, int]]:
    """[s, e] split until no piece is longer than max_frames, each time at the slowest inner minimum."""
    if e - s + 1 <= max_frames:
        return [(s, e)]
    lo, hi = s + min_frames - 1, e - min_frames + 1  # a cut here leaves both halves min_frames long
    window = speed[lo : hi + 1]
    minima, _ = find_peaks(-window)
    c = lo + int(minima[np.argmin(window[minima])] if minima.size else np.argmin(window))
    return _split(speed, s, c, min_frames, max_frames) + _split(speed, c, e, min_frames, max_frames)


def real_bases(arms: list[RealArm], *, min_frames: int = 24, max_frames: int = 96,
               min_path: float = 0.3) -> list[Base]:
    """The movement pieces of every arm (`movement_pieces`) as base motions, in the arms' order then in time."""
    bases = []
    for arm in arms:
        for s, e in movement_pieces(arm.points[:, 0], min_frames=min_frames, max_frames=max_frames,
                                    min_path=min_path):
            bases.append(Base(f"{arm.name}:{arm.side}:{s}-{e}", arm.points[s : e + 1, :4].astype(np.float64)))
    return bases


def descriptor_check(arms: list[RealArm], model, *, min_len: int = 20, max_len: int = 100, min_path: float = 0.3,
                     min_segments: int = 8) -> dict:
    """The Effort model against the Larboulette & Gibet descriptors on the movement segments of real arms.

    Each arm's segments are its `movement_pieces` of `min_len..max_len` frames between first and last (the
    rated candidate range, e - s); each is rated with `model` as `livelaban effort` rates a span
    (`CandidateRatings.span`) and described by `effort.descriptors` on the same frames. Per check of `CHECKS`,
    the Spearman rho between the factor's Effort (condensing − indulging) and the signed descriptor, pooled
    over every segment of every arm, and per recording (its arms together) where it has `min_segments` or
    more. The descriptors get the model frames, in arm lengths, not the metres their docstrings name: rho is
    rank-based, but pooled over recordings of performers of different sizes the unit matters, and arm
    lengths are what the model sees.

    Returns `{"n_segments", "n_unrated", "n_undescribed", "pooled": {check: {"rho", "p", "n"}},
    "per_recording": {name: {"n", "rho": {check: rho}}}}`; segments the model cannot rate (`SpanError`) or
    whose descriptor window (the segment and 15 frames either side) is occluded are counted and skipped.
    """
    rows: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    n_unrated = n_undescribed = 0
    for arm in arms:
        pieces = movement_pieces(arm.points[:, 0], min_frames=min_len + 1, max_frames=max_len + 1,
                                 min_path=min_path, fps=float(model.rate_hz))
        if not pieces:
            continue
        cands = CandidateRatings.of(arm.points, model, min_len=min_len, max_len=max_len)
        for s, e in pieces:
            try:
                effort = cands.span(s, e).effort
            except SpanError:
                n_unrated += 1
                continue
            try:
                desc = descriptors(arm.points, s, e, fps=float(model.rate_hz))
            except LivelabanError:
                n_undescribed += 1
                continue
            x = np.array([effort[f] for f, _, _ in CHECKS.values()])
            y = np.array([sign * desc[d] for _, d, sign in CHECKS.values()])
            rows.setdefault(arm.name, []).append((x, y))
    every = [r for recording in rows.values() for r in recording]
    per_recording = {}
    for name, recording in rows.items():
        if len(recording) >= min_segments:
            per_recording[name] = {"n": len(recording),
                                   "rho": {k: v["rho"] for k, v in rho_per_check(recording).items()}}
    return {"n_segments": len(every), "n_unrated": n_unrated, "n_undescribed": n_undescribed,
            "pooled": rho_per_check(every), "per_recording": per_recording}


def rho_per_check(rows: list[tuple[np.ndarray, np.ndarray]]) -> dict[str, dict[str, float]]:
    """Per check of `CHECKS`, the Spearman rho (and its p) of the model's value against the signed descriptor,
    over rows of (model values, signed descriptors), each in the order of `CHECKS`; NaN under 3 rows."""
    out = {}
    for j, key in enumerate(CHECKS):
        x = np.array([r[0][j] for r in rows])
        y = np.array([r[1][j] for r in rows])
        if len(rows) < 3:
            rho, p = float("nan"), float("nan")
        else:
            res = spearmanr(x, y)
            rho, p = float(res.statistic), float(res.pvalue)
        out[key] = {"rho": rho, "p": p, "n": len(rows)}
    return out
