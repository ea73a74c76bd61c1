"""Distilled mode (`model.mode: distilled`) against the ensemble: agreement, segmentation, per-frame cost.

Prints:
1. agreement of the distilled model with the ensemble over every candidate segment of held-out generated
   sessions (`distill.CHECK_SEEDS + i`, seeds no ensemble or distillation saw): per factor the share of
   candidates with the same winning class and the correlation of (condensing − indulging); the share of
   candidates whose vote (properly classified or not, `scorer.confidence`) is the same, and the votes'
   precision and recall against the ensemble's;
2. the boundaries of the whole pipeline (`livelaban segment`, final boundaries; `markers.limbs: [right_arm]`,
   the arm that gestures in these recordings) in both modes on the demo (`replay/demo.c3d`, truth
   `demo.boundaries.csv`) and on the tuning sessions (`generate_session(seed)`, truth their transitions): F1
   at ±0.5 s and mean error of each mode against the truth, and of the distilled boundaries against the
   ensemble's;
3. the per-frame cost of one performer's segmenter with `--limbs` voters (one feature stream of every limb,
   per limb a scorer; one histogram pair and the pickers), fed every limb's model frame, in both modes, alternating over
   `--rounds`: the arm model stands in for the leg's (same format) on different arm streams (the demo's right
   and left arms, then tuning sessions' right arms); and one limb's whole chain as `bench_live.py` times it.

    python bench/bench_distill.py [--ensemble PATH] [--distilled PATH] [--sessions 4] [--seeds 1 2 3 4]
                                  [--limbs 4] [--rounds 2] [--only agreement|segment|cost]
                                  [--distilled-confidence C]

Times are wall clock, one core, onnxruntime 1 thread; run it on an idle machine.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BUDGET_MS = 6.0  # issue 13: p99 per 30 Hz frame for four limbs on one core


def _configs(args):
    from livelaban.config import Config, replace_in
    from livelaban.wiring import load_model

    base = replace_in(Config(), "markers.limbs", ["right_arm"])  # the arm that gestures, whose truth we have
    cfg_e = replace_in(base, "model.path", args.ensemble)
    cfg_d = replace_in(replace_in(base, "model.mode", "distilled"), "model.path", args.distilled)
    if args.distilled_confidence is not None:
        cfg_d = replace_in(cfg_d, "scorer.confidence", args.distilled_confidence)
    return (cfg_e, load_model(cfg_e)), (cfg_d, load_model(cfg_d))


def agreement(args, ens, dis) -> None:
    from livelaban.output.events import FACTORS
    from livelaban.train.distill import CHECK_SEEDS, arm_sessions, check

    print(f"\n1. agreement over every candidate of {args.sessions} held-out sessions (seeds "
          f"{CHECK_SEEDS}..{CHECK_SEEDS + args.sessions - 1}; confidence {ens[0].scorer.confidence:g})")
    head = "  ".join(f"{f:>13}" for f in FACTORS)
    print(f"  {'seed':>6}  {'candidates':>10}  class agreement / effort corr: {head}  votes: same  ens share  "
          f"dis share  precision  recall")
    rows = []
    for i in range(args.sessions):
        sid = CHECK_SEEDS + i
        points, _ = arm_sessions(75.0)(sid)
        a = check(ens[1], dis[1], points)
        rows.append(a)
        cells = "  ".join(f"{a[f]['class_agreement']:.3f} / {a[f]['effort_correlation']:.3f}" for f in FACTORS)
        print(f"  {sid:>6}  {a['n']:>10}  {'':30}{cells}  {a['vote_agreement']:10.3f}  {a['teacher_vote_share']:9.3f}  "
              f"{a['student_vote_share']:9.3f}  {a['vote_precision']:9.3f}  {a['vote_recall']:6.3f}")
    mean = {f: (np.mean([r[f]["class_agreement"] for r in rows]), np.mean([r[f]["effort_correlation"] for r in rows]))
            for f in FACTORS}  # fmt: skip
    cells = "  ".join(f"{c:.3f} / {r:.3f}" for c, r in mean.values())
    print(f"  {'mean':>6}  {'':>10}  {'':30}{cells}  {np.mean([r['vote_agreement'] for r in rows]):10.3f}")


def _recordings(seeds: list[int], tmp: Path):
    """(name, replay URL, truth frames): the demo, then each tuning session written as C3D."""
    from livelaban.drivers.formats.c3d import write_c3d

    from livelaban.cli import read_truth
    from livelaban.train.session import generate_session, transitions

    out = [("demo", f"replay:{ROOT / 'replay' / 'demo.c3d'}?speed=0",
            read_truth(str(ROOT / "replay" / "demo.boundaries.csv")))]
    for seed in seeds:
        rec, bounds = generate_session(seed=seed)
        path = tmp / f"session-{seed}.c3d"
        write_c3d(path, rec)
        out.append((f"seed {seed}", f"replay:{path}?speed=0", transitions(bounds)))
    return out


def segment(args, ens, dis) -> None:
    from livelaban.evaluate import boundary_scores
    from livelaban.output.events import Boundary
    from livelaban.wiring import run_offline

    def finals(url, cfg, model):
        t0 = time.perf_counter()
        pipe, events = run_offline(url, cfg, model)
        n = max(c.n_model_frames for c in pipe.chains.values())
        return [e.frame for e in events if isinstance(e, Boundary) and e.status == "final"], n, time.perf_counter() - t0

    def f1(pred, truth, n):
        tol = boundary_scores(pred, truth, fps=30.0, n_frames=n)["tolerances"][0.5]
        return tol["f1"], tol["mae_frames"]

    print("\n2. final boundaries of the whole pipeline (livelaban segment), F1 at ±0.5 s (mean error of matched "
          "pairs, frames)")
    print(f"  {'recording':<10} {'truth':>5} {'ens':>4} {'dis':>4}  {'ensemble vs truth':>18}  "
          f"{'distilled vs truth':>18}  {'distilled vs ensemble':>21}  offline time ens / dis")
    sums = np.zeros(3)
    with tempfile.TemporaryDirectory() as tmp:
        recs = _recordings(args.seeds, Path(tmp))
        for name, url, truth in recs:
            pe, n, te = finals(url, *ens)
            pd, _, td = finals(url, *dis)
            scores = [f1(pe, truth, n), f1(pd, truth, n), f1(pd, pe, n)]
            sums += [s[0] for s in scores]
            cells = "  ".join(f"{s[0]:12.3f} ({s[1]:4.1f})" for s in scores)
            print(f"  {name:<10} {len(truth):>5} {len(pe):>4} {len(pd):>4}  {cells}     {te:5.1f} / {td:4.1f} s")
    m = sums / len(recs)
    print(f"  {'mean':<10} {'':>5} {'':>4} {'':>4}  {m[0]:12.3f}{'':7}  {m[1]:12.3f}{'':7}  {m[2]:12.3f}")


def _streams(n_limbs: int, cfg):
    """`n_limbs` normalised arm streams of equal length (model frames [n, 5, 3])."""
    from livelaban.drivers.formats import read_recording

    from livelaban.train.session import session_points
    from livelaban.wiring import model_points

    rec = read_recording(str(ROOT / "replay" / "demo.c3d"))
    out = [model_points(rec, cfg, side="right"), model_points(rec, cfg, side="left")]
    seed = 1
    while len(out) < n_limbs:
        out.append(session_points(seed)[0])
        seed += 1
    n = min(len(p) for p in out)
    return [np.asarray(p[:n], np.float32) for p in out[:n_limbs]]


LIMBS = ("right_arm", "left_arm", "right_leg", "left_leg")


def _limbs_cost(cfg, model, streams) -> np.ndarray:
    """Milliseconds per model frame of one performer's segmenter with a voter per stream (the limbs of
    `LIMBS`; the arm model stands in for the leg's), fed the limbs' frame k together."""
    from livelaban.wiring import build_segmenter

    seg = build_segmenter(cfg, {"arm": model, "leg": model}, limbs=LIMBS[: len(streams)])
    points = np.stack(streams, axis=1)  # [n, limbs, 5, 3]
    ms = np.empty((2, len(points)))  # wall clock, and this thread's CPU time (what other jobs do not inflate)
    for k in range(ms.shape[1]):
        t0, c0 = time.perf_counter(), time.thread_time()
        seg.process((k, points[k]))
        ms[:, k] = (time.perf_counter() - t0) * 1e3, (time.thread_time() - c0) * 1e3
    return ms


def _chain_cost(cfg, model) -> np.ndarray:
    """Milliseconds per model frame of one performer's whole chain on the demo (as bench_live.py times it)."""
    from livelaban.drivers.base import open_driver

    from livelaban.wiring import chain_factory

    with open_driver(f"replay:{ROOT / 'replay' / 'demo.c3d'}?speed=0") as driver:
        frames = list(driver)
        info = next(iter(driver.streams.values()))
    chain = chain_factory(cfg, model)(info)
    per: list[float] = []
    for f in frames:
        n0 = chain.n_model_frames
        t0 = time.perf_counter()
        chain.process(f)
        dt = (time.perf_counter() - t0) * 1e3
        made = chain.n_model_frames - n0
        per.extend([dt / made] * made if made else [])
    return np.asarray(per)


