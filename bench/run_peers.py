"""livelaban against the segmenters people use instead, side by side: writes docs/benchmarks.md (and prints it).

Every method is scored by `livelaban.evaluate.boundary_scores` (each true boundary matched at most once).
Data sets: CMU 86_01 against its behaviour boundaries (Time2State) and against the Bonn gesture-level
intervals (every start and end, merged within 0.25 s); the CMU `4d/` joint-angle trials 86_01, 02, 03 and
07 against their Time2State boundaries, for the peers that run on joint angles alone (scores pooled over
the four trials); the demo session against its gesture transitions and its stroke starts and ends.
livelaban runs as its CLI does (replay at speed 0 → `Pipeline` → `chain_factory`); the online peers are fed
their frames one by one (`bench/peers/common.py`), inputs made by `bench/peers/data.py`.

Cost: for online methods the mean time of one per-frame call of the algorithm on ready inputs (livelaban:
`Segmenter.process` on normalised points; peers: `process`), measured in this run; the ratio is livelaban's
per-frame time over the peer's. Offline methods: the total time on the whole take.

    python bench/run_peers.py [--model PATH] [--config YAML] [--out docs/benchmarks.md]
    python bench/run_peers.py --tiny     # development only: a tiny random model (tests/tinymodel.py)
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from bench.peers.common import PEERS, PeerRun, run_peer  # noqa: E402
from bench.peers.data import (  # noqa: E402
    CMU,
    DEMO,
    RATE,
    joint_angles_4d,
    joint_positions,
    time2state_truth,
)
from bench.run_results import truth_sets  # noqa: E402
from livelaban.evaluate import boundary_scores  # noqa: E402

TRIALS_4D = ("86_01", "86_02", "86_03", "86_07")
LIVELABAN = "livelaban"


class _TimedSegmenter:
    """Wraps a `Segmenter`: times each `process` call, forwards everything else."""

    def __init__(self, inner) -> None:
        object.__setattr__(self, "_inner", inner)
        object.__setattr__(self, "times_s", [])

    def process(self, item):
        t0 = time.perf_counter()
        out = self._inner.process(item)
        self.times_s.append(time.perf_counter() - t0)
        return out

    def __getattr__(self, name):
        return getattr(self._inner, name)

    def __setattr__(self, name, value):
        setattr(self._inner, name, value)


def run_livelaban(path: Path, cfg, model) -> PeerRun:
    """The whole pipeline on a recording, as `livelaban segment` runs it; per-frame time of the segmenter."""
    from livelaban.drivers.base import open_driver

    from livelaban.output.events import Boundary
    from livelaban.pipeline import Pipeline
    from livelaban.wiring import chain_factory

    make = chain_factory(cfg, model)
    timed: list[_TimedSegmenter] = []

    def make_chain(info):
        chain = make(info)
        chain.segmenter = _TimedSegmenter(chain.segmenter)
        timed.append(chain.segmenter)
        return chain

    t0 = time.perf_counter()
    with open_driver(f"replay:{path}?speed=0") as driver:
        events = list(Pipeline(driver, make_chain, [], status_interval_s=1e9).run())
    total = time.perf_counter() - t0
    finals = [e for e in events if isinstance(e, Boundary) and e.status == "final"]
    times = timed[0].times_s if timed else []
    run = PeerRun([b.frame for b in finals], [b.decided_at for b in finals],
                  float(np.mean(times)) if times else math.nan, total)
    run.phrases = phrase_run(events, run)  # type: ignore[attr-defined]
    return run


PHRASES = "livelaban phrase level"


def phrase_run(events, gesture: PeerRun) -> PeerRun:
    """livelaban's final phrase boundaries of the same run (decision 28), for the behaviour-level tables; the
    per-frame cost is the gesture level's (the phrase level's own is in docs/results.md)."""
    from livelaban.output.events import Phrase

    finals = [e for e in events if isinstance(e, Phrase) and e.status == "final"]
    return PeerRun([p.frame for p in finals], [p.decided_at for p in finals], gesture.per_frame_s, gesture.total_s)


def _row(name: str, kind: str, run: PeerRun, truth, n_frames: int, ll_per_frame: float | None) -> dict:
    s = boundary_scores(run.boundaries, truth, fps=RATE, n_frames=n_frames)
    lags = np.array(run.decided_at) - np.array(run.boundaries) if run.boundaries else np.array([])
    online = kind != "offline"
    return {
        "name": name, "kind": kind, "scores": s,
        "lag_s": float(np.median(lags)) / RATE if online and lags.size else math.nan,
        "per_frame_ms": run.per_frame_s * 1e3 if online else math.nan,
        "total_s": run.total_s,
        "ratio": (ll_per_frame / run.per_frame_s) if online and ll_per_frame and name != LIVELABAN else math.nan,
    }


def _fmt(x: float, spec: str = ".2f") -> str:
    return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def table(title: str, note: str, rows: list[dict]) -> list[str]:
    n_true = rows[0]["scores"]["n_true"]
    dur = rows[0]["scores"]["duration_s"]
    lines = [f"### {title}", "", f"{note} {dur:.1f} s, {n_true} true boundaries "
             f"({rows[0]['scores']['true_per_min']:.1f}/min).", "",
             "| method | kind | F1 ±0.25 s | F1 ±0.5 s | F1 ±1 s | P ±0.5 s | R ±0.5 s | MAE ±0.5 s (frames) "
             "| found/min | decision lag p50 | cost | livelaban/peer per frame |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        t = r["scores"]["tolerances"]
        cost = (f"{r['per_frame_ms']:.3f} ms/frame" if r["kind"] != "offline"
                else f"{r['total_s']:.2f} s total")
        lines.append(
            f"| {r['name']} | {r['kind']} | {t[0.25]['f1']:.2f} | {t[0.5]['f1']:.2f} | {t[1.0]['f1']:.2f} | "
            f"{t[0.5]['precision']:.2f} | {t[0.5]['recall']:.2f} | {_fmt(t[0.5]['mae_frames'], '.1f')} | "
            f"{r['scores']['pred_per_min']:.1f} | {_fmt(r['lag_s'])}{'' if math.isnan(r['lag_s']) else ' s'} | {cost} | {_fmt(r['ratio'], '.1f')} |")
    lines += [""] + wins(rows) + [""]
    return lines


def wins(rows: list[dict]) -> list[str]:
    """Where a peer beats livelaban, and what the numbers say about why."""
    ours = next((r for r in rows if r["name"] == LIVELABAN), None)
    if ours is None:
        return []
    out = []
    truth_rate = ours["scores"]["true_per_min"]
    f_ours = ours["scores"]["tolerances"]
    for r in rows:
        if r is ours:
            continue
        t = r["scores"]["tolerances"]
        better = [tol for tol in (0.25, 0.5, 1.0) if round(t[tol]["f1"], 2) > round(f_ours[tol]["f1"], 2)]
        if not better:
            continue
        rate, our_rate = r["scores"]["pred_per_min"], ours["scores"]["pred_per_min"]
        why = []
        if abs(math.log((rate + 1e-9) / (truth_rate + 1e-9))) < abs(math.log((our_rate + 1e-9) / (truth_rate + 1e-9))):
            why.append(f"its granularity is nearer the truth's ({rate:.1f} boundaries/min vs {truth_rate:.1f}; "
                       f"livelaban {our_rate:.1f})")
        tol = better[0]
        if round(t[tol]["recall"], 2) > round(f_ours[tol]["recall"], 2):
            why.append(f"it recalls more ({t[tol]['recall']:.2f} vs {f_ours[tol]['recall']:.2f} at ±{tol:g} s)")
        if round(t[tol]["precision"], 2) > round(f_ours[tol]["precision"], 2):
            why.append(f"it is more precise ({t[tol]['precision']:.2f} vs {f_ours[tol]['precision']:.2f} at ±{tol:g} s)")
        feats = PEERS[r["name"]].inputs if r["name"] in PEERS else ""
        if feats == "features":
            why.append("it sees every joint or marker, livelaban its four limbs (no trunk or head)")
        elif feats == "model":
            why.append("on the right arm's five points alone, plain wrist speed marks these boundaries better")
        if r["kind"] == "offline":
            why.append("it is offline: it sees the whole take before placing any boundary")
        elif not math.isnan(r["lag_s"]) and not math.isnan(ours["lag_s"]) and r["lag_s"] < ours["lag_s"]:
            why.append(f"besides, it decides sooner ({r['lag_s']:.2f} s vs {ours['lag_s']:.2f} s after the boundary)")
        tols = ", ±".join(f"{b:g}" for b in better)
        theirs = " / ".join(f"{t[b]['f1']:.2f}" for b in better)
        mine = " / ".join(f"{f_ours[b]['f1']:.2f}" for b in better)
        out.append(f"- **{r['name']} wins** at ±{tols} s (F1 {theirs} vs livelaban {mine}): " + "; ".join(why) + ".")
    return out or ["- No peer beats livelaban's F1 here at any tolerance."]


def _livelaban_setup(args):
    from livelaban.config import Config, load_config, replace_in
    from livelaban.wiring import load_models

    if args.tiny:
        sys.path.insert(0, str(ROOT / "tests"))
        from tinymodel import demo_setup

        setup = demo_setup(Path(tempfile.mkdtemp(prefix="livelaban-tiny-")))
        return setup["cfg"], setup["model"], "a TINY RANDOM development model (tests/tinymodel.py), not the shipped one"
    cfg = load_config(args.config) if args.config else Config()
    if args.model:
        cfg = replace_in(cfg, "model.path", args.model)
    model = load_models(cfg)
    return cfg, model, '; '.join(repr(m) for m in model.values())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default="", help="an Effort model (ONNX); default: the shipped one")
    ap.add_argument("--config", default="", help="a config YAML for livelaban's settings (default: the defaults)")
    ap.add_argument("--tiny", action="store_true", help="development only: a tiny random model")
    ap.add_argument("--out", default=str(ROOT / "docs" / "benchmarks.md"))
    args = ap.parse_args(argv)
    t_start = time.perf_counter()
    from livelaban.errors import LivelabanError

    try:
        cfg, model, model_text = _livelaban_setup(args)
    except LivelabanError as exc:
        print(f"run_peers: {exc} (give --model PATH, or --tiny for a development run)", file=sys.stderr)
        return 2

    def log(msg):
        print(f"[{time.perf_counter() - t_start:6.1f} s] {msg}", file=sys.stderr)

    sets = {name: truth for name, _, truth in truth_sets()}
    recordings = [("demo", DEMO, ["demo: gesture transitions", "demo: stroke starts and ends"])]
    if CMU.exists():
        recordings.insert(0, ("CMU 86_01", CMU / "86_01.amc", ["CMU 86_01: behaviour boundaries (Time2State)",
                                                                "CMU 86_01: Bonn gesture-level intervals"]))
    out = ["# livelaban against its peers", "",
           f"Made by `python bench/run_peers.py` in one run ({time.strftime('%Y-%m-%d', time.gmtime())}); "
           f"livelaban with {model_text} and the settings of "
           f"{'`' + args.config + '`' if args.config else 'the defaults'}.", "",
           "Scorer for all: `livelaban.evaluate.boundary_scores` — F1 at ±0.25, ±0.5 and ±1 s with each true "
           "boundary matched at most once (optimal one-to-one matching), precision P and recall R, the mean "
           "absolute error of matched pairs (MAE, 30 Hz frames), boundaries found per minute. Decision lag: "
           "median of (frame at which a boundary was known − its frame); offline methods see the whole take. "
           "Cost: online methods' mean time per model frame of the algorithm alone on ready inputs, "
           "offline methods' total time; the last column is livelaban's per-frame time over the peer's, "
           "measured in this run on the same machine.", "",
           "Inputs (`bench/peers/data.py`): livelaban runs its whole chain on the take, every limb it names "
           "voting (both arms with the arm nets, both legs with the leg nets, `markers.limbs`); the kinematic "
           "peer gets livelaban's five normalised right-arm points; the other peers get every joint (CMU) or marker (demo), resampled to 30 Hz by "
           "livelaban's resampler, root-relative and heading-normalised with livelaban's normaliser basis. "
           "Every peer's setting was frozen on 86_01 against the Bonn boundaries by `bench/peers/tune.py`.", ""]
    peer_rows: dict[str, list[dict]] = {}
    for rec_name, path, set_names in recordings:
        take = joint_positions(path, name=rec_name)
        log(f"{rec_name}: {take.n_frames} model frames, {take.flat.shape[1]} joint coordinates")
        ll = run_livelaban(path, cfg, model)
        log(f"{rec_name}: livelaban {len(ll.boundaries)} boundaries, {ll.per_frame_s * 1e3:.2f} ms/frame")
        runs = {}
        for peer in PEERS.values():
            x = take.model_points if peer.inputs == "model" else take.flat
            runs[peer.name] = run_peer(peer, x)
            log(f"{rec_name}: {peer.name} {len(runs[peer.name].boundaries)} boundaries")
        for set_name in set_names:
            truth = sets[set_name]
            rows = [_row(LIVELABAN, "online", ll, truth, take.n_frames, ll.per_frame_s)]
            if "behaviour" in set_name and getattr(ll, "phrases", None) is not None:
                rows.append(_row(PHRASES, "online", ll.phrases, truth, take.n_frames, None))
            rows += [_row(p.name, "online" if p.online else "offline", runs[p.name], truth, take.n_frames,
                          ll.per_frame_s) for p in PEERS.values()]
            peer_rows[set_name] = rows
            note = ("livelaban and the kinematic peer: the right arm; the others: 30 joints."
                    if rec_name.startswith("CMU") else "livelaban and the kinematic peer: the right arm; the "
                    "others: the 11 markers.")
            out += table(set_name, note, rows)
    if CMU.exists():
        title, lines, rows = table_4d(log)
        out += lines
        peer_rows[title] = rows
    else:
        out += [f"(`{CMU}` is absent here: only the demo session is evaluated.)", ""]
    out += summary(peer_rows)
    out += reading(peer_rows)
    out += ["## Settings", "", "| method | source | frozen setting |", "|---|---|---|",
            f"| livelaban | Bouchard & Badler 2007 | scorer confidence {cfg.scorer.confidence}, {cfg.scorer.vote} "
            f"votes, {cfg.peaks.method} picker (min_peak {cfg.peaks.min_peak}) |"]
    out += [f"| {p.name} | {p.cite} | {', '.join(f'{k}={v}' for k, v in p.params.items())} |" for p in PEERS.values()]
    out += ["", f"Whole run: {time.perf_counter() - t_start:.0f} s.", "",
            "The CMU data used here was obtained from mocap.cs.cmu.edu. The database was created with funding "
            "from NSF EIA-0196217. It is read from `../shared/data/cmu86/`, not shipped.", ""]
    text = "\n".join(out)
    Path(args.out).write_text(text)
    print(text)
    return 0


def summary(peer_rows: dict[str, list[dict]]) -> list[str]:
    """Per data set: the best F1 at ±0.5 s among online and offline methods, livelaban's rank, the granularities."""
    lines = ["## Summary", "", "| data set | true/min | livelaban F1 ±0.5 s (found/min) | rank among online "
             "| best online (F1, found/min) | best offline (F1) |", "|---|---|---|---|---|---|"]
    for name, rows in peer_rows.items():
        f1 = {r["name"]: r["scores"]["tolerances"][0.5]["f1"] for r in rows}
        online = sorted((r for r in rows if r["kind"] == "online"), key=lambda r: -f1[r["name"]])
        offline = sorted((r for r in rows if r["kind"] == "offline"), key=lambda r: -f1[r["name"]])
        ours = next((r for r in rows if r["name"] == LIVELABAN), None)
        best = online[0]
        if ours is None:
            mine = "– (does not run on joint angles) | –"
        else:
            rank = 1 + sum(1 for r in online if f1[r["name"]] > f1[LIVELABAN])
            mine = f"{f1[LIVELABAN]:.2f} ({ours['scores']['pred_per_min']:.1f}) | {rank} of {len(online)}"
        lines.append(f"| {name} | {rows[0]['scores']['true_per_min']:.1f} | {mine} | {best['name']} "
                     f"({f1[best['name']]:.2f}, {best['scores']['pred_per_min']:.1f}) | "
                     f"{offline[0]['name']} ({f1[offline[0]['name']]:.2f}) |")
    return lines + [""]


