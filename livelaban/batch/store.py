"""OUTDIR: one output per recording, written atomically, and the record that says it is finished.

For recording NAME the output is ``OUTDIR/NAME.json`` and its record ``OUTDIR/.livelaban-batch/NAME.json``
(the input's and the settings' sha256, the output's sha256 and the counts of the run that made it). The
output is written first, then the record, each to a temporary file in its folder and renamed over the old
one: a run killed at any moment leaves every output either whole and recorded, whole and unrecorded (redone
next time), or absent. A later run takes an output as finished only when its record's input and settings
hashes are the current ones and the output's bytes still hash to what the record says.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import tempfile
from pathlib import Path

from livelaban.batch.job import Job, JobResult
from livelaban.errors import ConfigError

STATE = ".livelaban-batch"
TMP_SUFFIX = ".tmp"


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


FILE_MODE = 0o666 & ~_umask()  # what open() would give a new file; mkstemp's own is 0600


def atomic_write(path: Path, text: str) -> None:
    """Write `text` to `path` through a temporary file in the same folder, synced, then renamed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=TMP_SUFFIX)
    try:
        os.fchmod(fd, FILE_MODE)
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


class OutputStore:
    """The outputs and records under `outdir`, held by one batch at a time (an advisory lock)."""

    def __init__(self, outdir: str | Path, settings_sha256: str) -> None:
        self.outdir = Path(outdir)
        self.settings = settings_sha256
        self.state = self.outdir / STATE
        try:
            self.state.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"output folder {str(self.outdir)!r}: {exc.strerror}") from None
        self._lock = open(self.state / "lock", "w")
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._lock.close()
            raise ConfigError(f"another livelaban batch is writing to {str(self.outdir)!r}") from None
        for tmp in self.outdir.rglob(f".*{TMP_SUFFIX}"):  # the leftovers of a killed run, never renamed
            tmp.unlink(missing_ok=True)

    def close(self) -> None:
        self._lock.close()

    def __enter__(self) -> OutputStore:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def output_path(self, name: str) -> Path:
        return self.outdir / f"{name}.json"

    def _record_path(self, name: str) -> Path:
        return self.state / f"{name}.json"

    def finished(self, job: Job) -> dict | None:
        """The record of `job`'s output if that output is current and intact, else None."""
        try:
            record = json.loads(self._record_path(job.name).read_text(encoding="utf-8"))
            data = self.output_path(job.name).read_bytes()
        except (OSError, ValueError):
            return None
        current = (
            isinstance(record, dict)
            and record.get("input_sha256") == job.input_sha256
            and record.get("settings_sha256") == self.settings
            and record.get("output_sha256") == hashlib.sha256(data).hexdigest()
        )
        return record if current else None

    def save(self, job: Job, result: JobResult) -> dict:
        """Write a finished job's output, then its record; return the record."""
        assert result.ok and result.text is not None
        record = {
            "input": job.path,
            "input_sha256": job.input_sha256,
            "settings_sha256": self.settings,
            "output_sha256": hashlib.sha256(result.text.encode("utf-8")).hexdigest(),
            "frames": result.frames,
            "skipped": result.skipped,
            "model_frames": result.model_frames,
            "seconds": result.seconds,
        }
        atomic_write(self.output_path(job.name), result.text)
        atomic_write(self._record_path(job.name), json.dumps(record, indent=1) + "\n")
        return record

    def forget(self, name: str) -> None:
        """Remove a failed file's earlier output and record, so that OUTDIR shows only this run's results."""
        self._record_path(name).unlink(missing_ok=True)
        self.output_path(name).unlink(missing_ok=True)
