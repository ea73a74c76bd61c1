"""Soak: is a long show safe? Memory over time, frames lost, per-frame p99 over time, events, and whether the
boundaries equal the offline result for the same frames.

    python bench/soak.py replay [--minutes 6] [--speed 10]     # an hour of the demo, looping, at 10x
    python bench/soak.py natnet [--minutes 60] [--performers 16] # real time, NatNet on loopback

`replay`: `livelaban run`'s loop (Pipeline, the shipped model, the default settings, an OSC sink to a UDP
socket on loopback that nothing reads) on ``replay:FILE?speed=S&loop=1`` for `--minutes` of wall clock.
Every `--sample-s` it prints the process's RSS (VmRSS), frames, the replay's lateness behind its schedule,
the worst status-interval p99 of the per-frame latency (driver read → events out) and the events so far.
At the end, the same number of frames is run offline (``speed=0``) and the final boundaries (performer,
frame, decision frame, strength) of both runs are compared by a running SHA-256 (the soak keeps no events).

`natnet`: a NatNet 3.0 server on loopback (the project's encoder, unicast to the driver's data port) sends
`--performers` marker sets, each the demo's markers offset in space and time, at the demo's rate, for
`--minutes`; the loop segments every performer. Same columns, plus the driver's dropped and malformed counts.
With `--faults` the faults of `bench/soak_faults.py` are injected one after the other during the run.

RSS growth is measured from the first sample after `--warmup-s` (allocator and onnxruntime arenas settle).
"""

from __future__ import annotations

import argparse
import hashlib
import os
import socket
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def rss_mb() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


class HashSink:
    """A sink that keeps no event: a running digest of the final boundaries, and counts."""

    def __init__(self) -> None:
        self.digest = hashlib.sha256()
        self.finals = 0
        self.events = 0

    def send(self, event) -> None:
        from livelaban.output.events import Boundary, Status

        if isinstance(event, Status):
            return
        self.events += 1
        if isinstance(event, Boundary) and event.status == "final":
            self.finals += 1
            self.digest.update(f"{event.performer},{event.frame},{event.decided_at},{event.strength:.6f};".encode())

    def close(self) -> None:
        pass


def osc_hole(port: int = 0):
    """(a UDP socket on loopback that never reads, an `OscSink` sending to it): `livelaban run`'s OSC output."""
    from livelaban.output.osc import OscSink

    hole = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    hole.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    hole.bind(("127.0.0.1", port))
    return hole, OscSink([f"udp://127.0.0.1:{hole.getsockname()[1]}"])


class Sampler:
    """Collects the status intervals' p99 and prints a row every `sample_s`."""

    def __init__(self, pipe, sink: HashSink, sample_s: float, schedule) -> None:
        self.pipe, self.sink, self.sample_s, self.schedule = pipe, sink, sample_s, schedule
        self.t0 = self.last = time.monotonic()
        self.worst_p99 = 0.0
        self.rows: list[tuple[float, float, int, float, float, int]] = []

    def __call__(self, st) -> None:
        self.worst_p99 = max(self.worst_p99, st.latency_ms)
        now = time.monotonic()
        if now - self.last >= self.sample_s:
            row = (now - self.t0, rss_mb(), self.pipe.counters["frames"], self.schedule(),
                   self.worst_p99, self.sink.events)
            self.rows.append(row)
            print(f"{row[0]:7.0f} s  RSS {row[1]:7.1f} MB  frames {row[2]:9d}  behind {row[3]:6.2f} s  "
                  f"p99 {row[4]:6.2f} ms  events {row[5]:7d}", flush=True)
            self.last, self.worst_p99 = now, 0.0


def run_until_stopped(pipe, minutes: float, sampler) -> None:
    """`pipe.run` for `minutes`; Ctrl-C (SIGINT) ends it early and the report still follows."""
    try:
        for _ in pipe.run(duration_s=minutes * 60.0, on_status=sampler):
            pass
    except KeyboardInterrupt:
        print("soak: stopped by Ctrl-C; the report covers the run so far", flush=True)


def _report(rows, warmup_s: float, pipe, driver, sink: HashSink, offline_hex: str | None) -> None:
    after = [r for r in rows if r[0] >= warmup_s]
    if len(after) >= 2:
        growth = after[-1][1] - after[0][1]
        print(f"RSS after warm-up ({after[0][0]:.0f} s): {after[0][1]:.1f} -> {after[-1][1]:.1f} MB, "
              f"growth {growth:+.2f} MB over {after[-1][0] - after[0][0]:.0f} s")
    p99s = [r[4] for r in rows]
    if p99s:
        print(f"per-frame p99 per sample: min {min(p99s):.2f}  median {sorted(p99s)[len(p99s) // 2]:.2f}  "
              f"max {max(p99s):.2f} ms")
    c = driver.counters
    print(f"frames {pipe.counters['frames']}, skipped {pipe.counters['skipped']}, chain errors "
          f"{pipe.counters['chain_errors']}, dropped {c.get('dropped', 0)}, malformed {c.get('malformed', 0)}, "
          f"overflow {c.get('overflow', 0)}, events {sink.events}, final boundaries {sink.finals}, sink errors "
          f"{pipe.counters['sink_errors']}")
    if offline_hex is not None:
        same = offline_hex == sink.digest.hexdigest()
        print(f"final boundaries equal to the offline run of the same frames: {'yes' if same else 'NO'} "
              f"({sink.digest.hexdigest()[:16]} live, {offline_hex[:16]} offline)")


