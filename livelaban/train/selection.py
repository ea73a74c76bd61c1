"""The selection steps of the paper's section 4.1, per factor: Ruck saliency over every usable feature, the
number of inputs from the accuracy-vs-inputs curve on validation performers (Fig. 4), PCA to 95 % of the
variance, the hidden size from PCA of a wide net's hidden weights, the weight decay, and the static net.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from livelaban.train.mlp import MLP, balanced_weights, fit_mlp, one_hot
from livelaban.train.saliency import ranked_saliency
from livelaban.train.settings import TrainSettings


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


def balanced_accuracy(pred: np.ndarray, labels: np.ndarray, n_classes: int = 3) -> float:
    """Mean over the present classes of the fraction of that class predicted right."""
    recalls = [np.mean(pred[labels == k] == k) for k in range(n_classes) if np.any(labels == k)]
    return float(np.mean(recalls))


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
    names: Sequence[str] | None = None,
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
