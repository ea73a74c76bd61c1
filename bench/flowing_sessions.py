"""What the arm's vote nets learned about boundaries, on generated sessions with holds and flowing, apart
(issue #13 item 3: "Measure what the nets learned on sessions with and without holds, apart").

The arm nets learned boundaries from sessions whose strokes are 0.2-0.5 s of stillness apart
(`session.generate_session`). A flowing session (`flowing=True`) has no hold: each stroke starts 2-8 frames
before the previous one ends and the two superpose. On held-out seeds (50000 + i, never trained, tuned or
checked on), per kind of session and per arm model (the shipped ensemble and its distilled student), in one
run:
- the mis-cut AUC: how well the least-factor confidence of every rated candidate singles out the well-cut
  ones (both ends within 3 frames of consecutive transitions) from mis-cut ones (an end more than 8 frames
  from every transition), `miscut.candidate_auc`; 0.5 is chance;
- the segmentation: the shipped config's final boundaries (the whole pipeline, as `livelaban segment`; the
  left arm rests and casts no vote), F1 at ±0.5 s against the gesture transitions (the middle of a hold or
  of an overlap), and the boundaries found per true one.

    python bench/flowing_sessions.py [--sessions 3] [--duration-s 75] [--model PATH ...]

`--model PATH` (repeatable) adds an arm ensemble to compare (`model.path` PATH, mode ensemble; a row named
by its file name after the shipped two), e.g. one trained with `livelaban train --flowing 0.5`.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from livelaban.drivers.formats.c3d import write_c3d  # noqa: E402

from livelaban.config import Config, replace_in  # noqa: E402
from livelaban.effort.span import CandidateRatings  # noqa: E402
from livelaban.evaluate import boundary_scores  # noqa: E402
from livelaban.output.events import Boundary  # noqa: E402
from livelaban.train.miscut import candidate_auc  # noqa: E402
from livelaban.train.session import generate_session, recording_points, transitions  # noqa: E402
from livelaban.wiring import load_models, run_offline  # noqa: E402

SEEDS = 50_000


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sessions", type=int, default=3, help="sessions of each kind (default 3)")
    ap.add_argument("--duration-s", type=float, default=75.0)
    ap.add_argument("--model", action="append", default=[], metavar="PATH",
                    help="also an arm ensemble of this file (repeatable)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    configs = {mode: replace_in(Config(), "model.mode", mode) for mode in ("ensemble", "distilled")}
    for path in args.model:
        configs[Path(path).name] = replace_in(configs["ensemble"], "model.path", str(path))
    models = {mode: load_models(cfg) for mode, cfg in configs.items()}
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for flowing in (False, True):
            for i in range(args.sessions):
                seed = SEEDS + i
                rec, bounds = generate_session(seed=seed, duration_s=args.duration_s, flowing=flowing)
                truth = transitions(bounds)
                points = recording_points(rec)
                path = Path(tmp) / f"session-{seed}-{int(flowing)}.c3d"
                write_c3d(path, rec)
                for mode, cfg in configs.items():
                    cands = CandidateRatings.of(points, models[mode]["arm"])
                    least = cands.ratings.max(axis=2).min(axis=1)
                    auc = candidate_auc(least, cands.starts, cands.ends, truth)
                    pipe, events = run_offline(f"replay:{path}?speed=0", cfg, models[mode])
                    pred = [e.frame for e in events if isinstance(e, Boundary) and e.status == "final"]
                    n = max(c.n_model_frames for c in pipe.chains.values())
                    f1 = boundary_scores(pred, truth, fps=30.0, n_frames=n)["tolerances"][0.5]["f1"]
                    rows.append((flowing, mode, seed, auc, float(f1), len(pred) / len(truth)))
    print(f"## The arm nets on generated sessions with holds and flowing ({args.sessions} of each, seeds "
          f"{SEEDS}..{SEEDS + args.sessions - 1}, {args.duration_s:g} s; {time.perf_counter() - t0:.0f} s, "
          f"load {os.getloadavg()[0]:.1f})\n")
    print("| sessions | arm model | mis-cut AUC (each) | F1 at ±0.5 s (each) | boundaries per true one |")
    print("|---|---|---|---|---|")
    for flowing in (False, True):
        for mode in configs:
            sel = [r for r in rows if r[0] == flowing and r[1] == mode]
            aucs = " / ".join(f"{r[3]:.2f}" for r in sel)
            f1s = " / ".join(f"{r[4]:.2f}" for r in sel)
            print(f"| {'flowing' if flowing else 'with holds'} | {mode} | {np.mean([r[3] for r in sel]):.3f} "
                  f"({aucs}) | {np.mean([r[4] for r in sel]):.3f} ({f1s}) | {np.mean([r[5] for r in sel]):.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