def soak_replay(args) -> int:
    from livelaban.drivers.base import open_driver

    from livelaban.config import Config
    from livelaban.pipeline import Pipeline
    from livelaban.wiring import chain_factory, load_models

    cfg = Config()
    model = load_models(cfg)
    hole, osc = osc_hole()
    sink = HashSink()
    url = f"replay:{args.file}?speed={args.speed:g}&loop=1"
    print(f"soak: {url} for {args.minutes:g} min of wall clock ({args.minutes * args.speed:g} min of session); "
          f"{'; '.join(m.describe() for m in model.values())}; pid {os.getpid()}", flush=True)
    with open_driver(url) as driver:
        info = next(iter(driver.streams.values()))
        start = time.monotonic()

        def behind() -> float:  # seconds of session the replay has not yet released, on its own schedule
            due = (time.monotonic() - start) * args.speed * info.rate_hz
            return max(0.0, due - driver.counters.get("frames", 0)) / info.rate_hz

        pipe = Pipeline(driver, chain_factory(cfg, model), [osc, sink], status_interval_s=1.0)
        sampler = Sampler(pipe, sink, args.sample_s, behind)
        run_until_stopped(pipe, args.minutes, sampler)
        n = pipe.counters["frames"]
    osc.close()
    print(f"offline: the same {n} frames at speed 0 ...", flush=True)
    ref = HashSink()
    with open_driver(f"replay:{args.file}?speed=0&loop=1") as d2:
        for _ in Pipeline(d2, chain_factory(cfg, model), [ref], status_interval_s=1e9).run(max_frames=n):
            pass
    _report(sampler.rows, args.warmup_s, pipe, driver, sink, ref.digest.hexdigest())
    return 0


def soak_natnet(args) -> int:
    from livelaban.drivers.base import open_driver
    from natnet_soak import (
        NatNetSoakServer,  # bench/natnet_soak.py: the loopback server
    )

    from livelaban.config import Config
    from livelaban.pipeline import Pipeline
    from livelaban.wiring import chain_factory, load_models

    cfg = Config()
    model = load_models(cfg)
    server = NatNetSoakServer(ROOT / "replay" / "demo.c3d", n_performers=args.performers)
    hole, osc = osc_hole()
    sink = HashSink()
    print(f"soak: NatNet on loopback, {args.performers} performers at {server.rate_hz:g} Hz for "
          f"{args.minutes:g} min; {'; '.join(m.describe() for m in model.values())}; pid {os.getpid()}", flush=True)
    with open_driver(server.url) as driver:
        stop = threading.Event()
        sender = threading.Thread(target=server.serve, args=(stop,), daemon=True)
        sender.start()
        pipe = Pipeline(driver, chain_factory(cfg, model), [osc, sink], status_interval_s=1.0)
        sampler = Sampler(pipe, sink, args.sample_s, lambda: server.behind_s())
        if args.faults:
            import soak_faults

            faults = soak_faults.start(soak_faults.parse_faults(args.faults), server, pipe, driver, osc, hole)
        run_until_stopped(pipe, args.minutes, sampler)
        stop.set()
        sender.join(5.0)
        offered = server.performer_frames
        print(f"server sent {server.sent} frames of data ({offered} performer frames); the loop read "
              f"{pipe.counters['frames']}: {offered - pipe.counters['frames']} not read (the driver's queue "
              f"overflow {driver.counters.get('overflow', 0)}, the rest in flight at the end)")
        _report(sampler.rows, args.warmup_s, pipe, driver, sink, None)
    osc.close()
    (faults.hole if args.faults else hole).close()
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("mode", choices=["replay", "natnet"])
    ap.add_argument("--minutes", type=float, default=None, help="wall-clock minutes (replay 6, natnet 60)")
    ap.add_argument("--speed", type=float, default=10.0, help="replay speed factor")
    ap.add_argument("--file", default=str(ROOT / "replay" / "demo.c3d"))
    ap.add_argument("--performers", type=int, default=16)
    ap.add_argument("--sample-s", type=float, default=30.0)
    ap.add_argument("--warmup-s", type=float, default=60.0)
    ap.add_argument("--faults", default="", help="natnet: inject faults, 'all' or a comma list of osc, garbage, "
                    "restart, vanish, disk (bench/soak_faults.py); the run ends when they are done")
    args = ap.parse_args(argv)
    if args.minutes is None:
        args.minutes = 6.0 if args.mode == "replay" else 60.0
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    return soak_replay(args) if args.mode == "replay" else soak_natnet(args)


if __name__ == "__main__":
    raise SystemExit(main())
