"""What one frame's decode costs a reader thread that has just woken up, beside the same work run back to back.

Run: /work/venv/bin/python bench/bench_wakeup.py [--frames N] [--gap-ms MS]  (root for the third way)

A live driver's reader sleeps in select()/poll() between frames (2.8 ms at 360 Hz) and then decodes one frame.
On a virtual machine the first instructions after such a sleep run with cold caches (and on a vCPU the host
may have given away), so the same Python and numpy code can take many times longer than in a tight loop; that
time is the `work` column of `bench/bench_drivers.py` and the seed of its latency tail. Each row here times
the same call on the same inputs, wall clock (`time.perf_counter`), in two ways, in one run: "hot", frame after
frame with no pause, and "after sleep", each call right after `time.sleep(gap)`. The first rows are single
primitives (an empty Python call, one numpy call, one `struct` call), the rest each driver's whole per-frame
session step on the packets `bench/bench_drivers.py` decodes (50 markers; VMC: 55 bones). A third way repeats
"after sleep" with a CPU latency request of 0 us held (`livelaban.cpu_latency`; root): the CPU then polls
through the sleep instead of halting, and the columns show how much of the cold cost that removes.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import struct
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_drivers as bd  # noqa: E402  (the packets of the decode benchmark)
from livelaban.drivers import natnet_messages as nm  # noqa: E402
from livelaban.drivers import qtm_protocol as qp  # noqa: E402
from livelaban.drivers import vmc  # noqa: E402
from livelaban.drivers.natnet_session import NatNetSession  # noqa: E402
from livelaban.drivers.osc_in import MarkerAssembler  # noqa: E402
from livelaban.drivers.qtm_session import QtmSession  # noqa: E402

from livelaban.cpu_latency import CpuLatencyRequest  # noqa: E402

SKIP = 20  # first calls of each way left out (imports, allocations, plans being learned)


def _times(step: Callable[[int], object], n: int, gap_s: float) -> np.ndarray:
    """Microseconds of `step(k)` for k = 0..n-1, each after a sleep of `gap_s` (none when 0)."""
    out = np.empty(n)
    for k in range(n):
        if gap_s:
            time.sleep(gap_s)
        t0 = time.perf_counter()
        step(k)
        out[k] = time.perf_counter() - t0
    return out[SKIP:] * 1e6


def cases(n: int) -> list[tuple[str, Callable[[], Callable[[int], object]]]]:
    """(name, make) pairs; `make()` returns a fresh step function over n frames."""
    raw = bytes(920)
    word = struct.Struct(">230I")

    def natnet():
        version = nm.Version(4, 1)
        packet, defs = bd.natnet_packets(version)
        packets = [bd._numbered(packet, k) for k in range(1, n + 1)]
        session = NatNetSession(version=version, names_wait_s=0.0)
        session.feed(defs, 0.0)
        return lambda k: session.feed(packets[k], 0.0)

    def qtm():
        wires, params = bd.qtm_packets(qp.ComponentType.THREE_D)
        session = QtmSession(component=qp.ComponentType.THREE_D)
        session.set_parameters(params)
        return lambda k: session.feed(qp.Packet(3, wires[k % len(wires)][8:]), 0.0)

    def osc_markers():
        dgrams = [bd.osc_markers(k, "markers") for k in range(n)]
        assembler = MarkerAssembler()
        return lambda k: assembler.process(dgrams[k], 0.0)

    def osc_vmc():
        dgrams = [bd.osc_vmc(k) for k in range(n)]
        assembler = vmc.VmcAssembler()
        return lambda k: assembler.process(dgrams[k], 0.0)

    return [
        ("empty Python call", lambda: lambda k: None),
        ("np.frombuffer of 920 bytes", lambda: lambda k: np.frombuffer(raw, np.uint32)),
        ("np.full([50, 3])", lambda: lambda k: np.full((50, 3), np.nan, np.float32)),
        ("struct.unpack of 230 words", lambda: lambda k: word.unpack(raw)),
        ("natnet 4.1 frame (session)", natnet),
        ("qtm 3D frame (session)", qtm),
        ("osc /livelaban/markers (session)", osc_markers),
        ("osc VMC 55 bones (session)", osc_vmc),
    ]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=400, help="calls per row and way")
    ap.add_argument("--gap-ms", type=float, default=1000.0 / bd.RATE_HZ, help="sleep before each call (one frame at 360 Hz)")
    args = ap.parse_args(argv)
    if args.frames <= SKIP or not args.gap_ms > 0:
        ap.error(f"need --frames > {SKIP} and --gap-ms > 0")
    gap = args.gap_ms / 1000.0
    request = CpuLatencyRequest(0)
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; {args.frames} calls per row and way, "
          f"sleep {args.gap_ms:.2f} ms; wall-clock microseconds per call")
    with request:
        held = request.held
    print(f"third way, after sleep with a CPU latency bound of 0 us held: "
          f"{'run' if held else 'skipped, ' + request.describe()}")
    print(f"{'call':34s} {'hot p50':>8s} {'p99':>7s}   {'after sleep p50':>15s} {'p99':>7s}   "
          f"{'bound 0 us p50':>14s} {'p99':>7s}")
    for name, make in cases(args.frames):
        hot = _times(make(), args.frames, 0.0)
        cold = _times(make(), args.frames, gap)
        with CpuLatencyRequest(0) if held else contextlib.nullcontext():
            bound = _times(make(), args.frames, gap) if held else np.full(1, np.nan)
        print(f"{name:34s} {np.median(hot):8.1f} {np.percentile(hot, 99):7.1f}   {np.median(cold):15.1f} "
              f"{np.percentile(cold, 99):7.1f}   {np.median(bound):14.1f} {np.percentile(bound, 99):7.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