def reading(peer_rows: dict[str, list[dict]]) -> list[str]:
    """What the numbers say, in words; every figure quoted is taken from the rows of this run."""
    def row(set_name, method):
        return next((r for r in peer_rows.get(set_name, []) if r["name"] == method), None)

    def f1(r, tol=0.5):
        return r["scores"]["tolerances"][tol]["f1"]

    lines = ["## Reading the numbers", ""]
    beh, bonn = "CMU 86_01: behaviour boundaries (Time2State)", "CMU 86_01: Bonn gesture-level intervals"
    demo = "demo: gesture transitions"
    ll_b, ll_n, ll_d = row(beh, LIVELABAN), row(bonn, LIVELABAN), row(demo, LIVELABAN)
    if ll_b and ll_n:
        lines.append(
            f"- **Granularity.** livelaban rates candidate segments of 0.67–3.33 s, so it cuts at gesture "
            f"scale: {ll_b['scores']['pred_per_min']:.1f} boundaries/min on 86_01, against "
            f"{ll_b['scores']['true_per_min']:.1f}/min behaviour boundaries and {ll_n['scores']['true_per_min']:.1f}/min "
            f"Bonn boundaries. Against the behaviour truth most of its cuts are unmatched (precision "
            f"{ll_b['scores']['tolerances'][0.5]['precision']:.2f} at ±0.5 s). The Barbič methods and the offline "
            f"ceiling were built for behaviours and cut nearer that rate ("
            + ", ".join(f"{r['name']} {r['scores']['pred_per_min']:.1f}/min" for r in peer_rows[beh]
                        if r["name"].startswith(("Barbič", "KernelCPD", "Pelt")))
            + "), which is much of their lead there.")
        best = max((r for r in peer_rows[bonn] if r["name"] != LIVELABAN), key=f1)
        lines.append(
            f"- **Features.** On the Bonn intervals, whose rate livelaban is nearer, it still trails "
            f"({f1(ll_n):.2f} at ±0.5 s against {best['name']}'s {f1(best):.2f}). 86_01 is a whole-body take: "
            f"its Bonn classes are move, turn, jump, punch and kick, and most of those boundaries change what the "
            f"legs and the trunk do; livelaban rates both arms and both legs (not the trunk), the kinematic peer "
            f"watches the right wrist, the Barbič methods, BOCPD and ruptures every joint.")
        kin = row(bonn, "kinematic speed minima")
        if kin:
            lines.append(
                f"- **Same five points.** The kinematic peer sees exactly livelaban's input and scores "
                f"{f1(kin):.2f} against livelaban's {f1(ll_n):.2f} on the Bonn intervals: on this take the stops "
                f"of the right wrist are a better cue than the Effort votes of the shipped model.")
    if ll_d:
        kin = row(demo, "kinematic speed minima")
        lines.append(
            f"- **The demo session** is built of strokes separated by holds of 0.2–0.5 s (`replay/README.md`): "
            f"every true boundary is a moment the wrist stops, which is what the speed-minima peer looks for "
            f"(F1 {f1(kin):.2f} at ±0.5 s against livelaban's {f1(ll_d):.2f}). The whole-body peers, frozen on "
            f"86_01, do not transfer to its 11 markers and arm-only motion: "
            + ", ".join(f"{r['name']} {r['scores']['pred_per_min']:.1f}/min" for r in peer_rows[demo]
                        if PEERS.get(r["name"]) and PEERS[r["name"]].inputs == "features")
            + f" against the truth's {ll_d['scores']['true_per_min']:.1f}/min.")
    lags = [(r["name"], r["lag_s"]) for rows in peer_rows.values() for r in rows
            if r["kind"] == "online" and not math.isnan(r["lag_s"])]
    if ll_b:
        peers_lag = [v for n, v in lags if n != LIVELABAN]
        lines.append(
            f"- **Lag.** A final livelaban boundary is decided {ll_b['lag_s']:.1f} s after the frame it names "
            f"(median, 86_01): by design a histogram bin is final only once every candidate segment that can "
            f"vote on it, up to 100 frames long, has been rated, then the picker needs its window. The online "
            f"peers decide {min(peers_lag):.2f}–{max(peers_lag):.2f} s after theirs. F1 does not count lag; a "
            f"live user does (livelaban's provisional boundaries, not scored here, come sooner).")
        ratios = [r["ratio"] for rows in peer_rows.values() for r in rows if not math.isnan(r["ratio"])]
        lines.append(
            f"- **Cost.** livelaban needs {ll_b['per_frame_ms']:.1f} ms per model frame on 86_01, well inside the "
            f"33 ms of a 30 Hz frame, and {min(ratios):.0f}–{max(ratios):.0f} times the per-frame time of the "
            f"online peers measured beside it.")
    return lines + [""]


