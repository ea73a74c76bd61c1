"""Marker mapping: the stream's marker or joint names → one limb's five model points.

A limb is an arm (wrist, elbow, shoulder, sternum: `MODEL_POINTS`) or a leg (ankle, knee, hip joint, pelvis
centre: `LEG_POINTS`), each followed by its centroid; the leg's points fill the arm's slots (distal, middle,
proximal, root), so the normaliser, features and scorer treat every limb alike. Each preset lists, for every
point of a limb but the centroid, alternatives tried in order; an alternative is
a list of names whose mean is the point (Plug-in-Gait wrist = mean of RWRA and RWRB). The first alternative
whose names the stream has all of is used. Matching ignores case, surrounding blanks and a ``Subject:``
prefix (``Derrick:RWRA`` matches ``RWRA``).

Per frame, a mean of several markers uses the markers that are present: it is NaN only when all of them
are NaN (so an occluded RWRB moves the wrist to RWRA, about 3 cm, rather than losing it). The centroid is the
mean of the first three points, NaN as soon as any of them is (a partial centroid is no centroid).

The left limbs (``side="left"``) use the same presets with the side token mirrored (RWRA → LWRA,
AcromionR → AcromionL, RightArm → LeftArm, rhumerus → lhumerus); names without a side token (pyomeca's
ACRO_tip, EPICl, STYLr) describe a single instrumented arm and are taken as the right arm only. The root
point is midline (sternum; the pelvis centre, the mean of both hips) and serves both sides. The normaliser
then mirrors a left limb onto the right-limb model.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from livelaban.capture.frame import MODEL_POINTS
from livelaban.config import MarkersConfig  # the one source of the defaults
from livelaban.errors import BadFrame, ConfigError, MarkerMapError

MAPPED_POINTS = MODEL_POINTS[:4]  # wrist, elbow, shoulder, sternum; the centroid is derived
LEG_POINTS = ("ankle", "knee", "hip", "pelvis", "centroid")  # a leg in the arm's slots
KINDS = ("arm", "leg")
KIND_POINTS: dict[str, tuple[str, ...]] = {"arm": MAPPED_POINTS, "leg": LEG_POINTS[:4]}
SIDES = ("right", "left")

# Templates: "{R}"/"{r}" is the side letter (R / L, r / l), "{Right}"/"{right}" the side word. Matching
# ignores case either way; the spelling is for messages. Arm alternatives without a token are right-arm only.
_TEMPLATES: dict[str, dict[str, list[list[str]]]] = {
    # Vicon Plug-in-Gait upper body (the tennis serve C3D, prefix Derrick:).
    "plug-in-gait": {
        "wrist": [["{R}WRA", "{R}WRB"], ["{R}WRI"], ["{R}WR"], ["{R}WRA"], ["{R}WRB"]],
        "elbow": [["{R}ELB"]],
        "shoulder": [["{R}SHO"]],
        "sternum": [["CLAV", "STRN"], ["STRN"], ["CLAV"]],
        # Plug-in-Gait lower body: the hip is the mean of that side's ASIS and PSIS (the lateral pelvis, near
        # the hip joint centre), the pelvis centre the mean of all four.
        "ankle": [["{R}ANK"]],
        "knee": [["{R}KNE"]],
        "hip": [["{R}ASI", "{R}PSI"], ["{R}ASI"]],
        "pelvis": [["LASI", "RASI", "LPSI", "RPSI"], ["LASI", "RASI", "SACR"], ["LASI", "RASI"]],
    },
    # Bony landmarks as ISB-style sets name them: spelled out (Qualisys/Kinetics Toolkit's racing C3D),
    # ISB abbreviations (Wu et al. 2005: AC, EL, EM, RS, US, IJ, PX), the CAST-style codes of the Qualisys
    # sports set (SAE, HLE, HME, RSP, USP, SJN, SXS), and pyomeca's single-arm names (right arm only).
    "isb": {
        "wrist": [
            ["RadialStyloid{R}", "UlnarStyloid{R}"],
            ["{R}RS", "{R}US"],
            ["{R}_RSP", "{R}_USP"],
            ["{R}RSP", "{R}USP"],
            ["STYLr", "STYLu"],
            ["RadialStyloid{R}"],
            ["UlnarStyloid{R}"],
            ["STYLr"],
        ],
        "elbow": [
            ["LateralEpicondyle{R}", "MedialEpicondyle{R}"],
            ["{R}EL", "{R}EM"],
            ["{R}_HLE", "{R}_HME"],
            ["{R}HLE", "{R}HME"],
            ["EPICl", "EPICm"],
            ["LateralEpicondyle{R}"],
            ["{R}_HLE"],
            ["EPICl"],
        ],
        "shoulder": [["Acromion{R}"], ["{R}AC"], ["{R}_SAE"], ["{R}SAE"], ["ACRO_tip"], ["ACRO"]],
        "sternum": [["Sternum"], ["IJ", "PX"], ["SJN", "SXS"], ["STER"], ["IJ"], ["SJN"]],
        # Lower body: spelled-out landmarks, the CAST codes (FAL/TAM malleoli, FLE/FME epicondyles, IAS/IPS
        # iliac spines) and pyomeca's ASISr/PSISr.
        "ankle": [
            ["LateralMalleolus{R}", "MedialMalleolus{R}"],
            ["{R}_FAL", "{R}_TAM"],
            ["{R}FAL", "{R}TAM"],
            ["LateralMalleolus{R}"],
            ["{R}_FAL"],
        ],
        "knee": [
            ["LateralFemoralEpicondyle{R}", "MedialFemoralEpicondyle{R}"],
            ["{R}_FLE", "{R}_FME"],
            ["{R}FLE", "{R}FME"],
            ["LateralFemoralEpicondyle{R}"],
            ["{R}_FLE"],
        ],
        "hip": [["{R}_IAS", "{R}_IPS"], ["{R}IAS", "{R}IPS"], ["ASIS{r}", "PSIS{r}"], ["{R}_FTC"], ["{R}_IAS"]],
        "pelvis": [["L_IAS", "R_IAS", "L_IPS", "R_IPS"], ["LIAS", "RIAS", "LIPS", "RIPS"],
                   ["ASISl", "ASISr", "PSISl", "PSISr"], ["L_IAS", "R_IAS"]],
    },
    # OptiTrack Motive's Baseline skeleton marker set (37 markers; NatNet streams them as "Skeleton:RWristOut",
    # the asset's name a prefix): WristOut/WristIn either side of the wrist, ElbowOut, ShoulderTop (the
    # acromion), Chest (on the sternum); KneeOut, AnkleOut, and four waist markers, front and back each side,
    # whose side's pair is the hip and all four the pelvis. Motive's Conventional sets use Plug-in-Gait names.
    "motive": {
        "wrist": [["{R}WristOut", "{R}WristIn"], ["{R}WristOut"], ["{R}WristIn"]],
        "elbow": [["{R}ElbowOut"]],
        "shoulder": [["{R}ShoulderTop"], ["{R}ShoulderBack"]],
        "sternum": [["Chest"]],
        "ankle": [["{R}AnkleOut"]],
        "knee": [["{R}KneeOut"]],
        "hip": [["Waist{R}Front", "Waist{R}Back"], ["Waist{R}Front"]],
        "pelvis": [["WaistLFront", "WaistRFront", "WaistLBack", "WaistRBack"], ["WaistLFront", "WaistRFront"]],
    },
    # CMU ASF/AMC joint positions, named by the bone whose DISTAL end they are: rclavicle ends at the
    # shoulder, rhumerus at the elbow, rradius at the wrist; thorax ends at the base of the neck, on the
    # spine where both clavicles start (the nearest joint to the sternum).
    "cmu-asf": {
        "wrist": [["{r}radius"]],
        "elbow": [["{r}humerus"]],
        "shoulder": [["{r}clavicle"]],
        "sternum": [["thorax"]],
        # rtibia ends at the ankle, rfemur at the knee, rhipjoint (from the root) at the hip joint.
        "ankle": [["{r}tibia"]],
        "knee": [["{r}femur"]],
        "hip": [["{r}hipjoint"]],
        "pelvis": [["lhipjoint", "rhipjoint"]],
    },
    # BVH rigs. Two conventions share the word "Shoulder": Collar/Shoulder/Elbow/Wrist (bvh-python's
    # mocapbank: Shoulder is the glenohumeral joint) and Shoulder/Arm/ForeArm/Hand (PyMO, CMU conversions,
    # Mixamo: Shoulder is the clavicle's root, Arm the glenohumeral joint). Arm, ForeArm and Hand are
    # therefore tried before Shoulder, and Wrist, Elbow before Hand, ForeArm. The sternum is the midpoint
    # of the clavicle roots (or the neck's root): the base of the neck on the spine.
    "bvh": {
        "wrist": [["{Right}Wrist"], ["{Right}Hand"]],
        "elbow": [["{Right}Elbow"], ["{Right}ForeArm"], ["{Right}LowArm"], ["{Right}LowerArm"]],
        "shoulder": [["{Right}Arm"], ["{Right}UpArm"], ["{Right}UpperArm"], ["{Right}Shoulder"]],
        "sternum": [
            ["LeftCollar", "RightCollar"],
            ["LeftClavicle", "RightClavicle"],
            ["Neck"],
            ["LeftShoulder", "RightShoulder"],
        ],
        # Legs: Hip/Knee/Ankle (bvh-python's mocapbank), UpLeg/Leg/Foot (PyMO, CMU conversions, Mixamo),
        # UpperLeg/LowerLeg/Foot (Unity's humanoid bones, so VMC); Knee and LowerLeg before Leg, Ankle before
        # Foot. The pelvis centre is the midpoint of the hip joints (or the Hips root).
        "ankle": [["{Right}Ankle"], ["{Right}Foot"]],
        "knee": [["{Right}Knee"], ["{Right}LowerLeg"], ["{Right}LowLeg"], ["{Right}Shin"], ["{Right}Leg"]],
        "hip": [["{Right}Hip"], ["{Right}UpLeg"], ["{Right}UpperLeg"], ["{Right}Thigh"]],
        "pelvis": [
            ["LeftHip", "RightHip"],
            ["LeftUpLeg", "RightUpLeg"],
            ["LeftUpperLeg", "RightUpperLeg"],
            ["LeftThigh", "RightThigh"],
            ["Hips"],
        ],
    },
    # Streams whose names already are the model's points (synthetic corpus, re-played model output).
    "model": {
        "wrist": [["wrist"], ["{right}_wrist"]],
        "elbow": [["elbow"], ["{right}_elbow"]],
        "shoulder": [["shoulder"], ["{right}_shoulder"]],
        "sternum": [["sternum"]],
        "ankle": [["ankle"], ["{right}_ankle"]],
        "knee": [["knee"], ["{right}_knee"]],
        "hip": [["hip"], ["{right}_hip"]],
        "pelvis": [["pelvis"], ["left_hip", "right_hip"]],
    },
}

PRESET_NAMES: tuple[str, ...] = tuple(_TEMPLATES)  # the order "auto" tries them in


_TOKENS = {
    "right": {"{Right}": "Right", "{right}": "right", "{R}": "R", "{r}": "r"},
    "left": {"{Right}": "Left", "{right}": "left", "{R}": "L", "{r}": "l"},
}


def _resolve(template: str, side: str) -> str:
    for token, text in _TOKENS[side].items():
        template = template.replace(token, text)
    return template


def _has_token(template: str) -> bool:
    return any(token in template for token in _TOKENS["right"])


def preset_alternatives(preset: str, side: str = "right", kind: str = "arm") -> dict[str, list[list[str]]]:
    """The alternatives of one preset for one limb: point → list of name lists (each averaged)."""
    if preset not in _TEMPLATES:
        raise ConfigError(f"unknown marker preset {preset!r}; known presets: {', '.join(('auto',) + PRESET_NAMES)}")
    if side not in SIDES:
        raise ConfigError(f"side must be one of {SIDES}, got {side!r}")
    if kind not in KINDS:
        raise ConfigError(f"limb kind must be one of {KINDS}, got {kind!r}")
    points = KIND_POINTS[kind]
    out: dict[str, list[list[str]]] = {}
    for point, alternatives in _TEMPLATES[preset].items():
        if point not in points:
            continue
        kept = []
        for alt in alternatives:
            sided = any(_has_token(t) for t in alt)
            if side == "left" and point != points[3] and not sided:
                continue  # a single-limb name is the right limb; never mirror it silently
            kept.append([_resolve(t, side) for t in alt])
        out[point] = kept
    return out


# The right-side names of every preset, as documented: PRESETS["plug-in-gait"]["wrist"][0] == ["RWRA", "RWRB"].
PRESETS: dict[str, dict[str, list[list[str]]]] = {p: preset_alternatives(p, "right") for p in PRESET_NAMES}
LEG_PRESETS: dict[str, dict[str, list[list[str]]]] = {p: preset_alternatives(p, "right", "leg") for p in PRESET_NAMES}


def name_key(name: str) -> str:
    """The form names are compared in: blanks stripped, ``Subject:`` prefix dropped, lower case."""
    return name.strip().rsplit(":", 1)[-1].strip().lower()


def _index_names(names: Sequence[str]) -> dict[str, list[int]]:
    keys: dict[str, list[int]] = {}
    for i, n in enumerate(names):
        keys.setdefault(name_key(n), []).append(i)
    return keys


def _lookup(wanted: str, names: Sequence[str], keys: Mapping[str, list[int]]) -> int | None:
    """Index of `wanted` in the stream; an exact match wins, else the one case/prefix-insensitive match."""
    for i, n in enumerate(names):
        if n == wanted:
            return i
    hits = keys.get(name_key(wanted), [])
    if len(hits) > 1:
        found = [names[i] for i in hits]
        raise MarkerMapError(f"marker name {wanted!r} is ambiguous in this stream: it matches {found}")
    return hits[0] if hits else None


def _fit(
    alternatives: Mapping[str, list[list[str]]], names: Sequence[str], keys: Mapping[str, list[int]], kind: str
) -> tuple[dict[str, list[int]], list[str]]:
    """Pick the first fitting alternative per point; returns (point → indices, points that found none)."""
    chosen: dict[str, list[int]] = {}
    missing: list[str] = []
    for point in KIND_POINTS[kind]:
        for alt in alternatives.get(point, []):
            idx = [_lookup(n, names, keys) for n in alt]
            if all(i is not None for i in idx):
                chosen[point] = idx  # type: ignore[assignment]
                break
        else:
            missing.append(point)
    return chosen, missing


def _describe(alternatives: list[list[str]]) -> str:
    return " | ".join("+".join(alt) for alt in alternatives) or "(none for this side)"


@dataclass(frozen=True, eq=False)
class MarkerMap:
    """Which stream markers make each model point, and how to turn a frame's markers into the 5 points.

    Build it with `MarkerMap.from_names`. `sources[point]` holds the stream names averaged for that point.

    Examples:
        >>> m = MarkerMap.from_names(["S:RWRA", "S:RWRB", "S:RELB", "S:RSHO", "S:CLAV", "S:STRN"])
        >>> m.preset, m.sources["wrist"]
        ('plug-in-gait', ('S:RWRA', 'S:RWRB'))
        >>> pos = np.arange(18, dtype=np.float32).reshape(6, 3)
        >>> m.apply(pos)[0].tolist()  # the wrist: mean of the first two rows
        [1.5, 2.5, 3.5]
    """

    preset: str
    side: str
    n_markers: int
    sources: dict[str, tuple[str, ...]]
    indices: dict[str, tuple[int, ...]]
    kind: str = "arm"
    # derived in __post_init__ (not fields: equality and repr are the five above)
    _used: np.ndarray = field(init=False, repr=False, compare=False)
    _members: np.ndarray = field(init=False, repr=False, compare=False)
    _weights: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # Weights over the used markers: rows wrist, elbow, shoulder, sternum (means of their members) and
        # the centroid (a third of each arm row), so that a frame without gaps is one small matmul.
        used = sorted({i for idx in self.indices.values() for i in idx})
        col = {m: k for k, m in enumerate(used)}
        members = np.zeros((4, len(used)), dtype=np.float32)
        for j, point in enumerate(self.points):
            for i in self.indices[point]:
                members[j, col[i]] = 1.0
        weights = np.zeros((5, len(used)), dtype=np.float32)
        weights[:4] = members / members.sum(axis=1, keepdims=True)
        weights[4] = weights[:3].sum(axis=0) / np.float32(3.0)
        object.__setattr__(self, "_used", np.asarray(used, dtype=np.intp))
        object.__setattr__(self, "_members", members)
        object.__setattr__(self, "_weights", weights)

    @property
    def mirrored(self) -> bool:
        """True for a left limb: the normaliser must mirror it onto the right-limb model."""
        return self.side == "left"

    @property
    def points(self) -> tuple[str, ...]:
        """The limb's mapped points, in slot order (`MAPPED_POINTS` for an arm, `LEG_POINTS[:4]` for a leg)."""
        return KIND_POINTS[self.kind]

    @property
    def limb(self) -> str:
        """The limb's name: ``right_arm``, ``left_leg`` ..."""
        return f"{self.side}_{self.kind}"

    @classmethod
    def from_names(
        cls,
        names: Iterable[str],
        *,
        preset: str = MarkersConfig.preset,
        side: str = MarkersConfig.side,
        kind: str = "arm",
        overrides: Mapping[str, Sequence[str]] | None = None,
    ) -> MarkerMap:
        """Map a stream's marker names to the model's points.

        Args:
            names: the stream's marker names, in the order of `Frame.positions` rows.
            preset: a name in `PRESET_NAMES`, or "auto" for the first preset that fits.
            side: "right" or "left" (the left limb's names are the mirrored preset names).
            kind: "arm" or "leg" (`KINDS`).
            overrides: point → names averaged for it (config `markers.map`), replacing the preset there;
                names are used as given (not mirrored); the points are the limb kind's (`KIND_POINTS`).

        Raises:
            ConfigError: unknown preset, side or override point.
            MarkerMapError: no preset fits; the message names what is missing per preset and the names
                the stream has.
        """
        names = list(names)
        if side not in SIDES:
            raise ConfigError(f"side must be one of {SIDES}, got {side!r}")
        if kind not in KINDS:
            raise ConfigError(f"limb kind must be one of {KINDS}, got {kind!r}")
        points = KIND_POINTS[kind]
        if preset != "auto" and preset not in _TEMPLATES:
            raise ConfigError(
                f"unknown marker preset {preset!r}; known presets: {', '.join(('auto',) + PRESET_NAMES)}"
            )
        overrides = dict(overrides or {})
        for point, given in overrides.items():
            if point not in points:
                raise ConfigError(f"markers.map: unknown point {point!r}; points of an {kind}: {list(points)}")
            if isinstance(given, str) or not given:
                raise ConfigError(f"markers.map.{point}: expected a non-empty list of names, got {given!r}")
        keys = _index_names(names)
        forced: dict[str, list[int]] = {}
        for point, given in overrides.items():
            idx = [_lookup(n, names, keys) for n in given]
            absent = [n for n, i in zip(given, idx) if i is None]
            if absent:
                raise MarkerMapError(
                    f"markers.map.{point}: the stream has no marker {absent}; it has: {_list_names(names)}"
                )
            forced[point] = idx  # type: ignore[assignment]

        tried = PRESET_NAMES if preset == "auto" else (preset,)
        reasons = []
        for name in tried:
            alternatives = preset_alternatives(name, side, kind)
            chosen, missing = _fit(alternatives, names, keys, kind)
            chosen.update(forced)
            missing = [p for p in missing if p not in forced]
            if not missing:
                return cls._build(name if len(forced) < 4 else "map", side, kind, names, chosen)
            wants = "; ".join(f"{p} needs {_describe(alternatives[p])}" for p in missing)
            reasons.append(f"  {name}: no {', '.join(missing)} ({wants})")
        raise MarkerMapError(
            f"no marker preset fits this stream ({side} {kind}; tried {', '.join(tried)}):\n"
            + "\n".join(reasons)
            + f"\nthe stream has {len(names)} names: {_list_names(names)}"
            + "\n(set markers.preset, or markers.map to name the markers of each missing point)"
        )

    @classmethod
    def _build(cls, preset: str, side: str, kind: str, names: list[str], chosen: dict[str, list[int]]) -> MarkerMap:
        indices = {p: tuple(chosen[p]) for p in KIND_POINTS[kind]}
        sources = {p: tuple(names[i] for i in indices[p]) for p in KIND_POINTS[kind]}
        return cls(preset=preset, side=side, n_markers=len(names), sources=sources, indices=indices, kind=kind)

    lag = 0  # a map of names: no history

    def process(self, positions: np.ndarray, /) -> list[np.ndarray]:
        """The stage: `[self.apply(positions)]`."""
        return [self.apply(positions)]

    def flush(self) -> list[np.ndarray]:
        """Nothing is held."""
        return []

    def reset(self) -> None:
        """Nothing to forget: the map is fixed when it is built."""

    def apply(self, positions: np.ndarray) -> np.ndarray:
        """`[n_markers, 3]` float32 marker positions → `[5, 3]` float32 model points (MODEL_POINTS order)."""
        if getattr(positions, "shape", None) != (self.n_markers, 3):
            raise BadFrame(
                f"marker map: positions must be [{self.n_markers}, 3], got {getattr(positions, 'shape', None)}"
            )
        used = positions[self._used].astype(np.float32, copy=False)
        out = self._weights @ used
        if np.isnan(out).any():  # some marker is occluded: mean of the present ones, per point
            out = self._partial(used)
        return out

    def apply_all(self, positions: np.ndarray) -> np.ndarray:
        """`[n_frames, n_markers, 3]` → `[n_frames, 5, 3]`: `apply` on each frame (bit-identical numbers)."""
        if getattr(positions, "ndim", None) != 3:
            raise BadFrame(f"marker map: positions must be [n_frames, {self.n_markers}, 3], got {positions!r:.80}")
        out = np.empty((positions.shape[0], 5, 3), dtype=np.float32)
        for k in range(positions.shape[0]):
            out[k] = self.apply(positions[k])
        return out

    def _partial(self, used: np.ndarray) -> np.ndarray:
        absent = np.isnan(used).any(axis=1)
        counts = self._members @ (~absent).astype(np.float32)  # present members per point
        sums = self._members @ np.where(absent[:, None], np.float32(0.0), used)
        out = np.full((5, 3), np.nan, dtype=np.float32)
        np.divide(sums, counts[:, None], out=out[:4], where=counts[:, None] > 0)  # none present: NaN
        out[4] = (out[0] + out[1] + out[2]) / np.float32(3.0)
        return out

    def describe(self) -> str:
        """One line for logs: preset, side and the names behind each point."""
        parts = [f"{p}={'+'.join(self.sources[p])}" for p in self.points]
        return f"markers: preset {self.preset}, {self.side} {self.kind}: " + ", ".join(parts)


def _list_names(names: Sequence[str], limit: int = 80) -> str:
    shown = ", ".join(repr(n) for n in names[:limit])
    return shown + (f", ... ({len(names) - limit} more)" if len(names) > limit else "")
