"""Two stylisation methods that are not EMOTE, applied to base motions: `warp` and `dynamics`.

The EMOTE corpus (`corpus.py`, `stroke.py`) reaches each Effort factor through EMOTE's parameters on the
paper's 12 primitive paths. A model trained on it alone learns that generator (issue #17). These two methods
reach the same factors by other means, and they start from a *base motion*, any recorded piece of arm
movement: a neutral EMOTE stroke (`synthetic_bases`) or a piece of a real recording in `../shared/data`
(`livelaban.train.realdata.real_bases`). A base is its configuration (wrist, elbow, shoulder, sternum) as a
function of the wrist's path progress q in [0, 1]; its own timing is discarded, and each method gives it a new
one, reshapes its path and moves the trunk. `docs/model.md` ("Other methods") gives the mapping and the
literature each follows (`../shared/reference/effort-notes.md`).

`warp` (kinematic profiles, after Larboulette & Gibet's descriptors and the velocity-profile literature):
- Time: the duration (sustained 2x, sudden 0.5x) and the velocity profile's peak and skew, with an
  anticipation before and an overshoot that returns after a sudden stroke.
- Weight: the speed peak moved late and sharpened (strong, an impact) or broadened to a plateau (light), the
  path scaled up or down (energy), the trunk sinking and leaning into the push or rising.
- Space: the wrist path pulled toward its chord (direct) or wound about it in a helix (indirect).
- Flow: bound as a train of 2-4 overlapping minimum-jerk submovements with physiological tremor (6-9 Hz) and
  the proximal joint held; free as one smoothed stroke with follow-through and the elbow leading.

`dynamics` (a second-order tracking system, as muscle-like control is modelled; notes 2 on Samadani et al.):
the progress q follows a command through x'' = w^2 (c - x) - 2 zeta w x' (+ a force noise), and the wrist's
deviation from its chord through a second damped system driven by a smooth random force.
- Time: the command's rise time and the natural frequency w (sudden: a near step and w high).
- Weight: the force limit (light: saturated, a low flat speed) or a push past the goal (strong); the trunk
  reacts to the arm's acceleration.
- Space: the deviation's stiffness (direct: stiff, the path straightened) against the random force
  (indirect: soft, it wanders).
- Flow: the damping ratio (free 0.5, under-damped: it swings past and settles; bound 1.8, over-damped, with
  a stick-slip dead zone and force noise).

Both give a `Take` like `corpus.perform`: rest frames before and after, random yaw and floor, marker noise.
Deterministic given the rng.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.ndimage import gaussian_filter1d

from livelaban.errors import LivelabanError
from livelaban.train.body import Performer, _sway, sample_performer, solve_elbow
from livelaban.train.corpus import REST_MAX, REST_MIN, Take, place_in_room, sample_efforts
from livelaban.train.stroke import FPS, MAX_STROKE, MIN_STROKE, PRIMITIVES, _plan, _pose, poles

METHODS = ("emote", "warp", "dynamics")
NEW_METHODS = METHODS[1:]
_GRID = 257  # samples of the base over q
MAX_NEUTRAL_RATIO = 1.5  # a base's wrist path is brought to at most this path / chord before it is stylised


def _arc(w: np.ndarray) -> np.ndarray:
    """Normalised cumulative arc length of a wrist path [m, 3], strictly increasing."""
    seg = np.linalg.norm(np.diff(w, axis=0), axis=1) + 1e-9
    cum = np.concatenate(([0.0], np.cumsum(seg)))
    return cum / cum[-1]


class _Path:
    """A base as a function of wrist progress q: configuration [4, 3] (wrist, elbow, shoulder, sternum) in
    arm lengths, extrapolated along the end tangents for q < 0 (anticipation) and q > 1 (overshoot)."""

    def __init__(self, points: np.ndarray, smooth: float = 0.0):
        p = np.asarray(points, dtype=np.float64)
        if p.ndim != 3 or p.shape[1:] != (4, 3) or p.shape[0] < 8 or not np.isfinite(p).all():
            raise LivelabanError(f"a base must be [m >= 8, 4, 3] finite (wrist, elbow, shoulder, sternum), got {p.shape}")
        q = _arc(p[:, 0])
        grid = np.linspace(0.0, 1.0, _GRID)
        self.cfg = np.stack([[np.interp(grid, q, p[:, j, k]) for k in range(3)] for j in range(4)]).transpose(2, 0, 1)
        _neutral_space(self.cfg)
        if smooth > 0:  # a smoothed path (free): point-reflected ends keep the end points and tangents
            pad = np.pad(self.cfg, ((24, 24), (0, 0), (0, 0)), mode="reflect", reflect_type="odd")
            self.cfg = gaussian_filter1d(pad, smooth, axis=0)[24:-24]
        self.l1 = float(np.median(np.linalg.norm(p[:, 2] - p[:, 1], axis=1)))
        self.l2 = float(np.median(np.linalg.norm(p[:, 1] - p[:, 0], axis=1)))
        self.length = float(np.linalg.norm(np.diff(p[:, 0], axis=0), axis=1).sum())
        d = 8
        self.t0 = (self.cfg[d] - self.cfg[0]) / (d / (_GRID - 1))
        self.t1 = (self.cfg[-1] - self.cfg[-1 - d]) / (d / (_GRID - 1))

    def at(self, q: np.ndarray) -> np.ndarray:
        """[n, 4, 3] configuration at progress q."""
        qc = np.clip(q, 0.0, 1.0)
        x = qc * (_GRID - 1)
        i = np.minimum(x.astype(int), _GRID - 2)
        f = (x - i)[:, None, None]
        out = self.cfg[i] * (1 - f) + self.cfg[i + 1] * f
        out += np.minimum(q, 0.0)[:, None, None] * self.t0 + np.maximum(q - 1.0, 0.0)[:, None, None] * self.t1
        return out


def _path_ratio(w: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(w, axis=0), axis=1).sum() / max(np.linalg.norm(w[-1] - w[0]), 1e-9))


def _neutral_space(cfg: np.ndarray, ratio: float = MAX_NEUTRAL_RATIO, min_chord: float = 0.25) -> None:
    """Bring a base's Space toward neutral in place: a wrist path wound more than `ratio` (path / chord) about a
    chord of at least `min_chord` arm lengths has its deviation from the chord scaled down until it is `ratio`;
    the elbow follows by half the change. A real piece is often more indirect than any neutral stroke, and
    labelling its neutral rendering "neutral" would teach Space nothing."""
    w = cfg[:, 0]
    chord = w[-1] - w[0]
    if np.linalg.norm(chord) < min_chord or _path_ratio(w) <= ratio:
        return
    on = w[0] + np.linspace(0.0, 1.0, len(w))[:, None] * chord
    lo, hi = 0.0, 1.0
    for _ in range(30):  # the ratio grows with the deviation's scale
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _path_ratio(on + mid * (w - on)) < ratio else (lo, mid)
    change = on + lo * (w - on) - w
    cfg[:, 0] += change
    cfg[:, 1] += 0.5 * change


def _minjerk(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x**3 * (10 - 15 * x + 6 * x * x)


def _bump(tau: np.ndarray, a: float, b: float) -> np.ndarray:
    """sin^2 bump over [a, b], 0 elsewhere (zero slope at both ends)."""
    r = np.clip((tau - a) / (b - a), 0.0, 1.0)
    return np.sin(np.pi * r) ** 2


def _integrate(v: np.ndarray) -> np.ndarray:
    cum = np.concatenate(([0.0], np.cumsum((v[1:] + v[:-1]) * 0.5)))
    return cum / cum[-1]


def _chord_frame(w0: np.ndarray, w1: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit chord direction and two unit normals (a random one when the path is closed)."""
    c = w1 - w0
    if np.linalg.norm(c) < 1e-3:
        c = rng.normal(size=3)
    c = c / np.linalg.norm(c)
    n1 = np.cross(c, (0.0, 1.0, 0.0))
    if np.linalg.norm(n1) < 1e-3:
        n1 = np.cross(c, (1.0, 0.0, 0.0))
    n1 /= np.linalg.norm(n1)
    return c, n1, np.cross(c, n1)


