"""TRC (track row column, OpenSim and Motion Analysis): tab- or comma-separated, positions in metres.

Layout: line 1 ``PathFileType  4  (X/Y/Z)  name`` (its first separator, a tab, a semicolon or a comma, is the file's); line 2 the header keys (DataRate, CameraRate, NumFrames,
NumMarkers, Units, OrigDataRate, OrigDataStartFrame, OrigNumFrames); line 3 their values; line 4 ``Frame#  Time``
then each marker name over its three columns; line 5 ``X1 Y1 Z1 X2 ...``; then the rows (a blank line may come
first). Blank cells are gaps (NaN). The rows are trusted over the header: a file whose NumFrames says 652 but
holds 93 rows gives 93 frames, and ``meta["header_num_frames"]``/``meta["discrepancies"]`` say so. Frame numbers
that skip are kept as gaps at their index (at most `MAX_SKIPPED` in all); a last row cut short without its line
end (a file truncated while written) is dropped and counted in ``meta["dropped_partial_rows"]``. What the header
gets wrong is said once, as a warning on the ``livelaban.drivers.formats`` logger.

What real tools write is taken: lines holding only white space or separators (OpenSim ends files with tab-only
lines), CRLF, a UTF-8 BOM (or UTF-16 with its BOM, Excel's "Unicode text"), marker names with spaces, and decimal
commas (``0,6997``) in tab- or semicolon-separated files, as a spreadsheet in a European locale saves them
(``meta["decimal_comma"]``).

TRC states no vertical axis. Files converted from lab C3D (like the shared pyomeca one) are Z-up, files prepared
for OpenSim are often Y-up; the reader says "z" (``meta["up_axis_from"] = "default"``); replay's ``up=`` overrides.
"""

from __future__ import annotations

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

_HEADER_KEYS = ("DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units")
MAX_SKIPPED = 100_000  # frame numbers a file may skip in all (14 min at 120 Hz) before it is refused


def _cells(line: str, delimiter: str) -> list[str]:
    return [c.strip() for c in line.split(delimiter)]


