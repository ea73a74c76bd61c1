"""The inputs every peer gets, made with the project's own readers: 30 Hz whole-body joint positions (root-
relative, heading-normalised), the livelaban model points, and the CMU `4d/` joint angles; the true boundaries.

Whole-body joint positions, per recording (`joint_positions`):
1. `livelaban.drivers.formats.read_recording` (ASF/AMC by forward kinematics, C3D markers as they are);
2. `livelaban.capture.resample.resample_offline` to 30 Hz, the joints taken four at a time in rows 0..3 of its
   `[n, 5, 3]` input (row 4, the centroid it recomputes, is dropped): every joint is interpolated exactly as
   livelaban interpolates its model points, gaps bridged by the same rule;
3. the heading and scale of `livelaban.capture.normalize.normalize_offline` on livelaban's own five model points
   (`MarkerMap.from_names`, resampled the same way): sternum→shoulder direction averaged causally over the
   last 30 frames is +x, up is +y, the unit is the arm length. `normalize_offline` maps row 4 of its input
   linearly (``(p - sternum) @ M_k``) without using it for its estimates, so the basis `M_k` of every frame
   is read out by passing ``sternum + e_i`` in row 4, once per axis i;
4. root-relative: ``(joint - root) @ M_k``, the root being the joint named ``root`` (ASF/AMC) or ``Hips``
   (BVH), else livelaban's sternum point (marker sets of the upper body, as the demo session). The root's
   own all-zero row is left out of `flat`.

Model frame k is the instant k / 30 s after the recording's first frame, as in livelaban's pipeline.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from livelaban.drivers.formats import read_recording

from livelaban.capture.markers import MarkerMap
from livelaban.capture.normalize import normalize_offline
from livelaban.capture.resample import resample_offline

ROOT = Path(__file__).resolve().parents[2]
SHARED = ROOT.parent / "shared" / "data"
CMU = SHARED / "cmu86"
DEMO = ROOT / "replay" / "demo.c3d"
RATE = 30.0
ROOT_NAMES = ("root", "hips")


@dataclass(frozen=True)
class Take:
    """One recording at the model rate: joints `[m, J, 3]`, livelaban's model points `[m, 5, 3]`."""

    name: str
    joint_names: tuple[str, ...]
    joints: np.ndarray  # root-relative, heading-normalised, arm-length unit
    model_points: np.ndarray  # livelaban's normalised five points (sternum origin), as its chain makes them
    root: str
    up_axis: str

    @property
    def n_frames(self) -> int:
        return self.joints.shape[0]

    @property
    def flat(self) -> np.ndarray:
        """`[m, 3 (J - 1)]` float64: every joint but the root, x y z each."""
        keep = [j for j, n in enumerate(self.joint_names) if n != self.root]
        return self.joints[:, keep].reshape(self.n_frames, -1).astype(np.float64)


def _resample_joints(times: np.ndarray, pos: np.ndarray, source_rate_hz: float) -> np.ndarray:
    """`[n, J, 3]` → `[m, J, 3]` float32 through `resample_offline`, four joints per call."""
    n, n_j, _ = pos.shape
    parts = []
    for a in range(0, n_j, 4):
        block = np.zeros((n, 5, 3), dtype=np.float32)
        b = min(a + 4, n_j)
        block[:, : b - a] = pos[:, a:b]
        parts.append(resample_offline(times, block, rate_hz=RATE, source_rate_hz=source_rate_hz)[:, : b - a])
    return np.concatenate(parts, axis=1)


def _bases(model_pts: np.ndarray, up_axis: str) -> np.ndarray:
    """`[m, 3, 3]` float64: livelaban's per-frame basis M_k (``out = (p - sternum) @ M_k``), NaN where unknown."""
    m = np.empty((model_pts.shape[0], 3, 3))
    for i in range(3):
        probe = model_pts.astype(np.float64).copy()
        probe[:, 4] = probe[:, 3]
        probe[:, 4, i] += 1.0
        m[:, i] = normalize_offline(probe, up_axis=up_axis)[:, 4]
    return m


def joint_positions(path: str | Path, *, name: str | None = None) -> Take:
    """Read a recording and make its 30 Hz root-relative, heading-normalised joints (module docstring)."""
    rec = read_recording(path)
    times = np.array([rec.time_of(k) for k in range(rec.n_frames)])
    mm = MarkerMap.from_names(rec.marker_names)
    model = resample_offline(times, mm.apply_all(rec.positions), rate_hz=RATE, source_rate_hz=rec.rate_hz)
    model_norm = normalize_offline(model, up_axis=rec.up_axis)
    joints = _resample_joints(times, rec.positions, rec.rate_hz)
    lower = [n.lower() for n in rec.marker_names]
    root_name = next((rec.marker_names[lower.index(r)] for r in ROOT_NAMES if r in lower), "")
    origin = joints[:, rec.marker_names.index(root_name)] if root_name else model[:, 3]
    basis = _bases(model, rec.up_axis)
    rel = joints.astype(np.float64) - origin.astype(np.float64)[:, None]
    out = np.einsum("mjc,mcd->mjd", rel, basis).astype(np.float32)
    return Take(name or Path(path).stem, tuple(rec.marker_names), out, model_norm, root_name, rec.up_axis)


def joint_angles_4d(path: str | Path, *, source_rate_hz: float = 120.0) -> np.ndarray:
    """A CMU `.4d` file (lhumerus.rx rhumerus.rx lfemur.rx rfemur.rx, degrees) at the model rate: `[m, 4]`.

    Sampled at the model instants k / 30 s by linear interpolation, as `resample_offline` does; at 120 Hz
    every instant is a sample, so this is every fourth row.
    """
    a = np.loadtxt(path, dtype=np.float64, ndmin=2)
    if a.ndim != 2 or a.shape[1] != 4 or not np.isfinite(a).all():
        raise ValueError(f"{path}: expected 4 finite columns per row, got shape {a.shape}")
    t = np.arange(a.shape[0]) / source_rate_hz
    m = int(np.floor(t[-1] * RATE + 1e-9)) + 1
    taus = np.arange(m) / RATE
    return np.stack([np.interp(taus, t, a[:, c]) for c in range(4)], axis=1)


def time2state_truth(trial: str) -> list[int]:
    """Behaviour boundaries of a CMU 86 trial (Time2State) in model frames (AMC index i → round(i · 30 / 120))."""
    gt = json.loads((CMU / "gt_time2state_86.json").read_text())[trial]
    step = RATE / gt["fps"]
    return [int(round(b * step)) for b in gt["boundaries"]]


def bonn_boundaries(trial: str) -> list[float]:
    """Every start and end of the Bonn intervals of a trial in model frames, unmerged (1-based frame f → (f-1)/4)."""
    out: list[float] = []
    with (CMU / "gt_bonn_manual_86.csv").open() as fh:
        for row in csv.DictReader(fh):
            if row["trial"] == trial:
                out += [(int(row["start_frame1"]) - 1) * RATE / 120.0,
                        (int(row["end_frame1_inclusive"]) - 1) * RATE / 120.0]
    return out
