"""Segmentation quality of the shipped model: writes docs/results.md (and prints it).

Data sets, each segmented by the whole streaming pipeline (replay at speed 0, frame by frame):
- the demo session `replay/demo.c3d` against its gesture transitions (`demo.boundaries.csv`) and against
  every stroke start and end (`demo.strokes.csv`);
- CMU subject 86 trial 01 (`../shared/data/cmu86/86_01.amc`) against its behaviour boundaries (Time2State)
  and against the gesture-level Bonn intervals (every interval start and end a boundary, merged within 0.25 s).

For each, the paper's two pickers and the fast ones (`peaks.method: causal`), all in one run: the paper's
Table 5 layout (first boundaries), F1 at ±0.25, ±0.5 and ±1 s, mean error of matched pairs, boundaries per
minute, the decision latency of provisional and final boundaries, and issue 14's table (provisional and final
boundaries each scored, their latency against the targets, the share retracted).

    python bench/run_results.py [--model PATH] [--out docs/results.md]
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
SHARED = ROOT.parent / "shared" / "data"
RATE = 30.0
# (label, peaks.method, peaks.provisional_method): the paper's two pickers as before issue 14 (provisional:
# the same picker on the end votes), the paper's final threshold picker with the fast provisional one, and
# the default: the fast final picker with the fast provisional one
PICKERS = (("threshold", "threshold", "same"), ("extrema", "extrema", "same"),
           ("threshold + fast provisional", "threshold", "causal"), ("causal (fast, default)", "causal", "causal"))


def merge_close(frames, within: float) -> list[int]:
    """Boundaries closer than `within` frames merged into their (rounded) mean, in order."""
    out: list[list[float]] = []
    for f in sorted(frames):
        if out and f - out[-1][-1] <= within:
            out[-1].append(f)
        else:
            out.append([f])
    return [int(round(np.mean(g))) for g in out]


def truth_sets() -> list[tuple[str, str, list[int]]]:
    """(name, url, true boundaries in model frames) for every data set present."""
    from livelaban.cli import read_truth

    sets = [
        ("demo: gesture transitions", f"replay:{ROOT / 'replay' / 'demo.c3d'}?speed=0",
         read_truth(str(ROOT / "replay" / "demo.boundaries.csv"))),
        ("demo: stroke starts and ends", f"replay:{ROOT / 'replay' / 'demo.c3d'}?speed=0",
         read_truth(str(ROOT / "replay" / "demo.strokes.csv"))),
    ]
    amc = SHARED / "cmu86" / "86_01.amc"
    if amc.exists():
        gt = json.loads((SHARED / "cmu86" / "gt_time2state_86.json").read_text())["86_01"]
        step = RATE / gt["fps"]  # AMC index i (0-based) is model frame i * 30 / 120 after the first frame
        behaviour = [int(round(b * step)) for b in gt["boundaries"]]
        bonn = []
        with (SHARED / "cmu86" / "gt_bonn_manual_86.csv").open() as fh:
            for row in csv.DictReader(fh):
                if row["trial"] == "86_01":
                    bonn += [(int(row["start_frame1"]) - 1) * step, (int(row["end_frame1_inclusive"]) - 1) * step]
        url = f"replay:{amc}?speed=0"
        sets += [
            ("CMU 86_01: behaviour boundaries (Time2State)", url, behaviour),
            ("CMU 86_01: Bonn gesture-level intervals", url, merge_close(bonn, 0.25 * RATE)),
        ]
    return sets


def run(url: str, cfg, model):
    from livelaban.drivers.base import open_driver

    from livelaban.pipeline import Pipeline
    from livelaban.wiring import chain_factory

    t0 = time.perf_counter()
    with open_driver(url) as driver:
        pipe = Pipeline(driver, chain_factory(cfg, model), [], status_interval_s=1e9)
        events = list(pipe.run())
    n_frames = max(c.n_model_frames for c in pipe.chains.values())
    return events, n_frames, time.perf_counter() - t0


TARGETS = "provisional p50 <= 0.5 s, p95 <= 1 s, F1 >= 0.8 x final F1; final p50 <= 3.7 s"


def decided_row(name, truth, events, n_frames, method) -> str:
    """One row of issue 14's table: provisional and final boundaries, each scored and timed."""
    from livelaban.evaluate import by_status, match, table5
    from livelaban.output.events import Boundary

    r = by_status(events, truth, fps=RATE, n_frames=n_frames)
    pl, fl = r["provisional"]["latency"], r["final"]["latency"]
    pf1 = r["provisional"]["scores"]["tolerances"][0.5]["f1"]
    ff1 = r["final"]["scores"]["tolerances"][0.5]["f1"]
    finals = [e for e in events if isinstance(e, Boundary) and e.status == "final"]
    at = {e.frame: e.decided_at for e in finals}
    after = [at[int(p)] - t for p, t in match([e.frame for e in finals], truth, 0.5 * RATE)]
    after_p50 = float(np.median(after)) / RATE if after else float("nan")
    err = table5([e.frame for e in finals], truth, fps=RATE)["mean_difference"]
    misses = []
    if not pl["p50_s"] <= 0.5:
        misses.append("prov p50")
    if not pl["p95_s"] <= 1.0:
        misses.append("prov p95")
    if not pf1 >= 0.8 * ff1:
        misses.append("prov F1")
    if not fl["p50_s"] <= 3.7:
        misses.append("final p50")
    ratio = pf1 / ff1 if ff1 > 0 else float("nan")
    return (f"| {name} | {method} | {pl['p50_s']:.2f} / {pl['p95_s']:.2f} s | {pf1:.2f} ({ratio:.2f} of final) | "
            f"{r['retracted_share']:.2f} | {fl['p50_s']:.2f} / {fl['p95_s']:.2f} s | {after_p50:.2f} s | "
            f"{ff1:.2f} | {err:.1f} | {', '.join(misses) or 'all met'} |")


