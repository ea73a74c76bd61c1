"""C3D through ezc3d: `read_c3d` and `write_c3d`, positions in metres, gaps as NaN.

Conventions, as the C3D format (c3d.org) states them and ezc3d reads them:
- A point is missing when its residual is negative; a point stored as exactly (0, 0, 0) is missing too
  (the older convention some writers still use). Both become NaN; `meta` counts each kind.
- Frame numbers are those of the file: C3D counts from 1 (header word 4), and ``TRIAL:ACTUAL_START_FIELD``
  (two 16-bit words, low first) overrides it when present, as Vicon writes it for long takes.
  `Recording.first_frame` is that number and frame k's time is ``(first_frame + k) / rate_hz``.
- The rate is ``POINT:RATE`` (the header's copy otherwise), kept exactly (69.99261474609375 Hz).
- The vertical axis is ``POINT:Y_SCREEN`` (the axis a viewer draws upwards, e.g. "+Z"); without it, Vicon and
  Qualisys files are Z-up; anything else is reported as "z" with ``meta["up_axis_from"] = "default"``.

ezc3d reads any real file but trusts what it is given (a truncated file silently loses its last frames, random
bytes can make it throw odd errors), so `_check_file` checks the header and walks the parameter section first.
"""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
from livelaban.drivers.formats import LENGTH_UNITS_M
from livelaban.drivers.formats._text import report

from livelaban.capture.frame import Recording
from livelaban.errors import FormatError

_KEY = 0x50  # byte 2 of every C3D file
_PROCESSORS = {84: "intel", 85: "dec", 86: "mips"}
_PARAM_TYPES = (-1, 1, 2, 4)  # char, byte, int16, float
_BLOCK = 512


