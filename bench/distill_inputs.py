"""Distilled students on fewer features (issue 13, cost): agreement with the ensemble and the feature stream's
cost per frame, for students reading k of their teacher's features (`DistillSettings.n_inputs`,
`distill.choose_inputs`), side by side in one run, on one distillation set.

    python bench/distill_inputs.py [--teacher PATH] [--k 40,60,0] [--sessions 6] [--max-iter 300]
                                   [--methods emote,warp,dynamics] [--out-dir DIR]

`--k 0` is the student on all its teacher's features (the shipped students' settings); `--rank qr,weights`
compares the two ways of choosing k (`DistillSettings.input_rank`). For each k it prints
the vote agreement and per-factor class agreement with the teacher on the held-out sessions
(`DistillSettings.check_sessions`), the fit time, and the mean wall time per frame of a one-limb
`FeatureStream` of the student's selection (lengths 20..100) on the first held-out session (the least of
three passes' means); with
`--out-dir` it writes each student there (`student-k<k>.onnx` and its report) for other benches
(`bench/bench_live.py --model`, `bench/bench_distill.py`). Same seed and settings as `livelaban distill`
(FULL) unless given. A teacher trained with other stylisation methods (the rating model's, `--methods`) is
distilled on their takes of the real recordings in ../shared/data as `livelaban distill` does.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from livelaban.effort.features import FeatureStream  # noqa: E402
from livelaban.effort.model import EffortModel  # noqa: E402
from livelaban.train.distill import CHECK_SEEDS, FULL, distill_on, distill_set, limb_of, sources  # noqa: E402

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def stream_ms(select: np.ndarray, points: np.ndarray, *, min_len: int, max_len: int, passes: int = 3) -> float:
    """Wall ms per frame of a one-limb feature stream of `select` over `points` (after it fills): the least of
    `passes` passes' means, so that another job's burst on the machine does not count."""
    means = []
    for _ in range(passes):
        fs = FeatureStream(select=select, min_len=min_len, max_len=max_len)
        spent = []
        for p in points.astype(np.float32):
            t0 = time.perf_counter()
            fs.push(p)
            spent.append(time.perf_counter() - t0)
        means.append(float(np.mean(spent[max_len + 20 :]) * 1e3))
    return min(means)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--teacher", default="", help="the ensemble to distil (default: the shipped arm ensemble)")
    ap.add_argument("--k", default="40,60,0", help="students' input counts, comma-separated (0: all)")
    ap.add_argument("--sessions", type=int, default=FULL.n_sessions, help="distillation sessions")
    ap.add_argument("--max-iter", type=int, default=FULL.max_iter, help="L-BFGS iterations per factor net")
    ap.add_argument("--methods", help="the teacher's stylisation methods (default: its metadata's)")
    ap.add_argument("--data", type=Path, default=DATA, help="real recordings, for --methods beyond emote")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rank", default="qr", help="how the k inputs are chosen, comma-separated to compare: qr "
                    "(unsupervised, choose_inputs), weights (a student on all inputs weighs them, weighted_inputs)")
    ap.add_argument("--out-dir", type=Path, help="write each student here")
    args = ap.parse_args(argv)
    data, source = EffortModel.read_bytes(args.teacher or None)
    teacher = EffortModel(data, source=source)
    methods = tuple((args.methods or ",".join(teacher.meta.get("methods", ["emote"]))).split(","))
    bases: list = []
    if methods != ("emote",):
        from livelaban.train.realdata import real_arms, real_bases

        if not args.data.is_dir():
            print(f"distill_inputs: no data folder {str(args.data)!r} for methods {methods}", file=sys.stderr)
            return 2
        bases = real_bases(real_arms(args.data))
    settings = replace(FULL, n_sessions=args.sessions, max_iter=args.max_iter)
    sessions, takes = sources(limb_of(teacher), settings, methods, bases)
    t0 = time.perf_counter()
    dset = distill_set(teacher, seed=args.seed, settings=settings, sessions=sessions, takes=takes)
    set_s = time.perf_counter() - t0
    print(f"{source}: {teacher.n_variants} variants, {len(teacher.feature_names)} features, limb "
          f"{limb_of(teacher)}, methods {','.join(methods)}; distillation set {len(dset.x)} candidates in "
          f"{set_s:.0f} s; {settings.n_sessions} sessions, max_iter {settings.max_iter}, seed {args.seed}\n")
    check_points, _ = sessions(CHECK_SEEDS + 100 * args.seed)
    rows = []
    runs = [(k, r) for r in args.rank.split(",") for k in (int(v) for v in args.k.split(","))]
    runs = list(dict.fromkeys((k, r if k else "all") for k, r in runs))  # all inputs once
    for k, rank in runs:
        s = replace(settings, n_inputs=k, input_rank=rank if k else settings.input_rank)
        result = distill_on(teacher, data, dset, seed=args.seed, settings=s, sessions=sessions, methods=methods,
                            clock={"set_s": set_s})
        student = EffortModel(result.model, source=f"<k={k}>")
        held = result.report["agreement"]["held_out"]
        ms = stream_ms(student.feature_index, check_points, min_len=s.min_len, max_len=s.max_len)
        rows.append((k or len(teacher.feature_names), rank, student, held, result.report, ms))
        if args.out_dir:
            args.out_dir.mkdir(parents=True, exist_ok=True)
            (args.out_dir / f"student-k{k}-{rank}.onnx").write_bytes(result.model)
            (args.out_dir / f"student-k{k}-{rank}-report.json").write_text(json.dumps(result.report, indent=1) + "\n")
        print(f"k={k} ({rank}): fitted in {result.report['timings_s']['fit_s']:.0f} s", file=sys.stderr)
    factors = ("space", "time", "weight", "flow")
    print("| inputs | chosen by | PCA dims | vote agreement (held-out sessions) | class agreement " + " / ".join(factors)
          + " | vote precision / recall | stream ms per frame, one limb | fit s |")
    print("|---|---|---|---|---|---|---|---|")
    for k, rank, student, held, report, ms in rows:
        votes = ", ".join(f"{h['vote_agreement']:.3f}" for h in held)
        cls = " / ".join(f"{np.mean([h[f]['class_agreement'] for h in held]):.3f}" for f in factors)
        pr = (f"{np.mean([h['vote_precision'] for h in held]):.3f} / "
              f"{np.mean([h['vote_recall'] for h in held]):.3f}")
        print(f"| {k} | {rank} | {report['inputs_pca']} | {votes} | {cls} | {pr} | {ms:.2f} | {report['timings_s']['fit_s']:.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
