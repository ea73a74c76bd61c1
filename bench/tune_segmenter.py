"""Choose the segmentation defaults on sessions the demo is not; prints them (they go into config.yaml).

The tuning sessions are `generate_session(seed=1)` .. `(seed=4)` (other simulated performers and other gestures
than the shipped demo, which is seed 0 and stays for evaluation, `bench/run_results.py`). The model's ratings of
every candidate segment are computed once per session by the exhaustive offline search (equal to the streaming
scorer, `tests/test_scorer.py`; `--cache DIR` keeps them, keyed by the model file's hash); each setting then
only re-votes and re-picks with the offline references (equal to the online stages, `tests/test_peaks.py`):

    hard-vote confidence × start-vote weight:          votes → histogram
        × locate (max, centroid) × min_gap:
            threshold picker (window 100), min_peak:   boundaries → F1 at ±0.5 s, mean error at ±1 s
            extrema picker, prune:                     ...

Rule: of the settings whose mean F1 at ±0.5 s over the sessions is within 0.02 of the best, the one with the
smallest mean boundary error of matched pairs at ±1 s (the paper's Table 5 error, goal 9.2 frames). The shared
keys (confidence, start weight, locate, min_gap) are chosen by both pickers' mean at each one's best size.

The fast pickers (`peaks.method: causal`, `peaks.causal` on every vote, `peaks.causal_provisional` on the end
votes) are chosen by the same rule on the same sessions, with the scorer's settings of config.yaml (shared with
the paper's pickers, which stay as they are), over the grid `CAUSAL_GRID`; the paper's pickers at their config
values are printed beside them (final and provisional), the yardstick for the default.

    python bench/tune_segmenter.py [--model PATH] [--seeds 1 2 3 4] [--cache DIR] [--only paper|causal]
                                   [--confidence C]   # the fast pickers' vote confidence (default: config.yaml's)
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def session_points(seed: int, cfg):
    """The tuning session through the offline references of marker map, resampler and normaliser."""
    from livelaban.train.session import session_points as points_of
    from livelaban.train.session import transitions

    points, strokes, _ = points_of(seed, rate_hz=cfg.resample.rate_hz, max_gap_s=cfg.resample.max_gap_s,
                                   scale_frames=cfg.normalize.scale_frames)
    return points, transitions(strokes)


def all_ratings(points, model, cfg):
    """Mean variant ratings of every candidate segment: (starts, ends, ratings [n, 4, 3])."""
    from livelaban.effort.features import FeatureStream, batch_features
    from livelaban.segment.scorer import IncrementalScorer, score_offline

    sc = IncrementalScorer(model=model, min_len=cfg.scorer.min_len, max_len=cfg.scorer.max_len)
    n = len(points) - FeatureStream(select=np.arange(1)).lag
    lengths = np.arange(sc.feature_min_len, sc.feature_max_len + 1)
    ends = np.repeat(np.arange(n), len(lengths))
    starts = ends - np.tile(lengths, n)
    rows = np.full((ends.size, len(model.feature_index)), np.nan)
    ok = starts >= 0
    rows[ok] = batch_features(points[:n + FeatureStream(select=np.arange(1)).lag], starts[ok], ends[ok],
                              select=model.feature_index)
    rows = rows.reshape(n, len(lengths), -1).astype(np.float32)
    _, ratings = score_offline(rows, model, min_len=cfg.scorer.min_len, max_len=cfg.scorer.max_len,
                               confidence=0.0)
    keys = sorted(ratings)
    return (np.array([k[0] for k in keys]), np.array([k[1] for k in keys]),
            np.stack([ratings[k] for k in keys]), n)


CONFIDENCES = (0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.55, 0.6)
START_WEIGHTS = (1.0, 0.5, 0.25, 0.0)  # a segment's start vote, its end vote weighing 1 (the paper: 1)
LOCATES = ("max", "centroid")
MIN_GAPS = (0, 20, 30)  # frames; 20 = the shortest candidate segment
SIZES = {"threshold": (0.5, 1.0, 2.0, 4.0, 8.0, 16.0), "extrema": (2.0, 4.0, 8.0, 16.0, 32.0, 64.0)}  # min_peak, prune
KNOBS = {"threshold": "min_peak", "extrema": "prune"}
F1_SLACK = 0.02  # settings within this of the best mean F1 at ±0.5 s compete on the mean error at ±1 s


def choose(rows: list) -> tuple:
    """Of (f1, error, ...) rows, the one with the smallest error among those within F1_SLACK of the best F1."""
    best = max(r[0] for r in rows)
    return min((r for r in rows if r[0] >= best - F1_SLACK), key=lambda r: (r[1], -r[0]))


def cached_ratings(seed: int, model, cfg, cache: Path | None):
    """`all_ratings` of the tuning session `seed`, from `cache` when it holds them for this model."""
    import hashlib
    from importlib import resources

    onnx = Path(cfg.model.path) if cfg.model.path else resources.files("livelaban") / "models" / "effort.onnx"
    key = hashlib.sha256(onnx.read_bytes()).hexdigest()[:12]
    path = cache / f"ratings-seed{seed}-{key}.npz" if cache else None
    if path is not None and path.exists():
        d = np.load(path)
        return d["starts"], d["ends"], d["ratings"], int(d["n"]), d["truth"].tolist()
    points, truth = session_points(seed, cfg)
    starts, ends, ratings, n = all_ratings(points, model, cfg)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, starts=starts, ends=ends, ratings=ratings, n=n, truth=np.asarray(truth))
    return starts, ends, ratings, n, truth


def pick(hist: np.ndarray, method: str, size: float, locate: str, min_gap: int, window: int):
    from livelaban.segment.peaks import make_picker

    kw = {"min_peak": size} if method == "threshold" else {"prune": size}
    picker = make_picker(method, window=window, locate=locate, min_gap=min_gap, **kw)
    return [f for f, _ in picker.peaks_in(hist)]


CAUSAL_GRID = {  # `CausalPicker` keys (the fast provisional picker, end votes)
    "window": (100,), "min_peak": (0.0, 4.0, 8.0), "pre": (5, 20, 45), "fall": (1, 2, 3), "drop": (0.0, 1.0, 2.0, 4.0),
    "min_gap": (15, 30), "shift": (0, 2, 4, 6, 8, 10, 12), "locate": ("max",),
}
FINAL_GRID = {  # `CausalPicker` keys (the fast final picker, every vote, looking ahead)
    "window": (50, 70, 100), "min_peak": (0.0, 2.0, 4.0), "pre": (10, 20, 30), "fall": (3, 5, 8, 12),
    "drop": (0.0, 2.0, 4.0), "min_gap": (15, 20, 30), "shift": (0, 2, 4, 6, 8), "locate": ("max",),
}


def open_bounds(starts, ends, weights, n: int, cfg):
    """`bounds(d)` for `causal_peaks`: the bins after the first d final ones as the segmenter shows them to
    the final picker (their votes so far, and at most every vote still to come), from the rated segments."""
    from livelaban.segment.histogram import histogram_offline, segment_votes

    sc, sw = cfg.scorer, cfg.scorer.start_weight
    n_seg = sc.max_len - sc.min_len + 1
    keep = np.asarray(weights) > 0
    s, e, w = np.asarray(starts)[keep], np.asarray(ends)[keep], np.asarray(weights)[keep]
    end_votes = histogram_offline(segment_votes(s, e, w, start_weight=0.0), n)
    by_start: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    order = np.argsort(s, kind="stable")
    for q, idx in zip(*np.unique(s[order], return_index=True)):
        stop = idx + int((s[order] == q).sum())
        by_start[int(q)] = (e[order][idx:stop], w[order][idx:stop])

    def bounds(d: int):
        rated = d - 1 + sc.max_len  # the newest segment end rated when bin d - 1 has just become final
        low, high = [], []
        for q in range(d, d + 12):
            ee, ww = by_start.get(q, (np.empty(0), np.empty(0)))
            lo = (end_votes[q] if q <= rated and q < n else 0.0) + sw * float(ww[ee <= rated].sum())
            to_come = min(n_seg, max(0, sc.max_len - max(rated - q, sc.min_len - 1)))
            low.append(lo)
            high.append(lo + sw * to_come + (n_seg if q > rated else 0))
        return low, high

    return bounds


def tune_causal(sessions, cfg) -> None:
    """Choose `peaks.causal` (the final picker, all votes) and `peaks.causal_provisional` (end votes); print
    them beside the paper's pickers at their config values, final and provisional."""
    from livelaban.config import replace_in
    from livelaban.evaluate import boundary_scores
    from livelaban.segment.histogram import histogram_offline, segment_votes
    from livelaban.segment.peaks import causal_peaks, make_pickers
    from livelaban.segment.scorer import classify

    fps = cfg.resample.rate_hz
    hists = []
    for starts, ends, ratings, n, truth in sessions:
        w = classify(ratings, vote=cfg.scorer.vote, confidence=cfg.scorer.confidence)
        full = histogram_offline(segment_votes(starts, ends, w, start_weight=cfg.scorer.start_weight), n)
        end = histogram_offline(segment_votes(starts, ends, w, start_weight=0.0), n)
        hists.append((full, end, truth, n))

    def rate(preds_per_session) -> tuple:
        rows = []
        for pred, (_, _, truth, n) in zip(preds_per_session, hists):
            t = boundary_scores(pred, truth, fps=fps, n_frames=n)["tolerances"]
            rows.append((t[0.5]["f1"], _mae(t[1.0])))
        a = np.array(rows)
        return float(a[:, 0].mean()), float(a[:, 1].mean())

    for method in ("threshold", "extrema"):
        paper = replace_in(replace_in(cfg, "peaks.method", method), "peaks.provisional_method", "same")
        final, prov = make_pickers(paper.peaks)
        f = rate([[b for b, _ in final.peaks_in(full)] for full, _, _, _ in hists])
        p = rate([[b for b, _ in prov.peaks_in(end)] for _, end, _, _ in hists])
        print(f"paper's {method} picker (config.yaml): final F1@0.5s {f[0]:.3f}, error {f[1]:.1f} frames; "
              f"provisional F1@0.5s {p[0]:.3f}, error {p[1]:.1f} frames")
    rows = []
    for values in itertools.product(*FINAL_GRID.values()):
        kw = dict(zip(FINAL_GRID, values))
        rows.append((*rate([[b for b, _, _ in causal_peaks(h[0], **kw)] for h in hists]), kw))
    f1, err, kw = choose(rows)
    from livelaban.effort.features import FeatureStream

    lag = FeatureStream(select=np.arange(1)).lag
    lat = []  # decision frame minus reported frame, looking ahead as the segmenter does
    for (starts, ends, ratings, n, _), (full, _, _, _) in zip(sessions, hists):
        w = classify(ratings, vote=cfg.scorer.vote, confidence=cfg.scorer.confidence)
        for f, _, at in causal_peaks(full, **kw, bounds=open_bounds(starts, ends, w, n, cfg)):
            if at < n:
                lat.append(at + cfg.scorer.max_len + cfg.scorer.max_shift + lag - f)
    lat_s = np.asarray(lat) / fps
    print(f"peaks.causal (final, every vote, looking ahead): {kw}: F1@0.5s {f1:.3f}, error {err:.1f} frames; "
          f"decided {np.median(lat_s):.2f} s (p50) / {np.percentile(lat_s, 95):.2f} s (p95) after the reported frame")
    rows = []
    for values in itertools.product(*CAUSAL_GRID.values()):
        kw = dict(zip(CAUSAL_GRID, values))
        rows.append((*rate([[b for b, _, _ in causal_peaks(h[1], **kw)] for h in hists]), kw))
    f1, err, kw = choose(rows)
    print(f"peaks.causal_provisional (end votes): {kw}: F1@0.5s {f1:.3f}, error {err:.1f} frames (±1 s); decided "
          f"{kw['fall'] - kw['shift']:+d} frames after the reported frame, plus the end votes' bin lag")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default="")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4])
    ap.add_argument("--cache", default="", help="folder for the ratings of each session (keyed by the model file)")
    ap.add_argument("--top", type=int, default=5, help="settings listed per picker")
    ap.add_argument("--only", choices=["paper", "causal"], help="tune only the paper's pickers or only the fast ones")
    ap.add_argument("--confidence", type=float, help="the fast pickers' scorer.confidence (default: config.yaml's)")
    args = ap.parse_args(argv)

    from livelaban.config import Config, replace_in
    from livelaban.evaluate import boundary_scores
    from livelaban.segment.histogram import histogram_offline, segment_votes
    from livelaban.segment.scorer import classify
    from livelaban.wiring import load_model

    if 0 in args.seeds:
        ap.error("seed 0 is the demo session, kept for evaluation: tune on other seeds")
    cfg = replace_in(Config(), "model.path", args.model)
    if args.confidence is not None:
        cfg = replace_in(cfg, "scorer.confidence", args.confidence)
    model = load_model(cfg)
    print(f"model: {model!r}")
    sessions = []
    for seed in args.seeds:
        starts, ends, ratings, n, truth = cached_ratings(seed, model, cfg, Path(args.cache) if args.cache else None)
        sessions.append((starts, ends, ratings, n, truth))
        least = ratings.max(axis=2).min(axis=1)
        print(f"tuning session seed {seed}: {n} frames, {len(truth)} true boundaries, {len(starts)} rated "
              f"segments; least-factor confidence quantiles 10/50/90 %: "
              f"{np.quantile(least, [0.1, 0.5, 0.9]).round(3).tolist()}")

    if args.only != "paper":
        tune_causal(sessions, cfg)
        if args.only == "causal":
            return 0
    results: dict[tuple, list] = {}  # (method, confidence, start_weight, locate, min_gap, size) -> per session
    for c, sw in itertools.product(CONFIDENCES, START_WEIGHTS):
        for starts, ends, ratings, n, truth in sessions:
            w = classify(ratings, vote="hard", confidence=c)
            hist = histogram_offline(segment_votes(starts, ends, w, start_weight=sw), n)
            for method, sizes in SIZES.items():
                for size, locate, gap in itertools.product(sizes, LOCATES, MIN_GAPS):
                    pred = pick(hist, method, size, locate, gap, cfg.peaks.window)
                    t = boundary_scores(pred, truth, fps=cfg.resample.rate_hz, n_frames=n)["tolerances"]
                    results.setdefault((method, c, sw, locate, gap, size), []).append(
                        (t[0.5]["f1"], _mae(t[1.0]), _mae(t[0.5]), len(pred), len(truth)))

    def summary(key) -> tuple:
        a = np.array([r[:3] for r in results[key]])
        return a[:, 0].mean(), a[:, 1].mean(), a[:, 2].mean(), key

    def line(f1, mae1, mae05, key) -> str:
        method, c, sw, locate, gap, size = key
        found = ", ".join(f"{r[3]}/{r[4]}" for r in results[key])
        return (f"confidence {c:g}, start_weight {sw:g}, {KNOBS[method]} {size:g}, locate {locate}, min_gap {gap}: "
                f"F1@0.5s {f1:.3f}, "
                f"error {mae1:.1f} (±1 s) / {mae05:.1f} (±0.5 s) frames; found/true {found}")

    # The confidence, start weight, locate and min_gap are shared by both pickers in config.yaml: each shared
    # setting is scored by both pickers at their own best size, then chosen by the mean of the two. The
    # provisional picker sees the end votes only, 1 / (1 + start_weight) of the final histogram's weight: its
    # scale follows from the start weight.
    joint = []
    for shared in itertools.product(CONFIDENCES, START_WEIGHTS, LOCATES, MIN_GAPS):
        best = {m: choose([summary((m, *shared, size)) for size in SIZES[m]]) for m in SIZES}
        f1 = np.mean([b[0] for b in best.values()])
        mae = np.mean([b[1] for b in best.values()])
        joint.append((f1, mae, shared, best))
    f1, mae, (c, sw, locate, gap), best = choose(joint)
    cur = cfg.scorer.confidence, cfg.scorer.start_weight, cfg.peaks.locate, cfg.peaks.min_gap
    for method in SIZES:
        size_now = cfg.peaks.min_peak if method == "threshold" else cfg.peaks.prune
        key_now = (method, *cur, size_now)
        print(f"\n{method} picker")
        if key_now in results:
            print(f"  config.yaml now:  {line(*summary(key_now))}")
        print(f"  chosen:           {line(*best[method])}")
        alone = choose([summary(k) for k in results if k[0] == method])
        print(f"  best on its own:  {line(*alone)}")
    print(f"\nchosen defaults (config.yaml): scorer.confidence {c:g}, scorer.start_weight {sw:g}, peaks.locate "
          f"{locate}, peaks.min_gap {gap}, peaks.min_peak {best['threshold'][3][5]:g}, peaks.prune "
          f"{best['extrema'][3][5]:g}, peaks.provisional_scale {1 / (1 + sw):.2f} "
          f"(mean F1@0.5s of the two pickers {f1:.3f}, mean error at ±1 s {mae:.1f} frames)")
    return 0


def _mae(s: dict) -> float:
    return s["mae_frames"] if s["mae_frames"] == s["mae_frames"] else 99.0


if __name__ == "__main__":
    sys.exit(main())
