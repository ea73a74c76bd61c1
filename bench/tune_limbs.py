"""Choose `scorer.min_extent` (a limb at rest casts no vote) on generated sessions with every arm voting.

The sessions are `generate_session(seed=1)` .. `(seed=4)` (tune_segmenter's; the shipped demo, seed 0, is not
tuned on). Each has a gesturing right arm and a left arm at rest, as a performer with one busy hand; the
pipeline runs as `livelaban segment` does (replay at speed 0 → `Pipeline` → `chain_factory`), once per
setting, with `markers.limbs` both arms, and beside it the right arm alone (the paper's single arm). Printed:
F1 at ±0.5 s against the gesture transitions and the mean error of matched pairs at ±1 s, per session and
mean. Rule (tune_segmenter's): of the settings whose mean F1 is within 0.02 of the best, the smallest error.

    python bench/tune_limbs.py [--seeds 1 2 3 4] [--grid 0 0.05 0.1 0.2 0.3]

`--check-86` prints instead, as a check (never tuned on), CMU 86_01's F1 at ±0.5 s against its Bonn and
behaviour boundaries (`bench/run_results.py`'s truths) for each set of voting limbs, at the shipped settings:

    python bench/tune_limbs.py --check-86
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def session_file(seed: int, directory: Path) -> tuple[Path, list[int]]:
    from livelaban.drivers.formats.c3d import write_c3d

    from livelaban.train.session import generate_session, transitions

    rec, boundaries = generate_session(seed=seed)
    path = directory / f"session{seed}.c3d"
    write_c3d(path, rec)
    return path, transitions(boundaries)


def run(path: Path, cfg, model) -> list[int]:
    from livelaban.output.events import Boundary
    from livelaban.wiring import run_offline

    _, events = run_offline(f"replay:{path}?speed=0", cfg, model)
    return [e.frame for e in events if isinstance(e, Boundary) and e.status == "final"]


def scores(pred: list[int], truth: list[int]) -> tuple[float, float]:
    from livelaban.evaluate import boundary_scores

    tol = boundary_scores(pred, truth, fps=30.0)["tolerances"]
    return float(tol[0.5]["f1"]), float(tol[1.0]["mae_frames"])


def check_86(base) -> int:
    """CMU 86_01 with each set of voting limbs, the shipped settings otherwise."""
    sys.path.insert(0, str(ROOT / "bench"))
    from run_results import run, truth_sets

    from livelaban.output.events import Boundary
    from livelaban.wiring import load_models

    sets = [(name, url, truth) for name, url, truth in truth_sets() if "86_01" in name]
    if not sets:
        print("../shared/data/cmu86 is absent: nothing to check")
        return 0
    models = load_models(base)
    for limbs in (["right_arm"], ["right_arm", "left_arm"], ["right_leg", "left_leg"],
                  ["right_arm", "left_arm", "right_leg", "left_leg"]):
        cfg = dataclasses.replace(base, markers=dataclasses.replace(base.markers, limbs=limbs))
        cells = []
        for name, url, truth in sets:
            events, _, _ = run(url, cfg, models)
            pred = [e.frame for e in events if isinstance(e, Boundary) and e.status == "final"]
            cells.append(f"{name.split(': ')[1]} F1@0.5s {scores(pred, truth)[0]:.3f} ({len(pred)} found)")
        print(f"{' + '.join(limbs):42s} " + "; ".join(cells), flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    from livelaban.config import Config
    from livelaban.wiring import load_model

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4])
    ap.add_argument("--grid", type=float, nargs="+", default=[0.0, 0.05, 0.1, 0.2, 0.3])
    ap.add_argument("--check-86", action="store_true", help="CMU 86_01 per set of voting limbs (a check)")
    args = ap.parse_args(argv)
    base = Config()
    if args.check_86:
        return check_86(base)
    model = load_model(base)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        files = [session_file(seed, Path(tmp)) for seed in args.seeds]
        for limbs in (["right_arm"], ["right_arm", "left_arm"]):
            for extent in args.grid:
                cfg = dataclasses.replace(
                    base, markers=dataclasses.replace(base.markers, limbs=limbs),
                    scorer=dataclasses.replace(base.scorer, min_extent=extent))
                per = [scores(run(path, cfg, model), truth) for path, truth in files]
                f1, err = np.mean([p[0] for p in per]), np.mean([p[1] for p in per])
                rows.append((" + ".join(limbs), extent, f1, err))
                cells = " ".join(f"{a:.3f}/{b:.1f}" for a, b in per)
                print(f"{' + '.join(limbs):22s} min_extent {extent:<5g} F1@0.5s {f1:.3f} error {err:.2f}  ({cells})",
                      flush=True)
    both = [r for r in rows if "left_arm" in r[0]]
    best = max(r[2] for r in both)
    pick = min((r for r in both if r[2] >= best - 0.02), key=lambda r: r[3])
    print(f"chosen for both arms: min_extent {pick[1]:g} (F1 {pick[2]:.3f}, error {pick[3]:.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
