"""The seeded Effort training corpus: the paper's 12 primitive arm motions (Table 2), each performed with one
Effort factor at indulging, neutral and condensing, by many simulated performers.

The Effort-to-kinematics mapping follows EMOTE (Chi, Costa, Zhao, Badler 2000) as written down in
`../shared/reference/effort-notes.md` sections 1.2-1.3; `docs/model.md` ("Corpus") gives the full mapping and
says where we depart from it. In short, per stroke:

- Space: Kochanek-Bartels tension T through the wrist keypoints (a perpendicular via point on spokes),
  an indirect out-of-plane meander and an elbow-swivel flourish.
- Time: the inflection time ti (time of peak speed), the time exponent texp and the duration.
- Weight: ti, anticipation v0 (a back-swing), the bell power kappa, a torso lean and shoulder drop or lift.
- Flow: stop-and-go speed modulation, smaller amplitude and higher tension when bound; overshoot v1,
  lower texp and successive flow (the elbow leads the wrist) when free.

The performer's body is `livelaban.train.body`, the stroke's plan `livelaban.train.stroke`; this module
performs a plan into a labelled take and draws the corpus. Body frame: the sternum at rest is the origin,
x right, y up, z forward (the normaliser's output frame); the right arm is modelled. Takes are returned in right-handed world coordinates (Y-up, metres, 30 Hz) after a
random yaw and floor translation, with marker noise, so that the paper's normalisation has work to do.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from livelaban.errors import LivelabanError
from livelaban.train.body import Performer, sample_performer, solve_elbow
from livelaban.train.stroke import (
    FPS,
    MAX_STROKE,
    MIN_STROKE,
    PRIMITIVES,
    _plan,
    _pose,
    emote_parameters,
    poles,
)

FACTOR_NAMES = ("space", "time", "weight", "flow")  # = livelaban.output.events.FACTORS

# Still frames before and after each stroke: a boundary moved by up to +-10 frames (a +-5 boundary error, then
# the +-5 variant offsets) stays inside the frames whose kinematics are complete (7 .. n - 7), unclipped.
REST_MIN, REST_MAX = 17, 27


@dataclass
class Take:
    """One performed stroke with rest frames around it.

    `points` is `[n, 5, 3]` float32 world positions in metres at 30 Hz, Y-up, in `MODEL_POINTS` order, not
    normalised. Frames `stroke_start..stroke_end` (inclusive) are the stroke; the arm is still before and
    after, with 17-27 rest frames on each side (so a boundary moved by up to +-10 frames stays inside the frames
    whose kinematics are complete).
    """

    points: np.ndarray
    factor: int
    level: int
    efforts: np.ndarray
    primitive: int
    performer: int
    stroke_start: int
    stroke_end: int
    method: str = "emote"  # the stylisation method (`livelaban.train.stylise.METHODS`)
    base: str = ""  # the base motion a method other than EMOTE stylised (a primitive's or a recording's piece)


# The body frame (x right, y up, z forward) is left-handed; a real person in a right-handed Y-up room with
# the right side at +x faces -z (forward = up x right). Flipping z makes the performer a person, not a mirror
# image, so that `livelaban.capture.normalize` recovers the body frame from the data as it does for real captures.
BODY_TO_WORLD = np.array([1.0, 1.0, -1.0])


def _yaw_matrix(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _primitive_index(primitive) -> int:
    if isinstance(primitive, str):
        if primitive not in PRIMITIVES:
            raise LivelabanError(f"unknown primitive {primitive!r}; known: {PRIMITIVES}")
        return PRIMITIVES.index(primitive)
    if not 0 <= int(primitive) < len(PRIMITIVES):
        raise LivelabanError(f"primitive index must be in 0..{len(PRIMITIVES) - 1}, got {primitive!r}")
    return int(primitive)


def place_in_room(body: np.ndarray, performer: Performer, rng: np.random.Generator) -> np.ndarray:
    """Body-frame (wrist, elbow, shoulder, sternum) `[n, 4, 3]` metres → the take's `points` `[n, 5, 3]` float32:
    the performer's facing ±15° per take (clipped to ±45°), floor position ±0.1 m, marker noise, centroid."""
    rot = _yaw_matrix(np.clip(performer.yaw_deg + rng.uniform(-15.0, 15.0), -45.0, 45.0))
    offset = np.array([performer.position_m[0], performer.sternum_height_m, performer.position_m[1]])
    world = (body * BODY_TO_WORLD) @ rot.T + offset + rng.uniform(-0.1, 0.1, 3) * (1.0, 0.1, 1.0)
    world += rng.normal(0.0, performer.marker_noise_m, world.shape)
    centroid = world[:, :3].mean(axis=1, keepdims=True)
    return np.concatenate([world, centroid], axis=1).astype(np.float32)