def section(name, truth, events, n_frames, wall_s, method, summary: list) -> list[str]:
    from livelaban.evaluate import boundary_scores, format_table5, latency_stats, table5
    from livelaban.output.events import Boundary

    pred = [e.frame for e in events if isinstance(e, Boundary) and e.status == "final"]
    sc = boundary_scores(pred, truth, fps=RATE, n_frames=n_frames)
    t5 = table5(pred, truth, fps=RATE)
    lines = [f"### {name} — {method} picker", ""]
    lines.append(f"{n_frames / RATE:.1f} s, {len(truth)} true boundaries ({sc['true_per_min']:.1f}/min), "
                 f"{len(pred)} found ({sc['pred_per_min']:.1f}/min); segmented in {wall_s:.1f} s "
                 f"({n_frames / RATE / wall_s:.1f}x real time).")
    lines += ["", "| tolerance | precision | recall | F1 | mean error of matched pairs (frames) |", "|---|---|---|---|---|"]
    for tol, s in sc["tolerances"].items():
        mae = "–" if s["mae_frames"] != s["mae_frames"] else f"{s['mae_frames']:.1f}"
        lines.append(f"| ±{tol:g} s | {s['precision']:.2f} | {s['recall']:.2f} | {s['f1']:.2f} | {mae} |")
    lat = latency_stats([e for e in events if isinstance(e, Boundary)], fps=RATE)
    lines += ["", "| decision latency | n | p50 | p95 | max |", "|---|---|---|---|---|"]
    for status, st in lat.items():
        if st["n"]:
            lines.append(f"| {status} | {st['n']} | {st['p50_s']:.2f} s | {st['p95_s']:.2f} s | {st['max_s']:.2f} s |")
    t = sc["tolerances"]
    summary.append(f"| {name} | {method} | {len(truth)} / {len(pred)} | {t[0.25]['f1']:.2f} / {t[0.5]['f1']:.2f} / "
                   f"{t[1.0]['f1']:.2f} | {t5['mean_difference']:.1f} "
                   f"({'within' if t5['mean_difference'] <= 9.2 else 'above'} 9.2) | "
                   f"{lat['provisional']['p50_s']:.2f} s / {lat['final']['p50_s']:.2f} s |")
    first = {k: (v[:12] if isinstance(v, list) else v) for k, v in t5.items()}
    lines += ["", "Table 5 layout (matched within ±1 s; the first 12 true boundaries):", "",
              format_table5(first, label=method.capitalize()).split("\n\nMean")[0], "",
              f"Mean difference over all matched pairs: {t5['mean_difference']:.2f} frames "
              f"(the paper: 8.5 threshold, 9 local maximum; annotators' spread 9.2).", ""]
    return lines


def _score_line(label: str, pred, truth, n_frames: int, extra: str = "") -> str:
    from livelaban.evaluate import boundary_scores

    sc = boundary_scores(pred, truth, fps=RATE, n_frames=n_frames)
    t = sc["tolerances"]
    mae = t[0.5]["mae_frames"]
    return (f"| {label} | {len(truth)} / {len(pred)} | {t[0.25]['f1']:.2f} / {t[0.5]['f1']:.2f} / {t[1.0]['f1']:.2f} | "
            f"{t[0.5]['precision']:.2f} / {t[0.5]['recall']:.2f} | {'–' if mae != mae else f'{mae:.1f}'} | {extra} |")


