"""Choose the phrase level's settings on spliced sessions (`bench/phrase_sessions.py`), never on CMU 86_01.

For every setting of a small grid (window, threshold, radius; min_gap and snap fixed), the phrase picker
runs on the whole-body descriptor of every session of the tuning seeds (1, 2) and is scored by
`livelaban.evaluate.boundary_scores` against the joins, F1 at ±0.5 s pooled over the sessions; the best
setting is then scored on seed 3's sessions, held out. No gesture level runs here (the pieces carry no
marker names), so nothing snaps: this chooses the two-window test alone.

    python bench/tune_phrases.py
"""

from __future__ import annotations

import itertools
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from bench.phrase_sessions import RATE_HZ, make_sessions  # noqa: E402
from livelaban.evaluate import boundary_scores  # noqa: E402
from livelaban.segment.phrases import (  # noqa: E402
    PhraseSettings,
    novelty_offline,
    pick_phrases_offline,
)
from livelaban.segment.wholebody import CloudSampler, describe_offline  # noqa: E402

MODEL_RATE = 30.0
GRID = {"window": (30, 45, 60, 90), "threshold": (0.5, 1.0, 1.5, 2.0, 3.0), "radius": (30, 45, 60)}


def session_rows(sess) -> np.ndarray:
    """The descriptor rows of a spliced session, through the same sampler the chain uses."""
    sampler = CloudSampler(rate_hz=MODEL_RATE)
    clouds = [c for i, p in enumerate(sess.positions) for _, c in sampler.process((i / RATE_HZ, p))]
    return describe_offline(np.array(clouds), up_axis="z", rate_hz=MODEL_RATE)


def pooled(rows_truth: list[tuple[np.ndarray, list[int]]], settings: PhraseSettings, cache: dict | None = None) -> dict:
    """F1, precision, recall at ±0.5 s over all sessions (counts summed), and phrases found per minute."""
    tp = n_pred = n_true = 0
    minutes = 0.0
    cache = {} if cache is None else cache
    for i, (rows, truth) in enumerate(rows_truth):
        key = (i, settings.window)
        if key not in cache:
            cache[key] = novelty_offline(rows, settings.window)
        pred = [p.frame for p in pick_phrases_offline(rows, settings, nov=cache[key]) if p.status == "final"]
        s = boundary_scores(pred, truth, fps=MODEL_RATE, n_frames=len(rows))["tolerances"][0.5]
        tp += s["n_matched"]
        n_pred += len(pred)
        n_true += len(truth)
        minutes += len(rows) / MODEL_RATE / 60
    p = tp / n_pred if n_pred else 0.0
    r = tp / n_true if n_true else 0.0
    return {"f1": 2 * p * r / (p + r) if p + r else 0.0, "precision": p, "recall": r,
            "per_min": n_pred / minutes, "true_per_min": n_true / minutes}


def sets(seeds) -> list[tuple[np.ndarray, list[int]]]:
    out = []
    for seed in seeds:
        for sess in make_sessions(seed):
            out.append((session_rows(sess), [int(round(t * MODEL_RATE)) for t in sess.truth_s]))
    return out


def tune(tuning_seeds=(1, 2), held_out_seed=3) -> tuple[PhraseSettings, dict, dict, list]:
    train = sets(tuning_seeds)
    table, cache = [], {}
    for w, th, rad in itertools.product(*GRID.values()):
        st = PhraseSettings(window=w, threshold=th, radius=rad, min_gap=60, snap=15)
        table.append((pooled(train, st, cache), st))
    table.sort(key=lambda x: -x[0]["f1"])
    best_score, best = table[0]
    return best, best_score, pooled(sets((held_out_seed,)), best), table


def main() -> int:
    best, score, held, table = tune()
    for sc, st in table[:10]:
        print(f"window {st.window} threshold {st.threshold:g} radius {st.radius}: F1 {sc['f1']:.3f} "
              f"(P {sc['precision']:.2f}, R {sc['recall']:.2f}, {sc['per_min']:.1f}/min vs {sc['true_per_min']:.1f})")
    print(f"best {best}: tuning F1 {score['f1']:.3f}, held-out seed 3 F1 {held['f1']:.3f} "
          f"(P {held['precision']:.2f}, R {held['recall']:.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
