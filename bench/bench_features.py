"""Per-frame time of FeatureStream.process (kinematics + all 101 segment lengths) on one core.

Run: python bench/bench_features.py [--frames 600] [--n-select 300] [--seed 0]
Prints the median and 95th percentile per frame (wall and CPU time) for the shipped model's own selection
(`EffortModel.load().feature_index`, what the live loop computes), for a random selection and for all
features, plus the batch path's time per segment.

    python bench/bench_features.py --limbs [--file ../shared/data/cmu86/86_01.amc] [--mode distilled] [--rounds 3]

A whole-body performer's features instead, side by side in one run, alternating: a stream per limb (each
its voter's selection, as the live loop computed them before one stream took every limb), a stream per limb
kind (the two arms, the two legs) and one `FeatureStream` of every limb (a selection per limb, what the live
loop computes now), on the recording's
normalised model frames of the four limbs, with `config.yaml`'s models for `--mode`; both give the same bits.
With `--widths 0,80,40,10` it times instead one stream of every limb with each limb's selection cut to a
seeded random k of its own features, alternating: how the cost follows the number of features.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from livelaban.effort import features as F  # noqa: E402


def motion(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 30.0
    freq = rng.uniform(0.2, 1.5, (1, 5, 3))
    p = np.sin(2 * np.pi * freq * t[:, None, None]) + np.cumsum(rng.normal(0, 0.01, (n, 5, 3)), axis=0)
    p[:, 3] = 0.0
    return p.astype(np.float32)


def time_stream(points: np.ndarray, select) -> tuple[np.ndarray, np.ndarray]:
    """Wall and CPU milliseconds per frame, after the window has filled (CPU time is the fairer number on
    a shared machine: it leaves out the time other processes held the core)."""
    fs = F.FeatureStream(select=select)
    wall, cpu = [], []
    for frame in points:
        t0, c0 = time.perf_counter(), time.process_time()
        fs.push(frame)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return np.array(wall[200:]) * 1e3, np.array(cpu[200:]) * 1e3


def limbs(args) -> None:
    """A stream per limb against one stream of every limb, on a recording's four limbs, alternating rounds."""
    from livelaban.drivers.base import open_driver

    from livelaban.capture.limbs import LIMBS
    from livelaban.config import Config, replace_in
    from livelaban.wiring import chain_factory, load_models

    cfg = replace_in(replace_in(Config(), "model.mode", args.mode), "markers.limbs", list(LIMBS))
    with open_driver(f"replay:{args.file}?speed=0") as driver:
        frames = list(driver)
        info = next(iter(driver.streams.values()))
    chain = chain_factory(cfg, load_models(cfg))(info)
    points = np.array([p for f in frames for _, p in chain.limbs.process((f.t_s, f.positions))])
    one = chain.segmenter.features
    selects = one.selects
    own = [F.FeatureStream(select=s, min_len=one.min_len, max_len=one.max_len) for s in selects]
    kinds = [k for k in ("arm", "leg") if any(n.endswith(k) for n in chain.limbs.names)]
    of_kind = [[i for i, n in enumerate(chain.limbs.names) if n.endswith(k)] for k in kinds]
    per_kind = [F.FeatureStream(select=[selects[i] for i in ix], min_len=one.min_len, max_len=one.max_len)
                for ix in of_kind]
    print(f"{args.file}: {len(points)} model frames of {', '.join(chain.limbs.names)}; model.mode {args.mode}; "
          f"features per limb {[len(s) for s in selects]}, {one.plan.n_sel} in all; {one.min_len}..{one.max_len}")
    if args.widths:
        return by_width(args, one, points)
    for p in points[:300]:  # warm-up: the first streams of a process pay for growing the heap
        [s.push(p[i]) for i, s in enumerate(own)], [s.push(p[ix]) for ix, s in zip(of_kind, per_kind)], one.push(p)
    for rnd in range(args.rounds):
        for label, push in (("a stream per limb", lambda p: [s.push(p[i]) for i, s in enumerate(own)]),
                            ("a stream per limb kind", lambda p: [s.push(p[ix]) for ix, s in zip(of_kind, per_kind)]),
                            ("one stream of every limb", one.push)):
            for s in (*own, *per_kind, one):
                s.reset()
            wall, cpu = [], []
            for p in points:
                t0, c0 = time.perf_counter(), time.process_time()
                push(p)
                wall.append(time.perf_counter() - t0)
                cpu.append(time.process_time() - c0)
            w, c = np.array(wall[200:]) * 1e3, np.array(cpu[200:]) * 1e3
            print(f"round {rnd + 1}, {label:>24}: wall p50 {np.median(w):.3f} p99 {np.percentile(w, 99):.3f} "
                  f"mean {w.mean():.3f} ms, CPU mean {c.mean():.3f} ms per model frame")


