"""Effort models side by side, per scorer call: `prepare` (a frame's feature rows through the first half) and
`rate_prepared` (the segments rated that frame), on the demo's real feature rows, interleaved in one run.

    python bench/bench_prepare.py [MODEL.onnx ...]   (default: the shipped students and the arm ensemble)

With `--stack 2` each call also runs on two limbs' rows at once (a frame's rows twice, the segments twice),
as `score_together` calls a model the two arms or the two legs share, side by side with one limb's call.

Compare a model before and after a change of its graph, e.g. the unfolded student of an older commit:
    git show 4c0ffee:livelaban/models/effort-distilled.onnx > /tmp/old.onnx
    python bench/bench_prepare.py /tmp/old.onnx livelaban/models/effort-distilled.onnx
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from livelaban.drivers.formats import read_recording  # noqa: E402

from livelaban.config import Config  # noqa: E402
from livelaban.effort.features import FeatureStream  # noqa: E402
from livelaban.effort.model import EffortModel  # noqa: E402
from livelaban.segment.scorer import IncrementalScorer  # noqa: E402
from livelaban.wiring import model_points  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ["effort-distilled.onnx", "effort-leg-distilled.onnx", "effort-rating.onnx", "effort.onnx"]


def _rows(model: EffortModel, points: np.ndarray) -> list[np.ndarray]:
    sc = IncrementalScorer(model=model)
    fs = FeatureStream(select=model.feature_index, min_len=sc.feature_min_len, max_len=sc.feature_max_len)
    return [r for p in points for _, r in fs.process(p) if np.isfinite(r).all()]


def main(argv: list[str]) -> int:
    stack = 1
    if argv[:1] == ["--stack"]:
        stack, argv = int(argv[1]), argv[2:]
    paths = argv or [str(ROOT / "livelaban" / "models" / n) for n in DEFAULT]
    models = [EffortModel.load(p) for p in paths]
    points = model_points(read_recording(ROOT / "replay" / "demo.c3d"), Config())[:600]
    frames = [_rows(m, points) for m in models]
    counts = (1, stack) if stack > 1 else (1,)
    times = {(i, n): ([], []) for i in range(len(models)) for n in counts}
    rng = np.random.default_rng(0)
    for rnd in range(3):  # rounds interleave the models, so that load drifts hit them alike
        for i, (m, rows) in enumerate(zip(models, frames)):
            for n in counts:  # one limb's call, then `stack` limbs' rows in one call
                tp, tr = times[i, n]
                out = m.prepare(np.concatenate([rows[0]] * n))
                for r in rows[::3]:
                    r = np.concatenate([r] * n) if n > 1 else r
                    t0 = time.perf_counter()
                    m.prepare(r, out=out)
                    t1 = time.perf_counter()
                    g = out[rng.integers(0, len(out), 81 * n)]
                    t2 = time.perf_counter()
                    m.rate_prepared(g)
                    t3 = time.perf_counter()
                    if rnd:  # the first round warms up
                        tp.append((t1 - t0) * 1e3)
                        tr.append((t3 - t2) * 1e3)
    print(f"load {os.getloadavg()[0]:.2f}; per call, ms (p50 / p99); 81 segments rated per limb and call\n")
    print("| model | features | variants | layout | limbs per call | rows | prepare | rate_prepared |")
    print("|---|---|---|---|---|---|---|---|")
    for i, (p, m, rows) in enumerate(zip(paths, models, frames)):
        for n in counts:
            tp, tr = times[i, n]
            print(f"| {Path(p).name} | {len(m.feature_index)} | {m.n_variants} | {m.meta.get('layout', '?')} | "
                  f"{n} | {n * len(rows[0])} | {np.percentile(tp, 50):.3f} / {np.percentile(tp, 99):.3f} | "
                  f"{np.percentile(tr, 50):.3f} / {np.percentile(tr, 99):.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