def _check_file(path: Path) -> dict:
    """Validate the header and the parameter section's structure; return what the header says.

    Raises `FormatError` for an empty, short, truncated or non-C3D file, before ezc3d ever sees it.
    """
    size = path.stat().st_size
    if size == 0:
        raise FormatError(f"{str(path)!r} is empty (0 bytes), not a C3D file")
    with open(path, "rb") as fh:
        head = fh.read(_BLOCK)
        if len(head) < _BLOCK:
            raise FormatError(f"{str(path)!r} is too short for a C3D header ({len(head)} of 512 bytes)")
        param_block, key = head[0], head[1]
        if key != _KEY:
            raise FormatError(f"{str(path)!r} is not a C3D file (byte 2 is {key:#04x}, a C3D file has 0x50)")
        if param_block < 2:
            raise FormatError(f"{str(path)!r}: bad C3D parameter block pointer {param_block}")
        param_start = (param_block - 1) * _BLOCK
        fh.seek(param_start)
        params = fh.read(4)
        if len(params) < 4:
            raise FormatError(f"{str(path)!r} is truncated: its parameter section at byte {param_start} is missing")
        n_param_blocks, proc = params[2], params[3]
        if proc not in _PROCESSORS:
            raise FormatError(f"{str(path)!r}: unknown C3D processor type {proc} (83 + 1, 2 or 3 expected)")
        fh.seek(param_start)
        section = fh.read(max(n_param_blocks, 1) * _BLOCK)
    order = ">" if _PROCESSORS[proc] == "mips" else "<"
    words = struct.unpack(order + "12H", head[:24])
    n_points, n_analog, first, last = words[1], words[2], words[3], words[4]
    data_block = words[8]
    if _PROCESSORS[proc] == "intel":
        float_data = head[15] & 0x80 != 0  # sign of the scale factor (words 7-8): negative = float data
    elif _PROCESSORS[proc] == "dec":
        float_data = head[13] & 0x80 != 0
    else:
        float_data = head[12] & 0x80 != 0
    found = _walk_parameters(path, section, order, n_param_blocks)
    used = found.get(("POINT", "USED"))
    if used is None:  # ezc3d would read such a file as holding no points at all
        raise FormatError(f"{str(path)!r}: C3D file has no POINT:USED parameter")
    if used[0] == 2 and used[2] is not None:
        n_used = struct.unpack(order + "H", used[2])[0]
        if n_used != words[1]:
            raise FormatError(f"{str(path)!r}: POINT:USED says {n_used} points, the header says {words[1]}")
    for name in ("SCALE", "OFFSET"):  # ezc3d dies of a segmentation fault reading analogs without them
        if n_analog > 0 and "ANALOG" in {g for g, _ in found} and ("ANALOG", name) not in found:
            raise FormatError(f"{str(path)!r}: C3D file has {n_analog} analog samples a frame but no ANALOG:{name}")
    info = {"n_points": n_points, "n_analog": n_analog, "first": first, "last": last, "processor": proc}
    if last < first:
        raise FormatError(f"{str(path)!r}: the C3D header's frames run from {first} to {last}: no frame")
    n_frames = last - first + 1
    if n_points + n_analog > 0 and n_frames > 0 and last < 0xFFFF:
        if data_block < 2:
            raise FormatError(f"{str(path)!r}: bad C3D data block pointer {data_block}")
        frame_bytes = (4 * n_points + n_analog) * (4 if float_data else 2)
        need = (data_block - 1) * _BLOCK + n_frames * frame_bytes
        if size < need:
            whole = max(0, (size - (data_block - 1) * _BLOCK) // frame_bytes)
            raise FormatError(
                f"{str(path)!r} is truncated: its header promises {n_frames} frames ({need} bytes), "
                f"the file has {size} bytes ({whole} whole frames)"
            )
    return info


def _walk_parameters(path: Path, section: bytes, order: str, n_blocks: int) -> dict:
    """Follow the chain of groups and parameters; every entry must fit inside the section.

    Returns ``{(GROUP, NAME): (type, dims, first two data bytes)}``. Also checks what ezc3d relies on without checking (it can crash on
    a parameter whose group does not exist, or on a group id used twice).
    """
    where = repr(str(path))
    end = len(section)
    if n_blocks < 1 or end < n_blocks * _BLOCK:
        raise FormatError(f"{where} is truncated in its parameter section ({end} of {n_blocks * _BLOCK} bytes)")
    groups: dict[int, str] = {}
    entries: list[tuple[int, str, int, tuple[int, ...], bytes | None]] = []
    pos = 4
    for _ in range(100_000):
        if pos + 2 > end:
            raise FormatError(f"{where}: C3D parameter section runs past its {n_blocks} blocks")
        n_chars = abs(struct.unpack("b", section[pos : pos + 1])[0])
        ident = struct.unpack("b", section[pos + 1 : pos + 2])[0]
        if n_chars == 0:
            break
        name_end = pos + 2 + n_chars
        if name_end + 2 > end or ident == 0:
            raise FormatError(f"{where}: malformed C3D parameter entry at byte {pos}")
        name = section[pos + 2 : name_end].decode("latin-1").strip().upper()
        offset = struct.unpack(order + "h", section[name_end : name_end + 2])[0]
        body = name_end + 2
        stop = min(name_end + offset if offset > 0 else end, end)  # an entry never reaches past the section
        if ident < 0:  # a group: description
            if body + 1 <= stop:
                _description(section[body], "group", name, pos, where)
            if -ident in groups or body + 1 > stop or body + 1 + section[body] > stop:
                raise FormatError(f"{where}: malformed or repeated C3D group {name!r} at byte {pos}")
            groups[-ident] = name
        else:  # a parameter: type, dimensions, data, description
            if body + 2 > stop:
                raise FormatError(f"{where}: C3D parameter {name!r} at byte {pos} is cut short")
            ptype = struct.unpack("b", section[body : body + 1])[0]
            n_dims = section[body + 1]
            if ptype not in _PARAM_TYPES or n_dims > 7 or body + 2 + n_dims > stop:
                raise FormatError(f"{where}: malformed C3D parameter {name!r} at byte {pos} (type {ptype})")
            if ptype == -1 and n_dims == 0:  # ezc3d 1.x crashes (SIGSEGV) or misreads on such a parameter
                raise FormatError(f"{where}: C3D parameter {name!r} at byte {pos} is text without dimensions")
            dims = tuple(section[body + 2 + i] for i in range(n_dims))
            data_end = body + 2 + n_dims + math.prod(dims) * abs(ptype)
            if data_end + 1 <= stop:
                _description(section[data_end], "parameter", name, pos, where)
            if data_end + 1 > stop or data_end + 1 + section[data_end] > stop:
                raise FormatError(f"{where}: C3D parameter {name!r} at byte {pos} holds more than its entry")
            first = body + 2 + n_dims
            entries.append((ident, name, ptype, dims, section[first : first + 2] if data_end >= first + 2 else None))
        if offset == 0:
            break
        if offset < 0 or stop <= pos or name_end + offset > end:
            raise FormatError(f"{where}: broken C3D parameter chain at byte {pos} (offset {offset})")
        pos = stop
    else:
        raise FormatError(f"{where}: C3D parameter chain does not end")
    found: dict[tuple[str, str], tuple[int, tuple[int, ...], bytes | None]] = {}
    for ident, name, ptype, dims, head in entries:
        if ident not in groups:
            raise FormatError(f"{where}: C3D parameter {name!r} belongs to group {ident}, which does not exist")
        found[(groups[ident], name)] = (ptype, dims, head)
    if "POINT" not in groups.values():
        raise FormatError(f"{where}: C3D file has no POINT group")
    return found


def _description(length: int, kind: str, name: str, pos: int, where: str) -> None:
    """ezc3d reads a description's length as a signed byte: from 128 it refuses the file, 255 (-1) kills the process
    with a segmentation fault; so every length from 128 is refused here."""
    if length >= 128:
        raise FormatError(f"{where}: C3D {kind} {name!r} at byte {pos}: description length {length} (over 127)")


def _param(params, group: str, name: str, default=None):
    try:
        return params[group][name]["value"]
    except (KeyError, TypeError):
        return default


def _text(params, group: str, name: str, where: str) -> list[str] | None:
    """A char parameter's strings (None when absent); `FormatError` when the file stores it as numbers."""
    value = _param(params, group, name)
    if value is None:
        return None
    if isinstance(value, str):
        return [value]
    if isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value):
        return list(value)
    raise FormatError(f"{where}: C3D parameter {group}:{name} is not text")


