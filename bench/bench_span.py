"""What `livelaban effort` costs: rating the candidates of a span of the demo session with the shipped model.

Run: python bench/bench_span.py [--spans-s 1 3 10] [--repeats 3]
Prints, per span length (a span starting at 10 s) and for the whole take, the CPU and wall seconds of
`CandidateRatings.of` (feature stream + incremental scorer over the span ± 39 frames) and the candidates
rated; reading and normalising the file is timed apart. The median of the repeats.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from livelaban.drivers.formats import read_recording  # noqa: E402

from livelaban.config import Config  # noqa: E402
from livelaban.effort.model import EffortModel  # noqa: E402
from livelaban.effort.span import CandidateRatings  # noqa: E402
from livelaban.wiring import model_points  # noqa: E402

DEMO = Path(__file__).resolve().parents[1] / "replay" / "demo.c3d"


def timed(fn, repeats: int):
    cpu, wall, out = [], [], None
    for _ in range(repeats):
        c0, w0 = time.process_time(), time.perf_counter()
        out = fn()
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
    return float(np.median(cpu)), float(np.median(wall)), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--spans-s", type=float, nargs="+", default=[1.0, 3.0, 10.0])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    model = EffortModel.load()
    cpu, wall, points = timed(lambda: model_points(read_recording(DEMO), Config()), args.repeats)
    print(f"read + marker map + resample + normalise, {len(points)} frames: cpu {cpu:.2f} s, wall {wall:.2f} s")
    rate = model.rate_hz
    cases = [(f"span {s:g} s", int(10 * rate), int((10 + s) * rate)) for s in args.spans_s]
    cases.append((f"whole take ({len(points) / rate:.0f} s)", None, None))
    for label, a, b in cases:
        cpu, wall, c = timed(lambda: CandidateRatings.of(points, model, start=a, end=b), args.repeats)
        print(f"{label}: cpu {cpu:.2f} s, wall {wall:.2f} s, {len(c.starts)} candidates rated "
              f"({1e3 * cpu / max(len(c.starts), 1):.3f} ms cpu each)")


if __name__ == "__main__":
    main()
