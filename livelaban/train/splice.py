"""Spliced arm sessions: pieces of different real recordings, each given a known Effort, joined without a hold
(issue 13 item 3: "sessions spliced from pieces of different real recordings in ../shared/data, blended at the
joins, the joins being the boundaries").

A spliced session is made from real movement pieces (`livelaban.train.realdata.real_bases`: the arms of the
shared recordings cut at the wrist's clear speed minima; never CMU 86_01, the held-out check take). Each piece
is performed with a known Effort by one of the project's own stylisation methods (`stylise.styled_stroke`,
warp or dynamics; the Effort drawn as the rating corpus draws a take's, `corpus.sample_efforts`: one factor at
a level, the other three near neutral), by one performer for the whole session, at 30 Hz. The pieces follow
each other with no hold (`join`): the next starts 2 to 8 frames before the previous one ends, the two
superposed, and the jump between the previous piece's end pose and the next one's start pose is carried over
as an offset that fades out over 6 to 12 frames (a minimum-jerk fade; longer for a long jump, so that the
fade moves no joint faster than 2.5 arm lengths/s where the next piece is long enough), so the positions never
jump and the motion flows through the join. Consecutive pieces come from different recordings where the pieces allow it
and start among the nearest third to where the last one ended (`pick`); every piece's arm is first moved to
the session performer's shoulder (`on_shoulder`: the recordings' bodies and marker sets differ). The session's transitions are the first piece's start, the middle of each overlap (one boundary
per join, as `session.transitions` gives for a flowing generated session) and the last piece's end; one second
of rest at each end. The markers are those of a generated session (`session.lab_markers`, Plug-in-Gait names,
Z-up, 1.5 mm noise), so a spliced session is a `Recording` that the live chain reads as it reads the demo.

The blend keeps the positions continuous, not the bone lengths: during a fade each joint carries its own
offset, so the arm's segments stretch or shrink for a few frames by up to the difference of the joints'
jumps. Seeded and deterministic; no I/O (the pieces come in as arrays).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from livelaban.capture.frame import Recording
from livelaban.errors import LivelabanError
from livelaban.train.body import _sway, sample_performer
from livelaban.train.corpus import sample_efforts
from livelaban.train.session import MARKER_NAMES, OVERLAP_FRAMES, REST_S, lab_markers, recording_points
from livelaban.train.settings import TrainSettings
from livelaban.train.stroke import FPS
from livelaban.train.stylise import NEW_METHODS, styled_stroke

NEAREST = 1 / 3  # the next piece is drawn among this share of the other recordings' pieces that start nearest
BLEND_FRAMES = (6, 12)  # the jump between two pieces' poses fades out over this many frames after the overlap
LINK_SPEED = 2.5  # arm lengths per second: the fastest a fade may move a joint, where the next piece is long enough
SPLICE_TAG = 5357  # the seed stream of a spliced session: default_rng([seed, SPLICE_TAG])


def recording_of(name: str) -> str:
    """The recording a piece was cut from, from its `Base.name` "<recording>:<side>:<first>-<last>"."""
    return name.split(":", 1)[0]


def pick(names: list[str], previous: str | None, rng: np.random.Generator, jumps: np.ndarray | None = None) -> int:
    """An index into `names` (piece names) drawn uniformly among the pieces of other recordings than the piece
    `previous`'s (any piece when there is no previous one, or when every piece comes from its recording); given
    `jumps` (per piece, how far its start lies from where the session is), among the `NEAREST` share of those
    whose start lies nearest (at least one), as a performer's next gesture starts near where the last ended."""
    if not names:
        raise LivelabanError("a spliced session needs real movement pieces; none given")
    rec = np.array([recording_of(nm) for nm in names])
    allowed = np.flatnonzero(rec != recording_of(previous)) if previous is not None else np.arange(len(names))
    if not allowed.size:
        allowed = np.arange(len(names))
    if jumps is not None:
        order = allowed[np.argsort(np.asarray(jumps)[allowed], kind="stable")]
        allowed = order[: max(1, int(np.ceil(NEAREST * len(order))))]
    return int(allowed[rng.integers(allowed.size)])


