"""Per-frame time of FeatureStream.process (kinematics + all 101 segment lengths) on one core.

Run: python bench/bench_features.py [--frames 600] [--n-select 300] [--seed 0]
Prints the median and 95th percentile per frame (wall and CPU time) for the shipped model's own selection
(`EffortModel.load().feature_index`, what the live loop computes), for a random selection and for all
features, plus the batch path's time per segment.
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument("--n-select", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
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
