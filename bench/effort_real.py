"""The Effort model on real motion (issue #17, item 3): its per-segment Effort against the Larboulette & Gibet
descriptors on every arm of the shared recordings, and the base motions those arms give for stylisation.

Run: python bench/effort_real.py [--data ../shared/data] [--model PATH ...]
Prints markdown, every model side by side (default: the shipped vote model and the shipped rating model):
per check the Spearman rho pooled over every movement segment of every arm (CMU 86_01
included: it is held out from training, not from a check), then per recording with 8 or more segments;
then per arm its frames and base motions (`real_bases` defaults; 86_01's are not for training), and the
recordings or sides that map no arm. Exit code 2 when the data folder is absent.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from livelaban.effort.model import EffortModel  # noqa: E402
from livelaban.train.realdata import CHECKS, descriptor_check, real_bases, scan_arms  # noqa: E402

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
HELD_OUT = ("cmu86",)  # real_arms' default exclusion: the segmentation check take


def _f(x: float) -> str:
    return "–" if not np.isfinite(x) else f"{x:+.2f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=DATA, help=f"the shared recordings (default: {DATA})")
    ap.add_argument("--model", action="append", help="an Effort model to check, repeatable; \"\" the shipped vote "
                    "model, \"rating\" the shipped rating model (default: both, side by side)")
    args = ap.parse_args(argv)
    if not args.data.is_dir():
        print(f"effort_real: no data folder {str(args.data)!r} (the shared recordings; --data PATH)", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    arms, skipped = scan_arms(args.data, exclude=())
    models = [EffortModel.load(None, limb="rating") if m == "rating" else EffortModel.load(m or None)
              for m in (args.model or ["", "rating"])]
    checks = [descriptor_check(arms, model) for model in models]
    seconds = time.perf_counter() - t0

    print("## Effort against the descriptors, side by side\n")
    for i, (model, check) in enumerate(zip(models, checks), 1):
        print(f"{i}. {model.source} ({model.mode}): {check['n_segments']} movement segments of {len(arms)} arms "
              f"({check['n_unrated']} unrated, {check['n_undescribed']} without descriptors)")
    print(f"\n{seconds:.0f} s in all.\n")
    print("| check | factor (condensing +) | descriptor | " + " | ".join(f"rho {i}" for i in range(1, len(models) + 1))
          + " | n |")
    print("|---|---|---|" + "---|" * len(models) + "---|")
    for key, (factor, name, sign) in CHECKS.items():
        rhos = " | ".join(_f(c["pooled"][key]["rho"]) for c in checks)
        print(f"| {key} | {factor} | {'−' if sign < 0 else '+'}{name} | {rhos} | {checks[0]['pooled'][key]['n']} |")
    print("\nPer recording (rho of each model in turn, 1/2/...):\n")
    print("| recording | n | " + " | ".join(CHECKS) + " |")
    print("|---|---|" + "---|" * len(CHECKS))
    for name, r in checks[0]["per_recording"].items():
        cells = [" / ".join(_f(c["per_recording"][name]["rho"][k]) for c in checks) for k in CHECKS]
        print(f"| {name} | {r['n']} | " + " | ".join(cells) + " |")

    print("\n## Base motions (real_bases defaults: 24..96 frames, wrist path >= 0.3 arm lengths)\n")
    print("| recording | side | frames | finite frames | bases | frames per base (median) |")
    print("|---|---|---|---|---|---|")
    n_train = 0
    for arm in arms:
        bases = real_bases([arm])
        held = arm.name.split("/")[0] in HELD_OUT
        n_train += 0 if held else len(bases)
        finite = int(np.isfinite(arm.points).all(axis=(1, 2)).sum())
        median = f"{np.median([len(b.points) for b in bases]):.0f}" if bases else "–"
        print(f"| {arm.name}{' (held out)' if held else ''} | {arm.side} | {len(arm.points)} | {finite} | "
              f"{len(bases)} | {median} |")
    print(f"\n{n_train} bases for training (without {', '.join(HELD_OUT)}).")
    if skipped:
        print("\nSkipped: " + "; ".join(f"{name} ({reason})" for name, reason in skipped) + ".")
    return 0


if __name__ == "__main__":
    sys.exit(main())