def _off_chord(path: _Path, q: np.ndarray, rng: np.random.Generator):
    """The wrist at progress q, the point of its chord at q, and the chord's frame (`_chord_frame`)."""
    w0, w1 = path.cfg[0, 0], path.cfg[-1, 0]
    frame = _chord_frame(w0, w1, rng)
    return path.at(q)[:, 0], w0 + np.clip(q, -0.2, 1.2)[:, None] * (w1 - w0), frame


def _frames(body: np.ndarray, tau: np.ndarray, n: int) -> np.ndarray:
    """The stroke [n + 1, 4, 3] at its n + 1 model frames, from `body` sampled at normalised times `tau`."""
    frames = np.linspace(0.0, 1.0, n + 1)
    return np.stack([[np.interp(frames, tau, body[:, j, k]) for k in range(3)] for j in range(4)]).transpose(2, 0, 1)


def _smooth_noise(n: int, rng: np.random.Generator, sigma: float) -> np.ndarray:
    """[n, 3] smooth random field, unit standard deviation, correlation length `sigma` samples."""
    x = gaussian_filter1d(rng.normal(size=(n + 6 * int(sigma) + 2, 3)), sigma, axis=0)[3 * int(sigma) + 1:][:n]
    return x / max(float(x.std()), 1e-9)


