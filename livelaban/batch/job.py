"""The job of one recording: segment it as `livelaban segment FILE --format json` does, and the keys that
say whether an output is still current (the input's content and the settings, model included).

A worker process holds one model session (`init_worker`, the pool's initializer, or a Ray actor's
constructor) and runs `segment_job` for each file it is given. Every exception of one file becomes that
file's failed `JobResult`: a batch never ends because one recording is bad.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote

from livelaban.config import Config

CHUNK = 1 << 20


@dataclass(frozen=True)
class Job:
    """One recording to segment: its absolute path, output name and content hash."""

    path: str
    name: str
    input_sha256: str
    size: int = 0


@dataclass
class JobResult:
    """What a worker sends back: the output document (the JSON text) or the error, and the counts."""

    name: str
    ok: bool
    text: str | None = None
    error: str | None = None
    frames: int = 0
    skipped: int = 0
    model_frames: int = 0
    seconds: float = 0.0


def input_sha256(path: str | Path) -> str:
    """sha256 of the file's bytes; for an .amc also of the .asf skeleton it is read with (an unreadable or
    missing file raises OSError; a missing skeleton is left to the reader to report)."""
    from livelaban.drivers.formats.asfamc import find_skeleton
    from livelaban.errors import FormatError

    path = Path(path)
    files = [path]
    if path.suffix.lower() == ".amc":
        try:
            files.append(find_skeleton(path))
        except FormatError:
            pass
    h = hashlib.sha256()
    for f in files:
        with open(f, "rb") as fh:
            while block := fh.read(CHUNK):
                h.update(block)
    return h.hexdigest()


def settings_sha256(cfg: Config, model_data: dict) -> str:
    """sha256 of what decides a file's output: every setting the offline run reads (not source or osc), the
    models' bytes (`model_data`: limb kind → (bytes, source)) and livelaban's version."""
    from livelaban import __version__

    settings = {k: v for k, v in dataclasses.asdict(cfg).items() if k not in ("source", "osc")}
    settings["model"] = {"threads": cfg.model.threads, "mode": cfg.model.mode,
                         "sha256": {kind: hashlib.sha256(blob).hexdigest() for kind, (blob, _) in model_data.items()}}
    settings["livelaban"] = __version__
    return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()


def segment_job(job: Job, cfg: Config, model) -> JobResult:
    """Segment one recording with `model`; any error is the result's `error`, never raised."""
    from livelaban.errors import LivelabanError
    from livelaban.output.document import events_text
    from livelaban.wiring import run_offline

    t0 = time.perf_counter()
    try:
        pipe, events = run_offline(f"replay:{quote(job.path)}?speed=0", cfg, model)
        text = events_text(events, "json")
    except Exception as exc:  # noqa: BLE001 — one bad file is one failed row, whatever it raised
        message = str(exc) if isinstance(exc, LivelabanError) else f"{type(exc).__name__}: {exc}"
        return JobResult(job.name, False, error=message, seconds=time.perf_counter() - t0)
    return JobResult(
        job.name, True, text=text,
        frames=pipe.counters["frames"], skipped=pipe.counters["skipped"],
        model_frames=max((c.n_model_frames for c in pipe.chains.values()), default=0),
        seconds=time.perf_counter() - t0,
    )


_WORKER: dict = {}


def init_worker(cfg: Config, model_data: dict) -> None:
    """A pool worker's initializer: its one model session per limb kind, built from the bytes its parent read."""
    from livelaban.wiring import load_models

    _WORKER["cfg"], _WORKER["model"] = cfg, load_models(cfg, model_data)


def worker_job(job: Job) -> JobResult:
    """`segment_job` with the worker's own settings and model session."""
    return segment_job(job, _WORKER["cfg"], _WORKER["model"])
