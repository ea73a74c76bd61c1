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
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np

from livelaban.output.events import FACTORS
from livelaban.train import miscut
from livelaban.train.export import (
    FactorModel,
    build_ensemble,
    numpy_forward,
    shift_grid,
)
from livelaban.train.mlp import MLP, balanced_weights, fit_mlp, one_hot
from livelaban.train.saliency import ranked_saliency

Progress = Callable[[str, int, int], None]
SESSION_SEEDS = 10_000  # training session i: SESSION_SEEDS + 100 * seed + i; check session i: 2 * SESSION_SEEDS + ...


@dataclass(frozen=True)
class TrainSettings:
    """Sizes of one training run (`FULL` and `QUICK` are the two used)."""

    n_performers: int = 16
    test_fraction: float = 0.25
    n_val: int = 3
    max_shift: int = 5
    perturb: int = 5
    saliency_restarts: int = 5
    saliency_hidden: int = 10
    saliency_iter: int = 150
    curve_counts: tuple[int, ...] = (5, 10, 15, 20, 30, 40, 50, 60, 80, 100, 120, 150)
    curve_restarts: int = 2
    curve_hidden: int = 10
    curve_iter: int = 200
    pca_variance: float = 0.95
    wide_hidden: int = 24
    hidden_variance: float = 0.95
    max_iter: int = 500
    variant_iter: int = 200
    l2_grid: tuple[float, ...] = (1e-3, 1e-2, 3e-2)
    boundary_error: int = 5  # variant net k trains on its shift plus an error in +-this per boundary (0: the paper)
    miscut_sessions: int = 8  # sessions whose gestures and mis-cut candidates the variant nets also see (0: the paper)
    miscut_per_session: int = 120  # mis-cut candidates per session and net
    miscut_gap: int = 8  # a candidate with an end more than this many frames from every transition is mis-cut
    miscut_weight: float = 0.3  # the mis-cut rows' total weight, relative to the well-cut rows'
    miscut_factors: tuple[str, ...] = ("space", "time", "weight", "flow")  # the factors whose nets see them
    check_sessions: int = 2  # held-out sessions on which the report measures the candidates' confidence AUC
    session_s: float = 75.0  # length of each of those sessions
    l2: float = 1e-3
    saliency_l2: float = 1e-2


FULL = TrainSettings()
QUICK = TrainSettings(
    n_performers=3,
    n_val=1,
    max_shift=1,
    saliency_restarts=1,
    saliency_iter=40,
    curve_counts=(10, 40),
    curve_restarts=1,
    curve_iter=60,
    wide_hidden=8,
    max_iter=150,
    variant_iter=60,
    l2_grid=(1e-3,),
    miscut_sessions=1,
    miscut_per_session=20,
    check_sessions=1,
    session_s=20.0,
)


@dataclass
class FactorReport:
    """What the selection steps found for one factor."""

    n_candidates: int
    saliency_sorted: list[float]
    curve_counts: list[int]
    curve_accuracy: list[float]
    n_inputs: int
    n_pca: int
    n_hidden: int
    hidden_spectrum: list[float]
    top_features: list[str]
    l2: float = 0.0
    l2_scores: list[float] = field(default_factory=list)


@dataclass
class TrainResult:
    """The ensemble's bytes, its parts and the report (Table 4, curves, sizes, timings)."""

    model: bytes
    factors: list[FactorModel]
    feature_index: np.ndarray
    report: dict = field(default_factory=dict)


def _rng(seed: int, *tags: int) -> np.random.Generator:
    return np.random.default_rng([seed, *tags])


def balanced_accuracy(pred: np.ndarray, labels: np.ndarray, n_classes: int = 3) -> float:
    """Mean over the present classes of the fraction of that class predicted right."""
    recalls = [np.mean(pred[labels == k] == k) for k in range(n_classes) if np.any(labels == k)]
    return float(np.mean(recalls))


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


