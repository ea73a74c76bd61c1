"""Readers for recorded motion files, one module per format, all returning a `Recording` in metres.

`read_recording` picks the reader from the file's extension and imports it only then:

=========  ==========================================  =========================================
``.c3d``   `livelaban.drivers.formats.c3d.read_c3d`    Vicon, Qualisys, OptiTrack, BTS, ... (ezc3d)
``.trc``   `livelaban.drivers.formats.trc.read_trc`    OpenSim / Motion Analysis track row column
``.tsv``   `livelaban.drivers.formats.tsv.read_tsv`    Qualisys QTM "TSV export" of 3D data
``.bvh``   `livelaban.drivers.formats.bvh.read_bvh`    Biovision hierarchy (forward kinematics)
``.amc``   `livelaban.drivers.formats.asfamc.read_amc`  CMU ASF/AMC (forward kinematics)
=========  ==========================================  =========================================

Every reader returns positions `[n_frames, n_markers, 3]` float32 in metres with NaN for gaps, the file's
own rate (69.9926 Hz stays 69.9926 Hz), its first frame number, and `meta["units"]` as the file said.
"""

from __future__ import annotations

import importlib
from pathlib import Path

from livelaban.capture.frame import Recording
from livelaban.errors import FormatError, LivelabanError

# Metres per unit, under the spellings files use.
LENGTH_UNITS_M = {
    "m": 1.0, "meter": 1.0, "meters": 1.0, "metre": 1.0, "metres": 1.0,
    "cm": 0.01, "centimeter": 0.01, "centimeters": 0.01,
    "mm": 0.001, "millimeter": 0.001, "millimeters": 0.001,
    "in": 0.0254, "inch": 0.0254, "inches": 0.0254,
}  # fmt: skip

# extension -> (module, reader function); modules are imported on first use.
READERS = {
    ".c3d": ("livelaban.drivers.formats.c3d", "read_c3d"),
    ".trc": ("livelaban.drivers.formats.trc", "read_trc"),
    ".tsv": ("livelaban.drivers.formats.tsv", "read_tsv"),
    ".bvh": ("livelaban.drivers.formats.bvh", "read_bvh"),
    ".amc": ("livelaban.drivers.formats.asfamc", "read_amc"),
}


def unit_scale_m(units: str, source: str = "") -> float:
    """Metres per `units` ("mm", "m", "cm", "in" and their long spellings); `FormatError` otherwise."""
    key = str(units).strip().lower()
    if key not in LENGTH_UNITS_M:
        where = f" in {source}" if source else ""
        raise FormatError(f"unknown length unit {units!r}{where}; known: mm, cm, m, in")
    return LENGTH_UNITS_M[key]


def read_recording(path: str | Path, *, skeleton: str | Path | None = None, units: str | None = None) -> Recording:
    """Read any supported motion file into a `Recording` (positions in metres, NaN for gaps).

    Args:
        path: the file; its extension picks the reader (see `READERS`).
        skeleton: ASF skeleton for an ``.amc`` file (default: the ``.asf`` beside it); other formats refuse it.
        units: length unit overriding what the file says (or guesses, for BVH): "mm", "cm", "m" or "in".

    Raises:
        FormatError: unknown extension, missing or unreadable file, or a file that is not what it claims.
    """
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in READERS:
        raise FormatError(f"unsupported file type {ext or path.name!r} ({path}); supported: {sorted(READERS)}")
    if not path.is_file():
        raise FormatError(f"no such file: {str(path)!r}")
    if units is not None:
        unit_scale_m(units, "the units option")
    if skeleton is not None and ext != ".amc":
        raise FormatError(f"skeleton= applies to .amc files only, not to {path.name!r}")
    module_name, func_name = READERS[ext]
    try:
        reader = getattr(importlib.import_module(module_name), func_name)
    except (ImportError, AttributeError) as exc:
        raise FormatError(f"the {ext} reader is not available: {exc}") from exc
    kwargs: dict = {"units": units}
    if ext == ".amc":
        kwargs["skeleton"] = skeleton
    try:
        return reader(path, **kwargs)
    except LivelabanError:
        raise
    except Exception as exc:  # a reader's own bug or a library's odd exception: still one clear error
        raise FormatError(f"cannot read {str(path)!r}: {type(exc).__name__}: {exc}") from exc


__all__ = ["LENGTH_UNITS_M", "READERS", "read_recording", "unit_scale_m"]