def _numbers(params, group: str, name: str, where: str) -> np.ndarray | None:
    """A numeric parameter's values, flat (None when absent); `FormatError` when the file stores it as text."""
    value = _param(params, group, name)
    if value is None:
        return None
    if isinstance(value, (str, list, tuple)) and any(isinstance(v, str) for v in np.ravel(value)):
        raise FormatError(f"{where}: C3D parameter {group}:{name} is not a number")
    return np.asarray(value, dtype=np.float64).ravel()


def _labels(params, n_points: int, where: str) -> tuple[list[str], int]:
    """POINT:LABELS, LABELS2, ... cut to the number of points; blanks and duplicates made unique."""
    raw = list(_text(params, "POINT", "LABELS", where) or [])
    i = 2
    while _param(params, "POINT", f"LABELS{i}") is not None:
        raw.extend(_text(params, "POINT", f"LABELS{i}", where) or [])
        i += 1
    names = [s.strip() for s in raw[:n_points]]
    names += [""] * (n_points - len(names))
    renamed = 0
    seen: set[str] = set()
    for k, name in enumerate(names):
        if not name or name in seen:
            base = name or f"point{k + 1}"
            candidate, j = base, 2
            while candidate in seen:
                candidate, j = f"{base}#{j}", j + 1
            names[k], renamed = candidate, renamed + 1
        seen.add(names[k])
    return names, renamed


def _up_axis(params, where: str) -> tuple[str, str]:
    y_screen = _text(params, "POINT", "Y_SCREEN", where)
    if y_screen:
        axis = y_screen[0].strip().lower().lstrip("+-")
        if axis in ("x", "y", "z"):
            return axis, "POINT:Y_SCREEN"
    company = ((_text(params, "MANUFACTURER", "COMPANY", where) or [""]) + [""])[0].strip().lower()
    if company.startswith(("vicon", "qualisys")):
        return "z", f"MANUFACTURER:COMPANY ({company})"
    return "z", "default"


