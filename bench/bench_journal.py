"""What the recorder's journal costs: one frame appended (one ``os.write``), one ``fsync``, and a whole take read
back by `read_journal` (what ``record --recover`` does before writing the C3D).

    python bench/bench_journal.py                       # 50 markers, 20 000 frames, in a temporary directory
    python bench/bench_journal.py --markers 100 --frames 50000 --dir /mnt/takes

The journal fsyncs once a second while frames come, so its cost per frame is the append plus the fsync divided
by the frames of one second; both depend on the file system and the disk under `--dir` (printed first).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from livelaban.drivers.journal import JournalWriter, read_journal

from livelaban.capture.frame import StreamInfo


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--markers", type=int, default=50)
    parser.add_argument("--frames", type=int, default=20_000)
    parser.add_argument("--syncs", type=int, default=50, help="fsyncs timed, each after 120 frames")
    parser.add_argument("--dir", default=None, help="where the journal is written (default: a temporary directory)")
    args = parser.parse_args(argv)
    where = Path(args.dir or tempfile.mkdtemp(prefix="bench_journal-"))
    fs = os.statvfs(where)
    print(f"bench_journal: {where} (block size {fs.f_bsize}), {args.markers} markers, {args.frames} frames, "
          f"load average {os.getloadavg()[0]:.2f}", file=sys.stderr)
    info = StreamInfo("p", tuple(f"m{k}" for k in range(args.markers)), 120.0, "z", "bench")
    pos = np.random.default_rng(0).normal(size=(args.markers, 3)).astype(np.float32)

    path = where / "append.journal"
    path.unlink(missing_ok=True)
    with JournalWriter(path, sync_s=1e9) as j:  # appends only: no fsync inside the timed loop
        j.stream(info)
        times = np.empty(args.frames)
        for k in range(args.frames):
            t = time.perf_counter()
            j.frame(k, k / 120.0, pos)
            times[k] = time.perf_counter() - t
    size = path.stat().st_size
    t = time.perf_counter()
    back = read_journal(path)
    read_s = time.perf_counter() - t
    assert len(back.rows) == args.frames

    sync_path = where / "sync.journal"
    sync_path.unlink(missing_ok=True)
    with JournalWriter(sync_path, sync_s=1e9) as j:
        j.stream(info)
        syncs = np.empty(args.syncs)
        for s in range(args.syncs):
            for k in range(120):  # one second of frames at 120 Hz, then the fsync the writer does once a second
                j.frame(s * 120 + k, 0.0, pos)
            t = time.perf_counter()
            j.sync()
            syncs[s] = time.perf_counter() - t
    path.unlink()
    sync_path.unlink()

    us = times * 1e6
    print(f"append one frame: median {np.median(us):.1f} us, p99 {np.percentile(us, 99):.1f} us, "
          f"max {us.max():.1f} us ({size / args.frames:.0f} bytes a frame)")
    ms = syncs * 1e3
    print(f"fsync after 120 frames: median {np.median(ms):.2f} ms, p99 {np.percentile(ms, 99):.2f} ms, "
          f"max {ms.max():.2f} ms")
    print(f"read back {args.frames} frames: {read_s * 1e3:.0f} ms ({args.frames / read_s:.0f} frames/s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
