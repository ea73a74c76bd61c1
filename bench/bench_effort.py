"""Time to rate all new candidate segments of one frame: 81 segments x 4 factors x N variants.

Runs the shipped model (`livelaban/models/effort.onnx`) as the scorer does each frame, then rebuilds an
ensemble of the same sizes (features, inputs, hidden units per factor, from the model's metadata) in every
graph layout of `livelaban.train.export.LAYOUTS` and times them side by side, with 1 and 2 intra-op threads.
"Per frame" is what the scorer pays: for the two-half layouts ("hidden", shipped, and "projected"),
`prepare` of the frame's 101 new feature rows, the gather of the [81, N, K] prepared rows from a cache of 11
frames' rows (np.take, as the scorer does) and `rate_prepared`; for the one-input layouts, the gather of
[81, N, F] feature rows and `rate`. `rate(X)` of a two-half layout prepares all 81 x N rows itself (the
compatibility path, not the scorer's).

    /work/venv/bin/python bench/bench_effort.py [--repeat 200] [--model PATH]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from livelaban.effort.model import EffortModel
from livelaban.train.export import (
    LAYOUTS,
    FactorModel,
    build_ensemble,
    numpy_forward,
    shift_grid,
)
from livelaban.train.mlp import init_mlp

N_SEGMENTS = 81  # segment lengths 20..100 end at each new frame
N_ROWS = 101  # feature rows entering the scorer's cache per frame (lengths 10..110)


def _time(fn, repeat: int) -> float:
    for _ in range(10):
        fn()
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts) * 1e3)


def _same_size_factors(model: EffortModel, seed: int = 0) -> list[FactorModel]:
    """Random factor models with the shipped model's per-factor (inputs, PCA, hidden) sizes."""
    rng = np.random.default_rng(seed)
    n_feat = len(model.feature_index)
    sizes = model.meta.get("inputs") or {f: [min(60, n_feat), 30, 10] for f in ("s", "t", "w", "f")}
    factors = []
    for g, (d, p, h) in enumerate(sizes.values()):
        d = min(d, n_feat)
        cols = np.sort(rng.choice(n_feat, d, replace=False))
        comp = rng.normal(size=(d, p)) / np.sqrt(d)
        factors.append(FactorModel(cols, rng.normal(size=d), rng.uniform(0.5, 2, d), comp,
                                   init_mlp(model.n_variants, p, h, seed=g)))
    return factors


def _per_frame(m: EffortModel, x: np.ndarray, repeat: int) -> tuple[float, float, float]:
    """(ms of preparing one frame's new rows, of gathering, of rating the gathered rows) as the scorer does."""
    rows = np.ascontiguousarray(x.reshape(-1, x.shape[2])[:N_ROWS])
    n_var = m.n_variants
    cache = np.concatenate([m.prepare(rows).reshape(-1, m.n_prepared)] * 11)  # 11 frames' prepared rows
    width = n_var if m.per_variant else 1
    idx = np.random.default_rng(2).integers(0, 11 * N_ROWS, (N_SEGMENTS, n_var)) * width
    if m.per_variant:
        idx = idx + np.arange(n_var)
    g = np.take(cache, idx, axis=0)
    gather = _time(lambda: np.take(cache, idx, axis=0), repeat)
    if m.format == "livelaban-effort-ensemble/1":
        return 0.0, gather, _time(lambda: m.rate(g), repeat)
    return _time(lambda: m.prepare(rows), repeat), gather, _time(lambda: m.rate_prepared(g), repeat)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=200)
    ap.add_argument("--model", default=None, help="an effort.onnx (default: the shipped one)")
    args = ap.parse_args()

    model = EffortModel.load(args.model, threads=1)
    n_feat, n_var = len(model.feature_index), model.n_variants
    print(f"model: {model}")
    print(f"sizes per factor (inputs, PCA, hidden): {json.dumps(model.meta.get('inputs'))}; layout {model.meta.get('layout')}")
    x = np.random.default_rng(1).normal(size=(N_SEGMENTS, n_var, n_feat)).astype(np.float32)
    for threads in (1, 2):
        m = EffortModel.load(args.model, threads=threads)
        prep, gather, rate = _per_frame(m, x, args.repeat)
        print(f"shipped model, {threads} thread(s), per frame: {prep + gather + rate:.2f} ms (prepare {N_ROWS} rows "
              f"{prep:.2f} ms + gather {gather:.2f} ms + rate {N_SEGMENTS} segments x 4 factors x {n_var} variants "
              f"{rate:.2f} ms); rate(X) {_time(lambda: m.rate(x), max(5, args.repeat // 4)):.2f} ms")

    factors = _same_size_factors(model)
    ref = numpy_forward(factors, x)
    t_np = _time(lambda: numpy_forward(factors, x), max(5, args.repeat // 20))
    print(f"\nsame sizes, random weights; numpy float64 reference {t_np:.2f} ms")
    print("per frame (prepare + gather + rate as the scorer does; gather + rate(X) for the one-input layouts)")
    print(f"{'layout':<10} {'1 thread':>9} {'2 threads':>10} {'size':>9}  max |err|/net")
    for layout in LAYOUTS:
        data = build_ensemble(factors, feature_names=list(model.feature_names), feature_index=model.feature_index,
                              shifts=shift_grid(int(np.abs(model.shifts).max())), seed=0, layout=layout)
        row = []
        for threads in (1, 2):
            m = EffortModel.from_bytes(data, threads=threads)
            row.append(sum(_per_frame(m, x, args.repeat)))
        err = np.abs(m.rate(x) - ref).max() / n_var
        print(f"{layout:<10} {row[0]:>7.2f}ms {row[1]:>8.2f}ms {len(data) / 1e6:>7.2f}MB  {err:.1e}")


if __name__ == "__main__":
    main()