def _tremor(tau: np.ndarray, dur: float, rng: np.random.Generator) -> np.ndarray:
    """[n, 3] unit-amplitude physiological tremor at 6-9 Hz with a slowly varying envelope, zero at the ends."""
    t = tau * dur
    f = rng.uniform(6.0, 9.0)
    ph = rng.uniform(0, 2 * np.pi, 3)
    env = (0.6 + 0.4 * np.sin(2 * np.pi * rng.uniform(0.5, 1.5) * t + rng.uniform(0, 6.3))) * _bump(tau, 0.0, 1.0) ** 0.5
    return env[:, None] * np.sin(2 * np.pi * f * t[:, None] + ph[None])


def _assemble(path: _Path, qw: np.ndarray, qe: np.ndarray, wrist_dev: np.ndarray, amp: float, trunk: np.ndarray,
              performer: Performer) -> np.ndarray:
    """Body-frame [n, 4, 3] metres from progress (wrist qw, elbow qe), a wrist deviation, an amplitude about the
    start, and a trunk displacement carried by the whole upper body. The elbow is solved by two-link IK toward
    the base's elbow (lengths from the base, scaled to the performer)."""
    cw, ce = path.at(qw), path.at(qe)
    start = path.cfg[0]
    wrist = start[0] + amp * (cw[:, 0] - start[0]) + wrist_dev
    elbow_ref = start[1] + amp * (ce[:, 1] - start[1]) + 0.5 * wrist_dev
    shoulder, sternum = cw[:, 2], cw[:, 3]
    scale = performer.arm_m / max(path.l1 + path.l2, 1e-6)
    l1, l2 = path.l1 * scale, path.l2 * scale
    sh = shoulder * performer.arm_m + trunk
    ref = elbow_ref * performer.arm_m + trunk - sh
    elbow, wr = solve_elbow(sh, wrist * performer.arm_m + trunk, np.zeros(len(qw)), l1, l2, ref)
    st = sternum * performer.arm_m + trunk
    return np.stack([wr, elbow, sh, st], axis=1)


def _duration(path: _Path, performer: Performer, rng: np.random.Generator) -> float:
    length_m = path.length * performer.arm_m
    return (0.8 + 0.9 * math.sqrt(max(length_m, 0.05))) * performer.tempo * rng.uniform(0.9, 1.1)


def _trunk(tau: np.ndarray, chord: np.ndarray, p: dict, performer: Performer, profile: np.ndarray) -> np.ndarray:
    """Whole-body Weight: strong sinks (3 cm) and leans into the push (2 cm); light rises (2 cm)."""
    push = np.array([chord[0], 0.0, chord[2]])
    push = push / max(np.linalg.norm(push), 1e-9)
    lift = (0.02 * p["lgt"] - 0.03 * p["str"]) * performer.scale
    lean = 0.02 * p["str"] * performer.scale
    return profile[:, None] * (lift * np.array([0.0, 1.0, 0.0]) + lean * push)[None]


