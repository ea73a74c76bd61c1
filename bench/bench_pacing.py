"""Replay pacing over a long stretch of wall clock: how late frames are released, and whether it drifts.

    python bench/bench_pacing.py                      # the tennis serve (50 Hz), looped, 60 s at speed 1
    python bench/bench_pacing.py --seconds 10 --speed 4 --file take.c3d

Lateness of frame k is ``recv_s - due_s(k)``, its release time minus the time it was due on the schedule that
starts at the first read (``t_start + (k / rate) / speed``). Drift is the slope of the median lateness of ten stretches over the run (a
schedule built by adding up frame periods would show a steadily growing lateness; one computed from the start
does not), and the frame count is compared with ``rate * speed * seconds``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from livelaban.drivers.base import open_driver

DEFAULT = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "c3d" / "ktk_kinematics_tennis_serve.c3d"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--file", default=str(DEFAULT), help="recording to replay (looped)")
    parser.add_argument("--seconds", type=float, default=60.0, help="wall clock to run for")
    parser.add_argument("--speed", type=float, default=1.0, help="replay speed factor")
    args = parser.parse_args(argv)
    if not Path(args.file).is_file():
        print(f"bench_pacing: no such file {args.file}", file=sys.stderr)
        return 2

    late: list[float] = []
    when: list[float] = []
    with open_driver(f"replay:{args.file}?speed={args.speed}&loop=1") as drv:
        rate = next(iter(drv.streams.values())).rate_hz
        n_streams = len(drv.streams)
        t0 = time.monotonic()
        k = 0
        while True:
            left = args.seconds - (time.monotonic() - t0)
            if left <= 0:
                break
            frame = drv.read(left)
            if frame is None:
                continue
            for _ in range(n_streams - 1):  # the other performers of the same instant
                drv.read(0)
            late.append(frame.recv_s - drv.due_s(k))
            when.append(frame.recv_s - t0)
            k += 1
    late_ms = np.array(late) * 1e3
    t = np.array(when)
    tenth = max(1, len(late_ms) // 10)
    # slope through the medians of ten equal stretches: robust to the odd late wake-up on a busy machine
    bins = [(np.median(t[i : i + tenth]), np.median(late_ms[i : i + tenth])) for i in range(0, len(t), tenth)]
    bx, by = np.array(bins).T if len(bins) > 1 else (np.zeros(2), np.full(2, np.nan))
    slope_ms_per_min = float(np.polyfit(bx, by, 1)[0] * 60.0) if len(bins) > 2 else float("nan")
    expected = rate * args.speed * args.seconds
    print(f"file            {args.file}")
    print(f"rate x speed    {rate:g} Hz x {args.speed:g} = {rate * args.speed:g} frames/s, {args.seconds:g} s")
    print(f"frames          {len(late_ms)} released, {expected:.1f} due ({len(late_ms) - expected:+.1f})")
    print(f"lateness        median {np.median(late_ms):.3f} ms, p99 {np.percentile(late_ms, 99):.3f} ms, "
          f"worst {late_ms.max():.3f} ms, earliest {late_ms.min():.3f} ms")  # fmt: skip
    print(f"drift           {slope_ms_per_min:+.4f} ms per minute (slope of the median lateness); median lateness first 10% "
          f"{np.median(late_ms[:tenth]):.3f} ms, last 10% {np.median(late_ms[-tenth:]):.3f} ms")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
