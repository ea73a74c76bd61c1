"""Two arm Effort models side by side: what changing the shipped model does to segmentation and to the Effort
checks (issue #17 item 5: "gesture-level segmentation no worse than before on the demo and on 86_01").

Per model (each with the shipped leg model of `--mode`, or the one `--leg` / `--base-leg` names, the default
config in that mode, every limb the file has), in one run:
- final boundaries of the whole pipeline (replay at speed 0 → `Pipeline` → `chain_factory`, as `livelaban
  segment`), F1 at ±0.5 s and the mean error of matched pairs (frames) on the demo session, the tuning sessions
  `generate_session(seed=1..4)`, and CMU 86_01 against its Bonn gesture-level and behaviour boundaries
  (`bench/run_results.py`'s truths; a check, never tuned on);
- the model against the Larboulette & Gibet descriptors on the shared recordings
  (`livelaban.train.realdata.descriptor_check`, pooled Spearman rho per factor);
- the model's leave-one-method-out table when its report (`<stem>-report.json` beside it) holds one.

    python bench/compare_models.py NEW.onnx [--base livelaban/models/effort.onnx] [--seeds 1 2 3 4]
    python bench/compare_models.py NEW.onnx --mode distilled [--leg NEW_LEG.onnx] [--base OLD.onnx]
                                   [--base-leg OLD_LEG.onnx]

With `--mode distilled` the models are students (`livelaban distill`) and the base defaults to the shipped
students.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for p in (ROOT, ROOT / "bench"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

DATA = ROOT.parent / "shared" / "data"


def _recordings(seeds: list[int], tmp: Path) -> list[tuple[str, str, list[int]]]:
    from bench_distill import _recordings as demo_and_sessions
    from run_results import truth_sets

    out = demo_and_sessions(seeds, tmp)
    out += [(name, url, truth) for name, url, truth in truth_sets() if "86_01" in name]
    return out


def _evaluate(model_path: str, leg_path: str, mode: str, seeds: list[int]) -> dict:
    from livelaban.config import Config, replace_in
    from livelaban.evaluate import boundary_scores
    from livelaban.output.events import Boundary
    from livelaban.wiring import load_model, run_offline

    cfg = replace_in(replace_in(Config(), "model.mode", mode), "model.path", model_path)
    cfg = replace_in(cfg, "model.leg_path", leg_path)
    models = {"arm": load_model(cfg), "leg": load_model(cfg, limb="leg")}
    out: dict = {"segmentation": {}, "sources": (models["arm"].source, models["leg"].source)}
    with tempfile.TemporaryDirectory() as tmp:
        for name, url, truth in _recordings(seeds, Path(tmp)):
            pipe, events = run_offline(url, cfg, models)
            n = max(c.n_model_frames for c in pipe.chains.values())
            pred = [e.frame for e in events if isinstance(e, Boundary) and e.status == "final"]
            tol = boundary_scores(pred, truth, fps=30.0, n_frames=n)["tolerances"][0.5]
            out["segmentation"][name] = (float(tol["f1"]), float(tol["mae_frames"]), len(pred), len(truth))
    if DATA.is_dir():
        from livelaban.train.realdata import descriptor_check, real_arms

        check = descriptor_check(real_arms(DATA, exclude=()), models["arm"])
        out["descriptors"] = {k: v["rho"] for k, v in check["pooled"].items()}
        out["descriptors_86"] = check["per_recording"].get("cmu86/86_01.amc", {}).get("rho", {})
    from livelaban.effort.model import shipped_name

    path = Path(model_path) if model_path else ROOT / "livelaban" / "models" / shipped_name(mode)
    report = path.with_name(f"{path.stem}-report.json")
    if report.exists():
        out["lomo"] = json.loads(report.read_text()).get("leave_one_method_out")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("model", help="the candidate arm model (.onnx)")
    ap.add_argument("--base", default="", help="the model to compare with (default: the shipped one of --mode)")
    ap.add_argument("--mode", choices=["ensemble", "distilled"], default="ensemble", help="model.mode")
    ap.add_argument("--leg", default="", help="the candidate's leg model (default: the shipped one of --mode)")
    ap.add_argument("--base-leg", default="", help="the base's leg model (default: the shipped one of --mode)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4])
    args = ap.parse_args(argv)
    with ProcessPoolExecutor(2) as pool:
        base, new = pool.map(_evaluate, [args.base, args.model], [args.base_leg, args.leg], [args.mode] * 2,
                             [args.seeds] * 2)
    for label, r in (("base", base), ("new", new)):
        print(f"{label + ':':<5} {r['sources'][0]}, leg {r['sources'][1]}")
    print()
    print("Final boundaries, F1 at ±0.5 s (mean error of matched pairs, frames; boundaries found / true)\n")
    print("| recording | base | new |")
    print("|---|---|---|")
    for name in base["segmentation"]:
        cells = [f"{f1:.3f} ({err:.1f}; {n}/{t})" for f1, err, n, t in (r["segmentation"][name] for r in (base, new))]
        print(f"| {name} | {cells[0]} | {cells[1]} |")
    tuned = [k for k in base["segmentation"] if k.startswith("seed")]
    if tuned:
        means = [np.mean([r["segmentation"][k][0] for k in tuned]) for r in (base, new)]
        print(f"| mean of {', '.join(tuned)} | {means[0]:.3f} | {means[1]:.3f} |")
    if "descriptors" in base:
        print("\nModel Effort against the L&G descriptors on the shared recordings, Spearman rho (pooled; 86_01 alone)\n")
        print("| check | base | new |")
        print("|---|---|---|")
        for k in base["descriptors"]:
            cells = [f"{r['descriptors'][k]:+.2f} ({r['descriptors_86'].get(k, float('nan')):+.2f})" for r in (base, new)]
            print(f"| {k} | {cells[0]} | {cells[1]} |")
    for label, r in (("base", base), ("new", new)):
        if r.get("lomo"):
            print(f"\nLeave-one-method-out ({label}): balanced accuracy / Spearman rho on the method left out\n")
            methods = list(next(iter(r["lomo"].values())))
            print("| factor | " + " | ".join(methods) + " |")
            print("|---|" + "---|" * len(methods))
            for f, rows in r["lomo"].items():
                print(f"| {f} | " + " | ".join(f"{rows[m]['balanced_accuracy']:.3f} / {rows[m]['spearman']:+.2f}"
                                             for m in methods) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