def _warp_take(path_pts: np.ndarray, efforts: np.ndarray, performer: Performer, rng: np.random.Generator):
    p = poles(efforts)
    path = _Path(path_pts, smooth=6.0 * p["fre"])
    dur = _duration(path, performer, rng) * (1.0 + 1.0 * p["sus"] - 0.5 * p["sud"])
    n = int(np.clip(round(dur * FPS), MIN_STROKE, MAX_STROKE))
    dur = n / FPS
    tau = np.linspace(0.0, 1.0, 1001)
    # velocity: a beta-like bell tau^a (1 - tau)^b, peak late for strong, early for sudden; a plateau mixed in
    # for sustained and light; bound: 2-4 overlapping minimum-jerk submovements
    a = 2.0 + 3.0 * p["str"] + rng.uniform(-0.2, 0.2)
    b = 2.0 + 4.0 * p["sud"] + rng.uniform(-0.2, 0.2)
    bell = tau**a * (1 - tau) ** b
    bell /= bell.max()
    plateau = np.where(tau < 0.25, _bump(tau, 0.0, 0.5), np.where(tau > 0.75, _bump(tau, 0.5, 1.0), 1.0))
    mix = min(1.0, 0.7 * p["sus"] + 0.6 * p["lgt"])
    speed = (1 - mix) * bell + mix * plateau
    q = _integrate(speed)
    n_sub = 1 + int(round(3.0 * p["bnd"] * rng.uniform(0.8, 1.0)))
    if n_sub > 1:  # corrective submovements: each a minimum-jerk piece, overlapping less the more bound
        edges = np.sort(rng.uniform(0.2, 0.8, n_sub - 1))
        gains = np.diff(np.concatenate(([0.0], edges, [1.0])))
        width = (1.0 / n_sub) * (1.6 - 0.5 * p["bnd"])
        centres = (np.arange(n_sub) + 0.5) / n_sub
        sub = np.sum([g * _minjerk((tau - c) / width + 0.5) for g, c in zip(gains, centres, strict=True)], axis=0)
        sub = (sub - sub[0]) / (sub[-1] - sub[0])
        q = (1 - p["bnd"]) * q + p["bnd"] * sub
    # Time: anticipation and an overshoot that returns; Flow free: follow-through that stays
    q = q - 0.05 * p["sud"] * _bump(tau, 0.0, 0.25) + 0.07 * p["sud"] * _bump(tau, 0.55, 1.0)
    q = q + 0.08 * p["fre"] * _minjerk((tau - 0.4) / 0.6)
    lead = 0.08 * p["fre"] - 0.05 * p["bnd"]  # free: the elbow leads; bound: the proximal joint held back
    qe = np.interp(np.clip(tau + lead * np.sin(np.pi * tau), 0, 1), tau, q)
    # Space: pull toward the chord (direct) or wind about it (indirect)
    w, on_chord, (c, n1, n2) = _off_chord(path, q, rng)
    dev = -0.8 * p["dir"] * (w - on_chord)
    turns = rng.uniform(1.0, 2.0)
    ph = rng.uniform(0, 2 * np.pi)
    arg = 2 * np.pi * turns * np.clip(q, 0, 1) + ph
    dev += (0.10 * p["ind"] * np.sin(np.pi * np.clip(q, 0, 1)))[:, None] * (
        np.cos(arg)[:, None] * n1 + np.sin(arg)[:, None] * n2)
    dev += 0.015 * p["bnd"] * _tremor(tau, dur, rng)
    amp = 1.0 + 0.25 * p["str"] - 0.2 * p["lgt"] - 0.1 * p["bnd"]
    trunk = _trunk(tau, c, p, performer, np.sin(np.pi * np.clip(q, 0, 1)))
    body = _assemble(path, q, qe, dev, amp, trunk, performer)
    return _frames(body, tau, n)


