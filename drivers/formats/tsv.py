"""Qualisys QTM "TSV export" of 3D data: `read_tsv` and `write_tsv`, positions in metres.

The layout, as QTM's manual describes the motion data file (docs.qualisys.com, "Motion data (.tsv)") and QTM
writes it: a header of one ``KEY<TAB>value`` per line, then the data::

    FILE_VERSION      2.0.0            (only from export format 2.0.0 on)
    NO_OF_FRAMES      1092
    NO_OF_CAMERAS     8
    NO_OF_MARKERS     39
    FREQUENCY         50               ("EXT" for an edge-triggered external timebase)
    NO_OF_ANALOG      0
    ANALOG_FREQUENCY  0
    DESCRIPTION       --
    TIME_STAMP        2019-05-24, 15:13:57.000  <TAB> seconds since the computer started
    DATA_INCLUDED     3D
    EVENT             name  frame  time  (zero or more)
    MARKER_NAMES      C7  CLAV  ...
    TRAJECTORY_TYPES  Measured  Gap-filled  ...
    Frame  Time  C7 X  C7 Y  C7 Z  CLAV X ...   (present when the time column is exported)
    1      0.00000  1493.211  ...

Positions are millimetres (QTM exports 3D data in mm). A marker without data in a frame is written as
``0.000 0.000 0.000`` by QTM; the reader turns an all-zero triple, empty cells and ``NULL`` into NaN, and
`write_tsv` writes gaps as zeros as QTM does. The rows are trusted over NO_OF_FRAMES (the difference goes to
``meta["discrepancies"]``, and one warning on the ``livelaban.drivers.formats`` logger). QTM's default global frame
is Z-up, so `up_axis` is "z".

What real exports hold is taken: CRLF, a UTF-8 BOM (or UTF-16 with its BOM), lines of white space only, marker
names with spaces, and decimal commas (``1493,211``), which QTM, Vicon and spreadsheets write in a European
locale (``meta["decimal_comma"]``; a TSV has no other use for a comma in its numbers).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from livelaban.drivers.formats import unit_scale_m
from livelaban.drivers.formats._text import (
    number,
    read_text,
    report,
    split_lines,
    whole_number,
)

from livelaban.capture.frame import Recording
from livelaban.errors import FormatError

_MISSING = ("", "null", "nan", "-nan")


def read_tsv(path: str | Path, *, units: str | None = None) -> Recording:
    """Read a QTM 3D TSV export into a `Recording` in metres (NaN for markers without data).

    Args:
        path: the .tsv file.
        units: overrides QTM's millimetres ("mm", "cm", "m", "in"), for files rescaled by other tools.

    Raises:
        FormatError: empty file, no QTM header, 2D data, unknown frequency, bad cells, no rows.
    """
    path = Path(path)
    where = repr(str(path))
    text = read_text(path, "QTM TSV")
    lines, terminated = split_lines(text), text.endswith(("\n", "\r"))

    header: dict[str, list[str]] = {}
    events: list[list[str]] = []
    k = 0
    while k < len(lines):
        cells = lines[k].split("\t")
        key = cells[0].strip()
        if not key.isupper() or not key.replace("_", "").isalpha():
            break  # the data (or its "Frame Time ..." row) begins
        if key == "EVENT":
            events.append(cells[1:])
        else:
            header[key] = cells[1:]
        k += 1
    if "MARKER_NAMES" not in header or "FREQUENCY" not in header:
        found = sorted(header) or [lines[0][:40]]
        raise FormatError(f"{where} is not a QTM 3D TSV export (no MARKER_NAMES/FREQUENCY header; found {found})")
    included = (header.get("DATA_INCLUDED") or ["3D"])[0].strip().upper()
    if included != "3D":
        raise FormatError(f"{where}: DATA_INCLUDED is {included!r}; only 3D TSV exports hold marker positions")
    names = [n.strip() for n in header["MARKER_NAMES"]]
    while names and not names[-1]:
        names.pop()
    if not names or any(not n for n in names):
        raise FormatError(f"{where}: MARKER_NAMES is empty or has blank names: {header['MARKER_NAMES'][:8]}")
    if len(set(names)) != len(names):
        raise FormatError(f"{where}: duplicate marker names {sorted({n for n in names if names.count(n) > 1})}")
    n_markers = len(names)
    freq = (header["FREQUENCY"] or [""])[0].strip().replace(",", ".")

    has_frame_col = k < len(lines) and lines[k].split("\t", 1)[0].strip().lower() == "frame"
    if has_frame_col:
        k += 1
    frame_numbers: list[int] = []
    times: list[float] = []
    rows: list[list[float]] = []
    row_lines: list[int] = []
    dropped_partial = 0
    decimal_comma = False
    n_lead = 2 if has_frame_col else None
    for lineno in range(k, len(lines)):
        line = lines[lineno]
        if not line.strip():
            continue
        if "," in line:
            line, decimal_comma = line.replace(",", "."), True
        cells = [c.strip() for c in line.split("\t")]
        while cells and cells[-1] == "" and len(cells) > 3 * n_markers + (n_lead or 0):
            cells.pop()  # QTM ends lines with a tab
        if n_lead is None:  # no header row: 3n cells, or Frame and Time then 3n
            n_lead = len(cells) - 3 * n_markers
            if n_lead not in (0, 2):
                raise FormatError(f"{where} line {lineno + 1}: {len(cells)} cells do not fit {n_markers} markers")
        n_cols = n_lead + 3 * n_markers
        if len(cells) != n_cols:
            if lineno == len(lines) - 1 and not terminated and len(cells) < n_cols:
                dropped_partial += 1
                continue
            raise FormatError(f"{where} line {lineno + 1}: {len(cells)} cells, {n_cols} expected")
        ctx = f"{where} line {lineno + 1}"
        if n_lead:
            frame_numbers.append(whole_number(cells[0], "Frame", ctx))
            times.append(number(cells[1], "Time", ctx))
            if not math.isfinite(times[-1]):
                raise FormatError(f"{ctx}: Time is not a finite number: {cells[1]!r}")
        row_lines.append(lineno + 1)
        values = []
        for c in cells[n_lead:]:
            values.append(math.nan if c.lower() in _MISSING else number(c, "a coordinate", ctx))
        rows.append(values)
    if not rows:
        raise FormatError(f"{where} holds no data rows after its header (truncated?)")

    data = np.asarray(rows, dtype=np.float64).reshape(len(rows), n_markers, 3)
    zeros = np.all(data == 0.0, axis=2)
    data[zeros] = np.nan
    file_units = "mm"
    scale = unit_scale_m(units if units is not None else file_units, where)

    times_s = np.asarray(times) if times else None
    if freq.upper() == "EXT" or not _is_positive(freq):
        if times_s is None or len(times_s) < 2:
            raise FormatError(f"{where}: FREQUENCY is {freq!r} and there is no time column to take a rate from")
        rate_hz = float(1.0 / np.median(np.diff(times_s)))
    else:
        rate_hz = float(freq)
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise FormatError(f"{where}: FREQUENCY {freq!r} and the time column give no rate (got {rate_hz!r} Hz)")
    first_frame = frame_numbers[0] if frame_numbers else 1
    if frame_numbers and list(np.diff(frame_numbers)) != [1] * (len(frame_numbers) - 1):
        raise FormatError(f"{where}: the Frame column must count up by one, got {frame_numbers[:5]}...")

    discrepancies = []
    stated = (header.get("NO_OF_FRAMES") or [""])[0].strip()
    if stated != str(len(rows)):
        discrepancies.append(f"NO_OF_FRAMES says {stated}, the file holds {len(rows)} rows")
    stated_m = (header.get("NO_OF_MARKERS") or [""])[0].strip()
    if stated_m != str(n_markers):
        discrepancies.append(f"NO_OF_MARKERS says {stated_m}, MARKER_NAMES lists {n_markers}")
    meta = {
        "format": "qualisys-tsv",
        "units": file_units,
        "units_used": units if units is not None else file_units,
        "scale_to_m": scale,
        "decimal_comma": decimal_comma,
        "header": {key: "\t".join(v) for key, v in header.items() if key not in ("MARKER_NAMES",)},
        "file_version": (header.get("FILE_VERSION") or [""])[0].strip(),
        "events": events,
        "n_rows": len(rows),
        "n_missing_zeros": int(zeros.sum()),
        "dropped_partial_rows": dropped_partial,
        "discrepancies": discrepancies,
        "up_axis_from": "QTM default (Z up)",
    }
    report(where, discrepancies)
    with np.errstate(over="ignore"):  # too large for float32 metres: inf, refused below
        positions = (data * scale).astype(np.float32)
    if np.isinf(positions).any():
        row = int(np.flatnonzero(np.isinf(positions).any(axis=(1, 2)))[0])
        raise FormatError(f"{where} line {row_lines[row]}: a coordinate is not finite (or too large for metres)")
    return Recording(names, positions, rate_hz, first_frame, "z", str(path), times_s, meta)


def _is_positive(text: str) -> bool:
    try:
        return math.isfinite(float(text)) and float(text) > 0
    except ValueError:
        return False


def write_tsv(path: str | Path, recording: Recording, *, n_cameras: int = 0, time_stamp: str = "") -> None:
    """Write `recording` as a QTM 3D TSV export (millimetres, three decimals, gaps as zeros, Frame/Time columns).

    Frame numbers start at ``recording.first_frame`` (QTM counts from 1); times are ``Recording.time_of``.
    """
    path = Path(path)
    names = recording.marker_names
    for n in names:
        if "\t" in n or "\n" in n:
            raise FormatError(f"marker name {n!r} cannot be written to a TSV file")
    mm = np.asarray(recording.positions, dtype=np.float64) * 1000.0
    mm = np.where(np.isnan(mm).any(axis=2, keepdims=True), 0.0, mm)
    rate = recording.rate_hz
    head = [
        ("NO_OF_FRAMES", str(recording.n_frames)),
        ("NO_OF_CAMERAS", str(n_cameras)),
        ("NO_OF_MARKERS", str(len(names))),
        ("FREQUENCY", f"{rate:g}" if float(rate).is_integer() else repr(float(rate))),
        ("NO_OF_ANALOG", "0"),
        ("ANALOG_FREQUENCY", "0"),
        ("DESCRIPTION", "--"),
        ("TIME_STAMP", time_stamp or "1970-01-01, 00:00:00.000\t0.00000000"),
        ("DATA_INCLUDED", "3D"),
        ("MARKER_NAMES", "\t".join(names)),
        ("TRAJECTORY_TYPES", "\t".join("Measured" for _ in names)),
    ]
    out = [f"{k}\t{v}\n" for k, v in head]
    out.append("Frame\tTime\t" + "\t".join(f"{n} {a}" for n in names for a in "XYZ") + "\t\n")
    for k in range(recording.n_frames):
        coords = "\t".join(f"{v:.3f}" for v in mm[k].ravel())
        out.append(f"{recording.first_frame + k}\t{recording.time_of(k):.5f}\t{coords}\n")
    try:
        path.write_text("".join(out), encoding="utf-8")
    except OSError as exc:
        raise FormatError(f"cannot write {str(path)!r}: {exc}") from exc
