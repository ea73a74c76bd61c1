"""The paper's training of the Effort nets (Bouchard & Badler 2007, section 4.1), end to end.

corpus -> normalise -> features of every take's exact stroke -> per factor: Ruck saliency over all features
-> the number of top-salient inputs chosen by validation accuracy (Fig. 4) -> PCA to 95 % variance -> MLP
with the hidden size from PCA of a wide net's hidden weights -> N boundary-variant nets trained on strokes
shifted by (ds, de), sharing the factor's selection and PCA -> one ONNX graph.

Data decisions (documented in docs/model.md):
- Performers, not takes, are held out: the last quarter of the (seeded, shuffled) performers are the test
  set; `n_val` of the training performers are the validation set of the selection steps, then rejoin.
- Every take trains every factor's net: a take that varied factor f gives f its level; a take that varied
  another factor gives f "neutral" (EMOTE keeps the other factors near neutral; the run-time nets see every
  kind of motion). Classes are balanced by sample weights, and accuracy is the balanced accuracy (the mean
  recall of the three classes), so always answering "neutral" scores 1/3, not 3/4.
- Boundaries at run time are never exact, so variant net k trains on its shift plus a boundary error drawn
  per (take, net) in +-`boundary_error` frames (the +-5 of the perturbation check), with fresh features.
- A shifted boundary is clipped to the frames with complete kinematics (the corpus's 17-27 rest frames
  around each stroke keep every boundary moved by up to +-10 frames inside them).
- The variant nets also train on `miscut_sessions` generated sessions (`livelaban.train.miscut`): their
  gestures with their levels, and mis-cut candidates with all outputs 0, so that a wrong cut is rated
  unconfidently and does not vote. The static net and the selection steps see the corpus's strokes only.
- `limb="leg"` trains the same steps on the leg corpus (`livelaban.train.legs`) and leg sessions
  (`livelaban.train.leg_session`: the odd training sessions flow without holds), checks the mis-cut AUC on
  sessions with holds and flowing ones apart, and writes `"limb": "leg"` into the metadata; the arm's path
  and bytes are the shipped model's.
- `arm_flowing` > 0 (`livelaban train --flowing SHARE`, an experiment; 0 by default and in the shipped model)
  makes that share of the arm's training sessions flowing ones (`session.generate_session(flowing=True)`; 0.5:
  the odd ones, the leg's rule) and checks the arm on flowing sessions too, apart.
- `arm_spliced` > 0 (`livelaban train --spliced SHARE`, an experiment; 0 by default): that share of the arm's
  sessions are spliced from real pieces (`splice`, `splice_bases`), and the arm is checked on spliced ones too.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.stats import spearmanr

from livelaban.capture.normalize import normalize_offline
from livelaban.effort.features import feature_names
from livelaban.output.events import FACTORS
from livelaban.train import miscut
from livelaban.train.corpus import Take, generate_corpus
from livelaban.train.export import (
    FactorModel,
    build_ensemble,
    numpy_forward,
    shift_grid,
)
from livelaban.train.leg_session import leg_session_points
from livelaban.train.legs import generate_leg_corpus
from livelaban.train.mlp import MLP, balanced_weights, fit_mlp, one_hot
from livelaban.train.segments import segment_features, valid_range
from livelaban.train.selection import (
    FactorReport,
    _standardise_fit,
    balanced_accuracy,
    fit_factor,
    pca_components,
    select_factor,
)
from livelaban.train.session import session_points, transitions
from livelaban.train.settings import FULL, QUICK, TrainSettings
from livelaban.train.splice import spliced, spliced_points
from livelaban.train.stylise import generate_styled
from livelaban.train.threads import blas_threads, one_blas_thread

Progress = Callable[[str, int, int], None]
SESSION_SEEDS = 10_000  # training session i: SESSION_SEEDS + 100 * seed + i; check session i: 2 * SESSION_SEEDS + ...
N_STEPS = 6 + 4 * 4  # progress steps: corpus, normalise, features, 4 selections, variant features, 4 x 3, check, export
LIMBS = ("arm", "leg")  # the arm: the paper's corpus and the demo's sessions; the leg: livelaban.train.legs

__all__ = [
    "FULL", "LIMBS", "QUICK", "SESSION_SEEDS", "FactorReport", "Progress", "TrainResult", "TrainSettings", "balanced_accuracy",
    "segment_features", "split_performers", "train", "valid_range",
]  # fmt: skip


@dataclass
class TrainResult:
    """The ensemble's bytes, its parts and the report (Table 4, curves, sizes, timings)."""

    model: bytes
    factors: list[FactorModel]
    feature_index: np.ndarray
    report: dict = field(default_factory=dict)


