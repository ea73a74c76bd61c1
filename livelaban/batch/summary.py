"""The summary table of a batch: one row per recording and one for the whole run, as CSV (and Parquet when
pyarrow is installed), with the `livelaban eval` scores per file and pooled when true boundaries are given.

Columns: file, status ("ok", "cached": finished by an earlier run with the same input and settings,
"failed"), error, duration_s (model frames / model rate), frames (read from the file), skipped_frames (bad
frames counted and dropped), boundaries (final), segments, segments_per_min, effort_<factor> (the mean over
the file's segments), seconds (taken by the run that segmented it). With truth: truth (its file), then
`evaluate.flat_scores` (n_pred, n_true, P/R/F1/MAE at each tolerance). The last row, file "(all)", sums
the finished files and pools their scores: precision is all matched pairs over all predictions, and so on.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path

from livelaban.output.events import FACTORS

EFFORT_COLUMNS = [f"effort_{f}" for f in FACTORS]
COLUMNS = ["file", "status", "error", "duration_s", "frames", "skipped_frames", "boundaries", "segments",
           "segments_per_min", *EFFORT_COLUMNS, "seconds"]
TOTAL = "(all)"


@dataclass
class FileStats:
    """The counts of one output document (or of several, added up)."""

    frames: int = 0
    skipped: int = 0
    model_frames: int = 0
    boundaries: int = 0
    segments: int = 0
    effort_sum: list = field(default_factory=lambda: [0.0] * len(FACTORS))
    effort_n: list = field(default_factory=lambda: [0] * len(FACTORS))
    boundary_frames: list = field(default_factory=list)

    @classmethod
    def of(cls, doc: dict, *, frames: int, skipped: int, model_frames: int) -> FileStats:
        st = cls(frames, skipped, model_frames, len(doc["boundaries"]), len(doc["segments"]))
        st.boundary_frames = [int(b["frame"]) for b in doc["boundaries"]]
        for seg in doc["segments"]:
            for i, x in enumerate(seg["effort"]):
                if x is not None:
                    st.effort_sum[i] += x
                    st.effort_n[i] += 1
        return st

    def add(self, other: FileStats) -> None:
        self.frames += other.frames
        self.skipped += other.skipped
        self.model_frames += other.model_frames
        self.boundaries += other.boundaries
        self.segments += other.segments
        for i in range(len(FACTORS)):
            self.effort_sum[i] += other.effort_sum[i]
            self.effort_n[i] += other.effort_n[i]

    def columns(self, rate_hz: float) -> dict:
        duration = self.model_frames / rate_hz
        return {
            "duration_s": duration,
            "frames": self.frames,
            "skipped_frames": self.skipped,
            "boundaries": self.boundaries,
            "segments": self.segments,
            "segments_per_min": self.segments / (duration / 60.0) if duration > 0 else math.nan,
            **{c: (s / n if n else math.nan) for c, s, n in zip(EFFORT_COLUMNS, self.effort_sum, self.effort_n)},
        }


def find_truth(truth_dir: str | Path, name: str) -> Path | None:
    """The true boundaries of output NAME (``sub/take.c3d``) in `truth_dir`: ``sub/take.boundaries.csv`` or
    ``sub/take.csv``, else the same names at the top of `truth_dir`; None when there is none."""
    rel = Path(name)
    stem = rel.name[: -len(rel.suffix)] if rel.suffix else rel.name
    for folder in (Path(truth_dir) / rel.parent, Path(truth_dir)):
        for candidate in (folder / f"{stem}.boundaries.csv", folder / f"{stem}.csv"):
            if candidate.is_file():
                return candidate
    return None


def score(stats: FileStats, truth: list[int], rate_hz: float) -> dict:
    """`evaluate.boundary_scores` of a file's final boundaries against its truth."""
    from livelaban.evaluate import boundary_scores

    return boundary_scores(stats.boundary_frames, truth, fps=rate_hz, n_frames=stats.model_frames)


def pooled(scores: list[dict], rate_hz: float) -> dict:
    """Several files' `boundary_scores` pooled into one of the same shape (sums of pairs, predictions and
    truths; the mean error over all matched pairs)."""
    n_pred = sum(s["n_pred"] for s in scores)
    n_true = sum(s["n_true"] for s in scores)
    duration = sum(s["duration_s"] for s in scores)
    out: dict = {
        "n_pred": n_pred, "n_true": n_true, "duration_s": duration,
        "pred_per_min": n_pred / (duration / 60.0) if duration > 0 else math.nan,
        "true_per_min": n_true / (duration / 60.0) if duration > 0 else math.nan,
        "tolerances": {},
    }
    for tol_s in (scores[0]["tolerances"] if scores else {}):
        per = [s["tolerances"][tol_s] for s in scores]
        k = sum(t["n_matched"] for t in per)
        prec = k / n_pred if n_pred else (1.0 if n_true == 0 else 0.0)
        rec = k / n_true if n_true else (1.0 if n_pred == 0 else 0.0)
        err = sum(t["mae_frames"] * t["n_matched"] for t in per if t["n_matched"])
        out["tolerances"][tol_s] = {
            "tol_frames": tol_s * rate_hz, "n_matched": k, "precision": prec, "recall": rec,
            "f1": 2 * prec * rec / (prec + rec) if prec + rec > 0 else 0.0,
            "mae_frames": err / k if k else math.nan,
        }
    return out


def _csv_text(rows: list[dict], columns: list[str]) -> str:
    buf = io.StringIO(newline="")
    w = csv.DictWriter(buf, fieldnames=columns, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for row in rows:
        w.writerow({k: ("" if v is None or (isinstance(v, float) and math.isnan(v)) else v)
                    for k, v in row.items()})
    return buf.getvalue()


def write_summary(outdir: Path, rows: list[dict]) -> list[Path]:
    """summary.csv, and summary.parquet when pyarrow is importable; both written atomically."""
    from livelaban.batch.store import atomic_write

    columns = list(COLUMNS) + [k for row in rows for k in row if k not in COLUMNS]
    columns = list(dict.fromkeys(columns))
    paths = [outdir / "summary.csv"]
    atomic_write(paths[0], _csv_text(rows, columns))
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return paths
    table = pa.Table.from_pylist([{c: row.get(c) for c in columns} for row in rows])
    path = outdir / "summary.parquet"
    tmp = outdir / f".{path.name}.tmp"
    pq.write_table(table, tmp)
    tmp.replace(path)
    return paths + [path]
