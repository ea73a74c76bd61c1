"""Distil the Effort ensemble into one net per factor that reads the unshifted segment (`model.mode: distilled`).

The ensemble rates a candidate [s, e] with the mean of its 121 variant nets, net k on [s + ds_k, e + de_k];
the distilled model rates it with one net per factor on the features of [s, e] alone, trained to give the
same mean ratings. The distillation set is made from our generated data only, with seeds no ensemble
training or check saw:

- candidates of generated sessions (`session.session_points`, seeds `SESSION_SEEDS + 100 * seed + i`), every
  length 20..100, as the scorer meets them live: every candidate with both ends within `near` frames of a
  gesture transition (the well-cut ones and their near misses), and a uniform sample of all the others
  (mis-cut: the scorer's vast majority);
- candidates of corpus takes (`corpus.generate_corpus(seed=CORPUS_SEEDS + seed)`, new performers): those with
  both ends within `near` frames of the stroke's, and a uniform sample of the rest of the take's.

Targets are the ensemble's own mean ratings of those candidates (`CandidateRatings.of`: the feature stream
and the incremental scorer, the numbers the live scorer computes); inputs are the candidates' unshifted
features (`segments.segment_features`, the model's `feature_index`). All factors share one standardisation
and whitened PCA of those features; each factor's net (`mlp.fit_mlp`, one sigmoid hidden layer) is fitted
to its three soft targets by the cross-entropy. The result is exported by `export.build_ensemble` with one
variant (shifts [[0, 0]]) and its projection folded into the first layer (`train/fold.py`), so `EffortModel`
and `IncrementalScorer` run it unchanged (max_shift 0).

A leg ensemble (metadata `limb: leg`) is distilled the same way on the leg's sessions and corpus
(`leg_session`, `legs`); `sources` picks them from the teacher's metadata.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import scipy.linalg

from livelaban.capture.normalize import normalize_offline
from livelaban.effort.model import EffortModel
from livelaban.effort.span import CandidateRatings
from livelaban.output.events import FACTORS
from livelaban.train.corpus import generate_corpus
from livelaban.train.export import FactorModel, build_ensemble, numpy_forward
from livelaban.train.fold import fold_single_variant
from livelaban.train.leg_session import leg_session_points
from livelaban.train.legs import generate_leg_corpus
from livelaban.train.miscut import distance_to
from livelaban.train.mlp import fit_mlp
from livelaban.train.segments import segment_features
from livelaban.train.selection import _standardise_fit, pca_components
from livelaban.train.session import session_points, transitions
from livelaban.train.stylise import generate_styled
from livelaban.train.threads import blas_threads, one_blas_thread

SESSION_SEEDS = 30_000  # distillation session i of seed s: SESSION_SEEDS + 100 * s + i (training: 10_000+, checks: 20_000+)
CHECK_SEEDS = 40_000  # held-out agreement session i of seed s: CHECK_SEEDS + 100 * s + i
CORPUS_SEEDS = 1_000  # the corpus of seed s: generate_corpus(seed=CORPUS_SEEDS + s) (the ensemble's: seed s)
MODE = "distilled"

Progress = Callable[[str, int, int], None]
# A source of sessions: seed -> (normalised model points [n, 5, 3], gesture transitions). The arm's by default;
# another limb's model is distilled on that limb's sessions.
SessionSource = Callable[[int], tuple[np.ndarray, list[int]]]
# A source of corpus takes: seed -> [(normalised model points [n, 5, 3], stroke start, stroke end)].
TakeSource = Callable[[int], list[tuple[np.ndarray, int, int]]]


@dataclass(frozen=True)
class DistillSettings:
    """Sizes of one distillation (`FULL` makes the shipped file, `QUICK` is for tests)."""

    n_sessions: int = 6
    session_s: float = 75.0
    per_session: int = 12_000  # mis-cut and other candidates drawn per session, beyond the near-transition ones
    corpus_performers: int = 1  # 144 takes
    per_take: int = 40  # candidates drawn per take, beyond the near-stroke ones
    near: int = 5  # frames: a candidate with both ends this close to transitions is always taken
    n_hidden: int = 24
    pca_variance: float = 0.99
    l2: float = 1e-3
    max_iter: int = 300
    check_sessions: int = 2  # held-out sessions the report measures the agreement on
    min_len: int = 20
    max_len: int = 100
    confidence: float = 0.2  # the vote threshold the agreement is measured at (scorer.confidence)
    n_inputs: int = 0  # features the student reads: 0, all its teacher's; k, k of them (`input_rank`)
    input_rank: str = "weights"  # how the k are chosen: "weights" (weighted_inputs) or "qr" (choose_inputs)


FULL = DistillSettings()
QUICK = DistillSettings(n_sessions=1, session_s=10.0, per_session=800, corpus_performers=0, n_hidden=6,
                        max_iter=30, check_sessions=1)


@dataclass
class DistillSet:
    """Candidate segments with their unshifted features `x` [m, F] and the ensemble's mean ratings [m, 4, 3]."""

    x: np.ndarray
    targets: np.ndarray
    starts: np.ndarray
    ends: np.ndarray
    source: np.ndarray  # [m] int: the session or take the candidate was cut from (its index in the set)
    counts: dict = field(default_factory=dict)