def _rng(seed: int, *tags: int) -> np.random.Generator:
    return np.random.default_rng([seed, *tags])


def split_performers(performers: np.ndarray, *, seed: int, test_fraction: float, n_val: int):
    """(train, val, test) masks over takes: whole performers go to one side, seeded."""
    ids = np.unique(performers)
    order = _rng(seed, 1).permutation(ids)
    n_test = max(1, int(round(test_fraction * len(ids))))
    if len(ids) - n_test < n_val + 1:
        raise ValueError(f"{len(ids)} performers cannot give {n_test} test, {n_val} validation and a training one")
    test_ids = set(order[len(ids) - n_test :].tolist())
    val_ids = set(order[: n_val].tolist())
    test = np.array([p in test_ids for p in performers])
    val = np.array([p in val_ids for p in performers])
    return ~test, val, test


def _predict_sum(fm: FactorModel, x_var: np.ndarray) -> np.ndarray:
    """Arg-max classes [B] of the summed variant outputs; `x_var` [B, N, F_union]."""
    return np.argmax(numpy_forward([fm], x_var)[:, 0], axis=-1)


def _static_predict(mean, scale, comp, net: MLP, x: np.ndarray) -> np.ndarray:
    return np.argmax(net.predict(((x - mean) / scale) @ comp)[0], axis=-1)


def _session(limb: str, sid: int, duration_s: float, flowing: bool, splice_from=None):
    """(points, transitions, strokes) of session `sid`: the arm's demo-style session (`session.session_points`)
    or a leg session (`leg_session.leg_session_points`), with holds or flowing; or, given the real pieces
    `splice_from`, the arm's spliced session (`splice.spliced_points`)."""
    if splice_from is not None:
        return spliced_points(splice_from, sid, duration_s=duration_s)
    if limb == "leg":
        points, bounds, strokes = leg_session_points(sid, duration_s=duration_s, flowing=flowing)
    elif flowing:
        points, bounds, strokes = session_points(sid, duration_s=duration_s, flowing=True)
    else:
        points, bounds, strokes = session_points(sid, duration_s=duration_s)
    return points, transitions(bounds), strokes


def flows(s: TrainSettings, i: int, limb: str = "arm") -> bool:
    """Whether training session i flows (no holds): the leg's odd ones; the arm's when floor((i + 1) * share) >
    floor(i * share) for share `s.arm_flowing` (0: none, the shipped model; 0.5: the odd ones; 1: all)."""
    if limb == "leg":
        return i % 2 == 1
    return not spliced(s, i) and math.floor((i + 1) * s.arm_flowing + 1e-9) > math.floor(i * s.arm_flowing + 1e-9)


def _session_rows(s: TrainSettings, seed: int, shifts: np.ndarray, union: np.ndarray, limb: str = "arm",
                  splice_bases=()):
    """The variant nets' rows from the training sessions: `x [N, m, F_union]`, labels `[m, 4]`. Leg sessions
    alternate: the odd ones flow (no holds); the arm's flow as `s.arm_flowing` says (`flows`), and are spliced
    from `splice_bases` as `s.arm_spliced` says (`spliced`)."""
    xs, ys = [], []
    for i in range(s.miscut_sessions):
        points, t, meta = _session(limb, SESSION_SEEDS + 100 * seed + i, s.session_s, flows(s, i, limb),
                                   splice_bases if limb == "arm" and spliced(s, i) else None)
        x, y = miscut.session_samples(
            points, t, meta, shifts=shifts, select=union, rng=_rng(seed, 4, i),
            boundary_error=s.boundary_error, n_miscut=s.miscut_per_session, gap=s.miscut_gap,
        )
        xs.append(x)
        ys.append(y)
    if not xs:
        return np.empty((len(shifts), 0, len(union))), np.empty((0, 4), np.int64)
    return np.concatenate(xs, axis=1), np.concatenate(ys)