def cost(args, ens, dis) -> None:
    def pct(ms: np.ndarray) -> str:
        return f"p50 {np.percentile(ms, 50):6.2f}  p99 {np.percentile(ms, 99):6.2f}  max {ms.max():6.2f} ms"

    streams = _streams(args.limbs, ens[0])
    print(f"\n3. per model frame, one core, {len(streams[0])} frames; load {os.getloadavg()[0]:.2f} at the start "
          f"(budget for {args.limbs} limbs: p99 <= {BUDGET_MS:g} ms)")
    for r in range(args.rounds):
        for name, (cfg, model) in (("ensemble", ens), ("distilled", dis)):
            limbs, cpu = _limbs_cost(cfg, model, streams)
            chain = _chain_cost(cfg, model)
            met = "met" if np.percentile(limbs, 99) <= BUDGET_MS else "NOT met"
            print(f"  round {r + 1} {name:<9}  {args.limbs} limbs' segmenter     {pct(limbs)}  ({met})")
            print(f"  round {r + 1} {name:<9}    the same, CPU time       {pct(cpu)}")
            print(f"  round {r + 1} {name:<9}  1 limb, whole chain     {pct(chain)}")
    print(f"  load {os.getloadavg()[0]:.2f} at the end")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ensemble", default="", help="the ensemble (default: the shipped effort.onnx)")
    ap.add_argument("--distilled", default="", help="the distilled model (default: the shipped effort-distilled.onnx)")
    ap.add_argument("--sessions", type=int, default=4, help="held-out sessions for the agreement")
    ap.add_argument("--seeds", type=int, nargs="*", default=[1, 2, 3, 4], help="tuning sessions segmented")
    ap.add_argument("--limbs", type=int, default=4)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--only", choices=["agreement", "segment", "cost"])
    ap.add_argument("--distilled-confidence", type=float,
                    help="scorer.confidence in distilled mode (default: config's, as in ensemble mode)")
    args = ap.parse_args(argv)
    ens, dis = _configs(args)
    print(f"ensemble {ens[1]!r}\ndistilled {dis[1]!r}")
    for part in (agreement, segment, cost):
        if args.only in (None, part.__name__):
            part(args, ens, dis)
            sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
