"""The Effort that `Segment` events carry, on the segments livelaban itself cuts in the shared recordings,
against the Larboulette & Gibet descriptors of the same frames: what a downstream user receives (issue #17).

Each arm of each recording under the data folder is segmented alone (`markers.limbs: [<side>_arm]`, the
shipped config otherwise) twice in one run: with the arms' rating model (`model.rating: separate`, the
default) and with the vote model rating (`model.rating: votes`, the paper). The boundaries are the same in
both (the vote model's), so the two columns rate the same segments. Per check, the Spearman rho of the
segment's Effort against the signed descriptor, pooled over every segment of every arm (CMU 86_01 included);
86_01 alone in brackets. Nothing is tuned here.

    python bench/effort_segments.py [--data ../shared/data]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from livelaban.drivers.base import open_driver  # noqa: E402

from livelaban.config import Config, replace_in  # noqa: E402
from livelaban.effort.descriptors import descriptors  # noqa: E402
from livelaban.errors import LivelabanError  # noqa: E402
from livelaban.output.events import FACTORS, Segment  # noqa: E402
from livelaban.pipeline import Pipeline  # noqa: E402
from livelaban.train.realdata import CHECKS, rho_per_check, scan_arms  # noqa: E402
from livelaban.wiring import chain_factory, load_models  # noqa: E402

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
RATINGS = ("separate", "votes")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=DATA, help=f"the shared recordings (default: {DATA})")
    args = ap.parse_args(argv)
    if not args.data.is_dir():
        print(f"effort_segments: no data folder {str(args.data)!r} (--data PATH)", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    arms, _ = scan_arms(args.data, exclude=())
    # rows[rating] = list of (recording, effort [4], signed descriptors per check)
    rows: dict[str, list[tuple[str, np.ndarray, np.ndarray]]] = {r: [] for r in RATINGS}
    for arm in arms:
        for rating in RATINGS:
            cfg = replace_in(replace_in(Config(), "markers.limbs", [f"{arm.side}_arm"]), "model.rating", rating)
            with open_driver(f"replay:{args.data / arm.name}?speed=0") as driver:  # not strict: a second
                # performer (a prop's markers) that maps no arm is counted and left out
                pipe = Pipeline(driver, chain_factory(cfg, load_models(cfg)), [], status_interval_s=1e9)
                events = list(pipe.run())
            for seg in (e for e in events if isinstance(e, Segment)):
                if not np.isfinite(seg.effort).all() or seg.end >= len(arm.points):
                    continue
                try:
                    desc = descriptors(arm.points, seg.start, seg.end, fps=30.0)
                except LivelabanError:
                    continue
                effort = np.array([seg.effort[FACTORS.index(f)] for f, _, _ in CHECKS.values()])
                signed = np.array([sign * desc[d] for _, d, sign in CHECKS.values()])
                rows[rating].append((arm.name, effort, signed))
    seconds = time.perf_counter() - t0
    n = {r: len(v) for r, v in rows.items()}
    print(f"## Segment Effort against the descriptors, livelaban's own segments of {len(arms)} arms\n")
    print(f"{n['separate']} segments with the rating model, {n['votes']} with the vote model rating; {seconds:.0f} s; "
          f"load {os.getloadavg()[0]:.1f}\n")
    print("| check | factor | descriptor | rating model (86_01 alone) | vote model (86_01 alone) |")
    print("|---|---|---|---|---|")
    rhos = {rating: (rho_per_check([r[1:] for r in rows[rating]]),
                     rho_per_check([r[1:] for r in rows[rating] if r[0].startswith("cmu86")])) for rating in RATINGS}
    for key, (factor, name, sign) in CHECKS.items():
        cells = [f"{pooled[key]['rho']:+.2f} ({alone[key]['rho']:+.2f})" for pooled, alone in rhos.values()]
        print(f"| {key} | {factor} | {'−' if sign < 0 else '+'}{name} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
