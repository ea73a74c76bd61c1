"""Arm vote models side by side on held-out sessions of three kinds, and on the demo, the tuning sessions and
CMU 86_01 (issue 13 item 3: "Measure what the nets learned on sessions with and without holds, apart").

The kinds of held-out session (seeds 50000 + i, never trained, tuned or checked on; `--sessions` of each):
- with holds: `session.generate_session`, strokes 0.2-0.5 s of stillness apart (what the shipped arm nets
  learned boundaries from);
- flowing: `generate_session(flowing=True)`, each stroke starting 2-8 frames before the last one ends;
- spliced: `splice.splice_session`, pieces of the shared real recordings (never cmu86), each stylised with a
  known Effort and joined without a hold (what `livelaban train --spliced SHARE` trains on: these sessions
  are of other seeds than the training ones, but there are 66 pieces of 4 recordings, so the pieces
  themselves overlap with training; their stylisation, Effort, performer and order are new).

Per kind and model: the mis-cut AUC (the least-factor confidence of every rated candidate, well-cut ones
against mis-cut ones, `miscut.candidate_auc`; 0.5 is chance) and the whole pipeline's final boundaries (as
`livelaban segment`, the default config with the model as `model.path`), F1 at ±0.5 s against the session's
transitions and the boundaries found per true one. Then the same pipeline on the demo (`replay/demo.c3d`,
`demo.boundaries.csv`), the tuning sessions `generate_session(seed=1..4)` and CMU 86_01 against the Bonn
gesture-level intervals (`bench/run_results.py`'s truth; a check, never tuned on).

    python bench/spliced_sessions.py --model A.onnx --model B.onnx [--sessions 3] [--duration-s 75]
        [--seeds 1 2 3 4] [--shipped]
    python bench/spliced_sessions.py --joins [--sessions 3]

Each `--model` is an arm ensemble (a column named by its file name); `--shipped` adds the shipped one first.
Run it on one core (`taskset -c 0`): every model and recording runs in this one process. `--joins` (no model)
describes the pieces and the held-out spliced sessions instead: per recording its pieces, where their
shoulder lies about the sternum (the median of the pieces' medians) and their fastest wrist; per session the wrist's speed near the joins (within 10
frames of a transition) against inside the pieces, and at the transitions.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parents[1]
for _p in (ROOT, ROOT / "bench"):
    if str(_p) not in sys.path:
        sys.path.insert(0, str(_p))

import numpy as np  # noqa: E402

DATA = ROOT.parent / "shared" / "data"
SEEDS = 50_000
KINDS = ("with holds", "flowing", "spliced")


def _held_out(kind: str, seed: int, duration_s: float, pieces):
    """(Recording, transitions) of one held-out session of `kind`."""
    from livelaban.train.session import generate_session, transitions
    from livelaban.train.splice import splice_session

    if kind == "spliced":
        rec, trans, _ = splice_session(pieces, seed=seed, duration_s=duration_s)
        return rec, trans
    rec, bounds = generate_session(seed=seed, duration_s=duration_s, flowing=kind == "flowing")
    return rec, transitions(bounds)


def joins(pieces, sessions: int, duration_s: float) -> None:
    """The `--joins` tables (arm lengths, and arm lengths per second of the normalised model points)."""
    from livelaban.train.session import recording_points
    from livelaban.train.splice import recording_of, splice_session

    print(f"## The pieces of the spliced sessions ({len(pieces)}, from {DATA})\n")
    print("| recording | pieces | shoulder about the sternum, median (x / y / z) | fastest wrist |")
    print("|---|---|---|---|")
    for rec in sorted({recording_of(p.name) for p in pieces}):
        mine = [p.points for p in pieces if recording_of(p.name) == rec]
        sho = np.array([np.median(p[:, 2] - p[:, 3], axis=0) for p in mine])
        fast = max(float(np.linalg.norm(np.diff(p[:, 0], axis=0), axis=1).max()) * 30.0 for p in mine)
        print(f"| {rec} | {len(mine)} | {' / '.join(f'{v:+.2f}' for v in np.median(sho, axis=0))} | {fast:.1f} |")
    print(f"\n## The joins of held-out spliced sessions (seeds {SEEDS}..{SEEDS + sessions - 1}, {duration_s:g} s)\n")
    print("| seed | pieces | wrist speed p95 near joins / inside | median at a transition | near joins, p10 |")
    print("|---|---|---|---|---|")
    for i in range(sessions):
        rec, trans, strokes = splice_session(pieces, seed=SEEDS + i, duration_s=duration_s)
        w = np.linalg.norm(np.diff(recording_points(rec)[:, 0], axis=0), axis=1) * 30.0
        t = np.array(trans[1:-1])
        near = np.abs(np.arange(len(w))[:, None] - t[None]).min(axis=1) <= 10
        print(f"| {SEEDS + i} | {len(strokes)} | {np.percentile(w[near], 95):.2f} / {np.percentile(w[~near], 95):.2f} "
              f"| {np.median(w[t]):.2f} | {np.percentile(w[near], 10):.2f} |")


def _finals(url: str, cfg, models, truth: list[int]) -> tuple[float, float, int]:
    """F1 at ±0.5 s, mean error of matched pairs (frames) and the count of the pipeline's final boundaries."""
    from livelaban.evaluate import boundary_scores
    from livelaban.output.events import Boundary
    from livelaban.wiring import run_offline

    pipe, events = run_offline(url, cfg, models)
    pred = [e.frame for e in events if isinstance(e, Boundary) and e.status == "final"]
    n = max(c.n_model_frames for c in pipe.chains.values())
    tol = boundary_scores(pred, truth, fps=30.0, n_frames=n)["tolerances"][0.5]
    return float(tol["f1"]), float(tol["mae_frames"]), len(pred)