@dataclass
class DistillResult:
    """The distilled model's bytes, its factor nets and the report."""

    model: bytes
    factors: list[FactorModel]
    report: dict


def arm_sessions(duration_s: float) -> SessionSource:
    """The arm's generated sessions (`session.session_points`, through the offline marker map, resampler and
    normaliser) with their gesture transitions."""

    def source(seed: int) -> tuple[np.ndarray, list[int]]:
        points, strokes, _ = session_points(seed, duration_s=duration_s)
        return points, transitions(strokes)

    return source


def arm_takes(n_performers: int, methods: tuple[str, ...] = ("emote",), bases=()) -> TakeSource:
    """The arm corpus's takes, normalised as the training normalises them (`up_axis="y"`): the EMOTE corpus's
    and, for the other stylisation `methods` its teacher was trained with (`stylise.generate_styled`, on
    synthetic and the real `bases`), theirs."""
    others = tuple(m for m in methods if m != "emote")

    def source(seed: int) -> list[tuple[np.ndarray, int, int]]:
        if n_performers < 1:
            return []
        takes = generate_corpus(seed=seed, n_performers=n_performers) if "emote" in methods else []
        if others:
            takes += generate_styled(seed=seed, n_performers=n_performers, methods=others, real_bases=bases)
        return [(np.asarray(normalize_offline(np.asarray(t.points, np.float64), up_axis="y")), t.stroke_start,
                 t.stroke_end) for t in takes]  # fmt: skip

    return source


def leg_sessions(duration_s: float) -> SessionSource:
    """The leg's generated sessions (`leg_session.leg_session_points`): with holds for an even seed, flowing for
    an odd one (as the leg ensemble's training alternates them)."""
    def source(seed: int) -> tuple[np.ndarray, list[int]]:
        points, strokes, _ = leg_session_points(seed, duration_s=duration_s, flowing=seed % 2 == 1)
        return points, transitions(strokes)

    return source


def leg_takes(n_performers: int) -> TakeSource:
    """The leg corpus's takes (`legs.generate_leg_corpus`), normalised as its training normalises them."""
    def source(seed: int) -> list[tuple[np.ndarray, int, int]]:
        if n_performers < 1:
            return []
        takes = generate_leg_corpus(seed=seed, n_performers=n_performers)
        return [(np.asarray(normalize_offline(np.asarray(t.points, np.float64), up_axis="y")), t.stroke_start,
                 t.stroke_end) for t in takes]  # fmt: skip

    return source


def limb_of(model) -> str:
    """The limb kind an ensemble was trained for: its metadata's `limb` ("leg"), else "arm"."""
    return "leg" if model.meta.get("limb") == "leg" else "arm"


def sources(limb: str, settings: DistillSettings, methods: tuple[str, ...] = ("emote",),
            bases=()) -> tuple[SessionSource, TakeSource]:
    """The generated sessions and corpus takes a model of `limb` ("arm" or "leg") is distilled on; an arm
    model trained with other stylisation `methods` (and real `bases`) is distilled on their takes too."""
    if limb == "leg":
        return leg_sessions(settings.session_s), leg_takes(settings.corpus_performers)
    if limb != "arm":
        raise ValueError(f"limb must be 'arm' or 'leg', got {limb!r}")
    return arm_sessions(settings.session_s), arm_takes(settings.corpus_performers, methods, bases)


