"""Choose `scorer.min_extent` (a limb at rest casts no vote) on generated sessions with every arm voting.

The sessions are `generate_session(seed=1)` .. `(seed=4)` (tune_segmenter's; the shipped demo, seed 0, is not
tuned on). Each has a gesturing right arm and a left arm at rest, as a performer with one busy hand; the
pipeline runs as `livelaban segment` does (replay at speed 0 → `Pipeline` → `chain_factory`), once per
setting, with `markers.limbs` both arms, and beside it the right arm alone (the paper's single arm). Printed:
F1 at ±0.5 s against the gesture transitions and the mean error of matched pairs at ±1 s, per session and
mean. Rule (tune_segmenter's): of the settings whose mean F1 is within 0.02 of the best, the smallest error.

    python bench/tune_limbs.py [--seeds 1 2 3 4] [--grid 0 0.05 0.1 0.2 0.3]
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


def main(argv: list[str] | None = None) -> int:
    from livelaban.config import Config
    from livelaban.wiring import load_model

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4])
    ap.add_argument("--grid", type=float, nargs="+", default=[0.0, 0.05, 0.1, 0.2, 0.3])
    args = ap.parse_args(argv)
    base = Config()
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
