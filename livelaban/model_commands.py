"""`livelaban train` and `livelaban distill`: the Effort models rebuilt from their seeds and written, with their
reports, where the user asks (the shipped files only when asked plainly)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def data_dir(given: str | None) -> Path | None:
    """The shared real recordings (`../shared/data`): `given`, else $LIVELABAN_DATA, else `../shared/data` from
    the working directory or from the repository; None when none exists."""
    import os

    import livelaban

    if given:
        return Path(given)
    env = os.environ.get("LIVELABAN_DATA")
    candidates = [Path(env)] if env else []
    candidates += [Path("../shared/data"), Path(livelaban.__file__).resolve().parents[2] / "shared" / "data"]
    return next((c for c in candidates if c.is_dir()), None)


def _real_bases(args: argparse.Namespace) -> tuple[list | None, Path | str | None]:
    """The real base motions of the arm's other stylisation methods and the folder they came from; none and no
    folder when not wanted; None and the path looked at when the recordings are missing."""
    from livelaban.train.realdata import real_arms, real_bases

    if args.limb == "leg" or args.methods == ("emote",) or args.no_real or (args.quick and not args.data):
        return [], None  # no other method to stylise with, or synthetic bases only (--quick: unless --data)
    folder = data_dir(args.data)
    if folder is None or not folder.is_dir():
        return None, args.data or "../shared/data"
    return real_bases(real_arms(folder)), folder


def _splice_pieces(args: argparse.Namespace, share: float) -> tuple[list | None, Path | str | None]:
    """The real movement pieces of the arm's spliced sessions (`--spliced`; every recording but cmu86, the
    held-out check take) and their folder; none without `--spliced`; None and the path looked at when the
    recordings are missing or map no arm."""
    from livelaban.train.realdata import real_arms, real_bases

    if share <= 0:
        return [], None
    folder = data_dir(args.data)
    if folder is None or not folder.is_dir():
        return None, args.data or "../shared/data"
    pieces = real_bases(real_arms(folder))
    return (pieces or None), folder


def _methods(command: str, text: str) -> tuple[str, ...] | None:
    """`--methods LIST` in the order of `stylise.METHODS`; None (said on stderr) when it is not such a list."""
    from livelaban.train.stylise import METHODS

    methods = tuple(m.strip() for m in text.split(",") if m.strip())
    if not methods or len(set(methods)) != len(methods) or not set(methods) <= set(METHODS):
        print(f"livelaban {command}: --methods takes a comma-separated list of {', '.join(METHODS)}, got "
              f"{text!r}", file=sys.stderr)
        return None
    return tuple(m for m in METHODS if m in methods)


def _cmd_train(args: argparse.Namespace) -> int:
    import json
    from dataclasses import replace

    import livelaban
    from livelaban.train.extras import require
    from livelaban.train.pipeline import train
    from livelaban.train.settings import FULL, QUICK

    if args.rating and args.limb == "leg":
        print("livelaban train: --rating distils an arm model (there is no leg rating model)", file=sys.stderr)
        return 2
    flowing, spliced = args.flowing, args.spliced
    for option, share, what, leg in (("--flowing", flowing, "that flow", "its sessions always alternate"),
                                     ("--spliced", spliced, "spliced from real recordings", "it has no spliced sessions")):
        if not 0.0 <= share <= 1.0 or (share > 0 and args.limb == "leg"):
            print(f"livelaban train: {option} takes the share in [0, 1] of the arm's training sessions {what}, got "
                  f"{share:g}{f' for the leg ({leg})' if args.limb == 'leg' else ''}", file=sys.stderr)
            return 2
    if args.miscut_sessions is not None and args.miscut_sessions < 0:
        print(f"livelaban train: --miscut-sessions takes a count >= 0, got {args.miscut_sessions}", file=sys.stderr)
        return 2
    default = "emote,warp,dynamics" if args.rating else "emote"
    args.methods = _methods("train", default if args.methods is None else args.methods)
    if args.methods is None:
        return 2
    tqdm = require("tqdm").tqdm
    shipped = (Path(livelaban.__file__).parent / "models" / "effort.onnx").resolve()
    if args.limb == "leg":  # the leg model ships beside the arm's: livelaban/models/effort-leg.onnx
        out = Path(args.output) if args.output else (Path("effort-leg-quick.onnx") if args.quick
                                                     else shipped.with_name("effort-leg.onnx"))
        if out.resolve() == shipped:
            print(f"livelaban train: {out} is the shipped arm model; a leg model cannot replace it.", file=sys.stderr)
            return 2
    else:
        out = Path(args.output) if args.output else Path("effort-quick.onnx" if args.quick else "effort.onnx")
    if out.resolve() == shipped and not args.force:
        print(f"livelaban train: {out} is the model shipped in the package; every `run` would use the new one. "
              "Add --force to replace it.", file=sys.stderr)
        return 2
    report = Path(args.report) if args.report else out.with_name(f"{out.stem}-report.json")
    bases, folder = _real_bases(args)
    if bases is None:
        print(f"livelaban train: no real recordings at {folder} (warp and dynamics stylise pieces of them); pass "
              "--data DIR, or --no-real to stylise synthetic bases only", file=sys.stderr)
        return 2
    pieces, data = _splice_pieces(args, spliced)
    if pieces is None:
        print(f"livelaban train: --spliced needs the real recordings whose pieces it splices; none at {data} (pass "
              "--data DIR)", file=sys.stderr)
        return 2
    bar = tqdm(total=1, desc="train", unit="step", file=sys.stderr)

    def progress(stage: str, done: int, total: int) -> None:
        bar.total = total
        bar.set_description(stage)
        bar.update(done - bar.n)

    settings = replace(QUICK if args.quick else FULL, methods=args.methods, arm_flowing=flowing, arm_spliced=spliced)
    if args.miscut_sessions is not None:
        settings = replace(settings, miscut_sessions=args.miscut_sessions)
    result = train(seed=args.seed, quick=args.quick, progress=progress, limb=args.limb, bases=bases,
                   settings=settings, splice_bases=pieces)
    bar.close()
    if isinstance(folder, Path):  # issue #17 item 3: the new model against the descriptors on the real recordings
        from livelaban.effort.model import EffortModel
        from livelaban.train.realdata import descriptor_check, real_arms

        check = descriptor_check(real_arms(folder, exclude=()), EffortModel(result.model, source=str(out)))
        result.report["real_descriptor_check"] = check
        result.report["real_data"] = str(folder)
    if pieces:
        result.report["spliced_from"] = {"data": str(data), "pieces": len(pieces),
                                         "recordings": sorted({p.name.split(":", 1)[0] for p in pieces})}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(result.model)
    report.write_text(json.dumps(result.report, indent=1) + "\n", encoding="utf-8")
    avg = result.report["accuracy"]["average"]
    print(
        f"wrote {out} ({len(result.model) / 1e6:.2f} MB) and {report} in {result.report['train_time_s']:.0f} s; "
        f"average balanced accuracy: static {avg['static_train']:.3f} train / {avg['static_test_perturbed']:.3f} "
        f"held-out, variant {avg['variant_train']:.3f} train / {avg['variant_test_perturbed']:.3f} held-out",
        file=sys.stderr,
    )
    if args.rating:  # the arms' rating model: this ensemble distilled on its methods' takes (decision 37)
        return _cmd_distill(argparse.Namespace(
            model=str(out), out=args.rating, seed=args.seed, quick=args.quick, methods=",".join(args.methods),
            data=args.data, no_real=args.no_real))
    return 0


def _cmd_distill(args: argparse.Namespace) -> int:
    import json
    from dataclasses import replace

    import livelaban
    from livelaban.effort.model import EffortModel
    from livelaban.train.distill import FULL, QUICK, distill

    out = Path(args.out) if args.out else Path("effort-distilled-quick.onnx" if args.quick else "effort-distilled.onnx")
    shipped = [(Path(livelaban.__file__).parent / "models" / n).resolve()
               for n in ("effort-distilled.onnx", "effort-leg-distilled.onnx", "effort-rating.onnx")]
    if args.quick and out.resolve() in shipped:
        print(f"livelaban distill: {out} is a shipped model; --quick would replace it with a toy", file=sys.stderr)
        return 2
    data, source = EffortModel.read_bytes(args.model or None)
    teacher = EffortModel(data, source=source)
    own = ",".join(teacher.meta.get("methods", ["emote"]))
    args.methods = _methods("distill", own if args.methods is None else args.methods)
    if args.methods is None:
        return 2
    args.limb = teacher.meta.get("limb", "arm")
    bases, folder = _real_bases(args)
    if bases is None:
        print(f"livelaban distill: no real recordings at {folder} (the takes of warp and dynamics stylise pieces "
              "of them); pass --data DIR, or --no-real for synthetic bases only", file=sys.stderr)
        return 2
    settings = QUICK if args.quick else FULL
    inputs = getattr(args, "inputs", 0)
    if not 0 <= inputs <= len(teacher.feature_names):
        print(f"livelaban distill: --inputs takes 0 (all) to {len(teacher.feature_names)} (the teacher's features), "
              f"got {inputs}", file=sys.stderr)
        return 2
    settings = replace(settings, n_inputs=inputs, input_rank=getattr(args, "rank", settings.input_rank))
    result = distill(teacher, data, seed=args.seed, settings=settings, methods=args.methods,
                     bases=bases or (),
                     progress=lambda stage, done, total: print(f"livelaban distill: {stage}", file=sys.stderr))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(result.model)
    report = out.with_name(f"{out.stem}-report.json")
    report.write_text(json.dumps(result.report, indent=1) + "\n", encoding="utf-8")
    held = result.report["agreement"]["held_out"]
    votes = ", ".join(f"{h['vote_agreement']:.3f}" for h in held)
    print(f"wrote {out} ({len(result.model) / 1e6:.2f} MB) and {report}; vote agreement with {source} on "
          f"{len(held)} held-out sessions: {votes}", file=sys.stderr)
    return 0
