"""A performer's limbs: which of them the stream has, and each limb's model frames, aligned by model frame.

A limb is named ``{side}_{kind}`` (`LIMBS`: right_arm, left_arm, right_leg, left_leg). Each limb the stream has
is its own capture chain: marker map (`MarkerMap`, its kind's preset names) → resampler → normaliser (a left
limb mirrored onto the right-limb model). `LimbStreams` runs them side by side on every source frame and
hands on model frame k as one `[L, 5, 3]` array once every limb has it: a limb inside an occlusion gap holds
its frames back for up to the resampler's lag while it waits to bridge the gap, and the others wait for it,
so the limbs never drift apart. A limb occluded for longer comes out NaN (the scorer rates none of its
segments, so it stops voting) and resumes when its markers are back.

`map_limbs` finds the limbs of a stream: those whose points the stream names; a stream that names none of
the requested limbs is a `MarkerMapError` listing, per limb, what is missing and the names the stream has.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from livelaban.capture.markers import KIND_POINTS, KINDS, SIDES, MarkerMap
from livelaban.capture.normalize import Normalizer
from livelaban.capture.resample import Resampler
from livelaban.errors import ConfigError, InvariantError, MarkerMapError

LIMBS: tuple[str, ...] = tuple(f"{side}_{kind}" for kind in KINDS for side in SIDES)  # right_arm, left_arm, ...


def split_limb(limb: str) -> tuple[str, str]:
    """``"left_leg"`` → ``("left", "leg")``; a name outside `LIMBS` is a `ConfigError`."""
    if limb not in LIMBS:
        raise ConfigError(f"unknown limb {limb!r}; limbs: {', '.join(LIMBS)}")
    side, kind = limb.split("_")
    return side, kind


def limb_overrides(overrides: Mapping[str, Sequence[str]], limb: str, *, side: str) -> dict[str, Sequence[str]]:
    """The `markers.map` entries of one limb: ``"left_arm.wrist"`` keys name their limb; a plain point name
    (``"wrist"``) is the point of the `side` limb of its kind (names are used as given, never mirrored)."""
    own_side, kind = split_limb(limb)
    out: dict[str, Sequence[str]] = {}
    for key, names in overrides.items():
        target, _, point = key.rpartition(".")
        if not target:
            kinds = [k for k in KINDS if point in KIND_POINTS[k]]
            if not kinds:
                every = sorted({p for k in KINDS for p in KIND_POINTS[k]})
                raise ConfigError(f"markers.map: unknown point {key!r}; points: {every} (or limb.point)")
            target = f"{side}_{kinds[0]}"
        else:
            split_limb(target)
        if target == limb:
            out[point] = names
    return out


def map_limbs(names: Sequence[str], *, limbs: Sequence[str], preset: str, side: str = "right",
              overrides: Mapping[str, Sequence[str]] | None = None) -> tuple[list[MarkerMap], list[str]]:
    """The marker maps of the requested `limbs` the stream has, in the order asked, and those it lacks.

    Raises:
        MarkerMapError: the stream has none of them (the message says, per limb, what each preset misses).
        ConfigError: an unknown limb, preset or override.
    """
    if not limbs:
        raise ConfigError("markers.limbs: name at least one limb of " + ", ".join(LIMBS))
    maps, missing, reasons = [], [], []
    for limb in limbs:
        limb_side, kind = split_limb(limb)
        try:
            maps.append(MarkerMap.from_names(names, preset=preset, side=limb_side, kind=kind,
                                             overrides=limb_overrides(overrides or {}, limb, side=side) or None))
        except MarkerMapError as exc:
            missing.append(limb)
            reasons.append(str(exc))
    if not maps:
        raise MarkerMapError(f"the stream maps none of the limbs {', '.join(limbs)}:\n" + "\n".join(reasons))
    return maps, missing


@dataclass(frozen=True, eq=False)
class Limb:
    """One limb's capture chain: its marker map, resampler and normaliser."""

    marker_map: MarkerMap
    resampler: Resampler
    normalizer: Normalizer

    @property
    def name(self) -> str:
        return self.marker_map.limb


class LimbStreams:
    """Every limb's chain on each source frame: `Stage[(t_s, positions[n_markers, 3]), (k, points[L, 5, 3])]`.

    Model frame k comes out once every limb has produced it (each limb's resampler emits every k, in order,
    so the frames are aligned by k and none is lost). `lag` is the longest resampler lag.
    """

    def __init__(self, limbs: Sequence[Limb]) -> None:
        if not limbs:
            raise ConfigError("LimbStreams needs at least one limb")
        self.limbs = tuple(limbs)
        self.names = tuple(limb.name for limb in self.limbs)
        self.lag = max(int(limb.resampler.lag) for limb in self.limbs)
        self.reset()

    def reset(self) -> None:
        for limb in self.limbs:
            limb.resampler.reset()
            limb.normalizer.reset()
        self._ready: list[deque] = [deque() for _ in self.limbs]

    def process(self, sample: tuple[float, np.ndarray], /) -> list[tuple[int, np.ndarray]]:
        """Take one source frame ``(t_s, positions)``; return the model frames every limb now has."""
        t_s, positions = sample
        mapped = [limb.marker_map.apply(positions) for limb in self.limbs]  # a bad shape fails before any state
        for limb, ready, points in zip(self.limbs, self._ready, mapped):
            for k, p in limb.resampler.process((t_s, points)):
                ready.append((k, limb.normalizer.apply(p)))
        return self._release()

    def flush(self) -> list[tuple[int, np.ndarray]]:
        """End of stream: what each resampler holds, aligned as ever."""
        for limb, ready in zip(self.limbs, self._ready):
            for k, p in limb.resampler.flush():
                ready.append((k, limb.normalizer.apply(p)))
        out = self._release()
        if any(self._ready):
            raise InvariantError(f"limbs ended with unequal frames: {[len(r) for r in self._ready]} left")
        return out

    def _release(self) -> list[tuple[int, np.ndarray]]:
        out = []
        for _ in range(min(len(r) for r in self._ready)):
            items = [r.popleft() for r in self._ready]
            k = items[0][0]
            if any(item[0] != k for item in items):
                raise InvariantError(f"limbs out of step: model frames {[item[0] for item in items]}")
            out.append((k, np.stack([item[1] for item in items])))
        return out

    def describe(self) -> str:
        """One line per limb for logs."""
        return "; ".join(limb.marker_map.describe().removeprefix("markers: ") for limb in self.limbs)