def _phrase_cost(settings) -> str:
    """Time per model frame of the phrase level online (cloud sampler, descriptor, picker), on seed 3's sessions."""
    from bench.phrase_sessions import RATE_HZ, make_sessions
    from livelaban.segment.phrases import PhrasePicker
    from livelaban.segment.wholebody import BodyDescriptor, CloudSampler

    times, n_markers = [], 0
    for sess in make_sessions(3):
        sampler, body = CloudSampler(rate_hz=RATE), BodyDescriptor(rate_hz=RATE)
        picker = PhrasePicker(settings, snap_to_gestures=False)
        n_markers = sess.positions.shape[1]
        for i, p in enumerate(sess.positions):
            t0 = time.perf_counter()
            for k, cloud in sampler.process((i / RATE_HZ, p)):
                picker.process((k, body.process(cloud)[0]))
            times.append(time.perf_counter() - t0)
    per_model_frame = np.array(times) * (RATE_HZ / RATE)  # two source frames per model frame
    return (f"Cost of the phrase level, online, per model frame ({n_markers} markers, seed 3's sessions, this run): "
            f"mean {per_model_frame.mean() * 1e3:.3f} ms, p99 of a source frame {np.percentile(times, 99) * 1e3:.3f} ms "
            f"(machine load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores while measured).")