def read_c3d(path: str | Path, *, units: str | None = None) -> Recording:
    """Read a C3D file's points into a `Recording` in metres (NaN where the file marks a point missing).

    Args:
        path: the .c3d file.
        units: overrides ``POINT:UNITS`` ("mm", "cm", "m", "in") for files that state it wrongly.

    Raises:
        FormatError: the file is empty, truncated, not a C3D file, or ezc3d cannot read it.
    """
    path = Path(path)
    if not path.is_file():
        raise FormatError(f"no such file: {str(path)!r}")
    header = _check_file(path)
    try:
        import ezc3d

        c3d = ezc3d.c3d(str(path))
    except Exception as exc:  # ezc3d raises OSError, RuntimeError, ... on bad files
        raise FormatError(f"ezc3d cannot read {str(path)!r}: {type(exc).__name__}: {exc}") from exc
    params = c3d["parameters"]
    points = np.asarray(c3d["data"]["points"])  # [4, n_points, n_frames]
    residuals = c3d["data"]["meta_points"].get("residuals")
    n_points, n_frames = points.shape[1], points.shape[2]
    discrepancies = []
    promised = header["last"] - header["first"] + 1
    if header["last"] != 0xFFFF and n_frames != promised:  # 0xFFFF: a long take, counted by POINT:FRAMES
        if n_frames < promised:
            raise FormatError(f"{str(path)!r}: ezc3d read {n_frames} frames, the C3D header promises {promised}")
        discrepancies.append(
            f"the header holds frames {header['first']}..{header['last']} ({promised} frames), "
            f"the data section {n_frames} frames"
        )  # ezc3d reads as many frames as the file's size allows; the header says which are the take's
        points, n_frames = points[:, :, :promised], promised
        if residuals is not None and np.size(residuals):
            residuals = np.asarray(residuals)[:, :, :promised]
    where = repr(str(path))
    names, renamed = _labels(params, n_points, where)

    file_units = ((_text(params, "POINT", "UNITS", where) or ["mm"]) + ["mm"])[0].strip()
    unit = units if units is not None else file_units
    if unit.lower() not in LENGTH_UNITS_M:
        raise FormatError(f"{str(path)!r}: unknown POINT:UNITS {unit!r}; pass units= (mm, cm, m, in)")
    scale = LENGTH_UNITS_M[unit.lower()]

    rate = _numbers(params, "POINT", "RATE", where)
    rate_hz = float(rate[0]) if rate is not None and len(rate) and np.isfinite(rate[0]) and rate[0] > 0 else 0.0
    if not rate_hz > 0:
        rate_hz = float(c3d["header"]["points"]["frame_rate"])
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise FormatError(f"{str(path)!r}: the C3D file states no point rate (POINT:RATE and header are 0)")

    first_frame = int(c3d["header"]["points"]["first_frame"]) + 1  # ezc3d counts from 0, the file from 1
    actual = _numbers(params, "TRIAL", "ACTUAL_START_FIELD", where)
    if actual is not None and len(actual) >= 1:
        if not np.isfinite(actual[:2]).all():
            raise FormatError(f"{where}: C3D parameter TRIAL:ACTUAL_START_FIELD is not a finite number")
        words = [int(v) & 0xFFFF for v in actual[:2]]
        first_frame = words[0] + (words[1] << 16 if len(words) > 1 else 0)

    xyz = np.transpose(points[:3], (2, 1, 0)).astype(np.float64)  # [n_frames, n_points, 3]
    invalid = np.zeros((n_frames, n_points), dtype=bool)
    if residuals is not None and np.size(residuals):
        invalid = np.asarray(residuals)[0].T < 0
    zeros = np.all(xyz == 0.0, axis=2) & ~invalid
    nan_in_file = np.isnan(xyz).any(axis=2) & ~invalid & ~zeros
    xyz[invalid | zeros] = np.nan
    positions = (xyz * scale).astype(np.float32)

    up_axis, up_from = _up_axis(params, where)
    subjects = _text(params, "SUBJECTS", "NAMES", where)
    company = _text(params, "MANUFACTURER", "COMPANY", where)
    meta = {
        "format": "c3d",
        "units": file_units,
        "units_used": unit,
        "scale_to_m": scale,
        "header_first_frame": header["first"],
        "header_last_frame": header["last"],
        "processor": _PROCESSORS[header["processor"]],
        "n_missing_residual": int(invalid.sum()),
        "n_missing_zeros": int(zeros.sum()),
        "n_missing_nan": int(nan_in_file.sum()),
        "up_axis_from": up_from,
        "labels_renamed": renamed,
        "manufacturer": company[0].strip() if company else "",
        "subjects": [s.strip() for s in subjects] if subjects else [],
        "discrepancies": discrepancies,
    }
    report(where, discrepancies)
    return Recording(names, positions, rate_hz, first_frame, up_axis, str(path), None, meta)