def _pick(cands: CandidateRatings, bounds: np.ndarray, *, near: int, n_other: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of the candidates to keep: all with both ends within `near` of `bounds`, `n_other` of the rest."""
    close = (distance_to(cands.starts, bounds) <= near) & (distance_to(cands.ends, bounds) <= near)
    rest = np.flatnonzero(~close)
    other = rng.choice(rest, size=min(n_other, len(rest)), replace=False) if len(rest) else rest
    return np.sort(np.concatenate([np.flatnonzero(close), other]))


def _candidates(points: np.ndarray, bounds: list[int], model, s: DistillSettings, rng: np.random.Generator,
                n_other: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """(features, ratings, starts, ends, n_close) of one recording's chosen candidates."""
    cands = CandidateRatings.of(points, model, min_len=s.min_len, max_len=s.max_len)
    t = np.asarray(sorted(bounds))
    idx = _pick(cands, t, near=s.near, n_other=n_other, rng=rng)
    starts, ends = cands.starts[idx], cands.ends[idx]
    x = segment_features(points, starts, ends, model.feature_index)
    n_close = int(np.sum((distance_to(starts, t) <= s.near) & (distance_to(ends, t) <= s.near)))
    return x, cands.ratings[idx].astype(np.float64), starts, ends, n_close


@one_blas_thread
def distill_set(model, *, seed: int, settings: DistillSettings = FULL, sessions: SessionSource | None = None,
                takes: TakeSource | None = None, progress: Progress | None = None) -> DistillSet:
    """The distillation set of `model` (an ensemble `EffortModel`): chosen candidates of `settings.n_sessions`
    sessions and of the corpus's takes (by default those of the model's limb, `sources`), their unshifted
    features and the ensemble's mean ratings."""
    s = settings
    default_sessions, default_takes = sources(limb_of(model), s)
    sessions = sessions or default_sessions
    takes = takes or default_takes
    rng = np.random.default_rng([seed, 71])
    parts: tuple[list[np.ndarray], ...] = ([], [], [], [], [])  # features, ratings, starts, ends, sources
    xs, ys, ss, es, src = parts
    n_close = 0
    for i in range(s.n_sessions):
        points, trans = sessions(SESSION_SEEDS + 100 * seed + i)
        x, y, a, b, c = _candidates(points, trans, model, s, rng, s.per_session)
        for out, v in zip(parts, (x, y, a, b, np.full(len(a), i))):
            out.append(v)
        n_close += c
        if progress is not None:
            progress(f"session {i + 1}/{s.n_sessions}", i + 1, s.n_sessions + 1)
    n_sess_rows = int(np.sum([len(v) for v in ss]))
    take_list = takes(CORPUS_SEEDS + seed)
    for j, (points, a0, b0) in enumerate(take_list):
        x, y, a, b, c = _candidates(points, [a0, b0], model, s, rng, s.per_take)
        for out, v in zip(parts, (x, y, a, b, np.full(len(a), s.n_sessions + j))):
            out.append(v)
        n_close += c
    if progress is not None:
        progress(f"{len(take_list)} corpus takes", s.n_sessions + 1, s.n_sessions + 1)
    x = np.concatenate(xs)
    if not np.isfinite(x).all():  # every candidate the ensemble rated has finite features
        raise ValueError(f"{int((~np.isfinite(x).all(axis=1)).sum())} candidates with non-finite features")
    counts = {"sessions": s.n_sessions, "session_rows": n_sess_rows, "takes": len(take_list),
              "take_rows": int(len(x) - n_sess_rows), "near_rows": n_close, "rows": int(len(x))}  # fmt: skip
    return DistillSet(x, np.concatenate(ys), np.concatenate(ss), np.concatenate(es), np.concatenate(src), counts)


def choose_inputs(x: np.ndarray, k: int) -> np.ndarray:
    """The k columns of `x` [m, F] (ascending) that span its standardised, centred columns best: the first k
    pivots of a QR decomposition with column pivoting (the greedy column subset selection: each pivot is the
    column with the most variance left after projecting out those chosen before it)."""
    if not 1 <= k <= x.shape[1]:
        raise ValueError(f"n_inputs must be in 1..{x.shape[1]} (the teacher's features), got {k}")
    mean, scale = _standardise_fit(x)
    z = (x - mean) / scale
    _, _, pivots = scipy.linalg.qr(z - z.mean(axis=0), mode="economic", pivoting=True)
    return np.sort(pivots[:k]).astype(np.int64)


def weighted_inputs(factors: list[FactorModel], k: int) -> np.ndarray:
    """The k inputs (ascending) that weigh most in a student fitted on all of them: by the norm, over every
    factor's hidden units, of the first-layer weights each standardised input carries (PCA folded in)."""
    n = len(factors[0].columns)
    if not 1 <= k <= n:
        raise ValueError(f"n_inputs must be in 1..{n} (the teacher's features), got {k}")
    weight = sum(np.sum((f.components @ f.nets.w1[0]) ** 2, axis=1) for f in factors)
    return np.sort(np.argsort(-np.asarray(weight), kind="stable")[:k]).astype(np.int64)


def fit_distilled(data: DistillSet, *, seed: int, settings: DistillSettings = FULL,
                  progress: Progress | None = None) -> list[FactorModel]:
    """One net per factor on the unshifted features, fitted to the ensemble's mean ratings (soft targets);
    all factors share the standardisation and whitened PCA of the distillation set's features."""
    s = settings
    mean, scale = _standardise_fit(data.x)
    comp = pca_components((data.x - mean) / scale, s.pca_variance)
    z = ((data.x - mean) / scale) @ comp
    columns = np.arange(data.x.shape[1], dtype=np.int64)
    out = []
    for g, _ in enumerate(FACTORS):
        nets = fit_mlp(z, data.targets[:, g], n_hidden=s.n_hidden, l2=s.l2, max_iter=s.max_iter, seed=seed * 10 + g)
        out.append(FactorModel(columns, mean, scale, comp, nets))
        if progress is not None:
            progress(f"net {FACTORS[g]}", g + 1, len(FACTORS))
    return out


def agreement(teacher: np.ndarray, student: np.ndarray, *, confidence: float) -> dict:
    """How far two models' mean ratings [n, 4, 3] of the same candidates agree.

    Per factor: the share whose winning class is the same, the correlation of (condensing − indulging), the
    mean absolute difference of the winning class's rating; and the share whose vote (properly classified:
    every factor's winning rating >= `confidence`, or not) is the same, with the votes' precision and recall
    taking the teacher's votes as the truth.
    """
    t, d = np.asarray(teacher, np.float64), np.asarray(student, np.float64)
    out: dict = {"n": int(len(t))}
    for g, f in enumerate(FACTORS):
        et, ed = t[:, g, 2] - t[:, g, 0], d[:, g, 2] - d[:, g, 0]
        out[f] = {
            "class_agreement": float(np.mean(t[:, g].argmax(axis=1) == d[:, g].argmax(axis=1))),
            "effort_correlation": float(np.corrcoef(et, ed)[0, 1]) if et.std() > 0 and ed.std() > 0 else float("nan"),
            "winning_abs_error": float(np.mean(np.abs(t[:, g].max(axis=1) - d[:, g].max(axis=1)))),
        }
    vt = t.max(axis=2).min(axis=1) >= confidence
    vd = d.max(axis=2).min(axis=1) >= confidence
    both = float(np.sum(vt & vd))
    out["vote_agreement"] = float(np.mean(vt == vd))
    out["teacher_vote_share"] = float(vt.mean())
    out["student_vote_share"] = float(vd.mean())
    out["vote_precision"] = float(both / vd.sum()) if vd.any() else float("nan")
    out["vote_recall"] = float(both / vt.sum()) if vt.any() else float("nan")
    return out


def check(teacher, student, points: np.ndarray, *, settings: DistillSettings = FULL) -> dict:
    """`agreement` of two models over every candidate of one recording that both rated."""
    s = settings
    a = CandidateRatings.of(points, teacher, min_len=s.min_len, max_len=s.max_len)
    b = CandidateRatings.of(points, student, min_len=s.min_len, max_len=s.max_len)
    ka = {(int(x), int(y)): i for i, (x, y) in enumerate(zip(a.starts, a.ends))}
    pairs = np.array([(ka[(int(x), int(y))], j) for j, (x, y) in enumerate(zip(b.starts, b.ends))
                      if (int(x), int(y)) in ka], dtype=np.int64).reshape(-1, 2)  # fmt: skip
    return agreement(a.ratings[pairs[:, 0]], b.ratings[pairs[:, 1]], confidence=s.confidence)


def _round(obj, digits: int = 4):
    if isinstance(obj, float):
        return round(obj, digits)
    if isinstance(obj, dict):
        return {k: _round(v, digits) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_round(v, digits) for v in obj]
    return obj


def distill(model, model_bytes: bytes, *, seed: int = 0, settings: DistillSettings = FULL,
            sessions: SessionSource | None = None, takes: TakeSource | None = None,
            methods: tuple[str, ...] = ("emote",), bases=(),
            progress: Progress | None = None) -> DistillResult:
    """Distil the ensemble `model` (an `EffortModel`, whose serialised bytes are `model_bytes`) into one net
    per factor, on the sessions and takes of its limb and its stylisation `methods` and real `bases`
    (`sources`) unless given; deterministic for a seed on one machine. The exported model's metadata holds
    `mode`, `limb`, the teacher's sha256, the agreement measured on `check_sessions` held-out sessions and,
    beyond EMOTE alone, `methods`."""
    s = settings
    if model.n_variants < 2:
        raise ValueError(f"{model.source} has {model.n_variants} variant: already distilled? (distil an ensemble)")
    default_sessions, default_takes = sources(limb_of(model), s, methods, bases)
    sessions, takes = sessions or default_sessions, takes or default_takes
    t0 = time.perf_counter()
    data = distill_set(model, seed=seed, settings=s, sessions=sessions, takes=takes, progress=progress)
    return distill_on(model, model_bytes, data, seed=seed, settings=s, sessions=sessions, methods=methods,
                      progress=progress, clock={"set_s": time.perf_counter() - t0})


@one_blas_thread
def distill_on(model, model_bytes: bytes, data: DistillSet, *, seed: int, settings: DistillSettings,
               sessions: SessionSource, methods: tuple[str, ...] = ("emote",), progress: Progress | None = None,
               clock: dict[str, float] | None = None) -> DistillResult:
    """`distill`'s steps after the distillation set `data` of `model`: the student's inputs
    (`settings.n_inputs`), its nets, the agreement on held-out `sessions` and the export (`clock` gathers
    the timings)."""
    s = settings
    clock = dict(clock or {})
    if s.input_rank not in ("qr", "weights"):
        raise ValueError(f"input_rank must be 'qr' or 'weights', got {s.input_rank!r}")
    inputs = np.arange(data.x.shape[1])
    if s.n_inputs and s.input_rank == "weights":  # a student on all inputs first, to weigh them
        inputs = weighted_inputs(fit_distilled(data, seed=seed, settings=s), s.n_inputs)
    elif s.n_inputs:
        inputs = choose_inputs(data.x, s.n_inputs)
    data = replace(data, x=data.x[:, inputs])
    t0 = time.perf_counter()
    factors = fit_distilled(data, seed=seed, settings=s, progress=progress)
    clock["fit_s"] = time.perf_counter() - t0
    fit = agreement(data.targets, _forward(factors, data.x), confidence=s.confidence)
    # the teacher's file name, not its folder: the same teacher gives the same bytes wherever it lies
    name = model.source if model.source.endswith("(shipped)") else Path(model.source).name
    teacher = {"source": name, "sha256": hashlib.sha256(model_bytes).hexdigest(),
               "n_variants": int(model.n_variants), "seed": model.meta.get("seed")}  # fmt: skip
    # all inputs: the metadata as before
    kept = {k: v for k, v in asdict(s).items() if s.n_inputs or k not in ("n_inputs", "input_rank")}
    meta = {"mode": MODE, "limb": limb_of(model), "teacher": teacher, "distill_settings": kept,
            "distill_counts": data.counts, "inputs_pca": int(factors[0].components.shape[1])}  # fmt: skip
    if tuple(methods) != ("emote",):
        meta["methods"] = list(methods)

    def export(extra: dict) -> bytes:  # one variant: the projection folded into the first layer (train/fold.py)
        return fold_single_variant(build_ensemble(
            factors, feature_names=[model.feature_names[i] for i in inputs],
            feature_index=np.asarray(model.feature_index)[inputs],
            shifts=np.zeros((1, 2), np.int64), seed=seed, rate_hz=model.rate_hz, extra={**meta, **extra}))

    t0 = time.perf_counter()
    student = EffortModel(export({}), threads=1, source="<distilled>")
    checks = []
    for i in range(s.check_sessions):
        sid = CHECK_SEEDS + 100 * seed + i
        points, _ = sessions(sid)
        checks.append({"seed": sid, **check(model, student, points, settings=s)})
    clock["check_s"] = time.perf_counter() - t0
    agree = _round({"fit": fit, "held_out": checks})
    data_bytes = export({"agreement": agree})
    report = {"seed": seed, **meta, "agreement": agree, "timings_s": _round(clock, 1), "model_bytes": len(data_bytes),
              "blas_threads": blas_threads()}
    return DistillResult(data_bytes, factors, report)


def _forward(factors: list[FactorModel], x: np.ndarray) -> np.ndarray:
    """The distilled nets' ratings [m, 4, 3] of unshifted feature rows `x` [m, F] (float64 reference)."""
    return numpy_forward(factors, np.asarray(x)[:, None, :])