def main(argv: list[str] | None = None) -> int:
    from livelaban.drivers.formats.c3d import write_c3d

    from livelaban.config import Config, replace_in
    from livelaban.effort.span import CandidateRatings
    from livelaban.train.miscut import candidate_auc
    from livelaban.train.session import recording_points
    from livelaban.wiring import load_models

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", action="append", default=[], metavar="PATH", help="an arm ensemble (repeatable)")
    ap.add_argument("--shipped", action="store_true", help="also the shipped arm ensemble, first")
    ap.add_argument("--sessions", type=int, default=3, help="held-out sessions of each kind (default 3)")
    ap.add_argument("--duration-s", type=float, default=75.0)
    ap.add_argument("--seeds", type=int, nargs="*", default=[1, 2, 3, 4], help="the tuning sessions")
    ap.add_argument("--joins", action="store_true", help="describe the pieces and the spliced sessions' joins")
    args = ap.parse_args(argv)
    if args.joins:
        from livelaban.train.realdata import real_arms, real_bases

        if not DATA.is_dir():
            ap.error(f"--joins needs the real recordings at {DATA}")
        joins(real_bases(real_arms(DATA)), args.sessions, args.duration_s)
        return 0
    if not args.model and not args.shipped:
        ap.error("name a --model (or --shipped), or ask for --joins")
    t0 = time.perf_counter()
    base = replace_in(Config(), "model.mode", "ensemble")
    configs = {"shipped": base} if args.shipped else {}
    for path in args.model:
        configs[Path(path).name] = replace_in(base, "model.path", str(path))
    models = {name: load_models(cfg) for name, cfg in configs.items()}
    pieces = []
    if DATA.is_dir():
        from livelaban.train.realdata import real_arms, real_bases

        pieces = real_bases(real_arms(DATA))  # cmu86 left out, as in training
    kinds = KINDS if pieces else KINDS[:2]
    held: dict = {}  # (kind, model) -> [(auc, f1, found per true)]
    fixed: dict = {}  # (recording, model) -> (f1, error, found, true)
    with tempfile.TemporaryDirectory() as tmp:
        for kind in kinds:
            for i in range(args.sessions):
                rec, truth = _held_out(kind, SEEDS + i, args.duration_s, pieces)
                points = recording_points(rec)
                path = Path(tmp) / f"{kind.replace(' ', '-')}-{SEEDS + i}.c3d"
                write_c3d(path, rec)
                for name, cfg in configs.items():
                    cands = CandidateRatings.of(points, models[name]["arm"])
                    auc = candidate_auc(cands.ratings.max(axis=2).min(axis=1), cands.starts, cands.ends, truth)
                    f1, _, found = _finals(f"replay:{path}?speed=0", cfg, models[name], truth)
                    held.setdefault((kind, name), []).append((auc, f1, found / len(truth)))
        from bench_distill import _recordings
        from run_results import truth_sets

        recordings = _recordings(args.seeds, Path(tmp))
        recordings += [(n, u, t) for n, u, t in truth_sets() if "86_01" in n and "Bonn" in n]
        for label, url, truth in recordings:
            for name, cfg in configs.items():
                fixed[(label, name)] = (*_finals(url, cfg, models[name], truth), len(truth))
    names = list(configs)
    print(f"## Arm vote models on held-out sessions with holds, flowing and spliced ({args.sessions} of each, seeds "
          f"{SEEDS}..{SEEDS + args.sessions - 1}, {args.duration_s:g} s), the demo, tuning sessions and 86_01 "
          f"({time.perf_counter() - t0:.0f} s, load {os.getloadavg()[0]:.1f})\n")
    print("Held-out sessions: mis-cut AUC, mean (each) / F1 at ±0.5 s, mean (each) / boundaries found per true one\n")
    print("| sessions | " + " | ".join(names) + " |")
    print("|---|" + "---|" * len(names))
    for kind in kinds:
        cells = []
        for name in names:
            r = np.array(held[(kind, name)])
            cells.append(f"AUC {r[:, 0].mean():.3f} ({' / '.join(f'{v:.2f}' for v in r[:, 0])}); F1 {r[:, 1].mean():.3f} "
                         f"({' / '.join(f'{v:.2f}' for v in r[:, 1])}); {r[:, 2].mean():.2f}")
        print(f"| {kind} | " + " | ".join(cells) + " |")
    if not pieces:
        print(f"\n(no spliced sessions: no real recordings at {DATA})")
    print("\nWhole pipeline, F1 at ±0.5 s (mean error of matched pairs, frames; boundaries found / true)\n")
    print("| recording | " + " | ".join(names) + " |")
    print("|---|" + "---|" * len(names))
    for label, _, _ in recordings:
        print(f"| {label} | " + " | ".join(
            "{:.3f} ({:.1f}; {}/{})".format(*fixed[(label, name)]) for name in names) + " |")
    tuned = [label for label, _, _ in recordings if label.startswith("seed ")]
    if tuned:
        print(f"| tuning sessions {', '.join(t[5:] for t in tuned)}: mean | " + " | ".join(
            f"{np.mean([fixed[(t, name)][0] for t in tuned]):.3f}" for name in names) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