def _session_weights(labels: np.ndarray, *, n_corpus: int, miscut_weight: float) -> np.ndarray:
    """Sample weights of one factor's session rows: gestures class-balanced (mean 1, like the corpus's
    takes); the mis-cut rows together weigh `miscut_weight` times all well-cut rows."""
    w = np.zeros(len(labels))
    good = labels != miscut.MISCUT
    if good.any():
        w[good] = balanced_weights(labels[good])
    if (~good).any():
        w[~good] = miscut_weight * (n_corpus + good.sum()) / (~good).sum()
    return w


def _check_sessions(s: TrainSettings, seed: int, factors: list[FactorModel], shifts: np.ndarray,
                    union: np.ndarray, limb: str = "arm", splice_bases=()) -> list[dict]:
    """On held-out sessions: the AUC of the least-factor confidence, well-cut against mis-cut candidates
    (`miscut.candidate_auc`), over a seeded sample of candidates rated by the float64 reference. The leg is
    checked on `check_sessions` sessions with holds and as many flowing ones (entries `"flowing"`), and so is an
    arm trained on flowing sessions too (`s.arm_flowing` > 0); an arm trained on spliced sessions too
    (`s.arm_spliced` > 0) also on as many spliced ones (entries `"spliced": true`)."""
    out = []
    m = int(np.abs(shifts).max())
    apart = limb == "leg" or s.arm_flowing > 0
    kinds = [(False, False), *([(True, False)] if apart else []), *([(False, True)] if s.arm_spliced > 0 else [])]
    for flowing, splice in kinds:
        for i in range(s.check_sessions):
            sid = 2 * SESSION_SEEDS + 100 * seed + i
            points, t, meta = _session(limb, sid, s.session_s, flowing, splice_bases if splice else None)
            starts, ends = miscut.check_candidates(t, meta, len(points), rng=_rng(seed, 5, i), per_gesture=4,
                                                   n_random=600, first=2 * m + 8)
            x = np.stack([segment_features(points, starts + ds, ends + de, union) for ds, de in shifts], axis=1)
            least = (numpy_forward(factors, x) / len(shifts)).max(axis=2).min(axis=1)
            entry = {"seed": sid, "auc": round(miscut.candidate_auc(least, starts, ends, t), 4),
                     "n_candidates": int(len(starts))}
            out.append({**entry, **({"flowing": flowing} if apart else {}), **({"spliced": True} if splice else {})})
    return out


def check_auc(check: list[dict]) -> dict[str, float]:
    """The mean mis-cut AUC of a report's check sessions, with holds, flowing and spliced apart."""
    def kind(c: dict) -> str:
        return "spliced" if c.get("spliced") else "flowing" if c.get("flowing") else "holds"

    return {k: round(float(np.mean([c["auc"] for c in check if kind(c) == k])), 4)
            for k in ("holds", "flowing", "spliced") if any(kind(c) == k for c in check)}


class _Clock:
    """Seconds per stage (summed over a stage's repeats) and the progress callback, one tick per step."""

    def __init__(self, progress: Progress | None) -> None:
        self.progress, self.step = progress, 0
        self.timings: dict[str, float] = {}
        self.last = time.perf_counter()

    def tick(self, stage: str) -> None:
        self.step += 1
        now = time.perf_counter()
        self.timings[stage] = self.timings.get(stage, 0.0) + now - self.last
        self.last = now
        if self.progress is not None:
            self.progress(stage, self.step, N_STEPS)


@dataclass
class _Corpus:
    """The takes, normalised, with their exact strokes, labels and the performer split."""

    takes: list[Take]
    points: list[np.ndarray]
    starts: np.ndarray
    ends: np.ndarray
    factor_of: np.ndarray  # the factor each take varied
    methods: np.ndarray  # the stylisation method of each take (train/stylise.py METHODS)
    labels: dict[str, np.ndarray]  # per factor: the take's level, or neutral (1) for a take that varied another
    performers: np.ndarray
    train_mask: np.ndarray
    val_mask: np.ndarray
    test_mask: np.ndarray


