"""The `livelaban` command: the only place that reads config.yaml and wires I/O together."""

from __future__ import annotations

import argparse
import sys

from livelaban import __version__
from livelaban.config import ResampleConfig  # the one source of the defaults
from livelaban.effort_command import EFFORT_ALIASES, _cmd_effort
from livelaban.errors import LivelabanError
from livelaban.model_commands import _cmd_distill, _cmd_train
from livelaban.record_command import _cmd_record, _cpu_latency


def _cmd_drivers(args: argparse.Namespace) -> int:
    from livelaban.drivers.base import driver_class, installed_drivers

    for scheme in installed_drivers():
        try:
            cls = driver_class(scheme)
        except LivelabanError as exc:
            print(f"{scheme}:  (unavailable: {exc})")
            continue
        print(f"{scheme}:  {cls.summary}")
        for name, opt in cls.options.items():
            print(f"    {name}={opt.default!r}  {opt.help}")
    return 0


def _settings(args: argparse.Namespace):
    """The config named by --config, else ./config.yaml if present, else the defaults (`command_config`)."""
    from livelaban.config import command_config

    return command_config(getattr(args, "config", None))


def _segment_run(args: argparse.Namespace, *, keep_trace: bool = False):
    """Run a recording through the whole pipeline as fast as it goes; return (pipeline, events, cfg)."""
    from livelaban.wiring import load_models, run_offline, source_url

    cfg, _ = _settings(args)
    pipe, events = run_offline(source_url(args.file, speed0=True), cfg, load_models(cfg), keep_trace=keep_trace)
    for note in pipe.notes:
        print(f"livelaban: {note}", file=sys.stderr)
    return pipe, events, cfg


class _LiveTools:
    """The monitor page (--monitor) and show control (--control) of a run, wired to the loop by a `LoopTap`."""

    def __init__(self, args: argparse.Namespace, prefix: str) -> None:
        from livelaban.control import Control, ControlListener
        from livelaban.output.monitor import MonitorFeed, MonitorServer, parse_listen

        def log(message: str) -> None:
            print(f"livelaban: {message}", file=sys.stderr, flush=True)

        self.log = log
        self.sinks: list = []
        self.feed = self.server = self.control = self.listener = None
        if args.control:
            self.control = Control(log=log)
            self.listener = ControlListener(args.control, self.control, prefix=prefix)
            self.sinks.append(self.control)
            host, port = self.listener.address
            log(f"control on udp://{host}:{port} ({prefix}/control/{{reset,pause,resume,ping,mark}})")
        if args.monitor:
            self.feed = MonitorFeed()
            try:
                self.server = MonitorServer(self.feed, *parse_listen(args.monitor), log=log).start()
            except BaseException:
                self.close()
                raise
            self.sinks.append(self.feed)
            log(f"monitor at {self.server.url}")

    def attach(self, pipe, tap) -> None:
        if self.control is not None:
            self.control.attach(pipe, tap)
        if self.feed is not None:
            self.feed.attach(pipe, tap, self.control)

    def ended(self, hold: bool) -> None:
        """The stream ended: the page gets the final state; with `hold`, it stays up until Ctrl-C."""
        if self.feed is None or self.server is None:
            return
        self.feed.tick(force=True)
        if hold:
            import signal
            import threading

            done = threading.Event()
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, lambda *_: done.set())
            print(f"livelaban: the stream ended; the monitor stays at {self.server.url} until Ctrl-C",
                  file=sys.stderr, flush=True)
            while not done.wait(0.5):
                pass

    def close(self) -> None:
        if self.server is not None:
            self.server.stop()
        if self.listener is not None:
            self.listener.close()


def _cmd_replay_view(args: argparse.Namespace) -> int:
    from livelaban.wiring import source_url

    args.url = source_url(args.file, speed0=False)
    args.monitor = args.monitor or "127.0.0.1:8765"
    return _cmd_run(args, hold=True)


