"""One leg stroke planned from its Effort (EMOTE, Chi, Costa, Zhao, Badler 2000, carried over to the leg), and
the right leg's pose of any number of overlapping strokes.

A leg primitive is two keypoint paths sharing one progress s: the right ankle's and the pelvis centre's, both
relative to the start, in units of the leg length L = thigh + shank. Every primitive starts and ends standing
with the ankle at its home under the hip (a step moves the pelvis with the foot: the weight is transferred).
`emote_parameters` (the arm's, `livelaban.train.stroke`) gives the low-level parameters; the leg reads them as
(`docs/model.md`, "Legs"):

- Space: Kochanek-Bartels tension through the keypoints, a horizontal via offset of the inner keypoints, a
  horizontal meander of the airborne foot and of the pelvis, and a knee-swivel flourish.
- Time: the duration, the time of peak speed ti and the time exponent texp.
- Weight: the bell power kappa, the anticipation v0 as a preparatory dip of the pelvis, the pelvis sinking
  (strong) or rising (light) while the stroke lasts.
- Flow: stop-and-go and a smaller, tenser figure with a 6-9 Hz tremor of the airborne foot when bound;
  overshoot of the apex keypoint, a lower texp and the knee leading the ankle when free.

Strokes superpose: the pose is the rest pose plus the sum of every stroke's displacement, so a stroke that starts
before the previous one has ended blends into it (co-articulation as overlapping sub-movements). A foot on the
floor stays there: the ankle's height is kept at the floor, it does not slide, and a leg that would be
over-stretched lowers the pelvis instead of lifting the foot. Body frame: the pelvis centre at rest is the
origin, x right, y up, z forward.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from livelaban.train.body import _cross
from livelaban.train.stroke import (
    _R_GRID,
    FPS,
    MAX_STROKE,
    MIN_STROKE,
    _kb_spline,
    _main_profile,
    _quintic,
    _warp,
    emote_parameters,
)

# name: (ankle keypoints, pelvis keypoints, apex keypoint, base duration s); keypoints in leg lengths L.
_Z3 = [(0.0, 0.0, 0.0)] * 3
_Z5 = [(0.0, 0.0, 0.0)] * 5
_PRIMITIVES: dict[str, tuple[list, list, int, float]] = {
    "step_forward": ([(0, 0, 0), (0, 0.10, 0.17), (0, 0, 0.36)], [(0, 0, 0), (0, -0.01, 0.12), (0, 0, 0.36)], 1, 1.1),
    "step_sideways": ([(0, 0, 0), (0.12, 0.08, 0), (0.28, 0, 0)], [(0, 0, 0), (0.07, -0.01, 0), (0.28, 0, 0)], 1, 1.1),
    "step_backward": ([(0, 0, 0), (0, 0.09, -0.14), (0, 0, -0.30)], [(0, 0, 0), (0, -0.01, -0.08), (0, 0, -0.30)], 1,
                      1.1),
    "kick_front": ([(0, 0, 0), (0, 0.12, -0.08), (0, 0.40, 0.50), (0, 0.10, 0.10), (0, 0, 0)],
                   [(0, 0, 0), (0, 0, 0.0), (0, -0.01, -0.05), (0, 0, -0.01), (0, 0, 0)], 2, 1.2),
    "kick_side": ([(0, 0, 0), (-0.03, 0.10, 0.02), (0.42, 0.30, 0.05), (0.08, 0.08, 0.02), (0, 0, 0)],
                  [(0, 0, 0), (0, 0, 0), (-0.06, -0.01, 0), (-0.01, 0, 0), (0, 0, 0)], 2, 1.2),
    "knee_raise": ([(0, 0, 0), (0, 0.20, 0.05), (0, 0.34, 0.16), (0, 0.15, 0.06), (0, 0, 0)],
                   [(0, 0, 0), (-0.01, 0, 0), (-0.02, 0, -0.01), (-0.01, 0, 0), (0, 0, 0)], 2, 1.3),
    "squat": (_Z5, [(0, 0, 0), (0, -0.12, -0.04), (0, -0.24, -0.08), (0, -0.12, -0.04), (0, 0, 0)], 2, 1.6),
    "jump_in_place": ([(0, 0, 0), (0, 0, 0), (0, 0.10, 0), (0, 0, 0), (0, 0, 0)],
                      [(0, 0, 0), (0, -0.12, -0.02), (0, 0.10, 0), (0, -0.08, -0.02), (0, 0, 0)], 2, 1.2),
    "jump_forward": ([(0, 0, 0), (0, 0, 0), (0, 0.10, 0.18), (0, 0, 0.36), (0, 0, 0.36)],
                     [(0, 0, 0), (0, -0.12, 0), (0, 0.08, 0.18), (0, -0.08, 0.34), (0, 0, 0.36)], 2, 1.2),
    "weight_shift": (_Z3, [(0, 0, 0), (0.10, -0.03, 0.0), (0, 0, 0)], 1, 1.5),
}
LEG_PRIMITIVES: tuple[str, ...] = tuple(_PRIMITIVES)

GROUND_BAND = 0.02  # metres: an ankle this far above the floor counts as airborne (it may slide, tremble, lead)
REACH = 0.98  # the hip-ankle distance stays below this many leg lengths (smoothly)


@dataclass(frozen=True)
class LegPerformer:
    """A simulated performer's right leg, habits and capture conditions (the leg's `body.Performer`)."""

    index: int
    scale: float
    thigh_m: float  # hip-knee
    shank_m: float  # knee-ankle
    hip_half_width_m: float  # pelvis centre to the hip joint centre, along x
    ankle_height_m: float  # the ankle joint above the floor
    tempo: float
    motion_noise: float
    marker_noise_m: float
    toe_out_rad: float  # habitual outward rotation of the knee
    yaw_deg: float
    position_m: tuple[float, float]

    @property
    def leg_m(self) -> float:
        return self.thigh_m + self.shank_m

    @property
    def home(self) -> np.ndarray:
        """The ankle's standing place relative to the pelvis centre at rest (body frame)."""
        return np.array([self.hip_half_width_m + 0.01 * self.leg_m, -0.955 * self.leg_m, 0.03 * self.leg_m])

    @property
    def pelvis_height_m(self) -> float:
        return self.ankle_height_m + 0.955 * self.leg_m