def _dynamics_take(path_pts: np.ndarray, efforts: np.ndarray, performer: Performer, rng: np.random.Generator):
    p = poles(efforts)
    path = _Path(path_pts)
    dur = _duration(path, performer, rng) * (1.0 + 0.9 * p["sus"] - 0.45 * p["sud"])
    dt = 1.0 / 300.0
    rise = dur * (0.45 + 0.4 * p["sus"] - 0.35 * p["sud"])  # the command ramps 0 -> goal over this time
    omega = 2 * np.pi * (1.6 + 1.8 * p["sud"] - 0.6 * p["sus"]) * rng.uniform(0.9, 1.1) / max(dur / 1.5, 0.5)
    zeta = 1.0 - 0.5 * p["fre"] + 0.8 * p["bnd"]
    goal = 1.0 + 0.12 * p["str"]  # strong pushes past the goal...
    f_max = np.inf if p["lgt"] < 0.05 else 4.0 / (rise * rise) / (0.25 + 0.75 * p["lgt"])  # light: limited force
    dead = 0.015 * p["bnd"]  # bound: stick-slip, the force must exceed a threshold
    noise = 0.15 * p["bnd"]
    steps = int(round((dur + 1.5) / dt))
    t = np.arange(steps) * dt
    cmd = goal * _minjerk(t / rise)
    push_back = p["str"] * 0.12 * _minjerk((t - rise) / (0.3 * dur))  # ...then settles back onto it
    cmd = cmd - push_back
    force_noise = _smooth_noise(steps, rng, 15.0)[:, 0] * noise * omega**2
    x = np.zeros(steps)
    v = 0.0
    xi = 0.0
    for k in range(1, steps):
        f = omega**2 * (cmd[k - 1] - xi) - 2 * zeta * omega * v + force_noise[k - 1]
        if dead > 0 and abs(f) < dead * omega**2 and abs(v) < 0.05:
            f, v = 0.0, 0.0
        f = max(-f_max, min(f_max, f))
        v += f * dt
        xi += v * dt
        x[k] = xi
    # the stroke ends when it has settled: within 0.5 % of the goal and slow, or at the longest stroke
    speed = np.abs(np.gradient(x, dt))
    settled = (np.abs(x - 1.0) < max(0.005, 1.5 * dead)) & (speed < 0.02 * speed.max())  # stuck short counts
    after = np.flatnonzero(settled & (t > rise))
    n = int(np.clip(round((t[after[0]] if len(after) else t[-1]) * FPS), MIN_STROKE, MAX_STROKE))
    tau = np.linspace(0.0, 1.0, n * 10 + 1)
    q = np.interp(tau * n / FPS, t, x)
    q = q + (1.0 - q[-1]) * _minjerk((tau - 0.7) / 0.3)  # land exactly on the goal
    # Space: the wrist's deviation from its chord is a damped system: stiff (direct) or driven (indirect)
    w, on_chord, (c, n1, n2) = _off_chord(path, q, rng)
    drive = _smooth_noise(len(tau), rng, 60.0)
    drive -= drive @ c[:, None] * c[None]  # perpendicular to the chord
    env = np.sin(np.pi * np.clip(q, 0, 1))[:, None]
    dev = -0.75 * p["dir"] * (w - on_chord) + 0.12 * p["ind"] * env * drive
    dev += 0.006 * p["bnd"] * _tremor(tau, n / FPS, rng)
    lead = 0.06 * p["fre"]
    qe = np.interp(np.clip(tau + lead * np.sin(np.pi * tau), 0, 1), tau, q)
    accel = np.gradient(np.gradient(q, tau), tau)
    react = -accel / max(float(np.abs(accel).max()), 1e-9)  # the trunk reacts against the arm's acceleration
    trunk = _trunk(tau, c, p, performer, np.sin(np.pi * np.clip(q, 0, 1)))
    trunk += (0.015 * p["str"] * performer.scale * react)[:, None] * np.array([c[0], 0.0, c[2]])[None]
    amp = 1.0 + 0.25 * p["str"] - 0.3 * p["lgt"] - 0.08 * p["bnd"]
    body = _assemble(path, q, qe, dev, amp, trunk, performer)
    return _frames(body, tau, n)


_STYLES = {"warp": _warp_take, "dynamics": _dynamics_take}


def styled_stroke(method: str, base: np.ndarray, efforts, performer: Performer, rng: np.random.Generator
                  ) -> np.ndarray:
    """The stroke alone of `stylise`: `base` performed with four Effort values by `method`, `[n + 1, 4, 3]`
    body-frame metres (wrist, elbow, shoulder, sternum) at 30 Hz, from rest to rest, no rest frames, not placed
    in the room (`livelaban.train.splice` joins such strokes into sessions)."""
    if method not in _STYLES:
        raise LivelabanError(f"unknown stylisation method {method!r}; known: {tuple(_STYLES)}")
    eff = np.asarray(efforts, dtype=float)
    if eff.shape != (4,) or not np.all(np.abs(eff) <= 1.0):
        raise LivelabanError(f"efforts must be 4 values in [-1, 1], got {efforts!r}")
    return _STYLES[method](base, eff, performer, rng)


