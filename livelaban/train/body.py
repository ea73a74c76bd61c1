"""The simulated performer's body: size, proportions and habits (`Performer`), and its right arm's geometry.

The two-link arm is solved analytically (`solve_elbow`, effort-notes 1.3.7) for a wrist target and an elbow
swivel; the wrist is kept off the shoulder (`_keep_off`) and the sternum sways slowly (`_sway`). Body frame:
the sternum at rest is the origin, x right, y up, z forward. `livelaban.train.stroke` plans the strokes this
body performs; `livelaban.train.corpus` turns them into takes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

KEEP_OFF = 0.30  # the wrist stays this many arm lengths from the shoulder (smoothly)


# Reference for the elbow swivel: outward, down and back from the shoulder (never along a primitive's reach).
_SWIVEL_REF = np.array([0.5, -1.0, -0.4]) / np.linalg.norm([0.5, -1.0, -0.4])


# The field whose roll the transport undoes: singular only where the wrist points straight inward.
_ALT_REF = np.array([-1.0, 0.0, 0.0])


@dataclass(frozen=True)
class Performer:
    """A simulated performer: body, habits and capture conditions.

    `handedness` says which arm gestures. Takes are always given in the model's right-arm frame (a left arm
    is mirrored onto the right-arm model by the marker mapping), so in the corpus a left-handed performer
    differs only through the other fields; the demo session gestures with the left arm for "left".
    """

    index: int
    scale: float  # body size relative to the reference adult
    upper_arm_m: float  # shoulder-elbow, l1
    forearm_m: float  # elbow-wrist, l2
    shoulder_m: tuple[float, float, float]  # right shoulder from the sternum, body frame
    sternum_height_m: float
    handedness: str  # "right" or "left"
    tempo: float  # stroke duration multiplier
    motion_noise: float  # execution variability: keypoint jitter 3 cm x this, swivel 10 deg x this
    marker_noise_m: float  # per-frame marker jitter, standard deviation per coordinate
    swivel_rad: float  # habitual elbow swivel from the reference plane
    yaw_deg: float  # facing direction in the room
    position_m: tuple[float, float]  # floor position (x, z) in the room

    @property
    def arm_m(self) -> float:
        return self.upper_arm_m + self.forearm_m


def sample_performer(rng: np.random.Generator, *, index: int = 0) -> Performer:
    """Draw a performer: size +-15 %, arm proportions +-7 %, 15 % left-handed, tempo 0.8-1.25, noise."""
    scale = rng.uniform(0.85, 1.15)
    sh = np.array([0.18, 0.12, 0.0]) * scale + rng.normal(0.0, 0.01, 3)
    return Performer(
        index=int(index),
        scale=float(scale),
        upper_arm_m=float(0.30 * scale * rng.uniform(0.93, 1.07)),
        forearm_m=float(0.27 * scale * rng.uniform(0.93, 1.07)),
        shoulder_m=(float(sh[0]), float(sh[1]), float(sh[2])),
        sternum_height_m=float(1.35 * scale * rng.uniform(0.97, 1.03)),
        handedness="left" if rng.random() < 0.15 else "right",
        tempo=float(np.exp(rng.uniform(np.log(0.8), np.log(1.25)))),
        motion_noise=float(rng.uniform(0.5, 1.5)),
        marker_noise_m=float(rng.uniform(0.001, 0.002)),
        swivel_rad=float(np.radians(rng.uniform(-5.0, 20.0))),
        yaw_deg=float(rng.uniform(-30.0, 30.0)),
        position_m=(float(rng.uniform(-1.0, 1.0)), float(rng.uniform(-1.0, 1.0))),
    )


def _cross(a, b):
    """Cross product over the last axis of [..., 3] arrays (np.cross is slow for small arrays)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    a1, a2, a3 = a[..., 0], a[..., 1], a[..., 2]
    b1, b2, b3 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a2 * b3 - a3 * b2, a3 * b1 - a1 * b3, a1 * b2 - a2 * b1], axis=-1)


def _rotate(u: np.ndarray, n: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotate [m, 3] vectors u (perpendicular to unit n) about n by angle [m]."""
    return u * np.cos(angle)[:, None] + _cross(n, u) * np.sin(angle)[:, None]


def solve_elbow(shoulder, wrist, swivel, l1: float, l2: float, ref=None):
    """Analytic two-link IK (effort-notes 1.3.7): the elbow for a wrist target and a swivel angle.

    Returns (elbow, wrist): the wrist is moved onto the reachable shell when the target is out of reach, so
    |shoulder - elbow| = l1 and |elbow - wrist| = l2 exactly. Arrays are [n, 3]; swivel is [n] radians.
    """
    dvec = wrist - shoulder
    d_raw = np.linalg.norm(dvec, axis=1)
    # beyond 90 % of the reach the distance saturates smoothly (tanh, slope 1 at the knee) at 98 %,
    # so a target out of reach gives a straight arm without a kink in the path
    knee, top = 0.90 * (l1 + l2), 0.98 * (l1 + l2)
    d = np.where(d_raw > knee, knee + (top - knee) * np.tanh((d_raw - knee) / (top - knee)), d_raw)
    d = np.maximum(d, abs(l1 - l2) + 0.02)
    n = dvec / np.maximum(d_raw, 1e-9)[:, None]
    a = (l1 * l1 - l2 * l2 + d * d) / (2 * d)
    r = np.sqrt(np.maximum(l1 * l1 - a * a, 0.0))
    ref = _SWIVEL_REF[None] if ref is None else np.asarray(ref)
    u = ref - (n * ref).sum(axis=1)[:, None] * n
    u /= np.linalg.norm(u, axis=1)[:, None]
    v = _cross(n, u)
    around = np.cos(swivel)[:, None] * u + np.sin(swivel)[:, None] * v
    elbow = shoulder + a[:, None] * n + r[:, None] * around
    return elbow, shoulder + d[:, None] * n


def _keep_off(vec: np.ndarray, r0: float, w: float = 0.03) -> np.ndarray:
    """Scale [n, 3] vectors to a smooth max of their length and r0 (softplus of width w metres).

    Keeps the wrist out of the shoulder's way, where the elbow of the IK would swing wildly; it matters when
    a session stroke starts where the previous one ended, and hardly ever in the corpus.
    """
    r = np.linalg.norm(vec, axis=1)
    return vec * ((r0 + w * np.logaddexp(0.0, (r - r0) / w)) / np.maximum(r, 1e-9))[:, None]


def _sway(t_s: np.ndarray, phases: np.ndarray) -> np.ndarray:
    """Slow postural sway of the sternum, about 3 mm: three sinusoids per axis at 0.13-0.47 Hz."""
    f = np.array([0.13, 0.29, 0.47])
    return 0.0015 * np.sin(2 * np.pi * f[None, None, :] * t_s[:, None, None] + phases[None]).sum(axis=2)