def sample_leg_performer(rng: np.random.Generator, *, index: int = 0) -> LegPerformer:
    """Draw a performer: size +-15 %, thigh and shank +-7 % each, tempo 0.8-1.25, noise, facing +-30 deg."""
    scale = rng.uniform(0.85, 1.15)
    return LegPerformer(
        index=int(index),
        scale=float(scale),
        thigh_m=float(0.45 * scale * rng.uniform(0.93, 1.07)),
        shank_m=float(0.43 * scale * rng.uniform(0.93, 1.07)),
        hip_half_width_m=float(0.09 * scale * rng.uniform(0.9, 1.1)),
        ankle_height_m=float(0.08 * scale),
        tempo=float(np.exp(rng.uniform(np.log(0.8), np.log(1.25)))),
        motion_noise=float(rng.uniform(0.5, 1.5)),
        marker_noise_m=float(rng.uniform(0.001, 0.002)),
        toe_out_rad=float(np.radians(rng.uniform(0.0, 15.0))),
        yaw_deg=float(rng.uniform(-30.0, 30.0)),
        position_m=(float(rng.uniform(-1.0, 1.0)), float(rng.uniform(-1.0, 1.0))),
    )


def _span(keys: np.ndarray) -> float:
    return float(np.max(np.linalg.norm(keys - keys[0], axis=1)))


def _horizontal_perp(keys: np.ndarray) -> np.ndarray:
    """A horizontal unit vector across the path's main horizontal direction (x when it has none)."""
    h = (keys - keys[0])[:, [0, 2]]
    main = h[np.argmax(np.linalg.norm(h, axis=1))]
    if np.linalg.norm(main) < 1e-6:
        return np.array([1.0, 0.0, 0.0])
    return np.array([-main[1], 0.0, main[0]]) / np.linalg.norm(main)


