"""`livelaban batch` throughput: files and recorded minutes per wall-clock minute, for the process pool at 1
and 2 workers and for Ray, side by side in one run, on the same archive.

Run: ``python bench/bench_batch.py [--copies 2] [--rounds 1] [--no-ray]``. The archive is a temporary
folder of symlinks to real recordings (the shipped demo, CMU 86_01 with its skeleton, and four takes of
../shared/data), each linked `--copies` times under other names, so that two workers get an even share.
Every run starts from an empty OUTDIR (nothing cached) and is timed on the wall clock from `run_batch`'s
call to its return: worker start-up and model loading count, as a user waits for them. For Ray, the local
Ray is started by the bench before the clock starts (as on a cluster that is already up); its start-up is
printed on its own. With `--rounds N` the backends take turns N times (in reverse order every other round, so that a drift of
the machine's load evens out) and the best round of each is kept. The load average before and after, and
the mean of the 1-minute load at the start and end of each kept run (`load`), are printed: on a machine
shared with other work the figures are low, and a speed-up is only meaningful between runs of equal load.
For the pool, the CPU seconds its workers used (`getrusage` of the reaped children) and that over the wall
time, `cores got`: the share of the machine the scheduler gave the batch (Ray's workers are not children
of this process, so it has no such column).
No assertions: the numbers are for the reader.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import tempfile
import time
from pathlib import Path

from livelaban.batch import run_batch
from livelaban.config import Config

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
FILES = [
    ROOT / "replay" / "demo.c3d",
    DATA / "cmu86" / "86_01.amc",
    DATA / "c3d" / "ktk_kinematics_tennis_serve.c3d",
    DATA / "c3d" / "ktk_kinematics_racing_full.c3d",
    DATA / "bvh" / "bvhpython_test_mocapbank.bvh",
    DATA / "bvh" / "pymo_AV_8Walk_Meredith_HVHA_Rep1.bvh",
]


def make_archive(folder: Path, copies: int) -> int:
    """Symlinks to every file of FILES that exists, `copies` times each; returns the number of files."""
    n = 0
    for c in range(copies):
        sub = folder / f"copy{c}"
        sub.mkdir(parents=True)
        for path in FILES:
            if not path.exists():
                continue
            (sub / path.name).symlink_to(path)
            if path.suffix == ".amc":
                (sub / "86.asf").symlink_to(path.with_name("86.asf"))
            n += 1
    return n


def measure(archive: Path, work: Path, label: str, **kwargs) -> dict:
    out = work / label.replace(" ", "_")
    shutil.rmtree(out, ignore_errors=True)
    load = os.getloadavg()[0]
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    report = run_batch([str(archive)], out, Config(), progress=False, **kwargs)
    wall = time.perf_counter() - t0
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)  # the pool's workers, reaped at its shutdown
    cpu = (ru1.ru_utime + ru1.ru_stime) - (ru0.ru_utime + ru0.ru_stime)
    total = report.rows[-1]
    return {"label": label, "wall_s": wall, "files": report.count("ok"), "failed": report.count("failed"),
            "rec_min": total["duration_s"] / 60.0, "load": (load + os.getloadavg()[0]) / 2,
            "cpu_s": cpu if "ray" not in kwargs else None}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--copies", type=int, default=2, help="links to each recording (default 2)")
    ap.add_argument("--rounds", type=int, default=1, help="turns of every backend; the best is kept")
    ap.add_argument("--no-ray", action="store_true", help="the pool only")
    args = ap.parse_args()
    ray = None
    if not args.no_ray:
        try:
            import ray
        except ImportError:
            print("(ray is not installed: pip install 'livelaban[ray]'; the pool only)")
    print(f"machine: {os.cpu_count()} CPUs; load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    with tempfile.TemporaryDirectory() as tmp:
        archive, work = Path(tmp) / "archive", Path(tmp) / "out"
        n = make_archive(archive, args.copies)
        print(f"archive: {n} files ({args.copies} links to each of {n // args.copies} recordings)")
        best: dict[str, dict] = {}
        ray_start_s: list[float] = []
        for k in range(args.rounds):
            order = ["pool 1", "pool 2", "ray 2"] if ray is not None else ["pool 1", "pool 2"]
            for label in order if k % 2 == 0 else order[::-1]:  # alternate, so that a load drift evens out
                if label != "ray 2":
                    r = measure(archive, work, label, jobs=int(label[-1]))
                else:  # up only for its own run, so that its idle daemons do not slow the pool's
                    t0 = time.perf_counter()
                    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
                    ray_start_s.append(time.perf_counter() - t0)
                    try:
                        r = measure(archive, work, label, jobs=2, ray="")
                    finally:
                        ray.shutdown()
                print(f"  round {k + 1}: {label}: {r['wall_s']:.1f} s (load {r['load']:.1f})", flush=True)
                if label not in best or r["wall_s"] < best[label]["wall_s"]:
                    best[label] = r
    base = best["pool 1"]["wall_s"]
    print(f"\n{'backend':<8} {'files':>5} {'failed':>6} {'rec. min':>8} {'wall s':>7} {'files/min':>9} "
          f"{'rec. min/min':>12} {'speed-up':>8} {'load':>5} {'worker CPU s':>12} {'cores got':>9}")
    for r in best.values():
        minutes = r["wall_s"] / 60.0
        print(f"{r['label']:<8} {r['files']:>5} {r['failed']:>6} {r['rec_min']:>8.2f} {r['wall_s']:>7.1f} "
              f"{r['files'] / minutes:>9.1f} {r['rec_min'] / minutes:>12.2f} {base / r['wall_s']:>7.2f}x {r['load']:>5.1f} "
              + (f"{r['cpu_s']:>12.1f} {r['cpu_s'] / r['wall_s']:>9.2f}" if r["cpu_s"] is not None else f"{'-':>12} {'-':>9}"))
    if ray_start_s:
        print(f"(local Ray start-up, before its clock: {min(ray_start_s):.1f} s)")
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