def _corpus(s: TrainSettings, seed: int, clock: _Clock, limb: str = "arm", bases=()) -> _Corpus:
    """Step 1 and 2 of docs/model.md: the corpus (the arm's or the leg's), normalised, its labels and the
    performer split. The arm's corpus holds the EMOTE takes and, per `s.methods`, the takes of the other
    stylisation methods on synthetic and (`bases`) real base motions."""
    if limb == "leg":
        takes = generate_leg_corpus(seed=seed, n_performers=s.n_performers)
    else:
        takes = generate_corpus(seed=seed, n_performers=s.n_performers) if "emote" in s.methods else []
        others = tuple(m for m in s.methods if m != "emote")
        if others:
            takes += generate_styled(seed=seed, n_performers=s.n_performers, methods=others, slots=s.method_slots,
                                     real_bases=bases, real_fraction=s.real_fraction)
    clock.tick("corpus")
    points = [np.asarray(normalize_offline(np.asarray(t.points, dtype=np.float64), up_axis="y")) for t in takes]
    clock.tick("normalise")
    factor_of = np.array([t.factor if isinstance(t.factor, str) else FACTORS[int(t.factor)] for t in takes])
    levels = np.array([int(t.level) for t in takes])
    performers = np.array([str(t.performer) for t in takes])
    train_mask, val_mask, test_mask = split_performers(
        performers, seed=seed, test_fraction=s.test_fraction, n_val=s.n_val
    )
    return _Corpus(
        takes=takes, points=points, starts=np.array([t.stroke_start for t in takes]),
        ends=np.array([t.stroke_end for t in takes]), factor_of=factor_of,
        methods=np.array([t.method for t in takes]),
        labels={f: np.where(factor_of == f, levels, 1) for f in FACTORS}, performers=performers,
        train_mask=train_mask, val_mask=val_mask, test_mask=test_mask,
    )  # fmt: skip


@dataclass
class _Variants:
    """The feature rows of the union of the selected features that the variant nets train and are scored on."""

    union: np.ndarray  # the selected features' indices into feature_names(), sorted
    shifts: np.ndarray  # [N, 2]
    x_var: np.ndarray  # [takes, N, F_union]: every take's exact stroke moved by each shift
    x_var_pert: np.ndarray  # [test takes, N, F_union]: the test takes' perturbed strokes moved by each shift
    x_pert_all: np.ndarray  # [takes, F_union]: every take's perturbed stroke
    x_var_train: np.ndarray  # [train takes, N, F_union]: net k's training rows (its shift plus an error)
    x_sess: np.ndarray  # [N, m, F_union]: the training sessions' gestures and mis-cut candidates
    y_sess: np.ndarray  # [m, 4]
    clipped: dict  # the counters of segments clipped to the valid frames
    clipped_error: dict


def _variant_features(s: TrainSettings, seed: int, c: _Corpus, selected: dict[str, np.ndarray],
                      limb: str = "arm", splice_bases=()) -> _Variants:
    """Steps 9 and 10: the variant features of every take, the perturbed held-out ones and the sessions' rows."""
    union = np.array(sorted(set(np.concatenate(list(selected.values())).tolist())), dtype=np.int64)
    shifts = shift_grid(s.max_shift)
    points, starts, ends = c.points, c.starts, c.ends
    clip_var: dict = {}
    # variant features of every take's exact stroke, and of a perturbed stroke for the test performers
    pert = _rng(seed, 2).integers(-s.perturb, s.perturb + 1, size=(len(points), 2))
    x_var = np.stack([
        segment_features(p, a + shifts[:, 0], b + shifts[:, 1], union, clip_var) for p, a, b in zip(points, starts, ends)
    ])  # [takes, N, F_union]
    x_var_pert = np.stack([
        segment_features(points[i], starts[i] + pert[i, 0] + shifts[:, 0], ends[i] + pert[i, 1] + shifts[:, 1], union)
        for i in np.flatnonzero(c.test_mask)
    ])
    x_pert_all = np.stack([
        segment_features(p, [a + d[0]], [b + d[1]], union)[0] for p, a, b, d in zip(points, starts, ends, pert)
    ])
    train_idx = np.flatnonzero(c.train_mask)
    clip_err: dict = {}
    if s.boundary_error > 0:  # net k's training segments: its shift plus a boundary error, one per (take, net)
        err = _rng(seed, 3).integers(-s.boundary_error, s.boundary_error + 1, size=(len(train_idx), len(shifts), 2))
        x_var_train = np.stack([
            segment_features(points[i], starts[i] + shifts[:, 0] + d[:, 0], ends[i] + shifts[:, 1] + d[:, 1], union, clip_err)
            for i, d in zip(train_idx, err)
        ])
    else:
        x_var_train = x_var[train_idx]
    x_sess, y_sess = _session_rows(s, seed, shifts, union, limb, splice_bases)
    return _Variants(union, shifts, x_var, x_var_pert, x_pert_all, x_var_train, x_sess, y_sess, clip_var, clip_err)


