"""Live-loop cost: per-frame processing time for one performer at 30 Hz with the shipped model.

Prints, side by side in one run:
- per model frame (30 Hz): p50, p99 and max of the whole chain (map + resample + normalise + features +
  rating + histogram + pickers), and of its stages measured separately;
- the pickers alone, per histogram bin, for pairs of `peaks.method` + `peaks.provisional_method` (final and
  provisional picker together, both fed the session's final histogram), the paper's and the fast ones in
  one run ("threshold + same" is the default before issue 14, "threshold + causal" after it);
- the offline real-time factor (session seconds per second of processing, as `livelaban segment` runs);
- how many performers fit in real time on one core (33.3 ms / mean, and / p99).

    python bench/bench_live.py [--model PATH] [--file replay/demo.c3d] [--threads 1] [--method causal]
                               [--mode ensemble|distilled] [--leg-model PATH] [--rating-model PATH]

With ``--monitor``, it prints instead the live loop's per-frame time (a driver frame's receive to the end of
its processing, the p99 that `/status` reports) on a real-time replay, without and with the monitor page open
in headless Chromium, alternating over ``--rounds``, side by side; ``--screenshot PNG`` saves the page at the
end of the last run with the browser (`docs/monitor.png`):

    python bench/bench_live.py --monitor [--seconds 40] [--rounds 2] [--pin] [--screenshot docs/monitor.png]

Times are wall clock on this machine with the given onnxruntime threads; run it on an idle machine.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _pct(ms: np.ndarray) -> str:
    return f"p50 {np.percentile(ms, 50):6.2f}  p99 {np.percentile(ms, 99):6.2f}  max {ms.max():6.2f} ms"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--file", default=str(ROOT / "replay" / "demo.c3d"))
    ap.add_argument("--model", default="", help="ONNX model (default: the shipped one)")
    ap.add_argument("--leg-model", default="", help="the legs' ONNX model (model.leg_path; default: the shipped one)")
    ap.add_argument("--rating-model", default="", help="the arms' rating model (model.rating_path; default: shipped)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--method", help="peaks.method of the chain (default: config.yaml's)")
    ap.add_argument("--mode", choices=["ensemble", "distilled"], default="ensemble",
                    help="model.mode: the shipped ensemble or the shipped distilled model (--model overrides the file)")
    ap.add_argument("--rating", choices=["separate", "votes"], default="separate",
                    help="model.rating: the arms' Effort from the rating model (default, the shipped config) or "
                         "from the vote model (decision 37)")
    ap.add_argument("--limbs", default="right_arm",
                    help="markers.limbs of the chain, comma-separated, or 'all' (the four; the file must name them, "
                         "e.g. ../shared/data/cmu86/86_01.amc)")
    ap.add_argument("--monitor", action="store_true", help="the loop without and with the monitor page open")
    ap.add_argument("--seconds", type=float, default=40.0, help="--monitor: seconds of the file per run")
    ap.add_argument("--rounds", type=int, default=2, help="--monitor: runs of each kind, alternating")
    ap.add_argument("--screenshot", help="--monitor: save the page as this PNG at the end")
    ap.add_argument("--pin", action="store_true", help="--monitor: the loop on CPU 0, the browser on CPU 1")
    args = ap.parse_args(argv)
    if args.monitor:
        from bench_monitor import compare

        return compare(args)

    from livelaban.drivers.base import open_driver

    from livelaban.capture.limbs import LIMBS
    from livelaban.config import Config, replace_in
    from livelaban.wiring import chain_factory, load_model, load_models

    cfg = replace_in(replace_in(Config(), "model.mode", args.mode), "model.path", args.model)
    cfg = replace_in(cfg, "model.threads", args.threads)
    cfg = replace_in(replace_in(cfg, "model.leg_path", args.leg_model), "model.rating_path", args.rating_model)
    cfg = replace_in(cfg, "model.rating", args.rating)
    cfg = replace_in(cfg, "markers.limbs", list(LIMBS) if args.limbs == "all" else args.limbs.split(","))
    if args.method:
        cfg = replace_in(cfg, "peaks.method", args.method)
    models = load_models(cfg)
    model = models.get("arm") or load_model(cfg)  # the stages below time one arm
    with open_driver(f"replay:{args.file}?speed=0") as driver:
        frames = list(driver)
        info = next(iter(driver.streams.values()))
    duration_s = frames[-1].t_s - frames[0].t_s
    print(f"{args.file}: {len(frames)} frames at {info.rate_hz:g} Hz ({duration_s:.1f} s); {model!r}; "
          f"onnxruntime threads {args.threads}; pid {os.getpid()}")

    # 1. The whole chain, frame by frame, timed per model frame (the 30 Hz deadline).
    chain = chain_factory(cfg, models)(info)
    raters = sum(v.rater is not None for v in chain.segmenter.voters)
    print(f"chain: {len(chain.segmenter.voters)} voting limbs ({', '.join(chain.limbs.names)}), {raters} with the "
          f"rating model (model.rating: {args.rating})")
    per_model: list[float] = []
    t_all = time.perf_counter()
    for f in frames:
        n0 = chain.n_model_frames
        t0 = time.perf_counter()
        chain.process(f)
        dt = (time.perf_counter() - t0) * 1e3
        made = chain.n_model_frames - n0
        if made:
            per_model.extend([dt / made] * made)
    chain.flush()
    total_s = time.perf_counter() - t_all
    ms = np.asarray(per_model)

    # 2. Stages of the segmenter, separately, on the same normalised model frames.
    from livelaban.capture.markers import MarkerMap
    from livelaban.capture.normalize import Normalizer
    from livelaban.capture.resample import Resampler
    from livelaban.wiring import build_segmenter

    mm = MarkerMap.from_names(info.marker_names)
    rs = Resampler(source_rate_hz=info.rate_hz)
    nm = Normalizer(up_axis=info.up_axis)
    pts = [nm.apply(p) for f in frames for _, p in rs.process((f.t_s, mm.apply(f.positions)))]
    seg = build_segmenter(cfg, model, keep_trace=True)
    t_feat, t_score, t_rest = [], [], []
    for k, p in enumerate(pts):
        t0 = time.perf_counter()
        out = seg.features.push(p[None])  # the segmenter's one stream, of its one limb
        t1 = time.perf_counter()
        if out is None:
            continue
        scored = seg.scorer.score(out[0], out[1][0])
        t2 = time.perf_counter()
        t_feat.append((t1 - t0) * 1e3)
        t_score.append((t2 - t1) * 1e3)
        del scored
    seg.reset()
    for k, p in enumerate(pts):  # the full segmenter, to get histogram + picker by difference
        t0 = time.perf_counter()
        seg.process((k, p))
        t_rest.append((time.perf_counter() - t0) * 1e3)

    # 3. The pickers alone, bin by bin, on the final histogram of that run: each method's pair.
    from livelaban.segment.peaks import make_pickers

    hist = np.asarray(seg.trace).tolist()
    t_pick: dict[str, np.ndarray] = {}
    pairs = [("threshold", "same"), ("threshold", "causal"), ("extrema", "same"), ("causal", "causal")]
    for method, prov_method in pairs:  # (final, provisional): before issue 14's default, after it, ...
        pc = replace_in(replace_in(cfg, "peaks.method", method), "peaks.provisional_method", prov_method)
        final, prov = make_pickers(pc.peaks)
        method = f"{method} + {prov_method}"
        us = []
        for f, v in enumerate(hist):
            t0 = time.perf_counter()
            final.process(f, v)
            if prov is not None:
                prov.process(f, v)
            us.append((time.perf_counter() - t0) * 1e6)
        t_pick[method] = np.asarray(us)

    budget_ms = 1000.0 / cfg.resample.rate_hz
    print(f"\nper model frame ({len(ms)} frames at {cfg.resample.rate_hz:g} Hz, budget {budget_ms:.1f} ms)")
    print(f"  whole chain        {_pct(ms)}")
    print(f"  features           {_pct(np.asarray(t_feat))}")
    print(f"  scorer (rating)    {_pct(np.asarray(t_score))}")
    print(f"  segmenter          {_pct(np.asarray(t_rest))}")
    print(f"\npickers alone, per bin (final + provisional, {len(hist)} bins; chain above: {cfg.peaks.method})")
    for method, us in t_pick.items():
        print(f"  {method:<20} p50 {np.percentile(us, 50):6.1f}  p99 {np.percentile(us, 99):6.1f}  "
              f"mean {us.mean():6.1f} us")
    print(f"\noffline: {duration_s:.1f} s of session in {total_s:.2f} s = {duration_s / total_s:.1f}x real time")
    print(f"performers per core in real time: {budget_ms / ms.mean():.1f} (by mean), "
          f"{budget_ms / np.percentile(ms, 99):.1f} (by p99)")
    if len(chain.segmenter.voters) > 1:  # issue 13's targets for a whole-body performer
        print("\nwhere a frame goes (a second run, each stage timed, so slower than the chain above; per model frame)")
        for label, share_ms in _stage_times(chain_factory(cfg, models)(info), frames).items():
            print(f"  {label:<34} {share_ms:6.2f} ms")
        together, alone = _scoring_together(chain_factory(cfg, models)(info), frames)
        print(f"scorers of one model together (a call per model, `score_together`) {together:.2f} ms per frame, "
              f"each limb alone {alone:.2f} ms (least of three passes, alternating, same rows)")
        per_core = budget_ms / np.percentile(ms, 99)
        print(f"whole body ({len(chain.segmenter.voters)} limbs): p99 <= 6 ms: "
              f"{'met' if np.percentile(ms, 99) <= 6 else 'NOT met'}; offline >= 10x: "
              f"{'met' if duration_s / total_s >= 10 else 'NOT met'}; >= 10 performers on 2 cores (by p99, "
              f"{2 * per_core:.1f}): {'met' if 2 * per_core >= 10 else 'NOT met'}")
    print(f"targets: p99 <= 10 ms per frame: {'met' if np.percentile(ms, 99) <= 10 else 'NOT met'}; "
          f"offline >= 10x real time: {'met' if duration_s / total_s >= 10 else 'NOT met'}")
    return 0


def _scoring_together(chain, frames, passes: int = 3) -> tuple[float, float]:
    """ms per model frame of the segmenter's scoring (every vote scorer and rater) on the rows the chain's
    stream gave on `frames`: the scorers of one model together, as the segmenter groups them, and each alone
    (a model call per limb); the least of `passes` passes of each, alternating."""
    seg = chain.segmenter
    score, groups, inputs = seg._score, seg._groups, []

    def record(end, rows):
        inputs.append((end, [r.copy() for r in rows]))
        return score(end, rows)

    object.__setattr__(seg, "_score", record)
    for f in frames:
        chain.process(f)
    spent: dict[str, list[float]] = {"together": [], "alone": []}
    for _ in range(passes):
        for name, grouped in (("together", groups), ("alone", [[k] for g in groups for k in g])):
            for v in seg.voters:
                v.scorer.reset()
                if v.rater is not None:
                    v.rater.reset()
            seg._groups = grouped
            t0 = time.perf_counter()
            for end, rows in inputs:
                score(end, rows)
            spent[name].append((time.perf_counter() - t0) / max(len(inputs), 1) * 1e3)
    return min(spent["together"]), min(spent["alone"])


def _stage_times(chain, frames) -> dict[str, float]:
    """The chain's time per model frame by stage: each stage's calls timed (wrapped on the instance)."""
    import collections
    import functools

    spent: collections.Counter = collections.Counter()

    def timed(obj, name: str, label: str) -> None:
        f = getattr(obj, name)

        @functools.wraps(f)
        def run(*a, **k):
            t0 = time.perf_counter()
            try:
                return f(*a, **k)
            finally:
                spent[label] += time.perf_counter() - t0

        object.__setattr__(obj, name, run)  # scorers and raters are frozen dataclasses or plain objects

    seg = chain.segmenter
    timed(chain, "process", "whole chain")
    timed(chain.limbs, "process", "limbs' capture chains")
    timed(seg, "process", "segmenter")
    timed(seg.features, "process", "features (every limb)")
    timed(seg, "_score", "scorers (vote and rating models)")  # every limb's, a call per model each way
    for stage, label in ((chain.cloud, "phrase level"), (chain.body, "phrase level"), (chain.phrases, "phrase level")):
        if stage is not None:
            timed(stage, "process", label)
    for f in frames:
        chain.process(f)
    n = max(chain.n_model_frames, 1)
    out = {k: spent[k] / n * 1e3 for k in ("whole chain", "limbs' capture chains", "features (every limb)",
                                             "scorers (vote and rating models)", "phrase level")}
    out["segmenter's rest (votes, pickers)"] = (spent["segmenter"] - spent["features (every limb)"]
                                               - spent["scorers (vote and rating models)"]) / n * 1e3
    return out


if __name__ == "__main__":
    sys.exit(main())