def table_4d(log) -> tuple[str, list[str], list[dict]]:
    """Peers that run on joint angles alone, pooled over the 4d trials (each trial offset so none touch)."""
    runs: dict[str, list] = {p.name: [] for p in PEERS.values() if p.inputs == "features"}
    truth_all, offset, pred_all = [], 0, {n: [] for n in runs}
    decided_all = {n: [] for n in runs}
    cost = {n: [0.0, 0] for n in runs}
    for trial in TRIALS_4D:
        x = joint_angles_4d(CMU / "4d" / f"amc_{trial}.4d")
        truth_all += [b + offset for b in time2state_truth(trial)]
        for name in runs:
            r = run_peer(PEERS[name], x)
            pred_all[name] += [b + offset for b in r.boundaries]
            decided_all[name] += [d + offset for d in r.decided_at]
            cost[name][0] += r.total_s
            cost[name][1] += len(x)
        log(f"4d {trial}: {len(x)} frames")
        offset += len(x) + 10 * int(RATE)  # 10 s apart: no match can span two trials
    rows = []
    for name in runs:
        online = PEERS[name].online
        run = PeerRun(pred_all[name], decided_all[name], cost[name][0] / cost[name][1] if online else math.nan,
                      cost[name][0])
        rows.append(_row(name, "online" if online else "offline", run, truth_all, offset, None))
    title = "CMU 86 joint angles (4d/: 86_01, 02, 03, 07) against the behaviour boundaries (Time2State)"
    note = ("Four joint angles (humerus and femur rx, both sides) at 30 Hz; livelaban and the kinematic peer need "
            "positions and do not run here. Pooled over the trials (trials placed 10 s apart on one time line);")
    return "CMU 86 4d joint angles: behaviour boundaries", table(title, note, rows), rows


if __name__ == "__main__":
    sys.exit(main())
