"""Tiny Effort ensembles for tests of the runtime: random nets whose input standardisation is fitted to real
feature values of given motion, so that their ratings vary from segment to segment (a random standardisation
saturates every sigmoid and every segment gets the same rating)."""

import dataclasses
from pathlib import Path

import numpy as np
from livelaban.drivers.formats import read_recording

from livelaban.capture.markers import MarkerMap
from livelaban.capture.normalize import normalize_offline
from livelaban.capture.resample import resample_offline
from livelaban.config import config_from_dict
from livelaban.effort.features import FeatureStream, batch_features, feature_names
from livelaban.effort.model import EffortModel
from livelaban.segment.histogram import histogram_offline
from livelaban.segment.scorer import score_offline
from livelaban.train.export import FactorModel, build_ensemble, shift_grid, tiny_factors
from livelaban.train.mlp import MLP
from livelaban.wiring import load_model

DEMO = Path(__file__).resolve().parents[1] / "replay" / "demo.c3d"


def feature_rows(points: np.ndarray, select: np.ndarray, *, min_len: int, max_len: int) -> np.ndarray:
    """Features of every segment [e - L, e], L = min_len..max_len, laid out by end frame: [n, n_len, F] float32."""
    n = len(points)
    lengths = np.arange(min_len, max_len + 1)
    ends = np.repeat(np.arange(n), len(lengths))
    starts = ends - np.tile(lengths, n)
    rows = np.full((n * len(lengths), len(select)), np.nan)
    ok = starts >= 0
    rows[ok] = batch_features(points, starts[ok], ends[ok], select=select)
    return rows.reshape(n, len(lengths), len(select)).astype(np.float32)


def fitted_tiny_ensemble(points: np.ndarray, *, n_features: int = 16, max_shift: int = 1, seed: int = 5) -> bytes:
    """A random ensemble over `n_features` real features, standardised on the features of `points`."""
    rng = np.random.default_rng(seed)
    index = np.sort(rng.choice(len(feature_names()), n_features, replace=False))
    rows = feature_rows(points, index, min_len=20, max_len=100).reshape(-1, n_features)
    rows = rows[np.isfinite(rows).all(axis=1)]
    mean, scale = rows.mean(axis=0), rows.std(axis=0) + 1e-9
    n_variants = (2 * max_shift + 1) ** 2
    factors = []
    for f in tiny_factors(n_features, n_variants=n_variants, seed=seed):
        nets = MLP(f.nets.w1 * 3, f.nets.b1, f.nets.w2 * 6, f.nets.b2)
        factors.append(FactorModel(f.columns, mean[f.columns], scale[f.columns], f.components, nets))
    names = feature_names()
    return build_ensemble(factors, feature_names=[names[i] for i in index], feature_index=index,
                          shifts=shift_grid(max_shift), seed=seed)


def _offline_points(rec, cfg):
    """Marker map → resample → normalise on the whole recording, the offline references of each stage."""
    mm = MarkerMap.from_names(rec.marker_names, preset=cfg.markers.preset, side=cfg.markers.side)
    times = np.array([rec.time_of(k) for k in range(rec.n_frames)])
    pts = resample_offline(times, mm.apply_all(rec.positions), rate_hz=30.0, max_gap_s=cfg.resample.max_gap_s,
                           source_rate_hz=rec.rate_hz)
    return normalize_offline(pts, up_axis=rec.up_axis, scale_frames=cfg.normalize.scale_frames)


def demo_setup(tmpdir: Path, *, end_s: float = 24.0) -> dict:
    """The first `end_s` of the demo session, a tiny model fitted to the demo's features, a confidence that lets about a third of segments vote, and
    a minimum peak size at a quarter of the histogram's range: a structured histogram to pick from."""
    rec = read_recording(DEMO)
    n_src = int(end_s * rec.rate_hz)
    rec = dataclasses.replace(rec, positions=rec.positions[:n_src])
    base = config_from_dict({"scorer": {"max_shift": 1}})
    points = _offline_points(rec, base)
    path = Path(tmpdir) / "tiny.onnx"
    path.write_bytes(fitted_tiny_ensemble(points, seed=5))
    model = EffortModel.load(path)
    rows = feature_rows(points, model.feature_index, min_len=18, max_len=102)[:-model_lag(points)]
    _, ratings = score_offline(rows, model, confidence=0.0)
    least = np.array([r.max(axis=1).min() for r in ratings.values()])
    confidence = float(np.quantile(least, 0.66))
    votes, _ = score_offline(rows, model, confidence=confidence)
    hist = histogram_offline(votes, len(rows))
    cfg = config_from_dict({
        "markers": {"limbs": ["right_arm"]},  # the paper's one arm: the offline references here are one limb's
        "model": {"path": str(path)},
        "scorer": {"max_shift": 1, "confidence": confidence, "min_extent": 0.0},  # every segment votes
        "peaks": {"min_peak": float(hist.max() / 4)},
        "osc": {"targets": []},
    })
    return {"cfg": cfg, "model": load_model(cfg), "points": points, "rows": rows, "hist": hist, "rec": rec,
            "end_s": end_s}


def model_lag(points) -> int:
    return FeatureStream(select=np.arange(3)).lag