def on_shoulder(points: np.ndarray, shoulder: np.ndarray) -> np.ndarray:
    """A piece `[m, 4, 3]` (wrist, elbow, shoulder, sternum) with its arm moved, as one, so that its shoulder's
    median lies at `shoulder` (relative to the sternum): the arm's motion kept, the body's proportions one
    performer's (recordings of other bodies and marker sets put the shoulder elsewhere about the sternum)."""
    p = np.array(points, dtype=np.float64)
    p[:, :3] += np.asarray(shoulder, dtype=np.float64) - np.median(p[:, 2] - p[:, 3], axis=0)
    return p


def _fade(x: np.ndarray) -> np.ndarray:
    """1 for x <= 0, a minimum-jerk fall to 0 at x = 1, 0 beyond."""
    x = np.clip(x, 0.0, 1.0)
    return 1.0 - x**3 * (10 - 15 * x + 6 * x * x)


def join(strokes: list[np.ndarray], overlaps: list[int], blends: list[int]) -> tuple[np.ndarray, list[int], list[int]]:
    """Strokes `[n_i, J, 3]` joined without a hold: `(positions [n, J, 3], starts, ends)`, each stroke's first and
    last frame in the joined positions.

    Stroke i + 1 starts `overlaps[i]` frames before stroke i ends. Its frame j becomes
    `b[j] + w(j) * (a(j) - b[0])`, where `a(j)` is what the joined positions so far hold at that frame (the
    previous stroke's rest of its movement; its last frame beyond its end) and `w` is 1 through the overlap,
    then fades to 0 over `blends[i]` frames (`_fade`). So the joined positions start the new stroke exactly
    where they were, carry the old stroke's remaining movement through the overlap, and then become the new
    stroke's own: no frame jumps by more than the strokes' own motion plus the fade's.
    """
    if len(overlaps) != len(strokes) - 1 or len(blends) != len(strokes) - 1:
        raise ValueError(f"{len(strokes)} strokes need {len(strokes) - 1} overlaps and blends, got "
                         f"{len(overlaps)} and {len(blends)}")
    out = np.asarray(strokes[0], dtype=np.float64).copy()
    starts, ends = [0], [len(out) - 1]
    for b, k, m in zip(strokes[1:], overlaps, blends):
        b = np.asarray(b, dtype=np.float64)
        if not 0 <= k < len(out) - 1 or m < 1 or len(b) <= k + m:
            raise ValueError(f"an overlap of {k} and a blend of {m} frames do not fit strokes of {len(out)} "
                             f"(so far) and {len(b)} frames")
        s = len(out) - 1 - k
        tail = out[s:]
        a = np.concatenate([tail, np.repeat(tail[-1:], len(b) - len(tail), axis=0)])
        w = _fade((np.arange(len(b)) - k) / m)
        out = np.concatenate([out[:s], b + w[:, None, None] * (a - b[0])])
        starts.append(s)
        ends.append(len(out) - 1)
    return out, starts, ends