def _cmd_run(args: argparse.Namespace, *, hold: bool = False) -> int:
    import signal

    from livelaban.control import LoopTap
    from livelaban.drivers.base import open_driver
    from livelaban.output.osc import OscSink
    from livelaban.output.printing import PrintSink, status_line
    from livelaban.pipeline import Pipeline
    from livelaban.stage import Sink
    from livelaban.wiring import chain_factory, load_models, resolve_url

    cfg, base = _settings(args)
    url = resolve_url(args.url or cfg.source.url, base)
    model = load_models(cfg)
    targets = args.osc or cfg.osc.targets
    sinks: list[Sink] = [PrintSink(rate_hz=cfg.resample.rate_hz)]
    osc = OscSink(targets, prefix=cfg.osc.prefix) if targets else None
    if osc is not None:
        sinks.insert(0, osc)
    described = "; ".join(f"{kind}: {m.describe()}" for kind, m in model.items())
    print(f"livelaban: {url} -> OSC {', '.join(targets) or '(none)'}; models {described}", file=sys.stderr)
    max_us = cfg.source.cpu_latency_us
    if args.cpu_latency_us is not None:  # the command line decides; a negative bound there means none
        max_us = args.cpu_latency_us if args.cpu_latency_us >= 0 else None
    with _cpu_latency(max_us), open_driver(url) as driver:
        tools = _LiveTools(args, cfg.osc.prefix)
        tap = LoopTap(driver, log=tools.log)
        pipe = Pipeline(tap, chain_factory(cfg, model), sinks + tools.sinks,
                        status_interval_s=cfg.osc.status_interval_s)
        tools.attach(pipe, tap)
        for sig in (signal.SIGINT, signal.SIGTERM):  # Ctrl-C ends the run cleanly: flush, counts, exit 0
            signal.signal(sig, lambda *_: pipe.stop())
        shown = [0, 0]

        def on_status(st) -> None:
            for note in pipe.notes[shown[1]:]:  # said once, when a performer's chain is built
                print(f"livelaban: {note}", file=sys.stderr)
            shown[1] = len(pipe.notes)
            print(status_line(st), file=sys.stderr)
            for message in pipe.errors[shown[0]:]:  # skips are logged as they happen, once each
                print(f"livelaban: skipped: {message}", file=sys.stderr)
            shown[0] = len(pipe.errors)

        try:
            for _ in pipe.run(duration_s=args.duration_s, on_status=on_status):
                pass  # the sinks have every event; nothing is kept
            tools.ended(hold and not pipe.stopped)
        finally:
            tools.close()
            if osc is not None:
                osc.close()
    for note in pipe.notes[shown[1]:]:
        print(f"livelaban: {note}", file=sys.stderr)
    for message in pipe.errors[shown[0]:]:
        print(f"livelaban: skipped: {message}", file=sys.stderr)
    counts = ", ".join(f"{k} {v}" for k, v in {**pipe.counters, **driver.counters, **tap.tap_counters}.items())
    print(f"livelaban: done: {counts}", file=sys.stderr)
    return 0


def _cmd_segment(args: argparse.Namespace) -> int:
    from livelaban.output.document import write_events

    pipe, events, _ = _segment_run(args)
    fmt = args.format or ("json" if args.output and args.output.endswith(".json") else "csv")
    if args.output:
        with open(args.output, "w", newline="") as out:
            write_events(events, out, fmt, all_events=args.all_events)
    else:
        write_events(events, sys.stdout, fmt, all_events=args.all_events)
    return 0


def _cmd_batch(args: argparse.Namespace) -> int:
    from livelaban.batch import run_batch

    cfg, _ = _settings(args)
    report = run_batch(args.inputs, args.output, cfg, jobs=args.jobs, ray=args.ray, truth_dir=args.truth_dir,
                       progress=not args.no_progress)
    print(f"livelaban: {report.describe()}", file=sys.stderr)
    return 1 if report.count("failed") else 0


