"""The recordings of a batch: files, folders (searched recursively) and globs, and each one's output name.

A folder or a glob yields the files of every format the replay driver reads (`READERS`: .c3d .trc .tsv .bvh
.amc); a file named on its own is taken whatever its extension (an unreadable one becomes a failed row).
A name that is none of these (a typo) is kept too, so that it shows as a failed row rather than vanishing.
"""

from __future__ import annotations

import glob
import os
from pathlib import Path

from livelaban.drivers.formats import READERS


def _motion(path: Path) -> bool:
    return path.suffix.lower() in READERS and path.is_file()


def discover(inputs: list[str], *, exclude: Path | None = None) -> list[Path]:
    """Absolute paths of the recordings that `inputs` name, each once, sorted; nothing under `exclude`."""
    found: list[Path] = []
    for text in inputs:
        path = Path(text)
        if path.is_dir():
            found += [p for p in path.rglob("*") if _motion(p)]
        elif path.exists() or not glob.has_magic(text):
            found.append(path)
        else:
            found += [p for p in map(Path, glob.glob(text, recursive=True)) if _motion(p)]
    skip = exclude.resolve() if exclude is not None else None
    unique = {Path(os.path.abspath(p)) for p in found}
    return sorted(p for p in unique if skip is None or not p.is_relative_to(skip))


def output_names(paths: list[Path]) -> dict[Path, str]:
    """Each path's name relative to the deepest folder holding them all (``c3d/take.c3d``): its output is
    OUTDIR/NAME.json, so that files of one name in different folders never overwrite each other."""
    if not paths:
        return {}
    root = Path(os.path.commonpath([p.parent for p in paths]))
    return {p: p.relative_to(root).as_posix() for p in paths}
