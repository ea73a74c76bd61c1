"""The seeded Effort training corpus for the leg: 10 primitive leg motions (steps forward, sideways and
backward, front and side kicks, a knee raise, a squat, jumps in place and forward, a weight shift), each
performed with one Effort factor at indulging, neutral and condensing, by many simulated performers.

The arm corpus's design (`livelaban.train.corpus`) carried over to the leg: the same labels, the same level
ranges, the same rest frames, the same `Take`. The leg's body, primitives and Effort mapping are
`livelaban.train.leg_stroke`; `docs/model.md` ("Legs") gives the mapping.

A take's `points` are `[n, 5, 3]` float32 world metres, Y-up, 30 Hz, in the arm's five slots: ANKLE, KNEE,
HIP (joint centre), PELVIS centre (the mean of both hip joints), CENTROID (the mean of rows 0..2). The right
leg is modelled; pelvis -> hip is the performer's right, so `livelaban.capture.normalize.normalize_offline(
points, up_axis="y")` gives the leg's frame: origin at the pelvis, heading from pelvis -> hip, unit = thigh +
shank. The floor is at y = 0.
"""

from __future__ import annotations

import numpy as np

from livelaban.capture.markers import LEG_POINTS  # the rows of a leg take, in MODEL_POINTS' slots
from livelaban.errors import LivelabanError
from livelaban.train.corpus import (
    BODY_TO_WORLD,
    REST_MAX,
    REST_MIN,
    Take,
    _yaw_matrix,
    effort_level,
    sample_efforts,
)
from livelaban.train.leg_stroke import (
    LEG_PRIMITIVES,
    LegPerformer,
    LegPlan,
    leg_pose,
    plan_leg,
    sample_leg_performer,
)


def _primitive_index(primitive) -> int:
    if isinstance(primitive, str):
        if primitive not in LEG_PRIMITIVES:
            raise LivelabanError(f"unknown leg primitive {primitive!r}; known: {LEG_PRIMITIVES}")
        return LEG_PRIMITIVES.index(primitive)
    if not 0 <= int(primitive) < len(LEG_PRIMITIVES):
        raise LivelabanError(f"leg primitive index must be in 0..{len(LEG_PRIMITIVES) - 1}, got {primitive!r}")
    return int(primitive)


def to_world(body: np.ndarray, performer: LegPerformer, yaw_deg: float, offset_jitter: np.ndarray,
             rng: np.random.Generator, *, noise_m: float | None = None) -> np.ndarray:
    """Body-frame ankle, knee, hip, pelvis `[n, 4, 3]` -> world `[n, 5, 3]` float32 with the centroid row:
    yawed, placed on the floor, with marker noise (the performer's, unless `noise_m`)."""
    offset = np.array([performer.position_m[0], performer.pelvis_height_m, performer.position_m[1]])
    world = (body * BODY_TO_WORLD) @ _yaw_matrix(yaw_deg).T + offset + offset_jitter
    sigma = performer.marker_noise_m if noise_m is None else noise_m
    if sigma > 0:
        world = world + rng.normal(0.0, sigma, world.shape)
    centroid = world[:, :3].mean(axis=1, keepdims=True)
    return np.concatenate([world, centroid], axis=1).astype(np.float32)


def perform_leg(
    primitive,
    efforts,
    performer: LegPerformer,
    rng: np.random.Generator,
    *,
    factor: int | None = None,
    level: int | None = None,
    noise_m: float | None = None,
) -> Take:
    """Perform one leg stroke of `primitive` (index or name) with four Effort values in [-1, 1].

    `factor` and `level` label the take; by default the factor with the largest |effort| and its level.
    `noise_m` replaces the performer's marker noise (0: none, for geometry checks).
    """
    k = _primitive_index(primitive)
    eff = np.asarray(efforts, dtype=float)
    if eff.shape != (4,) or not np.all(np.abs(eff) <= 1.0):
        raise LivelabanError(f"efforts must be 4 values in [-1, 1], got {efforts!r}")
    if factor is None:
        factor = int(np.argmax(np.abs(eff)))
    if level is None:
        level = int(effort_level(eff[factor]))
    plan: LegPlan = plan_leg(k, eff, performer, rng)
    n_pre, n_post = (int(x) for x in rng.integers(REST_MIN, REST_MAX + 1, size=2))
    n = n_pre + plan.n_frames + 1 + n_post
    frames = np.arange(n, dtype=float) + rng.uniform(0.0, 3000.0)  # a random phase of sway and tremor
    phases = rng.uniform(0.0, 2 * np.pi, (3, 3))
    body = leg_pose([plan], np.array([frames[0] + n_pre]), frames, performer, phases)
    yaw = float(np.clip(performer.yaw_deg + rng.uniform(-15.0, 15.0), -45.0, 45.0))
    jitter = rng.uniform(-0.1, 0.1, 3) * (1.0, 0.0, 1.0)
    points = to_world(body, performer, yaw, jitter, rng, noise_m=noise_m)
    return Take(
        points=points,
        factor=int(factor),
        level=int(level),
        efforts=eff.astype(np.float32),
        primitive=k,
        performer=performer.index,
        stroke_start=n_pre,
        stroke_end=n_pre + plan.n_frames,
    )


def generate_leg_corpus(*, seed: int, n_performers: int, repeats: int = 1) -> list[Take]:
    """Every performer x leg primitive x factor x level (x repeat): one take each, the arm corpus's design.

    Deterministic given the seed; each performer and take has its own seeded stream (other tags than the arm
    corpus's), so a corpus with more performers begins with the same takes.
    """
    if n_performers < 1 or repeats < 1:
        raise LivelabanError(f"need n_performers >= 1 and repeats >= 1, got {n_performers!r}, {repeats!r}")
    takes = []
    for i in range(n_performers):
        performer = sample_leg_performer(np.random.default_rng([seed, i, 7]), index=i)
        for k in range(len(LEG_PRIMITIVES)):
            for f in range(4):
                for lv in range(3):
                    for r in range(repeats):
                        rng = np.random.default_rng([seed, i, k, f, lv, r, 7])
                        eff = sample_efforts(f, lv, rng)
                        takes.append(perform_leg(k, eff, performer, rng, factor=f, level=lv))
    return takes


__all__ = [
    "LEG_POINTS",
    "LEG_PRIMITIVES",
    "LegPerformer",
    "generate_leg_corpus",
    "perform_leg",
    "sample_leg_performer",
    "to_world",
]
