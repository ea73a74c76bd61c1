"""One stroke of the corpus planned from its Effort (EMOTE, Chi, Costa, Zhao, Badler 2000): the paper's 12
primitive wrist paths (Table 2), EMOTE's low-level parameters, the path, its timing and the arm's pose.

`emote_parameters` maps four Effort values to EMOTE's parameters (`../shared/reference/effort-notes.md`
sections 1.2-1.3; `docs/model.md`, "Corpus", says where we depart from it); `_plan` turns a primitive, the
parameters and a `Performer` into a `_Plan` evaluable at any normalised time; `_pose` gives the body-frame
wrist, elbow, shoulder and sternum of a plan at those times.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from livelaban.train.body import (
    _ALT_REF,
    _SWIVEL_REF,
    KEEP_OFF,
    Performer,
    _cross,
    _keep_off,
    _rotate,
    _sway,
    solve_elbow,
)

FPS = 30.0


# Paper Table 2 (direction, reach, form), in its order.
PRIMITIVES: tuple[str, ...] = (
    "forward_mid_spoke",
    "downward_mid_spoke",
    "upward_mid_spoke",
    "downward_near_spoke",
    "horizontal_left_arc",
    "horizontal_right_circular",
    "diagonal_left_arc",
    "diagonal_right_arc",
    "sagittal_arc",
    "sagittal_spoke",
    "backward_far_circular",
    "glide_far_transverse",
)


# Stroke lengths e - s in model frames: inside the scorer's 20..100 with room for the +-5 variant shifts.
MIN_STROKE = 24


MAX_STROKE = 96


# Laban reach space as a fraction of the arm length l1 + l2 (shoulder to wrist).
NEAR, MID, FAR = 0.45, 0.70, 0.90


def _arc(centre, radius, plane, start_deg, end_deg, n):
    """n points on a circular arc; plane = (a, b) unit axes, angle 0 along a."""
    a, b = (np.asarray(v, float) for v in plane)
    ang = np.radians(np.linspace(start_deg, end_deg, n))
    return np.asarray(centre, float) + radius * (np.cos(ang)[:, None] * a + np.sin(ang)[:, None] * b)


def _backward_circle() -> np.ndarray:
    pts = _arc((0, 0, 0), FAR, ((0, 0, 1), (0, 1, 0)), -45, 210, 6)
    pts[:, 0] = -0.05 + 0.2 * (1 - np.cos(np.radians(np.linspace(-45, 210, 6)))) / 2  # drifts outward behind
    return pts


# Wrist keypoints relative to the right shoulder, in units of the arm length (body frame).
_KEYPOINTS: tuple[np.ndarray, ...] = tuple(
    np.asarray(k, float)
    for k in (
        [(0.05, -0.55, 0.30), (0.0, -0.10, 0.69)],  # forward, mid-reach, spoke
        [(0.0, 0.05, 0.55), (0.05, -0.66, 0.22)],  # downward, mid-reach, spoke
        [(0.05, -0.45, 0.50), (0.05, 0.60, 0.38)],  # upward, mid-reach, spoke
        [(-0.05, -0.05, 0.42), (0.02, -0.42, 0.16)],  # downward, near-reach, spoke
        _arc((0, -0.12, 0), MID, ((0, 0, 1), (1, 0, 0)), 45, -50, 3),  # horizontal arc, R to L across
        _arc((0.30, -0.20, 0.45), 0.2, ((0, 0, -1), (1, 0, 0)), 0, 270, 5),  # horizontal circle, right
        [(0.35, 0.30, 0.45), (0.0, -0.05, 0.68), (-0.35, -0.40, 0.45)],  # diagonal arc, high-R to low-L
        [(-0.25, -0.50, 0.40), (0.25, -0.05, 0.64), (0.50, 0.35, 0.30)],  # diagonal arc, low-L to high-R
        _arc((0.03, 0, 0), MID, ((0, 0, 1), (0, 1, 0)), -65, 55, 3),  # sagittal arc, forward-up
        [(0.02, -0.05, 0.70), (0.05, -0.45, 0.22)],  # sagittal spoke (retreat, pull in)
        _backward_circle(),  # backward, far-reach, circular (arm circle)
        [(0.50, -0.35, 0.55), (-0.30, -0.42, 0.70)],  # "glide": far-reach, transverse, flat
    )
)


def poles(efforts) -> dict[str, float]:
    """Split four Effort values in [-1, 1] into EMOTE's eight pole magnitudes in [0, 1].

    Negative is the indulging pole (indirect, sustained, light, free), positive the condensing pole.
    """
    sp, ti, we, fl = (float(np.clip(v, -1.0, 1.0)) for v in efforts)
    return {
        "ind": max(0.0, -sp), "dir": max(0.0, sp),
        "sus": max(0.0, -ti), "sud": max(0.0, ti),
        "lgt": max(0.0, -we), "str": max(0.0, we),
        "fre": max(0.0, -fl), "bnd": max(0.0, fl),
    }  # fmt: skip


def emote_parameters(efforts) -> dict[str, float]:
    """EMOTE's low-level parameters from the Effort values (effort-notes 1.2, 1.3 steps 4-5)."""
    p = poles(efforts)
    ind, drc, sus, sud = p["ind"], p["dir"], p["sus"], p["sud"]
    lgt, st, fre, bnd = p["lgt"], p["str"], p["fre"], p["bnd"]
    tension = -ind + min(ind, fre) + drc + 0.3 * bnd  # + bound: "higher tension" (notes 1.3.5)
    return {
        "tension": float(np.clip(tension, -1.0, 1.0)),
        "continuity": -0.5 * bnd,  # bound: less continuous tangents at via points
        "ti": 0.5 + 0.4 * max(st, sud) - 0.4 * max(lgt, sus) + 0.8 * min(bnd, lgt),
        "v0": max(0.0, 0.1 * st - max(0.06 * min(sus, st), 0.1 * min(fre, st))),
        "v1": max(0.03 * max(lgt, sus), 0.2 * fre - 0.1 * min(ind, fre)),
        "texp": float(np.clip(
            1 + 2 * sud + (0.2 * min(st, sud) - min(fre, sud))
            - 0.2 * max(st, min(drc, sus)) - 0.4 * fre - 0.5 * min(ind, fre), 0.5, 3.0)),
        "kappa": 1.0 + 1.5 * st - 0.6 * lgt,
        "duration_s": 1.5 * (1.0 - 0.5 * sud + 1.0 * sus),
        "stop_go": 0.85 * bnd,  # depth of the speed dips of bound stop-and-go
        "shrink": 0.15 * bnd,  # bound: smaller amplitude
        "lead_s": 0.1 * fre,  # free: successive flow, the elbow leads the wrist by up to 3 frames
        "meander_m": 0.04 * ind,
        "swivel_flourish_rad": 0.4 * ind * 0.6,  # EMOTE 0.4*ind of a typical 35 deg swivel
        "lean_m": 0.03 * st,  # strong: the sternum leans up to 3 cm along the push
        "girdle_m": -0.01 * st + 0.015 * lgt,  # strong: shoulder drops; light: shoulder rises
        "swivel_lift_rad": np.radians(15.0) * lgt,  # light: elbow raised
    }  # fmt: skip