def read_trc(path: str | Path, *, units: str | None = None) -> Recording:
    """Read a TRC file (tab or comma variant) into a `Recording` in metres.

    Args:
        path: the .trc file.
        units: overrides the header's Units ("mm", "cm", "m", "in").

    Raises:
        FormatError: empty or truncated header, not a TRC file, unknown units, non-numeric cells, no rows.
    """
    path = Path(path)
    where = repr(str(path))
    text = read_text(path, "TRC")
    lines, terminated = split_lines(text), text.endswith(("\n", "\r"))
    first = lines[0]
    if not first.lstrip().lower().startswith("pathfiletype"):
        raise FormatError(f"{where} is not a TRC file (line 1 does not begin with PathFileType: {first[:40]!r})")
    delimiter = next((d for d in ("\t", ";") if d in first), ",")
    decimal_comma = False
    if len(lines) < 5:
        raise FormatError(f"{where} is truncated: a TRC header has 5 lines, the file has {len(lines)}")

    keys, values = _cells(lines[1], delimiter), _cells(lines[2], delimiter)
    if delimiter != ",":
        values = [v.replace(",", ".") for v in values]
    header = {k: v for k, v in zip(keys, values) if k}
    missing = [k for k in _HEADER_KEYS if k not in header]
    if missing:
        raise FormatError(f"{where}: TRC header lacks {missing}; it has {sorted(header)}")
    rate_hz = number(header["DataRate"], "DataRate", where)
    if not (rate_hz > 0 and rate_hz != float("inf")):
        raise FormatError(f"{where}: DataRate must be a finite number > 0, got {header['DataRate']!r}")
    file_units = header["Units"]
    scale = unit_scale_m(units if units is not None else file_units, where)

    name_cells = _cells(lines[3], delimiter)
    if len(name_cells) < 2 or name_cells[0].lower() not in ("frame#", "frame"):
        raise FormatError(f"{where}: TRC line 4 must begin with Frame#, got {lines[3][:40]!r}")
    names, packed = _names(name_cells, where)
    n_markers = len(names)
    if len(set(names)) != n_markers:
        dup = sorted({n for n in names if names.count(n) > 1})
        raise FormatError(f"{where}: duplicate marker names {dup}")
    n_cols = 2 + 3 * n_markers

    frame_numbers: list[int] = []
    times: list[float] = []
    rows: list[list[float]] = []
    row_lines: list[int] = []
    dropped_partial = 0
    for lineno in range(5, len(lines)):
        line = lines[lineno]
        if not line.strip().strip(delimiter).strip():
            continue  # the blank line after the header, or trailing blank lines
        if delimiter != "," and "," in line:
            line, decimal_comma = line.replace(",", "."), True
        cells = _cells(line, delimiter)
        is_last = lineno == len(lines) - 1
        if is_last and not terminated and len(cells) < n_cols:
            dropped_partial += 1
            continue
        if len(cells) > n_cols and any(cells[n_cols:]):
            raise FormatError(
                f"{where} line {lineno + 1}: {len(cells)} cells, more than the {n_cols} the header describes"
            )
        cells = (cells + [""] * n_cols)[:n_cols]
        frame_numbers.append(whole_number(cells[0], "Frame#", f"{where} line {lineno + 1}"))
        times.append(number(cells[1], "Time", f"{where} line {lineno + 1}") if cells[1] else np.nan)
        if np.isinf(times[-1]):
            raise FormatError(f"{where} line {lineno + 1}: Time is not a finite number: {cells[1]!r}")
        row_lines.append(lineno + 1)
        try:
            rows.append([float(c) if c else np.nan for c in cells[2:]])
        except ValueError:
            bad = next(c for c in cells[2:] if c and not _is_float(c))
            raise FormatError(f"{where} line {lineno + 1}: not a number: {bad!r}") from None
    if not rows:
        raise FormatError(f"{where} holds no data rows after its header (truncated?)")

    frames = np.asarray(frame_numbers)
    data = np.asarray(rows, dtype=np.float64).reshape(len(rows), n_markers, 3)
    first_frame = int(frames[0])
    if np.any(np.diff(frames) <= 0):
        k = int(np.flatnonzero(np.diff(frames) <= 0)[0])
        raise FormatError(f"{where}: Frame# must increase, but {frame_numbers[k + 1]:g} follows {frame_numbers[k]:g}")
    offsets = (frames - first_frame).astype(np.int64)
    n_frames = int(offsets[-1]) + 1
    if n_frames - len(rows) > MAX_SKIPPED:
        raise FormatError(
            f"{where}: Frame# runs from {first_frame} to {frame_numbers[-1]:g} over {len(rows)} rows, skipping "
            f"more than {MAX_SKIPPED} frames"
        )
    positions = np.full((n_frames, n_markers, 3), np.nan)
    positions[offsets] = data * scale
    with np.errstate(over="ignore"):  # too large for float32 metres: inf, refused below
        positions = positions.astype(np.float32)
    if np.isinf(positions).any():
        row = int(np.flatnonzero(np.isinf(positions[offsets]).any(axis=(1, 2)))[0])
        raise FormatError(f"{where} line {row_lines[row]}: a coordinate is not finite (or too large for metres)")
    times_s = np.asarray(times)
    if np.isnan(times_s).any() or n_frames != len(rows):
        # fill skipped frames and blank times from the rate, anchored at the first stated time
        t0 = times_s[0] if not np.isnan(times_s[0]) else first_frame / rate_hz
        full = t0 + np.arange(n_frames) / rate_hz
        given = ~np.isnan(times_s)
        full[offsets[given]] = times_s[given]
        times_s = full

    discrepancies = []
    header_frames = header.get("NumFrames", "")
    if header_frames != str(n_frames):
        discrepancies.append(f"NumFrames says {header_frames}, the file holds {n_frames} frames ({len(rows)} rows)")
    if header.get("NumMarkers", "") != str(n_markers):
        discrepancies.append(f"NumMarkers says {header.get('NumMarkers')}, line 4 names {n_markers}")
    meta = {
        "format": "trc",
        "units": file_units,
        "units_used": units if units is not None else file_units,
        "scale_to_m": scale,
        "delimiter": delimiter,
        "decimal_comma": decimal_comma,
        "names_packed": packed,
        "header": header,
        "header_num_frames": int(header_frames) if header_frames.isdigit() else header_frames,
        "n_rows": len(rows),
        "dropped_partial_rows": dropped_partial,
        "discrepancies": discrepancies,
        "up_axis_from": "default",
    }
    report(where, discrepancies)
    return Recording(names, positions, rate_hz, first_frame, "z", str(path), times_s, meta)


def _names(cells: list[str], where: str) -> tuple[list[str], bool]:
    """Line 4's marker names, each above its X column (cells 2, 5, 8, ...), or packed one a cell with no blank
    between (as some hand-made files have them); whether they were packed."""
    given = [(k, c) for k, c in enumerate(cells[2:], 2) if c]
    if not given:
        raise FormatError(f"{where}: TRC line 4 names no markers")
    if all((k - 2) % 3 == 0 for k, _ in given):
        return [c for _, c in given], False
    if [k for k, _ in given] == list(range(2, 2 + len(given))):
        return [c for _, c in given], True
    k, name = next((k, c) for k, c in given if (k - 2) % 3)
    raise FormatError(f"{where} line 4: marker name {name!r} in column {k + 1} is not above an X column")


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
