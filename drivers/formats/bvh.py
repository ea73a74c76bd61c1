"""BVH (Biovision hierarchy) reader: joint world positions by forward kinematics, vectorised over frames.

Conventions (those of the Biovision format and of the tools that write it):
- A joint's local transform is ``T(translation) · R``, with ``R`` the product of its rotation channels in the
  order they are listed (``Zrotation Xrotation Yrotation`` → ``Rz · Rx · Ry``, column vectors), so the last
  listed rotation is applied first. Any permutation, any subset, channels in any order.
- Position channels, on any joint, replace the matching components of its OFFSET (the root of most files
  carries its absolute position in them; a root OFFSET is the rest position only).
- The position of a joint is the origin of its frame; an End Site is named ``<parent>_End``.
- BVH declares no length unit; `guess_length_unit` decides it from the figure's size (see there).
- The rows are trusted over ``Frames:``: a file that holds fewer or more rows gives the rows, and
  ``meta["discrepancies"]`` (and one warning on the ``livelaban.drivers.formats`` logger) says so; a last row cut
  short without its line end (a file truncated while written) is dropped and counted in
  ``meta["dropped_partial_rows"]``. Any other row must hold one value per channel.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from livelaban.drivers.formats._text import read_text, report, split_lines

from livelaban.capture.frame import Recording
from livelaban.errors import ConfigError, FormatError

# Metres per file unit.
LENGTH_UNITS_M = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}
_UNIT_SPELLINGS = {
    "meter": "m", "meters": "m", "metre": "m", "metres": "m", "centimeter": "cm", "centimeters": "cm",
    "millimeter": "mm", "millimeters": "mm", "inch": "in", "inches": "in",
}  # fmt: skip
# The size a whole human figure is assumed to have when the unit is guessed.
TYPICAL_SIZE_M = 1.7

_AXIS = {"x": 0, "y": 1, "z": 2}
_CHANNEL = re.compile(r"^([xyz])(position|rotation)$")
_FRAMES = re.compile(r"^frames\s*:\s*(\S+)\s*$", re.IGNORECASE)
_FRAME_TIME = re.compile(r"^frame\s+time\s*:\s*(\S+)\s*$", re.IGNORECASE)


def length_unit(units: str) -> str:
    """The short name ("m", "cm", "mm", "in") of a length unit given in any usual spelling; `ConfigError` if unknown."""
    key = str(units).strip().lower()
    key = _UNIT_SPELLINGS.get(key, key)
    if key not in LENGTH_UNITS_M:
        raise ConfigError(f"units must be one of {sorted(LENGTH_UNITS_M)} (or spelt out), got {units!r}")
    return key


def rotation_matrices(axes: str, angles_rad: np.ndarray) -> np.ndarray:
    """``[n, 3, 3]`` matrices ``R = R_axes[0](a[:, 0]) · R_axes[1](a[:, 1]) · ...`` (column vectors).

    Args:
        axes: one of "x", "y", "z" per column of `angles_rad`, e.g. "zxy"; "" gives identities.
        angles_rad: ``[n, len(axes)]`` angles in radians.

    Examples:
        >>> r = rotation_matrices("z", np.array([[np.pi / 2]]))
        >>> np.round(r[0] @ [1.0, 0.0, 0.0], 6) + 0.0
        array([0., 1., 0.])
    """
    angles_rad = np.asarray(angles_rad, dtype=np.float64)
    n = angles_rad.shape[0]
    out = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    for k, axis in enumerate(axes):
        i = _AXIS[axis]
        j, m = (i + 1) % 3, (i + 2) % 3  # the plane the rotation turns, right-handed
        c, s = np.cos(angles_rad[:, k]), np.sin(angles_rad[:, k])
        r = np.zeros((n, 3, 3))
        r[:, i, i] = 1.0
        r[:, j, j] = c
        r[:, j, m] = -s
        r[:, m, j] = s
        r[:, m, m] = c
        out = out @ r
    return out


def guess_length_unit(size: float) -> str:
    """The unit in which a figure `size` (file units) comes closest to a 1.7 m person, on a log scale.

    With candidate units m, in, cm, mm the thresholds fall at sizes 10.7 (m | in), 107 (in | cm) and
    537 (cm | mm): a 60-unit figure is in inches (1.52 m), a 170-unit one in cm, a 1.8-unit one in metres.
    A figure of no size (a single joint) is taken as cm, the most common BVH unit.
    """
    if not size > 0 or not math.isfinite(size):
        return "cm"
    return min(LENGTH_UNITS_M, key=lambda u: abs(math.log(size * LENGTH_UNITS_M[u] / TYPICAL_SIZE_M)))


@dataclass
class _Joint:
    name: str
    parent: int  # index into the joint list, -1 for a root
    is_end: bool = False
    offset: np.ndarray | None = None
    channels: list[str] = field(default_factory=list)  # e.g. ["xposition", "zrotation", ...]
    first: int = 0  # column of the first channel in a motion row


def read_bvh(path: str | Path, *, units: str | None = None) -> Recording:
    """Read a BVH file into a `Recording` of joint world positions in metres (Y up).

    Args:
        path: the .bvh file.
        units: the file's length unit, "m", "cm", "mm" or "in" (or spelt out); None guesses it from the rest pose's size
            (`guess_length_unit`). `meta` records the unit and how it was decided.

    Raises:
        FormatError: the file is missing, empty, truncated, binary, or not BVH; the message says where.
    """
    units = None if units is None else length_unit(units)
    path = Path(path)
    text = read_text(path, "BVH")
    try:
        return _read_bvh_text(text, path, units)
    except FormatError:
        raise
    except (ValueError, IndexError, KeyError, OverflowError) as exc:  # a case the checks below missed
        raise FormatError(f"{path}: not a readable BVH file ({exc})") from None


def _read_bvh_text(text: str, path: Path, units: str | None) -> Recording:
    text = "\n".join(split_lines(text)) + ("\n" if text.endswith(("\n", "\r")) else "")  # CR, CRLF -> LF
    match = re.search(r"^[ \t]*MOTION[ \t]*\r?$", text, re.MULTILINE)
    if match is None:
        raise FormatError(f"{path}: no MOTION section (not a BVH file, or truncated)")
    joints = _parse_hierarchy(text[: match.start()].split(), path)
    n_channels = sum(len(j.channels) for j in joints)
    frame_time, values, discrepancies, dropped = _parse_motion(text[match.end() :], n_channels, path)
    frame_time_s = float(frame_time)

    offsets = np.array([j.offset for j in joints])
    rest = _forward_kinematics(joints, offsets, np.zeros((1, n_channels)), rest=True)[0]
    size = float(np.max(rest.max(axis=0) - rest.min(axis=0)))
    if units is None:
        units = guess_length_unit(size)
        rule = (
            f"guessed: rest-pose size {size:.4g} file units is closest to {TYPICAL_SIZE_M} m "
            f"as {units} ({size * LENGTH_UNITS_M[units]:.3g} m)"
        )
    else:
        rule = f"given: units={units!r} (rest-pose size {size:.4g} file units)"
    scale = LENGTH_UNITS_M[units]

    with np.errstate(over="ignore", invalid="ignore"):  # overflow is reported just below
        positions = (_forward_kinematics(joints, offsets, values, rest=False) * scale).astype(np.float32)
    if not np.isfinite(positions).all():
        bad = int(np.flatnonzero(~np.isfinite(positions).all(axis=(1, 2)))[0])
        raise FormatError(f"{path}: frame {bad}: forward kinematics overflows (values too large)")
    rate_hz = _rate_from_frame_time(frame_time)
    names = _marker_names(joints)
    meta = {
        "format": "bvh",
        "units": units,
        "units_rule": rule,
        "rest_size": size,
        "frame_time_s": frame_time_s,
        "parents": tuple(names[j.parent] if j.parent >= 0 else None for j in joints),
        "offsets_m": tuple(tuple(float(v) * scale for v in j.offset) for j in joints),
        "channels": {names[k]: tuple(j.channels) for k, j in enumerate(joints) if j.channels},
        "n_rows": len(values),
        "dropped_partial_rows": dropped,
        "discrepancies": discrepancies,
    }
    report(str(path), discrepancies)
    return Recording(names, positions, rate_hz, 0, "y", str(path), None, meta)


def _parse_hierarchy(tokens: list[str], path: Path) -> list[_Joint]:
    if not tokens or tokens[0].upper() != "HIERARCHY":
        got = tokens[0][:40] if tokens else ""
        raise FormatError(f"{path}: not a BVH file: expected 'HIERARCHY' first, got {got!r}")
    joints: list[_Joint] = []
    stack: list[int] = []  # the joints whose braces are open, innermost last
    n_channels = 0
    i = 1

    def need(k: int, what: str) -> list[str]:
        if i + k > len(tokens):
            raise FormatError(f"{path}: hierarchy ends inside {what} (truncated)")
        return tokens[i : i + k]

    while i < len(tokens):
        tok = tokens[i]
        key = tok.upper()
        if key in ("ROOT", "JOINT"):
            if (key == "ROOT") == bool(stack):
                where = "inside a joint" if stack else "outside any ROOT"
                raise FormatError(f"{path}: {tok} {need(2, tok)[1]!r} {where}")
            if stack and joints[stack[-1]].is_end:
                raise FormatError(f"{path}: JOINT inside an End Site")
            end = i + 1
            while end < len(tokens) and tokens[end] != "{":
                end += 1
            if end >= len(tokens) or end == i + 1:
                raise FormatError(f"{path}: {tok} without a name and '{{' (truncated?)")
            name = " ".join(tokens[i + 1 : end])
            joints.append(_Joint(name, stack[-1] if stack else -1))
            stack.append(len(joints) - 1)
            i = end + 1
        elif key == "END":
            site = need(3, "End Site")
            if site[1].upper() != "SITE" or site[2] != "{" or not stack or joints[stack[-1]].is_end:
                raise FormatError(f"{path}: malformed End Site: {' '.join(site)!r}")
            joints.append(_Joint("", stack[-1], is_end=True))
            stack.append(len(joints) - 1)
            i += 3
        elif key == "OFFSET":
            if not stack or joints[stack[-1]].offset is not None:
                raise FormatError(f"{path}: OFFSET outside a joint, or twice in one")
            joints[stack[-1]].offset = np.array([_number(v, path, "OFFSET") for v in need(4, "OFFSET")[1:]])
            i += 4
        elif key == "CHANNELS":
            joint = joints[stack[-1]] if stack else None
            if joint is None or joint.is_end or joint.channels:
                raise FormatError(f"{path}: CHANNELS outside a joint, in an End Site, or twice in one")
            count = need(2, "CHANNELS")[1]
            if not count.isdigit():
                raise FormatError(f"{path}: joint {joint.name!r}: CHANNELS count is not a number: {count!r}")
            names = need(2 + int(count), "CHANNELS")[2:]
            for name in names:
                if _CHANNEL.match(name.lower()) is None:
                    raise FormatError(f"{path}: joint {joint.name!r}: unknown channel {name!r}")
            joint.channels = [n.lower() for n in names]
            joint.first = n_channels
            n_channels += len(names)
            i += 2 + int(count)
        elif tok == "}":
            if not stack:
                raise FormatError(f"{path}: unbalanced '}}' in the hierarchy")
            stack.pop()
            i += 1
        else:
            raise FormatError(f"{path}: unexpected {tok[:40]!r} in the hierarchy")
    if stack:
        raise FormatError(f"{path}: hierarchy ends with {len(stack)} open brace(s) (truncated)")
    if not joints:
        raise FormatError(f"{path}: the hierarchy has no ROOT")
    for j in joints:
        if j.offset is None:
            raise FormatError(f"{path}: joint {j.name or 'End Site'!r} has no OFFSET")
    names = [j.name for j in joints if not j.is_end]
    if len(set(names)) != len(names):
        raise FormatError(f"{path}: duplicate joint names: {sorted({n for n in names if names.count(n) > 1})}")
    return joints


def _number(text: str, path: Path, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise FormatError(f"{path}: {what}: not a number: {text[:40]!r}") from None
    if not math.isfinite(value):
        raise FormatError(f"{path}: {what}: not a finite number: {text!r}")
    return value


def _parse_motion(text: str, n_channels: int, path: Path) -> tuple[str, np.ndarray, list[str], int]:
    """The Frame Time as printed, the ``[n_rows, n_channels]`` channel values, what ``Frames:`` got wrong, and
    how many cut last rows were dropped."""
    lines = [ln for ln in split_lines(text) if ln.strip()]
    if len(lines) < 2:
        raise FormatError(f"{path}: MOTION section lacks 'Frames:' and 'Frame Time:' (truncated)")
    frames = _FRAMES.match(lines[0].strip())
    frame_time = _FRAME_TIME.match(lines[1].strip())
    if frames is None or frame_time is None or not frames.group(1).isdigit():
        raise FormatError(f"{path}: expected 'Frames: N' and 'Frame Time: T', got {lines[0][:40]!r}")
    n_frames = int(frames.group(1))
    frame_time_s = _number(frame_time.group(1), path, "Frame Time")
    if not frame_time_s > 0:
        raise FormatError(f"{path}: Frame Time must be > 0, got {frame_time_s!r}")
    rows = [ln.split() for ln in lines[2:]]
    dropped = 0
    if rows and len(rows[-1]) < n_channels and not text.endswith(("\n", "\r")):
        rows.pop()  # cut while written
        dropped = 1
    if not rows:
        raise FormatError(f"{path}: 'Frames: {n_frames}', but the file holds no motion rows")
    for k, row in enumerate(rows):
        if len(row) != n_channels:
            raise FormatError(f"{path}: frame {k}: {len(row)} values, the hierarchy has {n_channels} channels")
    try:
        values = np.array(rows, dtype=np.float64).reshape(len(rows), n_channels)
    except ValueError:
        bad = next(k for k, row in enumerate(rows) if not _all_numbers(row))
        raise FormatError(f"{path}: frame {bad}: a value is not a number") from None
    if not np.isfinite(values).all():
        bad = int(np.flatnonzero(~np.isfinite(values).all(axis=1))[0])
        raise FormatError(f"{path}: frame {bad}: non-finite value")
    discrepancies = []
    if n_frames != len(rows):
        discrepancies.append(f"Frames says {n_frames}, the file holds {len(rows)} rows")
    return frame_time.group(1), values, discrepancies, dropped


def _all_numbers(row: list[str]) -> bool:
    try:
        [float(v) for v in row]
    except ValueError:
        return False
    return True


def _forward_kinematics(joints: list[_Joint], offsets: np.ndarray, values: np.ndarray, *, rest: bool) -> np.ndarray:
    """``[n_frames, n_joints, 3]`` world positions in file units; `rest` ignores the channels."""
    n = values.shape[0]
    pos = np.zeros((n, len(joints), 3))
    rot = [np.empty(0)] * len(joints)
    for k, joint in enumerate(joints):
        local = np.broadcast_to(offsets[k], (n, 3)).copy()
        axes, cols = "", []
        for c, channel in enumerate(joint.channels):
            axis, kind = channel[0], channel[1:]
            if kind == "position":
                if not rest:
                    local[:, _AXIS[axis]] = values[:, joint.first + c]
            else:
                axes += axis
                cols.append(joint.first + c)
        if joint.parent < 0:
            pos[:, k] = local
            parent_rot = None
        else:
            parent_rot = rot[joint.parent]
            pos[:, k] = pos[:, joint.parent] + np.einsum("nij,nj->ni", parent_rot, local)
        if joint.is_end:
            continue
        own = rotation_matrices("" if rest else axes, np.radians(values[:, cols]))
        rot[k] = own if parent_rot is None else parent_rot @ own
    return pos


def _rate_from_frame_time(frame_time: str) -> float:
    """1 / Frame Time, snapped to the whole rate it was printed from (0.033333 → 30, 0.008333 → 120).

    A printed frame time with d decimals stands for any value within half a unit of its last digit; when the
    reciprocal of the nearest whole rate lies in that interval, the whole rate is taken (69.99 Hz stays).
    """
    frame_time_s = float(frame_time)
    rate = 1.0 / frame_time_s
    whole = round(rate)
    digits = re.fullmatch(r"[+]?\d*\.(\d+)", frame_time)
    decimals = len(digits.group(1)) if digits else 15
    if whole > 0 and abs(1.0 / whole - frame_time_s) <= 0.5 * 10.0**-decimals:
        return float(whole)
    return rate


def _marker_names(joints: list[_Joint]) -> tuple[str, ...]:
    taken = {j.name for j in joints if not j.is_end}
    names = []
    for j in joints:
        name = j.name
        if j.is_end:
            base = joints[j.parent].name + "_End"
            name, k = base, 2
            while name in taken:
                name, k = f"{base}{k}", k + 1
            taken.add(name)
        names.append(name)
    return tuple(names)
