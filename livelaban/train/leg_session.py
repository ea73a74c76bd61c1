"""Leg sessions: the leg primitives performed back to back, with true boundaries, for the mis-cut training and
its check (`livelaban.train.miscut`, docs/decisions.md items 14 and 32).

Each stroke is one of `LEG_PRIMITIVES` with its own Effort mix (`session._session_efforts`), planned by the same
code as the leg corpus (`livelaban.train.leg_stroke`). Two kinds of session:

- with holds (as the arm's `session.generate_session`): each stroke starts 6 to 15 frames after the previous
  one ended, the leg standing still in between;
- flowing: no hold; each stroke starts 2 to 8 frames before the previous one ends, and the two superpose, so
  the leg never comes to rest between gestures (co-articulation as overlapping sub-movements), with the tempo
  of each stroke varied by 0.75 to 1.3.

The true boundaries are the stroke starts and ends in 30 Hz model frames, in stroke order [start_1, end_1,
start_2, end_2, ...] (in a flowing session start_2 may come before end_1); `session.transitions` gives one
boundary per change of gesture, the middle of a hold or of an overlap.
"""

from __future__ import annotations

import numpy as np

from livelaban.capture.normalize import normalize_offline
from livelaban.errors import LivelabanError
from livelaban.train.leg_stroke import LEG_PRIMITIVES, LegPerformer, leg_pose, plan_leg, sample_leg_performer
from livelaban.train.legs import to_world
from livelaban.train.session import HOLD_FRAMES, OVERLAP_FRAMES, REST_S, _session_efforts
from livelaban.train.stroke import FPS

FLOWING_TEMPO = (0.75, 1.3)  # and each stroke's duration is multiplied by a factor drawn in this range


def generate_leg_session(
    *,
    seed: int = 0,
    duration_s: float = 75.0,
    flowing: bool = False,
    performer: LegPerformer | None = None,
    marker_noise_m: float = 0.0015,
) -> tuple[np.ndarray, list[int], list[dict]]:
    """World points `[n, 5, 3]` (ankle, knee, hip, pelvis, centroid; metres, Y-up, 30 Hz), the boundaries
    [start_1, end_1, ...] in stroke order, and the strokes (primitive, start, end, efforts, tempo)."""
    if not duration_s >= 10.0:
        raise LivelabanError(f"duration_s must be >= 10 s, got {duration_s!r}")
    rng = np.random.default_rng([seed, 5356, int(flowing)])
    if performer is None:
        performer = sample_leg_performer(rng)
    last_frame = int(np.floor(duration_s * FPS))
    cursor = int(REST_S * FPS)
    plans: list = []
    starts: list[int] = []
    strokes: list[dict] = []
    prev = -1
    while True:
        k = int(rng.choice([i for i in range(len(LEG_PRIMITIVES)) if i != prev]))
        eff = _session_efforts(rng)
        tempo = float(rng.uniform(*FLOWING_TEMPO)) if flowing else 1.0
        plan = plan_leg(k, eff, performer, rng, tempo=tempo)
        if cursor + plan.n_frames + REST_S * FPS > last_frame:
            break
        plans.append(plan)
        starts.append(cursor)
        strokes.append({"primitive": LEG_PRIMITIVES[k], "start": cursor, "end": cursor + plan.n_frames,
                        "efforts": [round(float(v), 4) for v in eff], "tempo": round(tempo, 4)})  # fmt: skip
        prev = k
        if flowing:
            cursor += plan.n_frames - int(rng.integers(OVERLAP_FRAMES[0], OVERLAP_FRAMES[1] + 1))
        else:
            cursor += plan.n_frames + int(rng.integers(HOLD_FRAMES[0], HOLD_FRAMES[1] + 1))
    if not plans:
        raise LivelabanError(f"duration_s={duration_s!r} leaves no room for a stroke")
    frames = np.arange(last_frame + 1, dtype=float)
    phases = rng.uniform(0.0, 2 * np.pi, (3, 3))
    body = leg_pose(plans, np.asarray(starts, float), frames, performer, phases)
    points = to_world(body, performer, performer.yaw_deg, np.zeros(3), rng, noise_m=marker_noise_m)
    boundaries = [int(b) for s in strokes for b in (s["start"], s["end"])]
    return points, boundaries, strokes


def leg_session_points(
    seed: int, *, duration_s: float = 75.0, flowing: bool = False, scale_frames: int = 30
) -> tuple[np.ndarray, list[int], list[dict]]:
    """A generated leg session as the model sees it: normalised model points `[n, 5, 3]` at 30 Hz (the
    offline normaliser, Y-up), its stroke boundaries [start_1, end_1, ...] and its strokes."""
    points, boundaries, strokes = generate_leg_session(seed=seed, duration_s=duration_s, flowing=flowing)
    normalised = normalize_offline(points.astype(np.float64), up_axis="y", scale_frames=scale_frames)
    return np.asarray(normalised), boundaries, strokes
