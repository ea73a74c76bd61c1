"""The local backend: a process pool, one model session per worker process, results as they finish.

Workers are spawned (not forked: the parent's onnxruntime threads and locks are not copied into them) and
each builds its session once, in the pool's initializer, from the model bytes its parent read. At most two
jobs per worker are queued, so that a worker that dies (a crash inside a reader library, the OOM killer)
takes only the files in flight with it: those are retried once in a fresh pool, and a file in flight at two
deaths is a failed row.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
from collections import Counter, deque
from collections.abc import Generator, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool

from livelaban.batch.job import Job, JobResult, init_worker, worker_job
from livelaban.config import Config

MAX_ATTEMPTS = 2
# One BLAS thread per worker, as Ray gives its workers: N workers on N cores, not N × the cores' threads.
# A variable the user has set is left as it is.
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def _one_thread_children():
    """The environment the pool's workers are spawned with (the parent's own libraries are loaded already)."""
    added = [k for k in THREAD_VARIABLES if k not in os.environ]
    os.environ.update({k: "1" for k in added})
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


class PoolBackend:
    """`run(jobs)` on `workers` local processes."""

    def __init__(self, workers: int, cfg: Config, model_data: dict) -> None:
        self.workers = workers
        self.initargs = (cfg, model_data)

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

        def fill() -> bool:
            """Submit up to two jobs per worker; False when the pool broke (the job not submitted goes back)."""
            while queue and len(inflight) < 2 * self.workers:
                job = queue.popleft()
                try:
                    inflight[pool.submit(worker_job, job)] = job
                except BrokenProcessPool:  # a worker died since the last wait: this job never ran
                    queue.appendleft(job)
                    return False
            return True

        with _one_thread_children():  # a worker is spawned at each of the first submissions
            broken = not fill()
        try:
            while queue or inflight:
                if broken or not fill():
                    lost += inflight.values()
                    # nothing in flight: the next job counts an attempt, so a pool that breaks at once ends
                    return lost or [queue.popleft()]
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