def _standardise_fit(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mean = x.mean(axis=0)
    scale = x.std(axis=0)
    return mean, np.where(scale > 1e-12 * np.maximum(1.0, np.abs(mean)), scale, 1.0)


def pca_components(z: np.ndarray, variance: float) -> np.ndarray:
    """Whitened PCA projection [D, P] of standardised `z` [m, D], P = fewest components reaching `variance`."""
    zc = z - z.mean(axis=0)
    _, sv, vt = np.linalg.svd(zc, full_matrices=False)
    var = sv**2 / max(len(z) - 1, 1)
    frac = np.cumsum(var) / var.sum()
    p = int(np.searchsorted(frac, variance) + 1)
    comp = vt[:p].T / np.sqrt(var[:p])
    # fix each component's sign (largest loading positive) so runs agree across BLAS builds
    signs = np.sign(comp[np.argmax(np.abs(comp), axis=0), np.arange(p)])
    return comp * signs


def hidden_size(net: MLP, variance: float) -> tuple[int, np.ndarray]:
    """Hidden units needed: components of the hidden units' incoming weight vectors reaching `variance`."""
    w = net.w1[0].T  # [H, D]: one row per hidden unit
    sv = np.linalg.svd(w - w.mean(axis=0), compute_uv=False)
    frac = np.cumsum(sv**2) / np.sum(sv**2)
    return int(np.searchsorted(frac, variance) + 1), frac


def select_factor(
    x: np.ndarray,
    labels: np.ndarray,
    fit_mask: np.ndarray,
    val_mask: np.ndarray,
    *,
    settings: TrainSettings,
    seed: int,
    names: list[str] | None = None,
    usable: np.ndarray | None = None,
) -> tuple[np.ndarray, FactorReport]:
    """Saliency over all usable columns of `x`, then the Fig. 4 curve on validation performers.

    Returns the selected column indices (most salient first) and the report. `fit_mask` are the training
    takes without the validation performers.
    """
    s = settings
    usable = np.arange(x.shape[1]) if usable is None else usable
    xf, yf = x[fit_mask][:, usable], labels[fit_mask]
    w = balanced_weights(yf)
    sal, order = ranked_saliency(
        xf, one_hot(yf), n_hidden=s.saliency_hidden, restarts=s.saliency_restarts, l2=s.saliency_l2,
        sample_weight=w, max_iter=s.saliency_iter, seed=seed,
    )
    ranked = usable[order]
    counts = [c for c in s.curve_counts if c <= len(ranked)] or [len(ranked)]
    curve = []
    xv, yv = x[val_mask], labels[val_mask]
    for j, c in enumerate(counts):
        cols = ranked[:c]
        mean, scale = _standardise_fit(x[fit_mask][:, cols])
        nets = fit_mlp(
            (x[fit_mask][:, cols] - mean) / scale, one_hot(yf), n_hidden=s.curve_hidden, n_nets=s.curve_restarts,
            l2=s.l2, sample_weight=w, max_iter=s.curve_iter, seed=seed * 1000 + j,
        )
        pred = np.argmax(nets.predict((xv[:, cols] - mean) / scale), axis=-1)
        curve.append(float(np.mean([balanced_accuracy(p, yv) for p in pred])))
    best = int(np.argmax(curve))  # the apex (the first, fewest inputs, on a tie)
    n_inputs = counts[best]
    rep = FactorReport(
        n_candidates=int(len(usable)),
        saliency_sorted=[float(v) for v in sal[order][:300]],
        curve_counts=counts,
        curve_accuracy=curve,
        n_inputs=n_inputs,
        n_pca=0,
        n_hidden=0,
        hidden_spectrum=[],
        top_features=[names[i] for i in ranked[:10]] if names else [],
    )
    return ranked[:n_inputs], rep


def fit_factor(
    x_sel: np.ndarray,
    labels: np.ndarray,
    train_mask: np.ndarray,
    val_mask: np.ndarray,
    *,
    settings: TrainSettings,
    seed: int,
    rep: FactorReport,
    x_val: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, MLP, float]:
    """Standardise + PCA on the training takes' static features, size the hidden layer, pick the weight
    decay on the validation performers (their features `x_val`, default the static ones; the pipeline
    passes boundaries perturbed by up to +-5 frames), train the static net on all training performers.

    Returns (mean, scale, components, net, l2).
    """
    s = settings
    xt, yt = x_sel[train_mask], labels[train_mask]
    mean, scale = _standardise_fit(xt)
    comp = pca_components((xt - mean) / scale, s.pca_variance)
    z = ((x_sel - mean) / scale) @ comp
    w = balanced_weights(yt)
    wide = fit_mlp(z[train_mask], one_hot(yt), n_hidden=s.wide_hidden, l2=s.l2, sample_weight=w,
                   max_iter=s.max_iter, seed=seed)
    n_hidden, spectrum = hidden_size(wide, s.hidden_variance)
    fit = train_mask & ~val_mask
    scores = []
    for l2 in s.l2_grid:
        if len(s.l2_grid) == 1:
            scores.append(0.0)
            break
        net = fit_mlp(z[fit], one_hot(labels[fit]), n_hidden=n_hidden, l2=l2, sample_weight=balanced_weights(labels[fit]),
                      max_iter=s.max_iter, seed=seed + 1)
        zv = z[val_mask] if x_val is None else ((x_val - mean) / scale) @ comp
        scores.append(balanced_accuracy(np.argmax(net.predict(zv)[0], axis=-1), labels[val_mask]))
    l2 = s.l2_grid[int(np.argmax(scores))]
    net = fit_mlp(z[train_mask], one_hot(yt), n_hidden=n_hidden, l2=l2, sample_weight=w, max_iter=s.max_iter,
                  seed=seed + 1)
    rep.n_pca, rep.n_hidden, rep.hidden_spectrum = comp.shape[1], n_hidden, [float(v) for v in spectrum]
    rep.l2, rep.l2_scores = l2, [float(v) for v in scores]
    return mean, scale, comp, net, l2


def valid_range(n_frames: int) -> tuple[int, int]:
    """First and last frame of a take whose kinematics rows are complete (the filters' support)."""
    from livelaban.effort import kinematics

    return kinematics.BACK - 1, n_frames - kinematics.LAG - 1


def segment_features(points, starts, ends, select, counter: dict | None = None) -> np.ndarray:
    """Features [len(starts), len(select)] of one normalised take's segments, clipped to its valid frames.

    `counter["clipped"]` counts the segments whose start or end had to be clipped (too few rest frames).
    """
    from livelaban.effort.features import batch_features

    lo, hi = valid_range(len(points))
    starts, ends = np.asarray(starts), np.asarray(ends)
    s = np.clip(starts, lo, hi - 1)
    e = np.clip(ends, s + 1, hi)
    if counter is not None:
        counter["clipped"] = counter.get("clipped", 0) + int(np.sum((s != starts) | (e != ends)))
        counter["segments"] = counter.get("segments", 0) + len(s)
    return np.asarray(batch_features(points, s, e, select=select), dtype=np.float64)


def _predict_sum(fm: FactorModel, x_var: np.ndarray) -> np.ndarray:
    """Arg-max classes [B] of the summed variant outputs; `x_var` [B, N, F_union]."""
    return np.argmax(numpy_forward([fm], x_var)[:, 0], axis=-1)


def _static_predict(mean, scale, comp, net: MLP, x: np.ndarray) -> np.ndarray:
    return np.argmax(net.predict(((x - mean) / scale) @ comp)[0], axis=-1)


def _session_rows(s: TrainSettings, seed: int, shifts: np.ndarray, union: np.ndarray):
    """The variant nets' rows from the training sessions: `x [N, m, F_union]`, labels `[m, 4]`."""
    from livelaban.train.session import session_points, transitions

    xs, ys = [], []
    for i in range(s.miscut_sessions):
        points, strokes, meta = session_points(SESSION_SEEDS + 100 * seed + i, duration_s=s.session_s)
        x, y = miscut.session_samples(
            points, transitions(strokes), meta, shifts=shifts, select=union, rng=_rng(seed, 4, i),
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
                    union: np.ndarray) -> list[dict]:
    """On held-out sessions: the AUC of the least-factor confidence, well-cut against mis-cut candidates
    (`miscut.candidate_auc`), over a seeded sample of candidates rated by the float64 reference."""
    from livelaban.train.session import session_points, transitions

    out = []
    m = int(np.abs(shifts).max())
    for i in range(s.check_sessions):
        sid = 2 * SESSION_SEEDS + 100 * seed + i
        points, strokes, meta = session_points(sid, duration_s=s.session_s)
        t = transitions(strokes)
        starts, ends = miscut.check_candidates(t, meta, len(points), rng=_rng(seed, 5, i), per_gesture=4,
                                               n_random=600, first=2 * m + 8)
        x = np.stack([segment_features(points, starts + ds, ends + de, union) for ds, de in shifts], axis=1)
        least = (numpy_forward(factors, x) / len(shifts)).max(axis=2).min(axis=1)
        out.append({"seed": sid, "auc": round(miscut.candidate_auc(least, starts, ends, t), 4),
                    "n_candidates": int(len(starts))})
    return out


def train(*, seed: int = 0, quick: bool = False, progress: Progress | None = None, settings: TrainSettings | None = None) -> TrainResult:
    """Train the Effort ensemble from the generated corpus; deterministic for a given seed and machine."""
    from livelaban.capture.normalize import normalize_offline
    from livelaban.effort.features import feature_names
    from livelaban.train.corpus import generate_corpus

    s = settings or (QUICK if quick else FULL)
    if not set(s.miscut_factors) <= set(FACTORS):
        raise ValueError(f"miscut_factors must name factors of {FACTORS}, got {s.miscut_factors!r}")
    clock = time.perf_counter()
    timings: dict[str, float] = {}
    n_steps = 6 + 4 * 4
    step = 0

    def tick(stage: str) -> None:
        nonlocal step, clock
        step += 1
        now = time.perf_counter()
        timings[stage] = timings.get(stage, 0.0) + now - clock
        clock = now
        if progress is not None:
            progress(stage, step, n_steps)

    takes = generate_corpus(seed=seed, n_performers=s.n_performers)
    tick("corpus")
    points = [np.asarray(normalize_offline(np.asarray(t.points, dtype=np.float64), up_axis="y")) for t in takes]
    starts = np.array([t.stroke_start for t in takes])
    ends = np.array([t.stroke_end for t in takes])
    tick("normalise")

    names = feature_names()
    clip_static: dict = {}
    clip_var: dict = {}
    x_all = np.concatenate([segment_features(p, [a], [b], None, clip_static) for p, a, b in zip(points, starts, ends)])
    usable = np.flatnonzero(np.all(np.isfinite(x_all), axis=0) & (np.ptp(x_all, axis=0) > 0))
    tick("features")

    factor_of = [t.factor if isinstance(t.factor, str) else FACTORS[int(t.factor)] for t in takes]
    levels = np.array([int(t.level) for t in takes])
    labels = {f: np.where(np.array(factor_of) == f, levels, 1) for f in FACTORS}
    performers = np.array([str(t.performer) for t in takes])
    train_mask, val_mask, test_mask = split_performers(
        performers, seed=seed, test_fraction=s.test_fraction, n_val=s.n_val
    )
    fit_mask = train_mask & ~val_mask

    selected, reports = {}, {}
    for g, f in enumerate(FACTORS):
        selected[f], reports[f] = select_factor(
            x_all, labels[f], fit_mask, val_mask, settings=s, seed=seed * 10 + g, names=names, usable=usable
        )
        tick(f"select {f}")

    union = np.array(sorted(set(np.concatenate(list(selected.values())).tolist())), dtype=np.int64)
    pos = {c: i for i, c in enumerate(union.tolist())}
    shifts = shift_grid(s.max_shift)
    # variant features of every take's exact stroke, and of a perturbed stroke for the test performers
    pert = _rng(seed, 2).integers(-s.perturb, s.perturb + 1, size=(len(takes), 2))
    x_var = np.stack([
        segment_features(p, a + shifts[:, 0], b + shifts[:, 1], union, clip_var) for p, a, b in zip(points, starts, ends)
    ])  # [takes, N, F_union]
    test_idx = np.flatnonzero(test_mask)
    x_var_pert = np.stack([
        segment_features(points[i], starts[i] + pert[i, 0] + shifts[:, 0], ends[i] + pert[i, 1] + shifts[:, 1], union)
        for i in test_idx
    ])
    x_pert_all = np.stack([
        segment_features(p, [a + d[0]], [b + d[1]], union)[0] for p, a, b, d in zip(points, starts, ends, pert)
    ])
    x_pert = x_pert_all[test_idx]
    train_idx = np.flatnonzero(train_mask)
    clip_err: dict = {}
    if s.boundary_error > 0:  # net k's training segments: its shift plus a boundary error, one per (take, net)
        err = _rng(seed, 3).integers(-s.boundary_error, s.boundary_error + 1, size=(len(train_idx), len(shifts), 2))
        x_var_train = np.stack([
            segment_features(points[i], starts[i] + shifts[:, 0] + d[:, 0], ends[i] + shifts[:, 1] + d[:, 1], union, clip_err)
            for i, d in zip(train_idx, err)
        ])
    else:
        x_var_train = x_var[train_idx]
    x_sess, y_sess = _session_rows(s, seed, shifts, union)
    tick("variant features")
    k0 = int(np.flatnonzero((shifts[:, 0] == 0) & (shifts[:, 1] == 0))[0])

    factor_models, table = [], {}
    for g, f in enumerate(FACTORS):
        cols = np.array([pos[c] for c in selected[f]], dtype=np.int64)
        y = labels[f]
        mean, scale, comp, net, l2 = fit_factor(
            x_var[:, k0][:, cols], y, train_mask, val_mask, settings=s, seed=seed * 10 + g, rep=reports[f],
            x_val=x_pert_all[val_mask][:, cols],
        )
        tick(f"net {f}")
        z_var = np.swapaxes(((x_var_train[:, :, cols] - mean) / scale) @ comp, 0, 1)  # [N, m, P]
        init = MLP(*(np.repeat(a, len(shifts), axis=0) for a in (net.w1, net.b1, net.w2, net.b2)))
        w, t = balanced_weights(y[train_mask]), one_hot(y[train_mask])
        if len(y_sess) and f in s.miscut_factors:
            z_var = np.concatenate([z_var, ((x_sess[:, :, cols] - mean) / scale) @ comp], axis=1)
            w_sess = _session_weights(y_sess[:, g], n_corpus=len(w), miscut_weight=s.miscut_weight)
            w, t = np.concatenate([w, w_sess]), np.concatenate([t, miscut.targets(y_sess[:, g])])
        nets = fit_mlp(z_var, t, init=init, l2=l2, sample_weight=w, max_iter=s.variant_iter)
        fm = FactorModel(cols, mean, scale, comp, nets)
        factor_models.append(fm)
        tick(f"variants {f}")
        yt = y[test_idx]
        table[f] = {
            "static_train": balanced_accuracy(_static_predict(mean, scale, comp, net, x_var[train_mask][:, k0][:, cols]), y[train_mask]),
            "static_test": balanced_accuracy(_static_predict(mean, scale, comp, net, x_var[test_idx][:, k0][:, cols]), yt),
            "static_test_perturbed": balanced_accuracy(_static_predict(mean, scale, comp, net, x_pert[:, cols]), yt),
            "variant_train": balanced_accuracy(_predict_sum(fm, x_var[train_mask]), y[train_mask]),
            "variant_test": balanced_accuracy(_predict_sum(fm, x_var[test_idx]), yt),
            "variant_test_perturbed": balanced_accuracy(_predict_sum(fm, x_var_pert), yt),
            "own_variant_test_perturbed": float(np.mean(
                (_predict_sum(fm, x_var_pert) == yt)[np.array(factor_of)[test_idx] == f]
            )),
        }
        tick(f"evaluate {f}")
    table["average"] = {k: float(np.mean([table[f][k] for f in FACTORS])) for k in table[FACTORS[0]]}
    check = _check_sessions(s, seed, factor_models, shifts, union)
    tick("check sessions")

    report = {
        "seed": seed,
        "quick": quick,
        "settings": asdict(s),
        "n_takes": len(takes),
        "n_performers": int(len(np.unique(performers))),
        "n_train_takes": int(train_mask.sum()),
        "n_test_takes": int(test_mask.sum()),
        "test_performers": sorted(np.unique(performers[test_mask]).tolist()),
        "clipped_static": clip_static,
        "clipped_variants": clip_var,
        "clipped_variants_error": clip_err,
        "n_features_total": len(names),
        "n_features_usable": int(len(usable)),
        "n_features_union": int(len(union)),
        "accuracy": table,
        "n_session_rows": {"gestures": int(np.sum(y_sess[:, 0] != miscut.MISCUT)),
                           "miscut": int(np.sum(y_sess[:, 0] == miscut.MISCUT))},
        "check_sessions": check,
        "factors": {f: asdict(reports[f]) for f in FACTORS},
    }
    accuracy = {k: round(v, 4) for k, v in table["average"].items()}
    accuracy.update({f"{f}_{k}": round(v, 4) for f in FACTORS for k, v in table[f].items()})
    model = build_ensemble(
        factor_models,
        feature_names=[names[i] for i in union],
        feature_index=union,
        shifts=shifts,
        seed=seed,
        accuracy=accuracy,
        extra={"quick": quick, "inputs": {f: [reports[f].n_inputs, reports[f].n_pca, reports[f].n_hidden] for f in FACTORS}},
    )
    tick("export")
    report["timings_s"] = {k: round(v, 2) for k, v in timings.items()}
    report["train_time_s"] = round(sum(timings.values()), 2)
    report["model_bytes"] = len(model)
    return TrainResult(model=model, factors=factor_models, feature_index=union, report=report)


def plot_report(report: dict, directory) -> list:
    """Write the saliency plot (paper Fig. 3) and the accuracy-vs-inputs curve (Fig. 4) as PNGs; return paths."""
    from pathlib import Path

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    fig, ax = plt.subplots(figsize=(6, 3.2), dpi=100)
    for f in FACTORS:
        ax.semilogy(report["factors"][f]["saliency_sorted"], label=f)
    ax.set_xlabel("feature rank")
    ax.set_ylabel("saliency (share of total)")
    ax.set_title("Ruck saliency, sorted (cf. paper Fig. 3)")
    ax.legend()
    fig.tight_layout()
    paths.append(directory / "model-saliency.png")
    fig.savefig(paths[-1])
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 3.2), dpi=100)
    for f in FACTORS:
        fr = report["factors"][f]
        (line,) = ax.plot(fr["curve_counts"], fr["curve_accuracy"], marker=".", label=f)
        ax.plot([fr["n_inputs"]], [fr["curve_accuracy"][fr["curve_counts"].index(fr["n_inputs"])]], "o",
                color=line.get_color(), mfc="none", ms=10)
    ax.set_xlabel("number of most salient inputs")
    ax.set_ylabel("validation balanced accuracy")
    ax.set_title("Accuracy vs inputs; circles: chosen (cf. paper Fig. 4)")
    ax.legend()
    fig.tight_layout()
    paths.append(directory / "model-fig4.png")
    fig.savefig(paths[-1])
    plt.close(fig)
    return paths