def _fit_variants(s: TrainSettings, g: int, f: str, c: _Corpus, v: _Variants, cols: np.ndarray, mean, scale, comp,
                  net: MLP, l2: float) -> FactorModel:
    """Step 9: factor f's N variant nets, warm-started from its static net, on the corpus and session rows."""
    y = c.labels[f]
    z_var = np.swapaxes(((v.x_var_train[:, :, cols] - mean) / scale) @ comp, 0, 1)  # [N, m, P]
    init = MLP(*(np.repeat(a, len(v.shifts), axis=0) for a in (net.w1, net.b1, net.w2, net.b2)))
    w, t = balanced_weights(y[c.train_mask]), one_hot(y[c.train_mask])
    if len(v.y_sess) and f in s.miscut_factors:
        z_var = np.concatenate([z_var, ((v.x_sess[:, :, cols] - mean) / scale) @ comp], axis=1)
        w_sess = _session_weights(v.y_sess[:, g], n_corpus=len(w), miscut_weight=s.miscut_weight)
        w, t = np.concatenate([w, w_sess]), np.concatenate([t, miscut.targets(v.y_sess[:, g])])
    nets = fit_mlp(z_var, t, init=init, l2=l2, sample_weight=w, max_iter=s.variant_iter)
    return FactorModel(cols, mean, scale, comp, nets)


def _evaluate(f: str, c: _Corpus, v: _Variants, fm: FactorModel, net: MLP, k0: int) -> dict[str, float]:
    """One factor's row of the accuracy tables (balanced accuracies; the last on its own takes only)."""
    y, cols, tr = c.labels[f], fm.columns, c.train_mask
    test_idx = np.flatnonzero(c.test_mask)
    yt = y[test_idx]
    x_pert = v.x_pert_all[test_idx]

    def static(x: np.ndarray) -> np.ndarray:
        return _static_predict(fm.mean, fm.scale, fm.components, net, x)

    return {
        "static_train": balanced_accuracy(static(v.x_var[tr][:, k0][:, cols]), y[tr]),
        "static_test": balanced_accuracy(static(v.x_var[test_idx][:, k0][:, cols]), yt),
        "static_test_perturbed": balanced_accuracy(static(x_pert[:, cols]), yt),
        "variant_train": balanced_accuracy(_predict_sum(fm, v.x_var[tr]), y[tr]),
        "variant_test": balanced_accuracy(_predict_sum(fm, v.x_var[test_idx]), yt),
        "variant_test_perturbed": balanced_accuracy(_predict_sum(fm, v.x_var_pert), yt),
        "own_variant_test_perturbed": float(np.mean((_predict_sum(fm, v.x_var_pert) == yt)[c.factor_of[test_idx] == f])),
    }


def _lomo(s: TrainSettings, f: str, c: _Corpus, x_sel: np.ndarray, rep: FactorReport, seed: int) -> dict:
    """Leave-one-method-out (issue #17): per method m, factor f's static net (the full model's selected
    features, hidden size and weight decay; its standardisation and PCA refitted) trained on the training
    performers' takes of every other method and scored on the held-out performers' takes of m: balanced
    accuracy, and Spearman rho of (P(condensing) - P(indulging)) against the level."""
    y = c.labels[f]
    out: dict = {}
    for m in sorted(set(c.methods.tolist()), key=list(s.methods).index):
        fit, test = c.train_mask & (c.methods != m), c.test_mask & (c.methods == m)
        mean, scale = _standardise_fit(x_sel[fit])
        comp = pca_components((x_sel[fit] - mean) / scale, s.pca_variance)
        z = ((x_sel - mean) / scale) @ comp
        net = fit_mlp(z[fit], one_hot(y[fit]), n_hidden=rep.n_hidden, l2=rep.l2, sample_weight=balanced_weights(y[fit]),
                      max_iter=s.max_iter, seed=seed + 1)
        prob = net.predict(z[test])[0]
        rho = spearmanr(prob[:, 2] - prob[:, 0], y[test]).statistic
        out[m] = {"balanced_accuracy": balanced_accuracy(np.argmax(prob, axis=-1), y[test]),
                  "spearman": float(rho) if np.isfinite(rho) else 0.0, "n_test": int(test.sum()),
                  "n_train": int(fit.sum())}
    return out


