"""`livelaban effort`: the Effort of a span of a recording, for the performer (every limb that rates it) or one
limb, as JSON or CSV (`docs/model.md`, "The Effort of a span")."""

from __future__ import annotations

import argparse
import sys

from livelaban.config import command_config

EFFORT_ALIASES = {"right": "right_arm", "left": "left_arm"}  # `--limb right|left`, before legs were rated


def _cmd_effort(args: argparse.Namespace) -> int:
    import csv
    import json

    from livelaban.capture.limbs import map_limbs, split_limb
    from livelaban.drivers.formats import read_recording
    from livelaban.effort.span import CLASSES, CandidateRatings, LimbCandidates, span_frames
    from livelaban.output.events import FACTORS
    from livelaban.wiring import load_model, model_points, rating_kind

    cfg, _ = command_config(args.config)
    rec = read_recording(args.file)
    limb = EFFORT_ALIASES.get(args.limb, args.limb)
    mk, sc = cfg.markers, cfg.scorer
    absent: dict[str, str] = {}
    if limb == "all":  # the limbs markers.limbs asks for that the file has, each rated by its kind's model
        maps, missing = map_limbs(rec.marker_names, limbs=mk.limbs, preset=mk.preset, side=mk.side,
                                  overrides=mk.map or None)
        absent = {name: "not in the file: no marker preset fits it (markers.preset, markers.map)"
                  for name in missing}
        names = [m.limb for m in maps]
        models = {kind: load_model(cfg, limb=rating_kind(cfg, kind))
                  for kind in dict.fromkeys(split_limb(n)[1] for n in names)}
        points = {n: model_points(rec, cfg, side=split_limb(n)[0], kind=split_limb(n)[1]) for n in names}
        rate_hz = models[split_limb(names[0])[1]].rate_hz
        start, end = span_frames(len(points[names[0]]), rate_hz, args.start_s, args.end_s)
        cands: CandidateRatings | LimbCandidates = LimbCandidates.of(
            points, models, min_extent=sc.min_extent, min_len=sc.min_len, max_len=sc.max_len, start=start, end=end)
    else:
        side, kind = split_limb(limb)
        model = load_model(cfg, limb=rating_kind(cfg, kind))
        one = model_points(rec, cfg, side=side, kind=kind)
        start, end = span_frames(len(one), model.rate_hz, args.start_s, args.end_s)
        cands = CandidateRatings.of(one, model, min_len=sc.min_len, max_len=sc.max_len, start=start, end=end)
    if args.window_s is None:
        spans = [(start, end)]
    else:
        spans = cands.windows(start, end, int(round(args.window_s * cands.rate_hz)))
    rows = [cands.span(a, b).as_dict() for a, b in spans]
    for r in rows if absent else ():
        r["limbs_left_out"].update(absent)
    if args.format == "json":
        print(json.dumps(rows[0] if args.window_s is None else rows, indent=1))
        return 0
    head = ["start_s", "end_s", "limb", "valid_fraction", "n_segments", *FACTORS]
    head += [f"{f}_{c}" for f in FACTORS for c in CLASSES]
    out = csv.writer(sys.stdout, lineterminator="\n")
    out.writerow(head)
    for r in rows:  # with --limb all: the performer's row ("all"), then each rating limb's
        for name, v in [(limb, r), *r.get("limbs", {}).items()]:
            out.writerow([f"{r['start_s']:.3f}", f"{r['end_s']:.3f}", name, f"{v['valid_fraction']:.4f}",
                          v["n_segments"], *(f"{v['effort'][f]:.6f}" for f in FACTORS),
                          *(f"{v['ratings'][f][c]:.6f}" for f in FACTORS for c in CLASSES)])
    return 0