def splice_session(bases, *, seed: int, duration_s: float = 75.0, methods: tuple[str, ...] = NEW_METHODS,
                   marker_noise_m: float = 0.0015) -> tuple[Recording, list[int], list[dict]]:
    """A spliced session of about `duration_s` seconds from the real movement pieces `bases` (objects with
    `.name` and `.points` [m, 4, 3], `realdata.Base`): `(Recording at 30 Hz, transitions, strokes)`.

    `strokes[i]` is piece i: its base, stylisation method and Effort (`"efforts"`, the labels of
    `miscut.session_samples`), and its first and last frame; `transitions` has one more entry than `strokes`
    (piece i runs from transition i to i + 1). Deterministic given the seed and the bases.
    """
    if not duration_s >= 10.0:
        raise LivelabanError(f"duration_s must be >= 10 s, got {duration_s!r}")
    bases = list(bases)
    if not bases:
        raise LivelabanError("a spliced session needs real movement pieces; none given")
    names = [str(b.name) for b in bases]
    rng = np.random.default_rng([seed, SPLICE_TAG])
    performer = replace(sample_performer(rng), handedness="right")
    shoulder = np.asarray(performer.shoulder_m) / performer.arm_m
    arms = [on_shoulder(b.points, shoulder) for b in bases]
    begin = np.stack([a[0, :3] for a in arms])  # each piece's first wrist, elbow, shoulder (arm lengths)
    rest = int(REST_S * FPS)
    room = int(np.floor(duration_s * FPS)) - 2 * rest  # frames the joined pieces may take
    pieces: list[np.ndarray] = []
    strokes: list[dict] = []
    overlaps: list[int] = []
    blends: list[int] = []
    length = 0
    while True:
        where = pieces[-1][-1, :3] / performer.arm_m if pieces else None
        jumps = None if where is None else np.linalg.norm(begin - where, axis=-1).max(axis=1)
        i = pick(names, strokes[-1]["base"] if strokes else None, rng, jumps)
        method = str(methods[int(rng.integers(len(methods)))])
        factor, level = int(rng.integers(4)), int(rng.integers(3))
        eff = sample_efforts(factor, level, rng)
        stroke = styled_stroke(method, arms[i], eff, performer, rng)
        k = int(rng.integers(OVERLAP_FRAMES[0], OVERLAP_FRAMES[1] + 1))
        m = int(rng.integers(BLEND_FRAMES[0], BLEND_FRAMES[1] + 1))
        if pieces:  # a long jump fades slower: its peak speed at most LINK_SPEED, as the stroke allows
            jump = float(np.linalg.norm(pieces[-1][-1] - stroke[0], axis=-1).max()) / performer.arm_m
            m = min(max(m, int(np.ceil(1.875 * FPS * jump / LINK_SPEED))), len(stroke) - k - 1)
        grown = len(stroke) if not pieces else length + len(stroke) - 1 - k
        if grown > room:
            break
        if pieces:
            overlaps.append(k)
            blends.append(m)
        pieces.append(stroke)
        length = grown
        strokes.append({"base": names[i], "method": method, "factor": factor, "level": level,
                        "efforts": [round(float(v), 4) for v in eff]})
    if len(pieces) < 2:
        raise LivelabanError(f"duration_s={duration_s!r} leaves no room for two pieces")
    arm, starts, ends = join(pieces, overlaps, blends)
    arm = np.concatenate([np.repeat(arm[:1], rest, axis=0), arm, np.repeat(arm[-1:], rest, axis=0)])
    t_s = np.arange(len(arm)) / FPS
    arm = arm + _sway(t_s + rng.uniform(0.0, 100.0), rng.uniform(0.0, 2 * np.pi, (3, 3)))[:, None]
    zup = lab_markers(arm, performer)
    zup += rng.normal(0.0, marker_noise_m, zup.shape)
    starts, ends = [s + rest for s in starts], [e + rest for e in ends]
    trans = [starts[0], *[(e + s) // 2 for e, s in zip(ends[:-1], starts[1:])], ends[-1]]
    for st, s, e in zip(strokes, starts, ends):
        st.update(start=s, end=e)
    meta = {"seed": seed, "model_rate_hz": FPS, "transitions": trans, "strokes": strokes,
            "performer": performer.index, "handedness": "right", "spliced": True}
    rec = Recording(MARKER_NAMES, zup.astype(np.float32), FPS, 0, "z", f"livelaban.train.splice seed={seed}",
                    None, meta)
    return rec, trans, strokes


def spliced(s: TrainSettings, i: int) -> bool:
    """Whether the arm's training session i is spliced: floor((j + 1) * share) > floor(j * share) for share
    `s.arm_spliced` and j = `s.miscut_sessions` - 1 - i, `pipeline.flows`' rule counted from the last session
    (0.5: the even ones of 8, so that with `arm_flowing` 0.5 too the two kinds take turns; 0: none, the shipped
    model). A spliced session does not also flow."""
    j = s.miscut_sessions - 1 - i
    return math.floor((j + 1) * s.arm_spliced + 1e-9) > math.floor(j * s.arm_spliced + 1e-9)


def spliced_points(bases, seed: int, *, duration_s: float = 75.0, scale_frames: int = 30
                   ) -> tuple[np.ndarray, list[int], list[dict]]:
    """A spliced session as the model sees it (`session.recording_points`: marker map, resampler, normaliser):
    `(points [n, 5, 3], transitions, strokes)`, the arguments of `miscut.session_samples`."""
    rec, trans, strokes = splice_session(bases, seed=seed, duration_s=duration_s)
    return recording_points(rec, scale_frames=scale_frames), trans, strokes


__all__ = ["BLEND_FRAMES", "NEAREST", "SPLICE_TAG", "join", "on_shoulder", "pick", "recording_of", "splice_session", "spliced", "spliced_points"]