def stylise(method: str, base: np.ndarray, efforts, performer: Performer, rng: np.random.Generator, *,
            factor: int, level: int, primitive: int = -1, base_name: str = "") -> Take:
    """Perform `base` ([m, 4, 3] wrist, elbow, shoulder, sternum; body frame, arm lengths) with four Effort values
    by `method` ("warp" or "dynamics"): a labelled `Take` with rest frames, placed in the room as
    `corpus.perform` places its takes."""
    eff = np.asarray(efforts, dtype=float)
    stroke = styled_stroke(method, base, eff, performer, rng)  # [n + 1, 4, 3]
    n_pre, n_post = (int(x) for x in rng.integers(REST_MIN, REST_MAX + 1, size=2))
    body = np.concatenate([np.repeat(stroke[:1], n_pre, axis=0), stroke, np.repeat(stroke[-1:], n_post, axis=0)])
    t_s = np.arange(len(body)) / FPS + rng.uniform(0.0, 100.0)
    body = body + _sway(t_s, rng.uniform(0.0, 2 * np.pi, (3, 3)))[:, None]  # the whole upper body sways
    points = place_in_room(body, performer, rng)
    return Take(points=points, factor=int(factor), level=int(level), efforts=eff.astype(np.float32),
                primitive=int(primitive), performer=performer.index, stroke_start=n_pre,
                stroke_end=n_pre + len(stroke) - 1, method=method, base=base_name)


def synthetic_base(primitive: int, performer: Performer, rng: np.random.Generator) -> np.ndarray:
    """A neutral EMOTE stroke of `primitive` by `performer` as a base: [m, 4, 3], body frame, arm lengths,
    sternum at the origin (as the normaliser gives real bases)."""
    plan = _plan(primitive, np.zeros(4), performer, rng)
    tau = np.linspace(0.0, 1.0, plan.n_frames + 1)
    wrist, elbow, shoulder, sternum = _pose(plan, performer, tau, tau * plan.duration_s, np.zeros((3, 3)))
    body = np.stack([wrist, elbow, shoulder, sternum], axis=1)
    return (body - sternum[:, None]) / performer.arm_m




def generate_styled(*, seed: int, n_performers: int, methods=NEW_METHODS, slots: int = 8,
                    real_bases=(), real_fraction: float = 0.5) -> list[Take]:
    """Every performer x method x factor x level x slot: one take each, on the EMOTE corpus's performers
    (`default_rng([seed, i])`, so the held-out performers are the same people in every method).

    Each take draws its own base: with probability `real_fraction` (when `real_bases` is not empty) a piece of
    a real recording (objects with `.name` and `.points`, `livelaban.train.realdata.Base`), else a neutral EMOTE
    stroke of a random primitive by this performer. Deterministic given the seed and the bases.
    """
    unknown = [m for m in methods if m not in _STYLES]
    if unknown or n_performers < 1 or slots < 1:
        raise LivelabanError(f"need methods in {tuple(_STYLES)}, n_performers >= 1, slots >= 1; "
                             f"got {methods!r}, {n_performers!r}, {slots!r}")
    real = list(real_bases)
    takes = []
    for i in range(n_performers):
        performer = sample_performer(np.random.default_rng([seed, i]), index=i)
        for method in methods:
            m = METHODS.index(method)
            for f in range(4):
                for lv in range(3):
                    for r in range(slots):
                        rng = np.random.default_rng([seed, i, 1000 + m, f, lv, r])
                        if real and rng.random() < real_fraction:
                            b = real[int(rng.integers(len(real)))]
                            base, name, k = np.asarray(b.points, dtype=np.float64), str(b.name), -1
                        else:
                            k = int(rng.integers(len(PRIMITIVES)))
                            base, name = synthetic_base(k, performer, rng), PRIMITIVES[k]
                        eff = sample_efforts(f, lv, rng)
                        takes.append(stylise(method, base, eff, performer, rng, factor=f, level=lv, primitive=k,
                                             base_name=name))
    return takes


__all__ = ["METHODS", "NEW_METHODS", "generate_styled", "styled_stroke", "stylise", "synthetic_base"]