def by_width(args, one, points) -> None:
    """One stream of every limb with each limb's selection cut to a seeded random k of its features (0: all),
    alternating rounds: how the stream's cost follows the features it computes."""
    rng = np.random.default_rng(args.seed)
    streams = []
    for k in (int(v) for v in args.widths.split(",")):
        sel = [s if k == 0 else np.sort(rng.choice(s, min(k, len(s)), replace=False)) for s in one.selects]
        streams.append((k, F.FeatureStream(select=sel, min_len=one.min_len, max_len=one.max_len)))
    for p in points[:300]:  # warm-up
        [fs.push(p) for _, fs in streams]
    for rnd in range(args.rounds):
        for k, fs in streams:
            fs.reset()
            wall = []
            for p in points:
                t0 = time.perf_counter()
                fs.push(p)
                wall.append(time.perf_counter() - t0)
            w = np.array(wall[200:]) * 1e3
            print(f"round {rnd + 1}, {k or 'all':>4} features per limb: {fs.n_features} in all, block width "
                  f"{fs._width}: wall p50 {np.median(w):.3f} mean {w.mean():.3f} ms per model frame")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument("--n-select", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--limbs", action="store_true", help="a whole-body performer: a stream per limb against one")
    ap.add_argument("--file", default="../shared/data/cmu86/86_01.amc", help="--limbs: the recording")
    ap.add_argument("--mode", choices=["ensemble", "distilled"], default="distilled", help="--limbs: model.mode")
    ap.add_argument("--rounds", type=int, default=3, help="--limbs: rounds of each, alternating")
    ap.add_argument("--widths", help="--limbs: instead, one stream with each limb's selection cut to a random k "
                    "of its own, for each k of this comma-separated list (0: all)")
    args = ap.parse_args()
    if args.limbs:
        limbs(args)
        return
    points = motion(args.frames, args.seed)
    sel = np.sort(np.random.default_rng(args.seed).choice(F.N_FEATURES, args.n_select, replace=False))
    from livelaban.effort.model import EffortModel

    shipped = EffortModel.load().feature_index
    time_stream(points[:300], None)  # warm-up: the first stream of a process pays for growing the heap
    runs = ((f"shipped {shipped.size}", shipped), (f"{args.n_select} random", sel), (f"all {F.N_FEATURES}", None))
    for label, select in runs:
        wall, cpu = time_stream(points, select)
        print(f"FeatureStream.process, {label:>12} features, 101 segments: wall median {np.median(wall):.3f} ms "
              f"(p95 {np.percentile(wall, 95):.3f}), CPU median {np.median(cpu):.3f} ms "
              f"(p95 {np.percentile(cpu, 95):.3f}) per frame")
    ends = np.repeat(np.arange(120, args.frames - 7), 11)
    starts = ends - np.tile(np.arange(10, 111, 10), len(ends) // 11)
    c0 = time.process_time()
    F.batch_features(points, starts, ends)
    dt = time.process_time() - c0
    print(f"batch_features, all features: {dt * 1e6 / len(ends):.1f} us CPU per segment ({len(ends)} segments)")
    ds, de = np.meshgrid(np.arange(-5, 6), np.arange(-5, 6), indexing="ij")
    c0 = time.process_time()
    for k in range(10):
        F.batch_features(points[: 150 + k], 40 + ds.ravel(), 110 + de.ravel())
    dt = (time.process_time() - c0) / 10
    print(f"batch_features, all features, the 121 boundary variants of one 150-frame take: {dt * 1e3:.1f} ms CPU")


if __name__ == "__main__":
    main()