@one_blas_thread
def train(*, seed: int = 0, quick: bool = False, progress: Progress | None = None, settings: TrainSettings | None = None,
          limb: str = "arm", bases=(), splice_bases=()) -> TrainResult:
    """Train the Effort ensemble from the generated corpus of `limb` ("arm": the shipped effort.onnx; "leg":
    effort-leg.onnx); deterministic for a given seed, machine and `bases` (the real base motions of the
    arm's other stylisation methods, `livelaban.train.realdata.real_bases`; none: synthetic bases only) and
    `splice_bases` (the real pieces of the arm's spliced sessions, needed when `arm_spliced` > 0)."""
    if limb not in LIMBS:
        raise ValueError(f"limb must be one of {LIMBS}, got {limb!r}")
    s = settings or (QUICK if quick else FULL)
    if not set(s.miscut_factors) <= set(FACTORS):
        raise ValueError(f"miscut_factors must name factors of {FACTORS}, got {s.miscut_factors!r}")
    if not 0.0 <= s.arm_flowing <= 1.0:
        raise ValueError(f"arm_flowing must be a share in [0, 1], got {s.arm_flowing!r}")
    if not 0.0 <= s.arm_spliced <= 1.0 or (s.arm_spliced > 0 and (limb == "leg" or not len(splice_bases))):
        raise ValueError(f"arm_spliced must be a share in [0, 1] of the arm's sessions, with real pieces to splice "
                         f"(splice_bases), got {s.arm_spliced!r} for the {limb} and {len(splice_bases)} pieces")
    if limb == "leg" and s.arm_flowing > 0:
        raise ValueError("arm_flowing is the arm's: the leg's training sessions always alternate")
    clock = _Clock(progress)
    c = _corpus(s, seed, clock, limb, bases)
    names = feature_names()
    clip_static: dict = {}
    x_all = np.concatenate([segment_features(p, [a], [b], None, clip_static) for p, a, b in zip(c.points, c.starts, c.ends)])
    usable = np.flatnonzero(np.all(np.isfinite(x_all), axis=0) & (np.ptp(x_all, axis=0) > 0))
    clock.tick("features")
    selected, reports = {}, {}
    for g, f in enumerate(FACTORS):
        selected[f], reports[f] = select_factor(x_all, c.labels[f], c.train_mask & ~c.val_mask, c.val_mask,
                                                settings=s, seed=seed * 10 + g, names=names, usable=usable)
        clock.tick(f"select {f}")
    v = _variant_features(s, seed, c, selected, limb, splice_bases)
    clock.tick("variant features")
    k0 = int(np.flatnonzero((v.shifts[:, 0] == 0) & (v.shifts[:, 1] == 0))[0])
    pos = {col: i for i, col in enumerate(v.union.tolist())}
    factor_models, table, lomo = [], {}, {}
    for g, f in enumerate(FACTORS):
        cols = np.array([pos[col] for col in selected[f]], dtype=np.int64)
        mean, scale, comp, net, l2 = fit_factor(
            v.x_var[:, k0][:, cols], c.labels[f], c.train_mask, c.val_mask, settings=s, seed=seed * 10 + g,
            rep=reports[f], x_val=v.x_pert_all[c.val_mask][:, cols],
        )
        clock.tick(f"net {f}")
        factor_models.append(_fit_variants(s, g, f, c, v, cols, mean, scale, comp, net, l2))
        clock.tick(f"variants {f}")
        table[f] = _evaluate(f, c, v, factor_models[-1], net, k0)
        if len(set(c.methods.tolist())) > 1:
            lomo[f] = _lomo(s, f, c, v.x_var[:, k0][:, cols], reports[f], seed * 10 + g)
        clock.tick(f"evaluate {f}")
    table["average"] = {k: float(np.mean([table[f][k] for f in FACTORS])) for k in table[FACTORS[0]]}
    check = _check_sessions(s, seed, factor_models, v.shifts, v.union, limb, splice_bases)
    clock.tick("check sessions")
    report = _report(s, seed, quick, c, v, table, check, reports, n_usable=len(usable), clip_static=clip_static)
    if lomo:
        report["leave_one_method_out"] = lomo
        report["methods"] = {m: int(np.sum(c.methods == m)) for m in dict.fromkeys(c.methods.tolist())}
        report["real_bases"] = sorted({t.base for t in c.takes if t.method != "emote" and t.primitive < 0})
    if limb == "leg":  # the arm's report keeps its keys; a missing "limb" means the arm
        report = {"limb": limb, **report, "check_auc": check_auc(check)}
    elif s.arm_flowing > 0 or s.arm_spliced > 0:  # an arm trained on other sessions too: its check, kind by kind
        report["check_auc"] = check_auc(check)
    model = _export(factor_models, v, reports, table, seed=seed, quick=quick, limb=limb)
    clock.tick("export")
    report["timings_s"] = {k: round(t, 2) for k, t in clock.timings.items()}
    report["train_time_s"] = round(sum(clock.timings.values()), 2)
    report["model_bytes"] = len(model)
    report["blas_threads"] = blas_threads()
    return TrainResult(model=model, factors=factor_models, feature_index=v.union, report=report)