def phrase_level_section(base, model) -> list[str]:
    """The phrase level (decision 28): spliced sessions (tuning and held out) and CMU 86_01 as a check."""
    from bench.phrase_sessions import make_sessions
    from bench.tune_phrases import MODEL_RATE, session_rows
    from livelaban.evaluate import latency_stats
    from livelaban.output.events import Boundary, Phrase
    from livelaban.segment.phrases import PhraseSettings, pick_phrases_offline

    ph = base.phrases
    settings = PhraseSettings(window=ph.window, threshold=ph.threshold, radius=ph.radius, min_gap=ph.min_gap,
                              snap=ph.snap)
    head = ["| data | true / found | F1 at ±0.25 / 0.5 / 1 s | P / R at ±0.5 s | mean error ±0.5 s (frames) "
            "| decision latency p50 |", "|---|---|---|---|---|---|"]
    lines = ["## Phrase level", "",
             f"The phrase picker (`livelaban/segment/phrases.py`, decision 28) with the defaults of `config.yaml` "
             f"`phrases:` (window {ph.window}, threshold {ph.threshold:g}, radius {ph.radius}, min_gap "
             f"{ph.min_gap}, snap {ph.snap}). window, threshold and radius were chosen by `python "
             f"bench/tune_phrases.py` on spliced sessions of seeds 1 and 2 (`bench/phrase_sessions.py`: pieces of "
             f"the bvh and c3d recordings of `../shared/data`, never CMU 86, blended at the joins, the joins being "
             f"the truth); min_gap and snap were set by hand, not tuned. Seed 3 is held out. The spliced pieces "
             f"carry no marker names, so there the gesture level does not run and nothing snaps.", ""] + head
    for seeds, label in (((1, 2), "spliced sessions, seeds 1–2 (tuned on)"), ((3,), "spliced sessions, seed 3 (held out)")):
        pred_all, truth_all, offset = [], [], 0
        for seed in seeds:
            for sess in make_sessions(seed):
                rows = session_rows(sess)
                pred_all += [p.frame + offset for p in pick_phrases_offline(rows, settings) if p.status == "final"]
                truth_all += [int(round(t * MODEL_RATE)) + offset for t in sess.truth_s]
                offset += len(rows) + 10 * int(RATE)  # 10 s apart: no match spans two sessions
        lines.append(_score_line(label, pred_all, truth_all, offset, f"{settings.window - 1 + settings.radius} frames"))
    cost = _phrase_cost(settings)
    sets = {name: (url, truth) for name, url, truth in truth_sets()}
    beh = "CMU 86_01: behaviour boundaries (Time2State)"
    if beh in sets:
        url, truth = sets[beh]
        events, n_frames, wall = run(url, base, model)
        phrases = [e for e in events if isinstance(e, Phrase)]
        lat = latency_stats(phrases, fps=RATE)
        gesture = [e.frame for e in events if isinstance(e, Boundary) and e.status == "final"]
        glat = latency_stats([e for e in events if isinstance(e, Boundary)], fps=RATE)
        finals = [p.frame for p in phrases if p.status == "final"]
        lines.append(_score_line("CMU 86_01 behaviour, phrase level (final, snapped to gesture boundaries)",
                                 finals, truth, n_frames, f"{lat['final']['p50_s']:.2f} s"))
        from livelaban.evaluate import boundary_scores

        f1 = boundary_scores(finals, truth, fps=RATE, n_frames=n_frames)["tolerances"][0.5]["f1"]
        lines.append(_score_line("CMU 86_01 behaviour, phrase level provisional (the two-window test's own frame)",
                                 [p.frame for p in phrases if p.status == "provisional"], truth, n_frames,
                                 f"{lat['provisional']['p50_s']:.2f} s"))
        lines.append(_score_line(f"CMU 86_01 behaviour, gesture level ({base.peaks.method} picker)", gesture, truth,
                                 n_frames, f"{glat['final']['p50_s']:.2f} s"))
        lines += ["", f"86_01 segmented with both levels in {wall:.1f} s ({n_frames / RATE / wall:.1f}x real time). "
                  "86_01 is a check, not a tuning set: no phrase setting was chosen on it. Its figures were looked "
                  "at once after the settings were frozen on the spliced sessions, and nothing was changed after "
                  "(the provisional row is reported because the snap onto gesture boundaries is the one design "
                  "step not measured on the spliced sessions). The issue's target, phrase-level F1 ≥ 0.8 at ±0.5 s "
                  f"against the behaviour boundaries: {'met' if f1 >= 0.8 else 'missed'} (F1 {f1:.2f})."]
    return lines + ["", cost, ""]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default="")
    ap.add_argument("--out", default=str(ROOT / "docs" / "results.md"))
    args = ap.parse_args(argv)

    from livelaban.config import Config, replace_in
    from livelaban.wiring import load_models

    base = replace_in(Config(), "model.path", args.model)
    model = load_models(base)
    out = ["# Segmentation results", "",
           f"Made by `python bench/run_results.py` with {'; '.join(repr(m) for m in model.values())} and the defaults of `config.yaml` "
           f"(scorer confidence {base.scorer.confidence}, {base.scorer.vote} votes, start votes weighing "
           f"{base.scorer.start_weight:g}; final picker `{base.peaks.method}`, provisional "
           f"`{base.peaks.provisional_method}`; for the paper's pickers: threshold window {base.peaks.window}, "
           f"min_peak {base.peaks.min_peak}, extrema prune {base.peaks.prune}, boundaries at the peak's "
           f"{base.peaks.locate}, at least {base.peaks.min_gap} frames apart). The settings were chosen by "
           f"`python bench/tune_segmenter.py` on simulated sessions 1-4, never on the demo (seed 0).", "",
           "Every boundary is matched at most once (`livelaban.evaluate.match`). Latency is the decision "
           "frame minus the boundary frame, as each event states it.", ""]
    if not SHARED.exists():
        out += [f"(`{SHARED}` is absent here: only the demo session is evaluated.)", ""]
    summary = ["## Summary", "",
               "| data set | picker | true / found | F1 at ±0.25 / 0.5 / 1 s | mean error, frames (±1 s; goal 9.2) "
               "| decision latency p50, provisional / final |", "|---|---|---|---|---|---|"]
    decided = ["## Decided in time (issue 14)", "",
               f"Targets: {TARGETS}; final F1 at ±0.5 s and mean error no worse than the paper's pickers'. "
               "Latency is the decision frame minus the boundary's frame as the event states it (p50 / p95); "
               "'final after truth' is the decision frame minus the true boundary it matched (±0.5 s), p50. "
               f"The causal pickers: final {asdict(base.peaks.causal)}, provisional "
               f"{asdict(base.peaks.causal_provisional)}. The fast provisional picker reports a boundary "
               f"`shift` frames after its peak bin (the end votes peak before the boundary they mark), so its "
               f"latency from that peak bin is `shift` frames more than the column says. All these settings "
               f"were chosen on simulated sessions 1-4 (`bench/tune_segmenter.py`), none on the demo or CMU "
               f"86_01: no number here moved because it was tuned on.", "",
               "| data set | picker | provisional latency p50 / p95 | provisional F1 at ±0.5 s | retracted share "
               "| final latency p50 / p95 | final after truth, p50 | final F1 at ±0.5 s | mean error, frames (±1 s) "
               "| targets |", "|---|---|---|---|---|---|---|---|---|---|"]
    sections: list[str] = ["## Per data set", ""]
    runs: dict = {}  # (url, method) -> one pipeline run, shared by the truth sets of one recording
    for name, url, truth in truth_sets():
        for method, final, provisional in PICKERS:
            if (url, method) not in runs:
                cfg = replace_in(replace_in(base, "peaks.method", final), "peaks.provisional_method", provisional)
                runs[(url, method)] = run(url, cfg, model)
                print(f"{url} / {method}: done in {runs[(url, method)][2]:.1f} s", file=sys.stderr)
            events, n_frames, wall = runs[(url, method)]
            sections += section(name, truth, events, n_frames, wall, method, summary)
            decided.append(decided_row(name, truth, events, n_frames, method))
    sections += phrase_level_section(base, model)
    sections += ["## Data", "", "The CMU data used here was obtained from mocap.cs.cmu.edu. The database was created with "
                 "funding from NSF EIA-0196217. It is read from `../shared/data/cmu86/`, not shipped.", ""]
    text = "\n".join(out + summary + [""] + decided + [""] + sections)
    Path(args.out).write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