def _param_dict(ptype: int, value, description: str = "") -> dict:
    return {"type": ptype, "description": description, "is_locked": False, "value": value}


def write_c3d(path: str | Path, recording: Recording) -> None:
    """Write `recording`'s points to a C3D file in metres; NaN becomes a missing point (residual -1).

    Keeps the marker names, the exact rate, the first frame (header, and ``TRIAL:ACTUAL_START_FIELD`` so that
    0 or numbers above 65535 survive) and the vertical axis (``POINT:X_SCREEN``/``Y_SCREEN``).
    """
    import ezc3d
    from ezc3d import ezc3d as _swig

    path = Path(path)
    if path.suffix.lower() != ".c3d":
        raise FormatError(f"a C3D file name must end in .c3d, got {str(path)!r}")
    first = int(recording.first_frame)
    if not 0 <= first < 2**32:
        raise FormatError(f"first frame {first} cannot be stored in a C3D file (0 .. 2**32 - 1)")
    pos = np.asarray(recording.positions, dtype=np.float64)  # [n_frames, n_markers, 3]
    n_frames, n_markers = pos.shape[0], pos.shape[1]
    missing = np.isnan(pos).any(axis=2)  # [n_frames, n_markers]
    points = np.ones((4, n_markers, n_frames))
    points[:3] = np.transpose(np.where(missing[..., None], 0.0, pos), (2, 1, 0))
    residuals = np.where(missing.T, -1.0, 0.0)[None]

    c3d = ezc3d.c3d()
    point = c3d["parameters"]["POINT"]
    point["RATE"]["value"] = [float(recording.rate_hz)]
    point["LABELS"]["value"] = list(recording.marker_names)
    point["DESCRIPTIONS"]["value"] = [""] * n_markers
    point["UNITS"]["value"] = ["m"]
    up = recording.up_axis
    point["X_SCREEN"] = _param_dict(_swig.CHAR, ["+Y" if up == "x" else "+X"])
    point["Y_SCREEN"] = _param_dict(_swig.CHAR, [f"+{up.upper()}"])
    words = [first & 0xFFFF, first >> 16]
    c3d["parameters"]["TRIAL"] = {
        "__METADATA__": {"DESCRIPTION": "trial", "IS_LOCKED": False},
        "ACTUAL_START_FIELD": _param_dict(
            _swig.INT, np.array([w - 0x10000 if w > 0x7FFF else w for w in words]), "first frame: low, high words"
        ),
    }
    c3d["header"]["points"]["first_frame"] = first - 1 if 1 <= first <= 0xFFFF else 0
    c3d["data"]["points"] = points
    c3d["data"]["meta_points"]["residuals"] = residuals
    c3d["data"]["meta_points"]["camera_masks"] = np.zeros((7, n_markers, n_frames), dtype=bool)
    try:
        c3d.write(str(path))
    except Exception as exc:
        raise FormatError(f"ezc3d cannot write {str(path)!r}: {type(exc).__name__}: {exc}") from exc