def report_tables(report: dict) -> str:
    """The report as markdown: the paper's Table 4 layout, the perturbation check, inputs per factor."""
    acc = report["accuracy"]
    rows = [*FACTORS, "average"]
    pct = lambda v: f"{100 * v:.1f} %"  # noqa: E731
    def accuracy_table(heads: list[str], keys: list[str]) -> list[str]:
        lines = ["| factor | " + " | ".join(heads) + " |", "|---" * (len(heads) + 1) + "|"]
        return lines + [f"| {r} | " + " | ".join(pct(acc[r][k]) for k in keys) + " |" for r in rows]

    out = accuracy_table(["static, training", "static, held-out", "variant, training", "variant, held-out"],
                         ["static_train", "static_test", "variant_train", "variant_test"])
    out += [""] + accuracy_table(
        ["static, held-out exact", "static, held-out ±5", "variant, held-out exact", "variant, held-out ±5",
         "variant ±5, own takes only"],
        ["static_test", "static_test_perturbed", "variant_test", "variant_test_perturbed", "own_variant_test_perturbed"])
    out += [
        "",
        "| factor | candidates | inputs (Fig. 4 apex) | after PCA 95 % | hidden units | weight decay | top features |",
        "|---|---|---|---|---|---|---|",
    ]
    for f in FACTORS:
        fr = report["factors"][f]
        top = ", ".join(f"`{n}`" for n in fr["top_features"][:3])
        out.append(f"| {f} | {fr['n_candidates']} | {fr['n_inputs']} | {fr['n_pca']} | {fr['n_hidden']} | "
                   f"{fr.get('l2', 0):g} | {top} |")
    out += ["", "| inputs | " + " | ".join(str(c) for c in report["factors"][FACTORS[0]]["curve_counts"]) + " |",
            "|---|" + "---|" * len(report["factors"][FACTORS[0]]["curve_counts"])]
    for f in FACTORS:
        fr = report["factors"][f]
        out.append(f"| {f} | " + " | ".join(f"{100 * v:.1f}" for v in fr["curve_accuracy"]) + " |")
    return "\n".join(out) + "\n"