def _report(s: TrainSettings, seed: int, quick: bool, c: _Corpus, v: _Variants, table: dict, check: list[dict],
            reports: dict[str, FactorReport], *, n_usable: int, clip_static: dict) -> dict:
    """The report JSON (docs/model.md's tables come from it), without the timings."""
    return {
        "seed": seed,
        "quick": quick,
        "settings": asdict(s),
        "n_takes": len(c.takes),
        "n_performers": int(len(np.unique(c.performers))),
        "n_train_takes": int(c.train_mask.sum()),
        "n_test_takes": int(c.test_mask.sum()),
        "test_performers": sorted(np.unique(c.performers[c.test_mask]).tolist()),
        "clipped_static": clip_static,
        "clipped_variants": v.clipped,
        "clipped_variants_error": v.clipped_error,
        "n_features_total": len(feature_names()),
        "n_features_usable": int(n_usable),
        "n_features_union": int(len(v.union)),
        "accuracy": table,
        "n_session_rows": {"gestures": int(np.sum(v.y_sess[:, 0] != miscut.MISCUT)),
                           "miscut": int(np.sum(v.y_sess[:, 0] == miscut.MISCUT))},
        **({"flowing_sessions": [i for i in range(s.miscut_sessions) if flows(s, i)]} if s.arm_flowing > 0 else {}),
        **({"spliced_sessions": [i for i in range(s.miscut_sessions) if spliced(s, i)]} if s.arm_spliced > 0 else {}),
        "check_sessions": check,
        "factors": {f: asdict(reports[f]) for f in FACTORS},
    }


def _export(factor_models: list[FactorModel], v: _Variants, reports: dict[str, FactorReport], table: dict, *,
            seed: int, quick: bool, limb: str = "arm") -> bytes:
    """Step 11: the ONNX bytes, with the accuracy table and the sizes per factor in the metadata (and
    `"limb": "leg"` for the leg; the arm's metadata has no "limb", so that its bytes stay the shipped ones)."""
    names = feature_names()
    accuracy = {k: round(val, 4) for k, val in table["average"].items()}
    accuracy.update({f"{f}_{k}": round(val, 4) for f in FACTORS for k, val in table[f].items()})
    return build_ensemble(
        factor_models,
        feature_names=[names[i] for i in v.union],
        feature_index=v.union,
        shifts=v.shifts,
        seed=seed,
        accuracy=accuracy,
        extra={"quick": quick, "inputs": {f: [reports[f].n_inputs, reports[f].n_pca, reports[f].n_hidden] for f in FACTORS},
               **({"limb": limb} if limb != "arm" else {})},
    )
