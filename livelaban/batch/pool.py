"""The local backend: a process pool, one model session per worker process, results as they finish.

Workers are spawned (not forked: the parent's onnxruntime threads and locks are not copied into them) and
each builds its session once, in the pool's initializer, from the model bytes its parent read. At most two
jobs per worker are queued, so that a worker that dies (a crash inside a reader library, the OOM killer)
takes only the files in flight with it: those are retried once in a fresh pool, and a file in flight at two
deaths is a failed row.
"""

from __future__ import annotations

import multiprocessing
from collections import Counter, deque
from collections.abc import Generator, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool

from livelaban.batch.job import Job, JobResult, init_worker, worker_job
from livelaban.config import Config

MAX_ATTEMPTS = 2


class PoolBackend:
    """`run(jobs)` on `workers` local processes."""

    def __init__(self, workers: int, cfg: Config, model_data: bytes, model_source: str) -> None:
        self.workers = workers
        self.initargs = (cfg, model_data, model_source)

    def describe(self) -> str:
        return f"a pool of {self.workers} worker process{'es' if self.workers != 1 else ''}"

    def run(self, jobs: list[Job]) -> Iterator[JobResult]:
        """Every job's result, in the order they finish."""
        queue = deque(jobs)
        attempts: Counter[str] = Counter()
        while queue:
            lost = yield from self._drain(queue)
            for job in lost:
                attempts[job.name] += 1
                if attempts[job.name] >= MAX_ATTEMPTS:
                    yield JobResult(job.name, False, error=f"the worker process died while segmenting it "
                                                           f"({attempts[job.name]} times)")
                else:
                    queue.appendleft(job)

    def _drain(self, queue: deque[Job]) -> Generator[JobResult, None, list[Job]]:
        """Run the queue on one pool until it is empty or the pool breaks; return the jobs lost in flight."""
        ctx = multiprocessing.get_context("spawn")
        pool = ProcessPoolExecutor(max_workers=min(self.workers, len(queue)), mp_context=ctx,
                                   initializer=init_worker, initargs=self.initargs)
        inflight: dict[Future, Job] = {}
        lost: list[Job] = []
        try:
            while queue or inflight:
                while queue and len(inflight) < 2 * self.workers:
                    job = queue.popleft()
                    inflight[pool.submit(worker_job, job)] = job
                done, _ = wait(inflight, return_when=FIRST_COMPLETED)
                for fut in done:
                    job = inflight.pop(fut)
                    try:
                        result = fut.result()
                    except BrokenProcessPool:
                        lost.append(job)
                        continue
                    yield result
                if lost:
                    lost += inflight.values()
                    return lost
            return lost
        finally:
            pool.shutdown(wait=not lost, cancel_futures=True)