def perform(
    primitive,
    efforts,
    performer: Performer,
    rng: np.random.Generator,
    *,
    factor: int | None = None,
    level: int | None = None,
) -> Take:
    """Perform one stroke of `primitive` (index or name) with four Effort values in [-1, 1].

    `factor` and `level` label the take; by default the factor with the largest |effort| and its level
    (|value| < 0.3 neutral, else by sign).
    """
    k = _primitive_index(primitive)
    eff = np.asarray(efforts, dtype=float)
    if eff.shape != (4,) or not np.all(np.abs(eff) <= 1.0):
        raise LivelabanError(f"efforts must be 4 values in [-1, 1], got {efforts!r}")
    if factor is None:
        factor = int(np.argmax(np.abs(eff)))
    if level is None:
        level = int(effort_level(eff[factor]))
    plan = _plan(k, eff, performer, rng)
    n_pre, n_post = (int(x) for x in rng.integers(REST_MIN, REST_MAX + 1, size=2))
    n = n_pre + plan.n_frames + 1 + n_post
    frames = np.arange(n)
    tau = (frames - n_pre) / plan.n_frames
    phases = rng.uniform(0.0, 2 * np.pi, (3, 3))
    t_s = frames / FPS + rng.uniform(0.0, 100.0)
    wrist, elbow, shoulder, sternum = _pose(plan, performer, tau, t_s, phases)
    points = place_in_room(np.stack([wrist, elbow, shoulder, sternum], axis=1), performer, rng)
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


LEVEL_RANGES = ((-1.0, -0.6), (-0.15, 0.15), (0.6, 1.0))  # indulging, neutral, condensing


def effort_level(effort):
    """The level (0 indulging, 1 neutral, 2 condensing) an Effort value in [-1, 1] labels: |value| < 0.3 is
    neutral, else by its sign. Works elementwise on arrays."""
    eff = np.asarray(effort, dtype=float)
    return np.where(np.abs(eff) < 0.3, 1, np.where(eff < 0, 0, 2))


def sample_efforts(factor: int, level: int, rng: np.random.Generator) -> np.ndarray:
    """One labelled factor at its level's range (notes 1.3.1), the other three near neutral."""
    eff = rng.uniform(-0.15, 0.15, 4)
    eff[factor] = rng.uniform(*LEVEL_RANGES[level])
    return eff


def generate_corpus(*, seed: int, n_performers: int, repeats: int = 1) -> list[Take]:
    """Every performer x primitive x factor x level (x repeat): one take each, the paper's 12 x 4 x 3 design.

    Deterministic given the seed; each performer and each take has its own seeded stream, so a corpus with
    more performers begins with the same takes.
    """
    if n_performers < 1 or repeats < 1:
        raise LivelabanError(f"need n_performers >= 1 and repeats >= 1, got {n_performers!r}, {repeats!r}")
    takes = []
    for i in range(n_performers):
        performer = sample_performer(np.random.default_rng([seed, i]), index=i)
        for k in range(len(PRIMITIVES)):
            for f in range(4):
                for lv in range(3):
                    for r in range(repeats):
                        rng = np.random.default_rng([seed, i, k, f, lv, r, 1])
                        eff = sample_efforts(f, lv, rng)
                        takes.append(perform(k, eff, performer, rng, factor=f, level=lv))
    return takes


__all__ = [
    "FPS",
    "LEVEL_RANGES",
    "MAX_STROKE",
    "MIN_STROKE",
    "PRIMITIVES",
    "Performer",
    "Take",
    "emote_parameters",
    "generate_corpus",
    "perform",
    "poles",
    "sample_efforts",
    "sample_performer",
    "solve_elbow",
]