def read_truth(path: str, *, rate_hz: float = ResampleConfig.rate_hz) -> list[int]:
    """True boundaries from a CSV with a `frame` column (model frames) or a `t_s` column (seconds)."""
    import csv

    from livelaban.errors import FormatError

    try:
        with open(path, newline="") as fh:
            rows = list(csv.DictReader(fh))
    except OSError as exc:
        raise FormatError(f"cannot read truth {path!r}: {exc.strerror}") from None
    if not rows:
        raise FormatError(f"truth {path!r} holds no rows")
    try:
        if "frame" in rows[0]:
            return sorted(int(r["frame"]) for r in rows)
        if "t_s" in rows[0]:
            return sorted(int(round(float(r["t_s"]) * rate_hz)) for r in rows)
    except (TypeError, ValueError) as exc:
        raise FormatError(f"truth {path!r}: {exc}") from None
    raise FormatError(f"truth {path!r} needs a 'frame' or 't_s' column, has {list(rows[0])}")


def _cmd_eval(args: argparse.Namespace) -> int:
    from livelaban.errors import ConfigError
    from livelaban.evaluate import (
        boundary_scores,
        by_status,
        flat_scores,
        format_table5,
        latency_stats,
        table5,
    )
    from livelaban.output.events import Boundary, Phrase

    pipe, events, cfg = _segment_run(args)
    rate = cfg.resample.rate_hz
    truth = read_truth(args.truth, rate_hz=rate)
    kind = Phrase if args.level == "phrase" else Boundary
    if kind is Phrase and not cfg.phrases.enabled:
        raise ConfigError("eval --level phrase: phrases.enabled is false in the settings")
    events = [e for e in events if isinstance(e, kind)]
    pred = [e.frame for e in events if e.status == "final"]
    n_frames = max((c.n_model_frames for c in pipe.chains.values()), default=None)
    what = "phrase boundaries found" if kind is Phrase else "boundaries found"
    print(f"{args.file}: {len(pred)} {what}, {len(truth)} true ({cfg.peaks.method} picker)\n")
    print(format_table5(table5(pred, truth, fps=rate), label=cfg.peaks.method.capitalize()))
    print()
    for key, value in flat_scores(boundary_scores(pred, truth, fps=rate, n_frames=n_frames)).items():
        print(f"{key}: {value:.3f}" if isinstance(value, float) else f"{key}: {value}")
    for status, st in latency_stats(events, fps=rate).items():
        print(f"latency {status}: n {st['n']}, p50 {st['p50_s']:.2f} s, p95 {st['p95_s']:.2f} s, "
              f"max {st['max_s']:.2f} s")
    report = by_status(events, truth, fps=rate, n_frames=n_frames)
    prov = report["provisional"]["scores"]["tolerances"]
    print("provisional " + ", ".join(f"F1@{tol:g}s: {sc['f1']:.3f}" for tol, sc in prov.items())
          + f"; retracted share: {report['retracted_share']:.3f}")
    return 0