def _warp(tau, texp):
    """EMOTE's time exponent as a smooth monotone warp of [0, 1]: >1 accelerates, <1 decelerates."""
    if texp >= 1.0:
        return tau**texp
    return 1.0 - (1.0 - tau) ** (1.0 / texp)


def _quintic(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (10.0 + x * (-15.0 + 6.0 * x))


_R_GRID = np.linspace(0.0, 1.0, 257)


def _main_profile(ri: float, kappa: float, stop_go: float, cycles: float) -> np.ndarray:
    """Normalised progress over the main phase on `_R_GRID`: the integral of EMOTE's asymmetric speed bell.

    The bell is sin^2(pi r / 2 ri) up to the peak at ri and cos^2(pi (r - ri) / 2 (1 - ri)) after it (both are
    1 with zero slope at ri, so speed and acceleration are continuous), shaped by kappa: bell^kappa for
    kappa >= 1 (a sharper peak), 1 - (1 - bell)^(1/kappa) below 1 (a broader one, still smooth at the ends).
    Bound flow multiplies the speed by 1 - stop_go sin^2(pi cycles r): stop-and-go.
    """
    r = _R_GRID
    bell = np.where(
        r < ri, np.sin(np.pi * r / (2 * ri)) ** 2, np.cos(np.pi * (r - ri) / (2 * (1 - ri))) ** 2
    )
    speed = bell**kappa if kappa >= 1.0 else 1.0 - (1.0 - bell) ** (1.0 / kappa)
    if stop_go > 0:
        speed = speed * (1.0 - stop_go * np.sin(np.pi * cycles * r) ** 2)
    cum = np.concatenate(([0.0], np.cumsum((speed[1:] + speed[:-1]) * 0.5)))
    return cum / cum[-1]


@dataclass
class _Plan:
    """A planned stroke that can be evaluated at any normalised time tau in [0, 1] (clipped outside)."""

    path: np.ndarray  # [m, 3] wrist path relative to the shoulder at rest, uniform in arc length
    length_m: float
    meander: np.ndarray  # [3] out-of-plane unit vector x amplitude in metres
    meander_cycles: float
    t0: float
    v0: float
    v1: float
    texp: float
    profile: np.ndarray  # main-phase progress on _R_GRID
    lead: float  # elbow lead in tau units
    swivel: tuple[float, float, float, float]  # start, end, flourish, lift (radians)
    lean: np.ndarray  # [3] sternum lean vector in metres
    girdle_m: float
    duration_s: float
    n_frames: int  # e - s in model frames
    frame: np.ndarray  # [len(_FRAME_GRID), 3] the elbow's zero-swivel direction (parallel transported)

    def progress(self, tau: np.ndarray) -> np.ndarray:
        """Path progress s(tau): anticipation 0 -> -v0 over [0, t0], then the stroke -v0 -> 1 + v1.

        The stroke ends past the goal by v1 (follow-through) and stays there: EMOTE's overshoot returns to
        the keypoint, but that return is a second sub-movement (docs/model.md, "Corpus").
        """
        u = _warp(np.clip(tau, 0.0, 1.0), self.texp)
        s = np.empty_like(u)
        a = u < self.t0
        if self.t0 > 0:
            s[a] = -self.v0 * _quintic(u[a] / self.t0)
        r = (u[~a] - self.t0) / (1.0 - self.t0)
        s[~a] = -self.v0 + (1.0 + self.v0 + self.v1) * np.interp(r, _R_GRID, self.profile)
        return s

    def frame_at(self, tau: np.ndarray) -> np.ndarray:
        """[n, 3] the elbow's zero-swivel reference at normalised times tau (interpolated)."""
        t = np.clip(tau, 0.0, 1.0)
        return np.stack([np.interp(t, _FRAME_GRID, self.frame[:, k]) for k in range(3)], axis=1)

    def wrist_target(self, tau: np.ndarray) -> np.ndarray:
        """[n, 3] wrist target relative to the shoulder at rest (extrapolated along the ends beyond 0, 1)."""
        s = self.progress(tau)
        sc = np.clip(s, 0.0, 1.0)
        grid = np.linspace(0.0, 1.0, len(self.path))
        out = np.stack([np.interp(sc, grid, self.path[:, k]) for k in range(3)], axis=1)
        t_beg = self.path[1] - self.path[0]
        t_end = self.path[-1] - self.path[-2]
        # anticipation and follow-through run along the end tangents, scaled by the path up to 0.5 m
        reach = min(self.length_m, 0.5)
        t_beg *= reach / np.linalg.norm(t_beg)
        t_end *= reach / np.linalg.norm(t_end)
        out += np.minimum(s, 0.0)[:, None] * t_beg + np.maximum(s - 1.0, 0.0)[:, None] * t_end
        wave = np.sin(np.pi * sc) * np.sin(2.0 * np.pi * self.meander_cycles * sc)  # flat at both ends
        out += wave[:, None] * self.meander
        return out


def _kb_spline(keys: np.ndarray, tension: float, continuity: float, n_per: int = 24) -> np.ndarray:
    """Dense Kochanek-Bartels spline (bias 0) through the keypoints; ends use duplicated end points."""
    ext = np.vstack([keys[:1], keys, keys[-1:]])
    d_prev = ext[1:-1] - ext[:-2]  # P_i - P_{i-1}
    d_next = ext[2:] - ext[1:-1]  # P_{i+1} - P_i
    k1, k2 = (1 - tension) * (1 + continuity) / 2, (1 - tension) * (1 - continuity) / 2
    out_tan = k1 * d_prev + k2 * d_next  # leaving P_i
    in_tan = k2 * d_prev + k1 * d_next  # arriving at P_i
    h = np.linspace(0.0, 1.0, n_per, endpoint=False)[:, None]
    h00, h10 = 2 * h**3 - 3 * h**2 + 1, h**3 - 2 * h**2 + h
    h01, h11 = -2 * h**3 + 3 * h**2, h**3 - h**2
    segs = [
        h00 * keys[i] + h10 * out_tan[i] + h01 * keys[i + 1] + h11 * in_tan[i + 1]
        for i in range(len(keys) - 1)
    ]
    return np.vstack(segs + [keys[-1:]])


def _arc_resample(pts: np.ndarray, n: int) -> tuple[np.ndarray, float]:
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    cum = np.concatenate(([0.0], np.cumsum(seg)))
    grid = np.linspace(0.0, cum[-1], n)
    return np.stack([np.interp(grid, cum, pts[:, k]) for k in range(3)], axis=1), float(cum[-1])


def _unit_perp(v: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    r = rng.normal(size=3)
    r -= r.dot(v) / v.dot(v) * v
    return r / np.linalg.norm(r)


def _plan(
    primitive: int,
    efforts: np.ndarray,
    performer: Performer,
    rng: np.random.Generator,
    *,
    start: np.ndarray | None = None,
    start_swivel: float | None = None,
    start_frame: np.ndarray | None = None,
) -> _Plan:
    """Plan one stroke. `start` (wrist relative to the shoulder, metres) replaces the first keypoint."""
    p = emote_parameters(efforts)
    keys = _KEYPOINTS[primitive] * performer.arm_m
    # where the performer puts the figure (3 cm) and how exactly they trace it (1 cm per keypoint)
    jitter = rng.normal(0.0, 0.03, 3) + rng.normal(0.0, 0.01, keys.shape)
    keys = keys + jitter * performer.motion_noise
    if start is not None:
        keys[0] = start
    keys = keys[0] + (keys - keys[0]) * (1.0 - p["shrink"])
    chord = keys[-1] - keys[0]
    if len(keys) > 2:  # tension rounds (T < 0) or flattens (T > 0) the figure about its chord
        w = np.clip((keys - keys[0]) @ chord / chord.dot(chord), 0.0, 1.0)
        on_chord = keys[0] + w[:, None] * chord
        keys = on_chord + (keys - on_chord) * (1.0 - 0.25 * p["tension"])
    if len(keys) == 2:  # a spoke: one via point off the chord, 0.15 (1 - T) |chord| (notes 1.3.3)
        perp = _unit_perp(chord, rng)
        mid = keys.mean(axis=0) + 0.15 * (1 - p["tension"]) * np.linalg.norm(chord) * perp
        keys = np.vstack([keys[0], mid, keys[1]])
        normal = _cross(chord, perp)
    else:
        normal = _cross(keys[len(keys) // 2] - keys[0], chord)
        if np.linalg.norm(normal) < 1e-9:
            normal = _cross(chord, _unit_perp(chord, rng))
    normal /= np.linalg.norm(normal)
    dense = _kb_spline(keys, p["tension"], p["continuity"])
    path, length = _arc_resample(dense, 160)
    # A real arm rounds the spline's corners. Point-reflected ends keep the end points and end tangents.
    pad = np.pad(path, ((12, 12), (0, 0)), mode="reflect", reflect_type="odd")
    path = gaussian_filter1d(pad, 3.0, axis=0)[12:-12]
    path, length = _arc_resample(path, 128)
    # the indirect meander: half-integer cycles, about one per 20 cm of path (at least two per stroke)
    meander_cycles = max(2.0, round(length / 0.1) / 2)

    # longer figures take longer (gently: a 2 m arm circle about 1.5 times a 0.5 m reach)
    dur = p["duration_s"] * performer.tempo * rng.uniform(0.9, 1.1) * max(1.0, length / 0.6) ** 0.3
    n_frames = int(np.clip(round(dur * FPS), MIN_STROKE, MAX_STROKE))
    dur = n_frames / FPS
    v0, v1 = p["v0"], p["v1"]
    t0 = 0.15 * min(1.0, v0 / 0.02)
    # ti is the time of peak speed in real time; place the bell's peak so that the warp puts it there.
    tau_peak = float(np.clip(p["ti"] + rng.normal(0.0, 0.03 * performer.motion_noise), 0.2, 0.8))
    ri = float(np.clip((_warp(tau_peak, p["texp"]) - t0) / (1.0 - t0), 0.15, 0.85))
    cycles = rng.uniform(3.0, 5.0) * dur * (1.0 - t0)  # stop-and-go at 3-5 Hz
    profile = _main_profile(ri, p["kappa"], p["stop_go"], cycles)

    sw0 = performer.swivel_rad if start_swivel is None else start_swivel
    sw1 = performer.swivel_rad + rng.normal(0.0, np.radians(10.0) * performer.motion_noise)
    push = np.array([chord[0], 0.0, chord[2]])
    push = push / max(np.linalg.norm(push), 1e-9)
    plan = _Plan(
        path=path,
        length_m=length,
        meander=normal * p["meander_m"] * performer.scale,
        meander_cycles=meander_cycles,
        t0=t0, v0=v0, v1=v1, texp=p["texp"],
        profile=profile,
        lead=p["lead_s"] / dur,
        swivel=(sw0, sw1, p["swivel_flourish_rad"], p["swivel_lift_rad"]),
        lean=push * p["lean_m"] * performer.scale,
        girdle_m=p["girdle_m"] * performer.scale,
        duration_s=dur,
        n_frames=n_frames,
        frame=np.zeros((len(_FRAME_GRID), 3)),  # set below, once the plan can evaluate its targets
    )  # fmt: skip
    plan.frame = _transported_frame(plan, start_frame, performer)
    return plan


_FRAME_GRID = np.linspace(0.0, 1.0, 241)


def _transported_frame(plan: _Plan, start: np.ndarray | None, performer: Performer) -> np.ndarray:
    """The elbow's zero-swivel direction along the stroke, on `_FRAME_GRID`: parallel transport.

    A fixed reference projected perpendicular to the shoulder-wrist axis is singular where the axis meets it
    (no fixed field avoids that on the whole sphere), and session strokes go anywhere. So the reference
    (down, out and back) is used only at the start (or `start`, the previous stroke's last direction), then
    carried along with the least twist: the projected reference rotated back by its own accumulated roll.
    """
    target = _keep_off(plan.wrist_target(_FRAME_GRID), KEEP_OFF * performer.arm_m)
    n = target / np.linalg.norm(target, axis=1)[:, None]
    ref = _SWIVEL_REF if start is None else np.asarray(start, float)
    ref = ref - ref.dot(n[0]) * n[0]
    if np.linalg.norm(ref) < 1e-6:
        ref = _cross(n[0], (1.0, 0.0, 0.0))
    ref = ref / np.linalg.norm(ref)
    # projected fixed field g and its roll between grid steps; g is well-defined except at isolated points
    g = _cross(_cross(n, _ALT_REF[None]), n)
    g /= np.maximum(np.linalg.norm(g, axis=1), 1e-12)[:, None]
    prev = g[:-1] - (g[:-1] * n[1:]).sum(axis=1)[:, None] * n[1:]
    roll = np.arctan2((_cross(prev, g[1:]) * n[1:]).sum(axis=1), (prev * g[1:]).sum(axis=1))
    twist = np.concatenate(([0.0], np.cumsum(roll)))
    start_angle = np.arctan2(_cross(g[0], ref).dot(n[0]), g[0].dot(ref))
    return _rotate(g, n, start_angle - twist)


def _pose(plan: _Plan, performer: Performer, tau: np.ndarray, t_s: np.ndarray, phases: np.ndarray):
    """Body-frame (wrist, elbow, shoulder, sternum), each [n, 3], of a plan at normalised times tau."""
    tau = np.clip(tau, 0.0, 1.0)
    s = np.clip(plan.progress(tau), 0.0, 1.0)
    bump = np.sin(np.pi * s)  # lean and girdle come and go with the stroke
    sternum = _sway(t_s, phases) + bump[:, None] * plan.lean
    shoulder = sternum + np.asarray(performer.shoulder_m)
    shoulder[:, 1] += plan.girdle_m * bump
    rest_sh = np.asarray(performer.shoulder_m)
    target = rest_sh + plan.wrist_target(tau)
    sw0, sw1, flourish, lift = plan.swivel
    swivel = sw0 + (sw1 - sw0) * _quintic(s) + flourish * np.sin(2 * np.pi * tau) + lift * bump
    l1, l2 = performer.upper_arm_m, performer.forearm_m
    target = shoulder + _keep_off(target - shoulder, KEEP_OFF * (l1 + l2))
    if plan.lead > 0:  # successive flow: the elbow follows the target lead ahead; the wrist trails
        tau_e = tau + plan.lead * np.sin(np.pi * tau)
        lead = shoulder + _keep_off(rest_sh + plan.wrist_target(tau_e) - shoulder, KEEP_OFF * (l1 + l2))
        elbow, _ = solve_elbow(shoulder, lead, swivel, l1, l2, plan.frame_at(tau_e))
        _, reachable = solve_elbow(shoulder, target, swivel, l1, l2, plan.frame_at(tau))
        toward = reachable - elbow  # = l2 at tau 0 and 1, where the lead vanishes
        wrist = elbow + l2 * toward / np.linalg.norm(toward, axis=1)[:, None]
    else:
        elbow, wrist = solve_elbow(shoulder, target, swivel, l1, l2, plan.frame_at(tau))
    return wrist, elbow, shoulder, sternum
