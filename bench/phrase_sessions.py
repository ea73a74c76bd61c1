"""Spliced whole-body sessions for the phrase level: pieces of different real recordings, blended at the joins.

The joins are the truth (a change of performer, marker set and activity at every one), never CMU 86_01
(that take stays a check). Each recording of `../shared/data` that holds a body (bvh, c3d; CMU 86 is left
out) gives pieces; a piece is brought to one form so that nothing but the movement gives a join away:
- `N_MARKERS` markers, chosen name-free: the markers valid in at least 90 % of the recording, sorted by
  their mean height, taken evenly from the top to the bottom (so marker i of one piece and of the next sit
  at about the same height, and the blend between them is a plausible movement);
- Z up, metres, its mean RMS radius about the centroid scaled to `BODY_RADIUS_M`, its lowest marker's
  median height on the floor, its start placed where the previous piece's centroid ended;
- resampled to `RATE_HZ` by linear interpolation.
At a join the previous piece's last frame fades into the new piece over `BLEND_S` (a linear cross-fade of
the marker positions); the true boundary is the middle of the fade.

    python bench/phrase_sessions.py   # prints what a seed's sessions hold
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
SHARED = ROOT.parent / "shared" / "data"
RATE_HZ = 60.0
N_MARKERS = 12
BODY_RADIUS_M = 0.45
BLEND_S = 0.4
PIECE_S = (3.0, 8.0)
SOURCES = (
    "bvh/pymo_AV_8Walk_Meredith_HVHA_Rep1.bvh",
    "bvh/bvhpython_test_mocapbank.bvh",
    "c3d/ktk_kinematics_tennis_serve.c3d",
    "c3d/pyomeca_markers_analogs.c3d",
    "c3d/ktk_c3d_sample_BTS.c3d",
    "c3d/ktk_kinematics_racing_full.c3d",
    "c3d/c3dorg_Sample01_Eb015pr.c3d",
)


@dataclass
class Session:
    name: str
    positions: np.ndarray  # [n, N_MARKERS, 3] metres, Z up, at RATE_HZ
    truth_s: list[float]  # join middles, seconds from the first frame
    pieces: list[str]

    @property
    def duration_s(self) -> float:
        return len(self.positions) / RATE_HZ


def _to_z_up(p: np.ndarray, up: str) -> np.ndarray:
    if up == "z":
        return p
    if up == "y":  # (x, y, z) Y-up → (x, -z, y): right-handed, Z up
        return np.stack([p[..., 0], -p[..., 2], p[..., 1]], axis=-1)
    return np.stack([p[..., 1], p[..., 2], p[..., 0]], axis=-1)


def load_source(rel: str) -> np.ndarray | None:
    """A recording as `[n, N_MARKERS, 3]` at RATE_HZ (module docstring), or None if absent or too small."""
    from livelaban.drivers.formats import read_recording

    path = SHARED / rel
    if not path.exists():
        return None
    rec = read_recording(path)
    p = _to_z_up(rec.positions.astype(np.float64), rec.up_axis)
    valid = (~np.isnan(p).any(axis=2)).mean(axis=0) >= 0.9
    if valid.sum() < N_MARKERS:
        return None
    idx = np.flatnonzero(valid)
    idx = idx[np.argsort(-np.nanmean(p[:, idx, 2], axis=0), kind="stable")]
    idx = idx[np.round(np.linspace(0, len(idx) - 1, N_MARKERS)).astype(int)]
    p = p[:, idx]
    t = np.array([rec.time_of(k) for k in range(rec.n_frames)])
    t -= t[0]
    taus = np.arange(int(t[-1] * RATE_HZ) + 1) / RATE_HZ
    out = np.empty((len(taus), N_MARKERS, 3))
    for j in range(N_MARKERS):
        for a in range(3):
            ok = ~np.isnan(p[:, j, a])
            out[:, j, a] = np.interp(taus, t[ok], p[ok, j, a])
    c = out.mean(axis=1, keepdims=True)
    radius = np.sqrt(((out - c) ** 2).sum(axis=2).mean(axis=1)).mean()
    out *= BODY_RADIUS_M / radius
    out[..., 2] -= np.median(out[..., 2].min(axis=1))
    return out


def make_sessions(seed: int, n_sessions: int = 6, n_pieces: int = 6) -> list[Session]:
    """`n_sessions` sessions of `n_pieces` pieces each, consecutive pieces from different recordings."""
    rng = np.random.default_rng(seed)
    sources = {rel: p for rel in SOURCES if (p := load_source(rel)) is not None}
    names = sorted(sources)
    if len(names) < 2:
        return []
    blend = int(round(BLEND_S * RATE_HZ))
    sessions = []
    for s in range(n_sessions):
        parts: list[np.ndarray] = []
        truth, used = [], []
        prev = None
        for _ in range(n_pieces):
            rel = rng.choice([n for n in names if n != prev])
            prev = rel
            src = sources[rel]
            want = int(rng.uniform(*PIECE_S) * RATE_HZ)
            n = min(want, len(src))
            start = int(rng.integers(0, len(src) - n + 1))
            piece = src[start:start + n].copy()
            if parts:
                last = parts[-1][-1]
                piece[..., :2] += last.mean(axis=0)[:2] - piece[0].mean(axis=0)[:2]
                alpha = (np.arange(1, blend + 1) / (blend + 1))[:, None, None]
                piece[:blend] = (1 - alpha) * last[None] + alpha * piece[:blend]
                truth.append((sum(len(q) for q in parts) + blend / 2) / RATE_HZ)
            parts.append(piece)
            used.append(f"{Path(rel).stem}[{start / RATE_HZ:.1f}+{n / RATE_HZ:.1f} s]")
        sessions.append(Session(f"seed {seed} session {s}", np.concatenate(parts).astype(np.float32), truth,
                                used))
    return sessions


def main() -> int:
    for sess in make_sessions(0):
        print(f"{sess.name}: {sess.duration_s:.1f} s, joins at "
              f"{', '.join(f'{t:.1f}' for t in sess.truth_s)} s; {' | '.join(sess.pieces)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
