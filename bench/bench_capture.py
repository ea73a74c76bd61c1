"""Capture-side throughput: read + map + resample + normalise (+ ring push) of the tennis serve C3D.

Run: ``python bench/bench_capture.py [PATH] [--repeat N]``. Prints frames per second (source frames) for the
whole chain fed by the replay driver at speed 0, and for each stage alone on one core. Target: at least
20,000 source frames/s for the chain. Times are CPU seconds of this process (`time.process_time`), the
best of the repeats, so that other work on a shared machine does not count; `--wall` uses wall-clock time.
No assertions: the numbers are for the reader.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from livelaban.capture.markers import MarkerMap
from livelaban.capture.normalize import Normalizer
from livelaban.capture.resample import Resampler
from livelaban.capture.ring import RingBuffer

DEFAULT = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "c3d" / "ktk_kinematics_tennis_serve.c3d"


_clock = time.process_time


def _frames(path: Path):
    """(StreamInfo, list of Frames) from the replay driver at speed 0, or straight from the reader."""
    try:
        from livelaban.drivers.base import open_driver

        driver = open_driver(f"replay:{path}?speed=0")
    except Exception as exc:  # the replay driver is not installed yet: frames from the reader
        print(f"(replay driver unavailable: {exc}; frames made from read_recording)")
        from livelaban.drivers.formats import read_recording

        from livelaban.capture.frame import Frame

        rec = read_recording(path)
        frames = [Frame(rec.first_frame + k, rec.time_of(k), 0.0, rec.positions[k]) for k in range(rec.n_frames)]
        return rec.info(), frames, None
    with driver:
        frames = list(driver)
    (info,) = driver.streams.values()
    return info, frames, driver


def _chain(info, frames) -> tuple[int, int]:
    mm = MarkerMap.from_names(info.marker_names)
    rs = Resampler(source_rate_hz=info.rate_hz)
    nz = Normalizer(up_axis=info.up_axis, mirror=mm.mirrored)
    ring = RingBuffer(capacity=256)
    n_out = 0
    for f in frames:
        for k, p in rs.process((f.t_s, mm.apply(f.positions))):
            ring.push(k, nz.apply(p))
            n_out += 1
    for k, p in rs.flush():
        ring.push(k, nz.apply(p))
        n_out += 1
    return len(frames), n_out


def _rate(n: int, seconds: float) -> str:
    return f"{n / seconds:>10,.0f} frames/s ({seconds * 1e6 / n:6.2f} us/frame)"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("path", nargs="?", default=str(DEFAULT))
    ap.add_argument("--repeat", type=int, default=5, help="timed passes; the best is reported")
    ap.add_argument("--wall", action="store_true", help="wall-clock time instead of process CPU time")
    args = ap.parse_args(argv)
    path = Path(args.path)
    global _clock
    _clock = time.perf_counter if args.wall else time.process_time

    from livelaban.drivers.formats import read_recording

    t = _clock()
    rec = read_recording(path)
    read_s = _clock() - t
    print(f"{path.name}: {rec.n_frames} frames, {len(rec.marker_names)} markers, {rec.rate_hz:g} Hz")
    print(f"read_recording           {_rate(rec.n_frames, read_s)}")

    best_replay = best_chain = float("inf")
    for _ in range(args.repeat):
        t = _clock()
        info, frames, _ = _frames(path)
        best_replay = min(best_replay, _clock() - t)
        t = _clock()
        n_in, n_out = _chain(info, frames)
        best_chain = min(best_chain, _clock() - t)
    print(f"replay (speed 0, read+frames) {_rate(n_in, best_replay)}")
    print(f"map+resample+normalise+ring   {_rate(n_in, best_chain)}  -> {n_out} model frames")
    print(f"TOTAL read..normalise         {_rate(n_in, best_replay + best_chain)}   (target >= 20,000)")

    # Each stage alone, on its own input, best of the repeats.
    mm = MarkerMap.from_names(info.marker_names)
    pos = [f.positions for f in frames]
    mapped = [mm.apply(p) for p in pos]
    times = [f.t_s for f in frames]
    rs = Resampler(source_rate_hz=info.rate_hz)
    resampled = [p for t_s, q in zip(times, mapped) for _, p in rs.process((t_s, q))]
    stages = {
        "MarkerMap.apply": (lambda: [mm.apply(p) for p in pos], len(pos)),
        "Resampler.process": (lambda: _resample(info.rate_hz, times, mapped), len(pos)),
        "Normalizer.process": (lambda: _normalise(info.up_axis, resampled), len(resampled)),
        "RingBuffer.push": (lambda: _push(resampled), len(resampled)),
    }
    for name, (fn, n) in stages.items():
        best = float("inf")
        for _ in range(args.repeat):
            t = _clock()
            fn()
            best = min(best, _clock() - t)
        print(f"  {name:<22} {_rate(n, best)}")
    return 0


def _resample(rate_hz, times, mapped):
    rs = Resampler(source_rate_hz=rate_hz)
    for t_s, q in zip(times, mapped):
        rs.process((t_s, q))


def _normalise(up_axis, points):
    nz = Normalizer(up_axis=up_axis)
    for p in points:
        nz.apply(p)


def _push(points):
    ring = RingBuffer(capacity=256)
    for k, p in enumerate(points):
        ring.push(k, p)


if __name__ == "__main__":
    raise SystemExit(main())