def _cmd_plot(args: argparse.Namespace) -> int:
    import numpy as np

    from livelaban.train.extras import require

    require("matplotlib").use("Agg")
    plt = require("matplotlib.pyplot")

    from livelaban.output.events import Boundary, Phrase
    from livelaban.segment.peaks import dynamic_threshold

    pipe, events, cfg = _segment_run(args, keep_trace=True)
    rate = cfg.resample.rate_hz
    fig, ax = plt.subplots(figsize=(12, 4))
    for chain in pipe.chains.values():
        hist = np.asarray(chain.segmenter.trace)
        t = np.arange(hist.size) / rate
        ax.plot(t, hist, lw=0.8, color="0.3", label=f"histogram ({chain.info.performer})")
        if cfg.peaks.method == "threshold" and hist.size:
            dyn = dynamic_threshold(hist, window=cfg.peaks.window)
            ax.plot(t, dyn + cfg.peaks.min_peak / 2, lw=0.8, color="tab:red", label="upper threshold")
            ax.plot(t, dyn - cfg.peaks.min_peak / 2, lw=0.8, color="tab:blue", label="lower threshold")
    finals = [e for e in events if isinstance(e, Boundary) and e.status == "final"]
    for i, b in enumerate(finals):
        ax.axvline(b.frame / rate, color="tab:green", lw=1.2, label="boundary" if i == 0 else None)
    phrases = [e for e in events if isinstance(e, Phrase) and e.status == "final"]
    for i, p in enumerate(phrases):
        ax.axvline(p.frame / rate, color="tab:purple", lw=3.0, alpha=0.5, label="phrase" if i == 0 else None)
    if args.truth:
        for i, f in enumerate(read_truth(args.truth, rate_hz=rate)):
            ax.axvline(f / rate, color="k", ls="--", lw=0.8, label="truth" if i == 0 else None)
    if args.phrase_truth:
        for i, f in enumerate(read_truth(args.phrase_truth, rate_hz=rate)):
            ax.axvline(f / rate, color="tab:purple", ls=":", lw=1.2, label="phrase truth" if i == 0 else None)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("votes")
    ax.set_title(f"{args.file}: boundary histogram ({cfg.peaks.method} picker), gesture and phrase boundaries")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(args.output, dpi=120)
    print(f"wrote {args.output}", file=sys.stderr)
    return 0


