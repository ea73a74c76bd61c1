"""The cluster backend: the same jobs on Ray actors, one model session per actor, results as they finish.

`address` None starts a new local Ray (``num_cpus`` = the worker count) and shuts it down at the end; "auto"
(the cluster this machine is a node of) or ``ray://host:10001`` (Ray Client) joins a running one, left running. A Ray already initialised by the caller (a test,
a notebook) is used as it is. The model's bytes are put in the object store once and every actor builds its
session from that one object. Each actor runs one file at a time; an actor that dies is one failed row and
is replaced. Paths are read where the actor runs: on a cluster of several machines the archive must be on a
filesystem they all mount (docs/batch.md).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator

from livelaban.batch.job import Job, JobResult, segment_job
from livelaban.config import Config
from livelaban.errors import ConfigError


class _Segmenter:
    """The body of a Ray actor: settings and one model session, built once."""

    def __init__(self, cfg: Config, model_data: dict) -> None:
        from livelaban.wiring import load_models

        self.cfg, self.model = cfg, load_models(cfg, model_data)

    def work(self, job: Job) -> JobResult:
        return segment_job(job, self.cfg, self.model)


def _ray():
    try:
        import ray
    except ImportError:
        raise ConfigError("--ray needs Ray: pip install 'livelaban[ray]'") from None
    return ray


class RayBackend:
    """`run(jobs)` on Ray actors: `workers` of them, or one per CPU of the cluster when None."""

    def __init__(self, address: str | None, workers: int | None, cfg: Config, model_data: dict) -> None:
        self.address, self.workers = address, workers
        self.cfg, self.model_data = cfg, model_data
        self.ray = _ray()  # not installed: said before any file is looked at

    def describe(self) -> str:
        where = f"the Ray cluster at {self.address}" if self.address else "a local Ray"
        return f"{where}, {self.workers or 'one per CPU'} actors"

    def run(self, jobs: list[Job]) -> Iterator[JobResult]:
        """Every job's result, in the order they finish."""
        if not jobs:
            return
        ray = self.ray
        started = not ray.is_initialized()
        if started:
            local = self.address is None  # "local": a new Ray here, never one found through RAY_ADDRESS
            ray.init(address="local" if local else self.address, num_cpus=self.workers if local else None,
                     include_dashboard=False, log_to_driver=False, configure_logging=False)
        try:
            yield from self._dispatch(ray, jobs)
        finally:
            if started:
                ray.shutdown()

    def _dispatch(self, ray, jobs: list[Job]) -> Iterator[JobResult]:
        from ray.exceptions import RayActorError, RayError

        model_ref = ray.put(self.model_data)  # once; every actor reads this one object
        actor_cls = ray.remote(num_cpus=1)(_Segmenter)
        n = self.workers or max(1, int(ray.cluster_resources().get("CPU", 1)))

        def new_actor():
            return actor_cls.remote(self.cfg, model_ref)

        idle = [new_actor() for _ in range(min(n, len(jobs)))]
        queue = deque(jobs)
        inflight: dict = {}
        while queue or inflight:
            while queue and idle:
                actor, job = idle.pop(), queue.popleft()
                inflight[actor.work.remote(job)] = (job, actor)
            # with a timeout, so that Ctrl-C is seen: a wait without one blocks signals until a result comes
            ready, _ = ray.wait(list(inflight), num_returns=1, timeout=0.5)
            for ref in ready:
                job, actor = inflight.pop(ref)
                try:
                    result = ray.get(ref)
                except RayActorError as exc:
                    yield JobResult(job.name, False, error=f"the Ray actor died while segmenting it: {exc}")
                    idle.append(new_actor())
                    continue
                except RayError as exc:  # e.g. a result that cannot be sent back
                    yield JobResult(job.name, False, error=f"Ray: {exc}")
                    idle.append(actor)
                    continue
                idle.append(actor)
                yield result
