"""`run_batch`: find the recordings, skip the finished ones, segment the rest on a backend, write each output
as it arrives, and the summary table at the end.

The parent process hashes every input, decides what is finished (`OutputStore.finished`), sends the rest
to the workers largest file first (so that the last file to start is a small one and no worker idles long
at the end), and is the only writer of OUTDIR. A file that cannot be hashed (missing, unreadable) is a
failed row without reaching a worker.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from livelaban.batch.discover import discover, output_names
from livelaban.batch.job import Job, JobResult, input_sha256, settings_sha256
from livelaban.batch.store import OutputStore
from livelaban.batch.summary import (
    TOTAL,
    FileStats,
    find_truth,
    pooled,
    score,
    write_summary,
)
from livelaban.config import Config
from livelaban.errors import ConfigError, LivelabanError


@dataclass
class BatchReport:
    """What a batch did: its summary rows (the "(all)" row last), counts, wall time and files written."""

    rows: list[dict]
    backend: str
    wall_s: float
    written: list[Path]

    def count(self, status: str) -> int:
        return sum(r["status"] == status for r in self.rows if r["file"] != TOTAL)

    def describe(self) -> str:
        return (f"{self.count('ok')} segmented, {self.count('cached')} already done, {self.count('failed')} "
                f"failed ({self.rows[-1]['duration_s'] / 60:.1f} recorded minutes in all) in {self.wall_s:.1f} s "
                f"on {self.backend}; summary in {', '.join(str(p) for p in self.written)}")


class Progress:
    """Files done and failed, frames per second and time left, on a tqdm bar when tqdm is installed and
    asked for, else nothing. Time left is estimated from the bytes still to read."""

    def __init__(self, n_files: int, n_cached: int, todo_bytes: int, *, enabled: bool) -> None:
        self.bar = None
        if enabled:
            try:
                from tqdm import tqdm
            except ImportError:
                tqdm = None
            if tqdm is not None:
                self.bar = tqdm(total=n_files, initial=n_cached, unit="file", file=sys.stderr, dynamic_ncols=True,
                                bar_format="{desc}{percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} files "
                                           "[{elapsed}{postfix}]", desc="batch ")
        self.todo_bytes, self.done_bytes, self.frames, self.failed = todo_bytes, 0, 0, 0
        self.t0 = time.monotonic()

    def update(self, job: Job, result: JobResult) -> None:
        self.done_bytes += job.size
        self.frames += result.frames
        self.failed += not result.ok
        if self.bar is None:
            return
        elapsed = time.monotonic() - self.t0
        left = elapsed * (self.todo_bytes - self.done_bytes) / self.done_bytes if self.done_bytes else math.nan
        self.bar.set_postfix_str(f"{self.failed} failed, {self.frames / elapsed:.0f} frames/s, "
                                 f"~{left:.0f} s left", refresh=False)
        self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _backend(cfg: Config, model_data: dict, jobs: int | None, ray: str | None):
    if jobs is not None and jobs < 1:
        raise ConfigError(f"--jobs must be >= 1, got {jobs}")
    if ray is None:
        from livelaban.batch.pool import PoolBackend

        return PoolBackend(jobs or os.cpu_count() or 1, cfg, model_data)
    if ray and Path(ray).exists():
        raise ConfigError(f"--ray took {ray!r} as a cluster address, but it is a file or folder; write "
                          f"--ray=ADDRESS, or put --ray after the inputs")
    from livelaban.batch.ray_backend import RayBackend

    return RayBackend(ray or None, jobs, cfg, model_data)


def _row(name: str, status: str, error: str | None, stats: FileStats | None, seconds: float, rate_hz: float):
    row: dict = {"file": name, "status": status, "error": error}
    if stats is not None:
        row.update(stats.columns(rate_hz))
    row["seconds"] = seconds
    return row


def run_batch(inputs: list[str], outdir: str | Path, cfg: Config, *, jobs: int | None = None,
              ray: str | None = None, truth_dir: str | Path | None = None, progress: bool = True) -> BatchReport:
    """Segment every recording that `inputs` name into `outdir` (see `livelaban batch --help`).

    `jobs`: worker processes (pool) or actors (Ray); default the CPU count (pool) or the cluster's CPUs.
    `ray`: None for the local pool; "" for a local Ray; an address ("auto", "ray://host:10001") to join one.
    """
    from livelaban.effort.model import EffortModel
    from livelaban.wiring import load_models, model_kinds, model_path

    t0 = time.monotonic()
    outdir = Path(outdir)
    model_data = {kind: EffortModel.read_bytes(model_path(cfg, kind) or None, mode=cfg.model.mode, limb=kind)
                  for kind in model_kinds(cfg)}
    load_models(cfg, model_data)  # a model that does not fit the settings stops here
    backend = _backend(cfg, model_data, jobs, ray)
    rate = cfg.resample.rate_hz
    paths = discover(inputs, exclude=outdir)
    names = output_names(paths)
    rows: dict[str, dict] = {}
    stats: dict[str, FileStats] = {}
    with OutputStore(outdir, settings_sha256(cfg, model_data)) as store:
        todo: list[Job] = []
        for path, name in names.items():
            try:
                job = Job(str(path), name, input_sha256(path), path.stat().st_size)
            except OSError as exc:
                store.forget(name)
                rows[name] = _row(name, "failed", f"cannot read {str(path)!r}: {exc.strerror}", None, 0.0, rate)
                continue
            record = store.finished(job)
            if record is None:
                todo.append(job)
                continue
            doc = json.loads(store.output_path(name).read_text(encoding="utf-8"))
            stats[name] = FileStats.of(doc, frames=record["frames"], skipped=record["skipped"],
                                       model_frames=record["model_frames"])
            rows[name] = _row(name, "cached", None, stats[name], record["seconds"], rate)
        todo.sort(key=lambda j: (-j.size, j.name))
        by_name = {j.name: j for j in todo}
        bar = Progress(len(names), len(names) - len(todo), sum(j.size for j in todo), enabled=progress)
        try:
            for result in backend.run(todo):
                job = by_name[result.name]
                if result.ok:
                    store.save(job, result)
                    stats[job.name] = FileStats.of(json.loads(result.text), frames=result.frames,
                                                   skipped=result.skipped, model_frames=result.model_frames)
                    rows[job.name] = _row(job.name, "ok", None, stats[job.name], result.seconds, rate)
                else:
                    store.forget(job.name)
                    rows[job.name] = _row(job.name, "failed", result.error, None, result.seconds, rate)
                bar.update(job, result)
        finally:
            bar.close()
        ordered = [rows[n] for n in sorted(rows)]
        total = FileStats()
        for st in stats.values():
            total.add(st)
        ordered.append(_row(TOTAL, "total", None, total, sum(r["seconds"] for r in ordered), rate))
        if truth_dir is not None:
            _add_scores(ordered, stats, truth_dir, rate)
        written = write_summary(outdir, ordered)
    return BatchReport(ordered, backend.describe(), time.monotonic() - t0, written)


def _add_scores(rows: list[dict], stats: dict[str, FileStats], truth_dir: str | Path, rate: float) -> None:
    """The eval scores of each finished file that has a truth file, and of them all pooled, into `rows`."""
    from livelaban.cli import read_truth  # the reader `livelaban eval --truth` uses
    from livelaban.evaluate import flat_scores

    if not Path(truth_dir).is_dir():
        raise ConfigError(f"--truth-dir {str(truth_dir)!r} is not a folder")
    scored = []
    for row in rows[:-1]:
        truth = find_truth(truth_dir, row["file"]) if row["file"] in stats else None
        if truth is None:
            continue
        row["truth"] = str(truth)
        try:
            s = score(stats[row["file"]], read_truth(str(truth), rate_hz=rate), rate)
        except LivelabanError as exc:
            row["error"] = f"truth: {exc}"
            continue
        row.update(flat_scores(s))
        scored.append(s)
    if scored:
        rows[-1].update(flat_scores(pooled(scored, rate)))