def _live_options(p: argparse.ArgumentParser, *, monitor_default: str | None = None) -> None:
    p.add_argument("--monitor", metavar="[HOST:]PORT",
                   help="serve the monitor page on HOST (default 127.0.0.1) and PORT (0: any free one)"
                        + (f"; default {monitor_default}" if monitor_default else "; default: off"))
    p.add_argument("--control", metavar="udp://HOST:PORT",
                   help="listen for show control over OSC (docs/osc.md, \"Control\"); default: off")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="livelaban", description=__doc__)
    parser.add_argument("--version", action="version", version=f"livelaban {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("drivers", help="list the installed driver schemes and their URL options")
    p.set_defaults(func=_cmd_drivers)

    p = sub.add_parser("run", help="segment a live or replayed stream, events over OSC and on stdout")
    p.add_argument("url", nargs="?", help="driver URL (default: source.url of the config)")
    p.add_argument("--config", help="settings file (default: ./config.yaml, else built-in defaults)")
    p.add_argument("--osc", action="append", help="OSC target udp://host:port or tcp://host:port (repeatable)")
    p.add_argument("--duration-s", type=float, help="stop after this many seconds")
    p.add_argument("--cpu-latency-us", type=int, metavar="US",
                   help="hold a CPU wake-up latency bound while running (Linux, root; 0: CPUs poll when idle; "
                        "-1: none; default: source.cpu_latency_us of the config)")
    _live_options(p)
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("replay-view", help="replay a recording in real time with the monitor page, to rehearse")
    p.add_argument("file", help="a recording (or a replay: URL, e.g. replay:take.c3d?speed=2)")
    p.add_argument("--config", help="settings file")
    p.add_argument("--osc", action="append", help="OSC target udp://host:port or tcp://host:port (repeatable)")
    p.add_argument("--duration-s", type=float, help="stop after this many seconds")
    p.set_defaults(func=_cmd_replay_view, cpu_latency_us=None)
    _live_options(p, monitor_default="127.0.0.1:8765")

    p = sub.add_parser("segment", help="segment a recording offline, as fast as it goes (CSV or JSON)")
    p.add_argument("file", help="a recording (or a driver URL)")
    p.add_argument("-o", "--output", help="output file (default: stdout)")
    p.add_argument("--format", choices=["csv", "json"], help="default: from the output's extension, else csv")
    p.add_argument("--all-events", action="store_true",
                   help="every event as `run` sends it (provisional, final, retracted boundaries, segments), "
                        "in that order, each with its status")
    p.add_argument("--config", help="settings file")
    p.set_defaults(func=_cmd_segment)

    p = sub.add_parser("batch", help="segment every recording of files, folders or globs into OUTDIR (JSON per "
                                     "file, summary.csv) on a process pool or on Ray; a rerun skips what is done")
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="recordings, folders (recursive) or globs")
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="the folder for outputs and summary")
    p.add_argument("--jobs", type=int, help="worker processes, or Ray actors (default: the CPU count)")
    p.add_argument("--ray", nargs="?", const="", metavar="ADDRESS",
                   help="run on Ray: alone, a local Ray; --ray=auto or --ray=ray://HOST:10001 joins a cluster")
    p.add_argument("--config", help="settings file")
    p.add_argument("--truth-dir", help="true boundaries per file (NAME.boundaries.csv or NAME.csv): eval scores")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.set_defaults(func=_cmd_batch)

    p = sub.add_parser("eval", help="boundary error, F1 and latency of a recording against true boundaries")
    p.add_argument("file", help="a recording (or a driver URL)")
    p.add_argument("--truth", required=True, help="CSV with a frame (model frames) or t_s column")
    p.add_argument("--level", choices=["gesture", "phrase"], default="gesture",
                   help="score the gesture boundaries (default) or the phrase boundaries")
    p.add_argument("--config", help="settings file")
    p.set_defaults(func=_cmd_eval)

    p = sub.add_parser("plot", help="plot the boundary histogram, thresholds, boundaries and truth")
    p.add_argument("file", help="a recording (or a driver URL)")
    p.add_argument("-o", "--output", required=True, help="the PNG to write")
    p.add_argument("--truth", help="CSV with a frame or t_s column")
    p.add_argument("--phrase-truth", help="CSV of true phrase boundaries (frame or t_s column)")
    p.add_argument("--config", help="settings file")
    p.set_defaults(func=_cmd_plot)

    p = sub.add_parser("effort", help="the Effort of a span of a recording (whole file, or fixed windows)")
    p.add_argument("file", help="a recording (c3d, trc, bvh, ...)")
    p.add_argument("--start-s", type=float, help="span start, seconds from the first frame (default: 0)")
    p.add_argument("--end-s", type=float, help="span end, seconds (default: the last frame)")
    p.add_argument("--limb", choices=["all", "right_arm", "left_arm", "right_leg", "left_leg", *EFFORT_ALIASES],
                   default="all", help="all (default): the performer's Effort, the mean over the limbs of "
                   "markers.limbs that the file has and that rate the span, and each limb's; or one limb "
                   "(right, left: the arms)")
    p.add_argument("--window-s", type=float, help="one row per window of this many seconds (>= 0.5) over the span")
    p.add_argument("--format", choices=["json", "csv"], default="json", help="default: json")
    p.add_argument("--config", help="settings file")
    p.set_defaults(func=_cmd_effort)

    p = sub.add_parser("record", help="write any driver's stream (one performer) to a C3D file, journaled as it comes")
    p.add_argument("url", nargs="?", help="driver URL, e.g. natnet://239.255.42.99:1511 or replay:take.trc?speed=0")
    p.add_argument("output", nargs="?", help="the .c3d file to write")
    p.add_argument("--journal", metavar="PATH", help="where frames are journaled as they arrive (default: OUTPUT.journal)")
    p.add_argument("--recover", metavar="PATH",
                   help="write the C3D a journal holds (PATH: the journal, or the output it was kept for) after a "
                        "kill or a crash; an optional second argument names the .c3d")
    p.add_argument("--duration-s", type=float, help="stop after this many seconds of wall clock")
    p.add_argument("--frames", type=int, help="stop after this many frames")
    p.add_argument("--performer", help="the performer to record (needed when the stream has several)")
    p.add_argument("--cpu-latency-us", type=int, metavar="US",
                   help="hold a CPU wake-up latency bound while recording (Linux, root; 0: CPUs poll when idle)")
    p.set_defaults(func=_cmd_record)

    p = sub.add_parser("train", help="train the Effort model from the generated corpus and export it (ONNX)")
    p.add_argument("--seed", type=int, default=0, help="corpus and training seed (the shipped model: 0)")
    p.add_argument("--quick", action="store_true", help="a small run (fewer performers and variants, < 1 min)")
    p.add_argument("-o", "--output", help="the .onnx to write (default: ./effort.onnx, ./effort-quick.onnx with --quick); "
                   "use it with model.path or --config")
    p.add_argument("--force", action="store_true", help="allow writing over the model shipped in the package")
    p.add_argument("--report", help="the report JSON (default: <output stem>-report.json beside it)")
    p.add_argument("--limb", choices=("arm", "leg"), default="arm",
                   help="the corpus and sessions: arm (default) or leg (default output: the package's "
                        "models/effort-leg.onnx; ./effort-leg-quick.onnx with --quick)")
    p.add_argument("--methods", metavar="LIST",
                   help="the arm corpus's stylisation methods, comma-separated, of emote, warp, dynamics (default: "
                        "emote, the shipped vote model; with --rating all three; docs/model.md, \"Other "
                        "stylisation methods\")")
    p.add_argument("--rating", metavar="OUT", help="then distil the trained ensemble into the arms' rating model OUT "
                   "(the shipped one: livelaban train --seed 0 -o effort-3m.onnx --rating "
                   "livelaban/models/effort-rating.onnx; decision 37)")
    p.add_argument("--data", metavar="DIR", help="the real recordings whose movement pieces warp and dynamics "
                   "stylise (default: $LIVELABAN_DATA or ../shared/data; --quick uses them only when given)")
    p.add_argument("--no-real", action="store_true",
                   help="stylise synthetic base motions only (not the shipped recipe)")
    p.add_argument("--flowing", type=float, default=0.0, metavar="SHARE",
                   help="the share of the arm's mis-cut training sessions that flow without holds (default 0, the "
                        "shipped vote model; 0.5: the odd ones, as the leg's); an experiment")
    p.add_argument("--spliced", type=float, default=0.0, metavar="SHARE",
                   help="the share of the arm's mis-cut training sessions spliced from pieces of the real recordings "
                        "(--data; never cmu86), each stylised with a known Effort and joined without a hold "
                        "(default 0, the shipped vote model); an experiment")
    p.add_argument("--miscut-sessions", type=int, metavar="N",
                   help="how many generated sessions the variant nets learn boundaries from (default: 8, 1 with "
                        "--quick; the shares of --flowing and --spliced are of these); an experiment")
    p.set_defaults(func=_cmd_train)

    p = sub.add_parser("distill", help="distil the Effort ensemble into one net per factor (model.mode: distilled)")
    p.add_argument("--seed", type=int, default=0, help="distillation seed (the shipped distilled model: 0)")
    p.add_argument("--model", help="the ensemble to distil (default: the shipped livelaban/models/effort.onnx)")
    p.add_argument("--out", help="the .onnx to write (default: ./effort-distilled.onnx; the shipped one: "
                   "livelaban/models/effort-distilled.onnx); its report JSON goes beside it")
    p.add_argument("--quick", action="store_true", help="a small run (one short session, small nets), for tests")
    p.add_argument("--methods", metavar="LIST", help="the stylisation methods whose takes it is distilled on, of "
                   "emote, warp, dynamics (default: the teacher's metadata `methods`, else emote)")
    p.add_argument("--data", metavar="DIR", help="the real recordings warp and dynamics stylise (as in train)")
    p.add_argument("--no-real", action="store_true", help="stylise synthetic base motions only")
    p.add_argument("--inputs", type=int, default=0, metavar="K",
                   help="the student reads K of the teacher's features (default 0: all, the shipped students)")
    p.add_argument("--rank", choices=["weights", "qr"], default="weights",
                   help="with --inputs, how the K are chosen: by a student on all inputs' first-layer weights "
                        "(default) or by a column-pivoted QR of the features")
    p.set_defaults(func=_cmd_distill)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except LivelabanError as exc:
        print(f"livelaban: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `livelaban segment ... | head`: the reader left; say nothing more
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