def _shape(keys: np.ndarray, apex: int, p: dict, sign: float) -> np.ndarray:
    """Effort on the keypoints: bound shrinks, free overshoots the apex, tension rounds or flattens the figure."""
    keys = keys * (1.0 - p["shrink"])
    keys[apex] = keys[apex] * (1.0 + p["v1"])
    inner = np.sin(np.pi * np.arange(len(keys)) / (len(keys) - 1))[:, None]
    return keys + sign * 0.15 * (1.0 - p["tension"]) * _span(keys) * inner * _horizontal_perp(keys)


@dataclass
class LegPlan:
    """A planned leg stroke, evaluable at any normalised time tau in [0, 1] (clipped outside)."""

    ankle: np.ndarray  # [m, 3] ankle displacement on a uniform progress grid, metres
    pelvis: np.ndarray  # [m, 3] pelvis displacement on the same grid
    texp: float
    profile: np.ndarray  # progress on _R_GRID
    t0: float
    dip_m: float  # anticipation: the pelvis dips this far over [0, t0] and comes back
    sink_m: float  # the pelvis sinks (< 0 rises) by this times sin(pi s)
    meander: tuple[np.ndarray, np.ndarray, float]  # ankle and pelvis meander vectors (metres), cycles
    tremor: tuple[float, float, np.ndarray]  # amplitude m, Hz, [3] direction
    flourish_rad: float
    lead: float  # the knee's lead in tau units
    n_frames: int

    def progress(self, tau: np.ndarray) -> np.ndarray:
        u = _warp(np.clip(tau, 0.0, 1.0), self.texp)
        r = np.clip((u - self.t0) / (1.0 - self.t0), 0.0, 1.0)
        return np.interp(r, _R_GRID, self.profile)

    def displacement(self, tau: np.ndarray, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(ankle path [n, 3], ankle airborne extras [n, 3], pelvis [n, 3], knee swivel [n]) displacements."""
        tau = np.clip(tau, 0.0, 1.0)
        s = self.progress(tau)
        grid = np.linspace(0.0, 1.0, len(self.ankle))
        ankle = np.stack([np.interp(s, grid, self.ankle[:, k]) for k in range(3)], axis=1)
        pelvis = np.stack([np.interp(s, grid, self.pelvis[:, k]) for k in range(3)], axis=1)
        bump = np.sin(np.pi * s)
        wave = (bump * np.sin(2.0 * np.pi * self.meander[2] * s))[:, None]
        u = _warp(tau, self.texp)
        dip = np.where(u < self.t0, _quintic(u / max(self.t0, 1e-9)), 1.0 - _quintic((u - self.t0) / 0.3))
        pelvis = pelvis + wave * self.meander[1]
        pelvis[:, 1] -= self.sink_m * bump + (self.dip_m * dip if self.t0 > 0 else 0.0)
        amp, hz, direction = self.tremor
        extra = wave * self.meander[0] + (amp * bump * np.sin(2 * np.pi * hz * t_s))[:, None] * direction
        return ankle, extra, pelvis, self.flourish_rad * np.sin(2 * np.pi * tau)


def plan_leg(primitive: int, efforts: np.ndarray, performer: LegPerformer, rng: np.random.Generator, *,
             tempo: float = 1.0) -> LegPlan:
    """Plan one leg stroke of `LEG_PRIMITIVES[primitive]` with four Effort values in [-1, 1]."""
    p = emote_parameters(efforts)
    ankle_keys, pelvis_keys, apex, base_s = _PRIMITIVES[LEG_PRIMITIVES[primitive]]
    L = performer.leg_m
    sign = float(rng.choice([-1.0, 1.0]))
    noise = rng.normal(0.0, 0.01, (2, len(ankle_keys), 3)) * performer.motion_noise
    noise[:, 0] = 0.0
    a = _shape(np.asarray(ankle_keys, float) * L, apex, p, sign)
    a[1:-1] += noise[0, 1:-1] * (np.abs(a[1:-1]).sum(axis=1) > 0)[:, None]  # a still foot stays still
    # Space bends the pelvis's path only where the foot stays put (a squat, a shift): when the foot travels, its
    # path bends relative to the pelvis, which is what the normalised frame shows
    foot_moves = min(1.0, _span(a) / (0.2 * L))
    pk = _shape(np.asarray(pelvis_keys, float) * L, apex, p, sign * (1.0 - foot_moves)) + noise[1] * 0.5
    pk[-1] = a[-1]  # every stroke ends with the foot home under the hip: the weight is transferred
    both = np.concatenate([_kb_spline(a, p["tension"], p["continuity"]),
                           _kb_spline(pk, p["tension"], p["continuity"])], axis=1)  # [m, 6]
    # resample by the combined arc length of foot and pelvis; a real leg rounds the spline's corners
    path, length = _arc_resample6(both, 160)
    pad = np.pad(path, ((12, 12), (0, 0)), mode="reflect", reflect_type="odd")
    path, length = _arc_resample6(gaussian_filter1d(pad, 3.0, axis=0)[12:-12], 128)

    dur = base_s * p["duration_s"] / 1.5 * performer.tempo * tempo * rng.uniform(0.9, 1.1)
    n_frames = int(np.clip(round(dur * FPS), MIN_STROKE, MAX_STROKE))
    dur = n_frames / FPS
    t0 = 0.15 * min(1.0, p["v0"] / 0.02)
    tau_peak = float(np.clip(p["ti"] + rng.normal(0.0, 0.03 * performer.motion_noise), 0.2, 0.8))
    ri = float(np.clip((_warp(tau_peak, p["texp"]) - t0) / (1.0 - t0), 0.15, 0.85))
    cycles = rng.uniform(3.0, 5.0) * dur * (1.0 - t0)
    perp_a, perp_p = _horizontal_perp(a), _horizontal_perp(pk)
    pol = emote_pole_extras(efforts)
    direction = rng.normal(size=3)
    return LegPlan(
        ankle=path[:, :3], pelvis=path[:, 3:], texp=p["texp"],
        profile=_main_profile(ri, p["kappa"], p["stop_go"], cycles), t0=t0,
        dip_m=0.5 * p["v0"] * L,  # v0 <= 0.1: a dip of up to 5 % of the leg
        sink_m=pol["sink_m"] * performer.scale,
        meander=(perp_a * p["meander_m"] * performer.scale * foot_moves,
                 perp_p * 0.5 * p["meander_m"] * performer.scale * (1.0 - foot_moves), max(2.0, round(length / 0.1) / 2)),
        tremor=(pol["tremor_m"], float(rng.uniform(6.0, 9.0)), direction / np.linalg.norm(direction)),
        flourish_rad=p["swivel_flourish_rad"], lead=p["lead_s"] / dur, n_frames=n_frames,
    )  # fmt: skip


def emote_pole_extras(efforts) -> dict[str, float]:
    """The leg's own parameters beside EMOTE's: pelvis sinking (strong) or rising (light), bound's tremor."""
    we, fl = float(np.clip(efforts[2], -1, 1)), float(np.clip(efforts[3], -1, 1))
    return {"sink_m": 0.03 * max(0.0, we) - 0.02 * max(0.0, -we), "tremor_m": 0.0025 * max(0.0, fl)}


def _arc_resample6(pts: np.ndarray, n: int) -> tuple[np.ndarray, float]:
    """Resample [m, 6] (ankle, pelvis) by the arc length of the 6-vector; the length in metres."""
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    if seg.sum() < 1e-9:
        return np.repeat(pts[:1], n, axis=0), 0.0
    cum = np.concatenate(([0.0], np.cumsum(seg)))
    grid = np.linspace(0.0, cum[-1], n)
    return np.stack([np.interp(grid, cum, pts[:, k]) for k in range(6)], axis=1), float(cum[-1])


def _softmin(x: np.ndarray, cap: float, w: float) -> np.ndarray:
    return cap - w * np.logaddexp(0.0, (cap - x) / w)


def solve_knee(hip: np.ndarray, ankle: np.ndarray, swivel: np.ndarray, l1: float, l2: float) -> np.ndarray:
    """Analytic two-link IK of the leg: the knee for the hip, the ankle and a swivel about the hip-ankle axis.

    The knee bends forward: its zero-swivel direction is the hip-ankle direction n crossed with the body's x
    axis, forward for a hanging leg and up for a leg kicked forward. Needs |ankle - hip| < l1 + l2.
    """
    dvec = ankle - hip
    d = np.linalg.norm(dvec, axis=1)
    n = dvec / d[:, None]
    a = (l1 * l1 - l2 * l2 + d * d) / (2 * d)
    r = np.sqrt(np.maximum(l1 * l1 - a * a, 0.0))
    u = np.stack([np.zeros_like(d), n[:, 2], -n[:, 1]], axis=1)
    u /= np.linalg.norm(u, axis=1)[:, None]
    v = _cross(n, u)
    return hip + a[:, None] * n + r[:, None] * (np.cos(swivel)[:, None] * u + np.sin(swivel)[:, None] * v)


def leg_pose(plans: list[LegPlan], starts: np.ndarray, frames: np.ndarray, performer: LegPerformer,
             phases: np.ndarray) -> np.ndarray:
    """Body-frame ankle, knee, hip and pelvis `[n, 4, 3]` at model-frame times `frames` of strokes starting at
    `starts` (they may overlap: the displacements add)."""
    n = len(frames)
    t_s = frames / FPS
    ankle, extra, pelvis, lead_ankle = (np.zeros((n, 3)) for _ in range(4))
    swivel = np.full(n, -performer.toe_out_rad)
    for plan, s0 in zip(plans, starts):
        tau = (frames - s0) / plan.n_frames
        da, de, dp, sw = plan.displacement(tau, t_s)
        ankle += da
        extra += de
        pelvis += dp
        swivel += sw
        if plan.lead > 0:
            lead_ankle += plan.displacement(tau + plan.lead * np.sin(np.pi * np.clip(tau, 0, 1)), t_s)[0] - da
    f = np.array([0.13, 0.29, 0.47])  # postural sway, about 3 mm, as the arm's sternum
    pelvis += 0.0015 * np.sin(2 * np.pi * f[None, None, :] * t_s[:, None, None] + phases[None]).sum(axis=2)
    home = performer.home
    ankle = home + ankle
    ankle[:, 1] = np.maximum(ankle[:, 1], home[1])  # the floor
    air = _quintic((ankle[:, 1] - home[1]) / GROUND_BAND)  # 0 on the floor, 1 once clear of it
    ankle += air[:, None] * extra
    l1, l2 = performer.thigh_m, performer.shank_m
    hip = pelvis + np.array([performer.hip_half_width_m, 0.0, 0.0])
    # an over-stretched leg: a foot on the floor lowers the pelvis, an airborne one is pulled in
    dvec = ankle - hip
    h = np.linalg.norm(dvec[:, [0, 2]], axis=1)
    d = np.linalg.norm(dvec, axis=1)
    cap = _softmin(d, REACH * (l1 + l2), 0.005 * (l1 + l2))
    drop = -dvec[:, 1] - np.sqrt(np.maximum(cap * cap - h * h, 0.0))
    pelvis[:, 1] -= (1.0 - air) * np.maximum(drop, 0.0)
    hip = pelvis + np.array([performer.hip_half_width_m, 0.0, 0.0])
    dvec = ankle - hip
    d = np.linalg.norm(dvec, axis=1)
    pull = np.minimum(_softmin(d, REACH * (l1 + l2), 0.005 * (l1 + l2)), d) / d
    ankle = hip + dvec * (1.0 + air * (pull - 1.0))[:, None]
    # successive flow: the knee follows the ankle's path ahead, where both the ankle and that path are airborne
    ahead = ankle + lead_ankle
    lead_air = air * _quintic((ahead[:, 1] - home[1]) / GROUND_BAND)
    target = ankle + lead_air[:, None] * lead_ankle
    dt = target - hip
    dn = np.linalg.norm(dt, axis=1)
    target = hip + dt * (np.minimum(dn, 0.995 * (l1 + l2)) / dn)[:, None]
    knee = solve_knee(hip, target, swivel, l1, l2)
    toward = ankle - knee  # exact leg lengths; the same ankle unless the knee leads
    ankle = knee + l2 * toward / np.linalg.norm(toward, axis=1)[:, None]
    return np.stack([ankle, knee, hip, pelvis], axis=1)
