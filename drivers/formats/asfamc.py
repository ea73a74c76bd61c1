"""Acclaim ASF/AMC (the CMU motion database's format): skeleton, motion, and forward kinematics.

Forward kinematics the CMU way (mocapPlayer, Acclaim spec), column vectors:
- ``C`` = rotation from a bone's ``axis`` angles in their order (``axis 0 0 20 XYZ`` → ``C = Rz · Ry · Rx``);
- ``M`` = rotation from the frame's dof values in the dof order, first listed applied first
  (``dof rx ry rz`` → ``M = Rz · Ry · Rx``); ``L = C · M · C⁻¹``;
- a bone's world rotation is ``W = W_parent · L``; its distal end (the joint at its tip) is
  ``parent end + W · (length · direction)``, the direction being given in world axes of the rest pose.
- The root: translation dofs replace the components of ``:root position``; rotation dofs in ``order``
  order; ``orientation`` (in ``axis`` order) is the root's ``C``.
Lengths: ASF and AMC lengths are in ``1 / length`` of the length unit, the unit being inches (CMU,
Acclaim): metres = value / length × 0.0254. Angles in ``:units angle`` (deg or rad); AMC values in the
AMC's ``:DEGREES``/``:RADIANS`` if it says so, else the ASF's. AMC has no rate: 120 Hz, the CMU rate.
Every bone with dofs must have its line in every frame (as ``:FULLY-SPECIFIED`` files do); frame numbers must
increase, and numbers skipped become NaN frames so that stored frame k is AMC frame ``first_frame + k``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from livelaban.drivers.formats._text import read_text, split_lines
from livelaban.drivers.formats.bvh import LENGTH_UNITS_M, length_unit, rotation_matrices

from livelaban.capture.frame import Recording
from livelaban.errors import FormatError

AMC_RATE_HZ = 120.0  # the CMU database's capture rate; AMC files do not store one
MAX_SKIPPED = 100_000  # frame numbers an AMC may skip in all before it is refused (a stray digit, not a gap)
DEFAULT_LENGTH_UNIT = "in"  # the Acclaim/CMU unit of 1 / `:units length` file units

_DOFS = ("tx", "ty", "tz", "rx", "ry", "rz", "l")
_LIMIT = re.compile(r"\(\s*(\S+)\s+(\S+)\s*\)")


@dataclass(frozen=True)
class Bone:
    """One ASF bone: `direction` (unit, rest-pose world axes) times `length` (file units) is its vector."""

    name: str
    direction: tuple[float, float, float]
    length: float
    axis_rad: tuple[float, float, float]  # rotation about x, y, z of the bone's local frame
    axis_order: str  # e.g. "xyz": the order the axis rotations are applied in
    dofs: tuple[str, ...] = ()  # e.g. ("rx", "ry", "rz"), the order of the bone's values in AMC lines
    limits: tuple[tuple[float, float], ...] = ()  # as written, in the ASF's angle unit (not enforced)
    id: int | None = None


@dataclass(frozen=True)
class Skeleton:
    """A parsed ASF file. `parents` maps every bone to its parent ("root" for the root's children)."""

    name: str
    bones: dict[str, Bone]  # in file order
    parents: dict[str, str]
    root_order: tuple[str, ...] = ("tx", "ty", "tz", "rx", "ry", "rz")
    root_axis: str = "xyz"
    root_position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    root_orientation_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mass: float = 1.0
    length: float = 1.0  # `:units length`: file values are in 1 / length of the length unit
    angle: str = "deg"
    source: str = ""

    def order(self) -> tuple[str, ...]:
        """Bone names with every parent before its children (children in file order)."""
        children: dict[str, list[str]] = {}
        for bone in self.bones:
            children.setdefault(self.parents[bone], []).append(bone)
        out, todo = [], list(reversed(children.get("root", [])))
        while todo:
            bone = todo.pop()
            out.append(bone)
            todo.extend(reversed(children.get(bone, [])))
        return tuple(out)


def read_asf(path: str | Path) -> Skeleton:
    """Read an ASF skeleton.

    Raises:
        FormatError: the file is missing, empty, binary, truncated or malformed; the message says where.
    """
    path = Path(path)
    text = read_text(path, "ASF")
    try:
        return _parse_asf(text, path)
    except FormatError:
        raise
    except (ValueError, IndexError, KeyError, OverflowError) as exc:
        raise FormatError(f"{path}: not a readable ASF file ({exc})") from None


def read_amc(
    path: str | Path, *, skeleton: Skeleton | str | Path | None = None, units: str | None = None
) -> Recording:
    """Read an AMC motion into a `Recording` of `"root"` and every bone's distal end, in metres (Y up).

    Args:
        path: the .amc file.
        skeleton: a `Skeleton`, or the path of its .asf; None looks beside the AMC for the .asf named by the
            subject number (``86_01.amc`` → ``86.asf``), else the only .asf there.
        units: the unit of ``value × 1 / length`` ("m", "cm", "mm", "in"); None is inches, the CMU convention.

    Raises:
        FormatError: a missing or ambiguous skeleton, an unknown bone, a wrong number of values, a file that
            is empty, binary or truncated.
    """
    units = None if units is None else length_unit(units)
    path = Path(path)
    if skeleton is None:
        skeleton = read_asf(find_skeleton(path))
    elif not isinstance(skeleton, Skeleton):
        skeleton = read_asf(skeleton)
    text = read_text(path, "AMC")
    try:
        numbers, values, degrees = _parse_amc(text, path, skeleton)
    except FormatError:
        raise
    except (ValueError, IndexError, KeyError, OverflowError) as exc:
        raise FormatError(f"{path}: not a readable AMC file ({exc})") from None

    unit = units or DEFAULT_LENGTH_UNIT
    scale = LENGTH_UNITS_M[unit] / skeleton.length
    names, parents, positions = forward_kinematics(skeleton, values, degrees=degrees)
    with np.errstate(over="ignore", invalid="ignore"):  # overflow is reported just below
        positions = (positions * scale).astype(np.float32)
    if not np.isfinite(positions).all():
        raise FormatError(f"{path}: forward kinematics overflows (values too large)")
    first = numbers[0]
    if numbers[-1] - first + 1 - len(numbers) > MAX_SKIPPED:
        raise FormatError(
            f"{path}: frame numbers run from {first} to {numbers[-1]} over {len(numbers)} frames, skipping more "
            f"than {MAX_SKIPPED}"
        )
    if numbers[-1] - first + 1 != len(numbers):  # gaps in the numbering stay as NaN frames
        full = np.full((numbers[-1] - first + 1, len(names), 3), np.nan, dtype=np.float32)
        full[np.asarray(numbers) - first] = positions
        positions = full
    meta = {
        "format": "amc",
        "skeleton": skeleton.source,
        "units": unit,
        "asf_length": skeleton.length,
        "units_rule": (
            f"metres = value / {skeleton.length:g} (ASF :units length) × {LENGTH_UNITS_M[unit]:g} "
            + (f"(units={units!r})" if units else "(inches, the CMU/Acclaim convention)")
        ),
        "angle_unit": "deg" if degrees else "rad",
        "rate_rule": f"AMC stores no rate; {AMC_RATE_HZ:g} Hz, the CMU database's rate",
        "parents": parents,
        "bone_lengths_m": {b.name: b.length * scale for b in skeleton.bones.values()},
        "n_missing_frames": int(positions.shape[0] - len(numbers)),
    }
    return Recording(names, positions, AMC_RATE_HZ, first, "y", str(path), None, meta)


def find_skeleton(amc_path: str | Path) -> Path:
    """The .asf beside an AMC: the one named by its subject number (``86_01.amc`` → ``86.asf``), else the only one."""
    amc_path = Path(amc_path)
    folder = amc_path.parent
    subject = amc_path.stem.split("_")[0]
    asfs = sorted(p for p in folder.glob("*") if p.suffix.lower() == ".asf" and p.is_file())
    named = [p for p in asfs if p.stem.lower() == subject.lower()]
    if len(named) == 1:
        return named[0]
    if len(asfs) == 1:
        return asfs[0]
    found = f"found {[p.name for p in asfs]}" if asfs else "found no .asf"
    raise FormatError(
        f"{amc_path}: no skeleton given; looked in {str(folder)!r} for {subject + '.asf'!r} "
        f"(the subject number) or a single .asf file, {found}; pass skeleton=PATH"
    )


def forward_kinematics(
    skeleton: Skeleton, values: dict[str, np.ndarray], *, degrees: bool = True
) -> tuple[tuple[str, ...], tuple[str | None, ...], np.ndarray]:
    """Root and bone-end world positions for all frames at once, in file length units.

    Args:
        values: ``"root"`` and each bone with dofs → ``[n_frames, n_dofs]`` in `root_order` / the bone's dof order.
        degrees: whether the angles in `values` are degrees (else radians).

    Returns:
        names (``"root"`` then bones in file order), their parents (None for the root), positions
        ``[n_frames, 1 + n_bones, 3]``.
    """
    to_rad = math.pi / 180.0 if degrees else 1.0
    root = values["root"]
    n = root.shape[0]
    names = ("root", *skeleton.bones)
    index = {name: k for k, name in enumerate(names)}
    pos = np.zeros((n, len(names), 3))
    rot: dict[str, np.ndarray] = {}

    pos[:, 0] = skeleton.root_position
    axes, cols = "", []
    for c, dof in enumerate(skeleton.root_order):
        if dof[0] == "t":
            pos[:, 0, "xyz".index(dof[1])] = root[:, c]
        else:
            axes, cols = axes + dof[1], cols + [c]
    c_root = _axis_matrix(skeleton.root_axis, skeleton.root_orientation_rad)
    rot["root"] = c_root @ _dof_matrices(axes, root[:, cols] * to_rad) @ c_root.T

    for name in skeleton.order():
        bone = skeleton.bones[name]
        parent = skeleton.parents[name]
        c = _axis_matrix(bone.axis_order, bone.axis_rad)
        given = values.get(name, np.zeros((n, 0)))
        axes, cols = "", []
        length = np.full(n, bone.length)
        shift = np.zeros((n, 3))
        for k, dof in enumerate(bone.dofs):
            if dof[0] == "r":
                axes, cols = axes + dof[1], cols + [k]
            elif dof == "l":
                length = length + given[:, k]
            else:
                shift[:, "xyz".index(dof[1])] = given[:, k]
        world = rot[parent] @ (c @ _dof_matrices(axes, given[:, cols] * to_rad) @ c.T)
        rot[name] = world
        tip = length[:, None] * np.asarray(bone.direction) + shift @ c.T  # translation dofs in the axis frame
        pos[:, index[name]] = pos[:, index[parent]] + np.einsum("nij,nj->ni", world, tip)
    parents = (None, *(skeleton.parents[b] for b in skeleton.bones))
    return names, parents, pos


def _axis_matrix(order: str, angles_rad: tuple[float, float, float]) -> np.ndarray:
    """C for an axis rotation applied in `order` ("xyz" → Rz · Ry · Rx)."""
    return _dof_matrices(order, np.array([[angles_rad["xyz".index(a)] for a in order]]))[0]


def _dof_matrices(axes: str, angles_rad: np.ndarray) -> np.ndarray:
    """Rotations applied in the order of `axes`, first listed first (so the product is reversed)."""
    return rotation_matrices(axes[::-1], angles_rad[:, ::-1])


def _parse_asf(text: str, path: Path) -> Skeleton:
    sections: dict[str, list[tuple[int, list[str]]]] = {}
    current = None
    for number, raw in enumerate(split_lines(text), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        if line.startswith(":"):
            key, *rest = line.split()
            current = key.lower()
            sections.setdefault(current, [])
            if rest:
                sections[current].append((number, rest))
        elif current is None:
            raise FormatError(f"{path}: line {number}: not an ASF file: {line[:40]!r} before any ':' section")
        else:
            sections[current].append((number, line.split()))
    for required in (":root", ":bonedata", ":hierarchy"):
        if required not in sections:
            raise FormatError(f"{path}: no {required} section (not an ASF file, or truncated)")

    mass, length, angle = 1.0, 1.0, "deg"
    for number, words in sections.get(":units", []):
        key = words[0].lower()
        if key in ("mass", "length"):
            value = _finite(words, 1, path, number)
            if not value > 0:
                raise FormatError(f"{path}: line {number}: :units {key} must be > 0, got {value!r}")
            mass, length = (value, length) if key == "mass" else (mass, value)
        elif key == "angle":
            angle = words[1].lower() if len(words) > 1 else ""
            if angle not in ("deg", "rad"):
                raise FormatError(f"{path}: line {number}: :units angle must be deg or rad, got {angle!r}")
    to_rad = math.pi / 180.0 if angle == "deg" else 1.0

    root_order = ("tx", "ty", "tz", "rx", "ry", "rz")
    root_axis, root_pos, root_ori = "xyz", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    for number, words in sections[":root"]:
        key = words[0].lower()
        if key == "order":
            root_order = tuple(w.lower() for w in words[1:])
            if not set(root_order) <= set(_DOFS[:6]) or len(set(root_order)) != len(root_order):
                raise FormatError(f"{path}: line {number}: bad :root order {' '.join(words[1:])!r}")
        elif key == "axis":
            root_axis = _order(words[1] if len(words) > 1 else "", path, number)
        elif key == "position":
            root_pos = tuple(_finite(words, k, path, number) for k in (1, 2, 3))
        elif key == "orientation":
            root_ori = tuple(_finite(words, k, path, number) * to_rad for k in (1, 2, 3))

    bones = _parse_bones(sections[":bonedata"], path, to_rad)
    parents = _parse_hierarchy(sections[":hierarchy"], path, bones)
    name = " ".join(sections[":name"][0][1]) if sections.get(":name") else path.stem
    return Skeleton(
        name, bones, parents, root_order, root_axis, root_pos, root_ori, mass, length, angle, str(path)
    )


def _finite(words: list[str], k: int, path: Path, number: int) -> float:
    if k >= len(words):
        raise FormatError(f"{path}: line {number}: {words[0]!r} needs {k} value(s), got {len(words) - 1}")
    try:
        value = float(words[k])
    except ValueError:
        raise FormatError(f"{path}: line {number}: not a number: {words[k][:40]!r}") from None
    if not math.isfinite(value):
        raise FormatError(f"{path}: line {number}: not a finite number: {words[k]!r}")
    return value


def _order(text: str, path: Path, number: int) -> str:
    order = text.lower()
    if sorted(order) != ["x", "y", "z"]:
        raise FormatError(f"{path}: line {number}: rotation order must be a permutation of XYZ, got {text!r}")
    return order


def _parse_bones(lines: list[tuple[int, list[str]]], path: Path, to_rad: float) -> dict[str, Bone]:
    bones: dict[str, Bone] = {}
    block: dict | None = None
    for number, words in lines:
        key = words[0].lower()
        if key == "begin":
            if block is not None:
                raise FormatError(f"{path}: line {number}: 'begin' inside a bone (missing 'end')")
            block = {"line": number, "limits": []}
        elif block is None:
            raise FormatError(f"{path}: line {number}: {words[0][:40]!r} outside a bone's begin/end")
        elif key == "end":
            bone = _make_bone(block, path)
            if bone.name in bones or bone.name == "root":
                raise FormatError(f"{path}: line {number}: bone name {bone.name!r} used twice")
            bones[bone.name] = bone
            block = None
        elif key == "id":
            block["id"] = int(_finite(words, 1, path, number))
        elif key == "name":
            if len(words) < 2:
                raise FormatError(f"{path}: line {number}: bone without a name")
            block["name"] = words[1]
        elif key == "direction":
            block["direction"] = tuple(_finite(words, k, path, number) for k in (1, 2, 3))
        elif key == "length":
            block["length"] = _finite(words, 1, path, number)
        elif key == "axis":
            angles = tuple(_finite(words, k, path, number) * to_rad for k in (1, 2, 3))
            block["axis"] = (angles, _order(words[4] if len(words) > 4 else "xyz", path, number))
        elif key == "dof":
            dofs = tuple(w.lower() for w in words[1:])
            if not set(dofs) <= set(_DOFS) or len(set(dofs)) != len(dofs):
                raise FormatError(f"{path}: line {number}: bad dof list {' '.join(words[1:])!r}")
            block["dofs"] = dofs
        elif key == "limits" or words[0].startswith("("):
            text = " ".join(words[1:] if key == "limits" else words)
            for low, high in _LIMIT.findall(text):
                block["limits"].append((float(low), float(high)))
        # other keywords (bodymass, cofmass, ...) do not affect the kinematics
    if block is not None:
        raise FormatError(f"{path}: :bonedata ends inside a bone (line {block['line']}; truncated?)")
    if not bones:
        raise FormatError(f"{path}: :bonedata holds no bones")
    return bones


def _make_bone(block: dict, path: Path) -> Bone:
    for key in ("name", "direction", "length"):
        if key not in block:
            raise FormatError(f"{path}: bone at line {block['line']} has no {key}")
    direction = np.asarray(block["direction"])
    norm = float(np.linalg.norm(direction))
    if norm == 0 and block["length"] != 0:
        raise FormatError(f"{path}: bone {block['name']!r}: zero direction")
    direction = direction / norm if norm > 0 else direction
    angles, order = block.get("axis", ((0.0, 0.0, 0.0), "xyz"))
    return Bone(
        block["name"], tuple(map(float, direction)), block["length"], angles, order,
        block.get("dofs", ()), tuple(block["limits"]), block.get("id"),
    )


def _parse_hierarchy(lines: list[tuple[int, list[str]]], path: Path, bones: dict[str, Bone]) -> dict[str, str]:
    parents: dict[str, str] = {}
    for number, words in lines:
        if words[0].lower() in ("begin", "end"):
            continue
        parent, *children = words
        for name in (parent, *children):
            if name != "root" and name not in bones:
                raise FormatError(f"{path}: line {number}: :hierarchy names unknown bone {name!r}")
        for child in children:
            if child == "root" or child in parents:
                raise FormatError(f"{path}: line {number}: bone {child!r} has two parents")
            parents[child] = parent
    orphans = [b for b in bones if b not in parents]
    if orphans:
        raise FormatError(f"{path}: bones missing from :hierarchy: {orphans}")
    for bone in bones:  # every chain must reach the root
        seen, node = set(), bone
        while node != "root":
            if node in seen:
                raise FormatError(f"{path}: :hierarchy has a cycle through {bone!r}")
            seen.add(node)
            node = parents[node]
    return parents


def _parse_amc(text: str, path: Path, skeleton: Skeleton) -> tuple[list[int], dict[str, np.ndarray], bool]:
    """Frame numbers, values per bone ``[n_frames, n_dofs]``, and whether angles are degrees."""
    widths = {"root": len(skeleton.root_order)}
    widths.update({name: len(b.dofs) for name, b in skeleton.bones.items() if b.dofs})
    slots, start = {}, 0
    for name, width in widths.items():
        slots[name] = (start, width)
        start += width
    n_values = start

    degrees = skeleton.angle == "deg"
    numbers: list[int] = []
    rows: list[list[str]] = []
    seen: set[str] = set()
    row: list[str] = []
    for line_no, raw in enumerate(split_lines(text), 1):
        line = raw.strip()
        if not line or line[0] == "#":
            continue
        if line[0] == ":":
            key = line.split()[0].upper()
            if key == ":DEGREES":
                degrees = True
            elif key == ":RADIANS":
                degrees = False
            continue
        words = line.split()
        if len(words) == 1 and words[0].isdigit():
            if numbers:
                _check_frame(numbers[-1], seen, widths, path)
            number = int(words[0])
            if numbers and number <= numbers[-1]:
                raise FormatError(f"{path}: line {line_no}: frame {number} after frame {numbers[-1]}")
            numbers.append(number)
            row = ["nan"] * n_values
            rows.append(row)
            seen = set()
            continue
        name = words[0]
        if name not in slots:
            if name in skeleton.bones:
                raise FormatError(f"{path}: line {line_no}: bone {name!r} has no dofs in {skeleton.source}")
            raise FormatError(
                f"{path}: line {line_no}: bone {name[:40]!r} is not in the skeleton {skeleton.source}"
                f" (bones: {', '.join(skeleton.bones)})"
            )
        if not numbers:
            raise FormatError(f"{path}: line {line_no}: values before the first frame number")
        first, width = slots[name]
        if len(words) - 1 != width:
            raise FormatError(
                f"{path}: line {line_no}: frame {numbers[-1]}: {name!r} has {len(words) - 1} values,"
                f" the skeleton gives it {width}"
            )
        if name in seen:
            raise FormatError(f"{path}: line {line_no}: frame {numbers[-1]}: {name!r} given twice")
        seen.add(name)
        row[first : first + width] = words[1:]
    if not numbers:
        raise FormatError(f"{path}: no frames (not an AMC file, or empty)")
    _check_frame(numbers[-1], seen, widths, path)
    try:
        table = np.array(rows, dtype=np.float64)
    except ValueError:
        for k, r in enumerate(rows):
            for v in r:
                try:
                    float(v)
                except ValueError:
                    raise FormatError(f"{path}: frame {numbers[k]}: not a number: {v[:40]!r}") from None
        raise
    if not np.isfinite(table).all():
        k = int(np.flatnonzero(~np.isfinite(table).all(axis=1))[0])
        raise FormatError(f"{path}: frame {numbers[k]}: a value is not a finite number")
    values = {name: table[:, s : s + w] for name, (s, w) in slots.items()}
    return numbers, values, degrees


def _check_frame(number: int, seen: set[str], widths: dict[str, int], path: Path) -> None:
    if len(seen) != len(widths):
        missing = [name for name in widths if name not in seen]
        raise FormatError(f"{path}: frame {number} lacks {missing} (truncated, or a different skeleton?)")
