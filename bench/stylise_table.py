"""The Larboulette & Gibet descriptors of every stylisation method's takes, per labelled factor and level, side
by side: EMOTE (`train/corpus.py`), `warp` and `dynamics` (`train/stylise.py`) on synthetic bases (neutral EMOTE
strokes of the 12 primitives) and on real bases (movement pieces of the shared recordings). The medians it
prints are docs/model.md's table in "Other stylisation methods".

    python bench/stylise_table.py [--performers 6] [--data ../shared/data]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from livelaban.effort.descriptors import descriptors  # noqa: E402
from livelaban.train.body import sample_performer  # noqa: E402
from livelaban.train.corpus import perform, sample_efforts  # noqa: E402
from livelaban.train.stylise import NEW_METHODS, stylise, synthetic_base  # noqa: E402

FACTORS = ("Space", "Time", "Weight", "Flow")
LEVELS = (("indirect", "neutral", "direct"), ("sustained", "neutral", "sudden"), ("light", "neutral", "strong"),
          ("free", "neutral", "bound"))
COLUMNS = ("space_path_ratio", "time_mean_acceleration", "weight_peak_kinetic", "flow_log_dimensionless_jerk",
           "flow_speed_minima_hz")
SEED = 11  # not the training seed: these performers are not the shipped corpus's


def table(method: str, bases: str, n_performers: int, real: list) -> dict:
    rows: dict = {}
    for i in range(n_performers):
        performer = sample_performer(np.random.default_rng([SEED, i]), index=i)
        pool = real[i::n_performers] if bases == "real" else range(12)
        for b, base in enumerate(pool):
            for f in range(4):
                for lv in range(3):
                    rng = np.random.default_rng([SEED, i, b, f, lv])
                    eff = sample_efforts(f, lv, rng)
                    if method == "emote":
                        tk = perform(int(base), eff, performer, rng, factor=f, level=lv)
                    else:
                        pts = base.points if bases == "real" else synthetic_base(int(base), performer, rng)
                        tk = stylise(method, pts, eff, performer, rng, factor=f, level=lv)
                    d = descriptors(tk.points, tk.stroke_start, tk.stroke_end)
                    rows.setdefault((f, lv), []).append([d[c] for c in COLUMNS] + [tk.stroke_end - tk.stroke_start])
    return {k: (np.median(v, axis=0), len(v)) for k, v in rows.items()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--performers", type=int, default=6)
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data"))
    args = ap.parse_args()
    real: list = []
    if Path(args.data).is_dir():
        from livelaban.train.realdata import real_arms, real_bases

        real = real_bases(real_arms(args.data))
    else:
        print(f"no real recordings at {args.data}: synthetic bases only", file=sys.stderr)
    runs = [("emote", "synthetic")] + [(m, b) for m in NEW_METHODS for b in ("synthetic", "real") if b != "real" or real]
    print(f"Medians over {args.performers} performers (seed {SEED}); synthetic bases: the 12 primitives; real bases: "
          f"{len(real)} movement pieces of the shared recordings, split among the performers.\n")
    print("| method | bases | factor | level | n | path/chord | mean abs(a) | peak abs(v)^2 | LDJ | minima/s | frames |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for method, bases in runs:
        t = table(method, bases, args.performers, real)
        for (f, lv), (med, n) in sorted(t.items()):
            own = {0: 0, 1: 1, 2: 2, 3: 3}[f]
            cells = [f"**{v:.2f}**" if (j == own or (f == 3 and j == 4)) else f"{v:.2f}" for j, v in enumerate(med[:5])]
            print(f"| {method} | {bases} | {FACTORS[f]} | {LEVELS[f][lv]} | {n} | " + " | ".join(cells)
                  + f" | {med[5]:.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
