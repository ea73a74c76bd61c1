"""Typed settings: `config.yaml` loaded into frozen dataclasses, one per stage.

Every key is checked: an unknown key or a value of the wrong type is a `ConfigError` naming the key's path
(``peaks.min_peak: expected float, got 'high'``). Stages never see YAML; `cli.py` builds each stage from its
section. `docs/config.md` describes every key.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from livelaban.errors import ConfigError


@dataclass(frozen=True)
class SourceConfig:
    url: str = "replay:replay/demo.c3d?speed=1"
    cpu_latency_us: int | None = None


@dataclass(frozen=True)
class MarkersConfig:
    preset: str = "auto"
    side: Literal["right", "left"] = "right"
    map: dict[str, list[str]] = field(default_factory=dict)
    limbs: list[str] = field(default_factory=lambda: ["right_arm", "left_arm", "right_leg", "left_leg"])
    weights: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        known = ("right_arm", "left_arm", "right_leg", "left_leg")  # = livelaban.capture.limbs.LIMBS
        for key, names in (("limbs", self.limbs), ("weights", list(self.weights))):
            bad = [n for n in names if n not in known]
            if bad:
                raise ConfigError(f"markers.{key}: unknown limb {bad[0]!r}; limbs: {', '.join(known)}")
        if len(set(self.limbs)) != len(self.limbs):
            raise ConfigError(f"markers.limbs: a limb is named twice in {self.limbs}")
        for limb, w in self.weights.items():
            if not w >= 0.0 or w == float("inf"):
                raise ConfigError(f"markers.weights.{limb}: expected a finite weight >= 0, got {w!r}")

    def weight(self, limb: str) -> float:
        """What the limb's votes weigh in the performer's histogram (1 unless `weights` says)."""
        return float(self.weights.get(limb, 1.0))


@dataclass(frozen=True)
class ResampleConfig:
    rate_hz: float = 30.0
    max_gap_s: float = 0.2


@dataclass(frozen=True)
class NormalizeConfig:
    up_axis: Literal["auto", "x", "y", "z"] = "auto"
    scale_frames: int = 30


@dataclass(frozen=True)
class ModelConfig:
    path: str = ""
    leg_path: str = ""
    threads: int = 1
    # ensemble: the paper's 121 boundary-variant nets per factor (livelaban/models/effort.onnx); distilled: one
    # net per factor on the unshifted segment (effort-distilled.onnx; the scorer's max_shift is then the
    # model's, 0, and scorer.max_shift is not used: docs/decisions.md 33)
    mode: Literal["ensemble", "distilled"] = "ensemble"
    # separate: the arms' Segment Effort (and `livelaban effort`) come from the rating model (rating_path, else
    # livelaban/models/effort-rating.onnx; docs/decisions.md 37); votes: from the vote model (the paper)
    rating: Literal["separate", "votes"] = "separate"
    rating_path: str = ""

    def __post_init__(self) -> None:
        if self.mode not in ("ensemble", "distilled"):  # the YAML loader checks it too; this guards Python callers
            raise ConfigError(f"model.mode: expected 'ensemble' or 'distilled', got {self.mode!r}")
        if self.rating not in ("separate", "votes"):
            raise ConfigError(f"model.rating: expected 'separate' or 'votes', got {self.rating!r}")


@dataclass(frozen=True)
class ScorerConfig:
    min_len: int = 20
    max_len: int = 100
    max_shift: int = 5
    vote: Literal["hard", "soft"] = "hard"
    confidence: float = 0.2
    start_weight: float = 1.0
    min_extent: float = 0.1


@dataclass(frozen=True)
class CausalPeaksConfig:
    """A fast picker (`livelaban.segment.peaks.causal`): the provisional one (`peaks.causal_provisional`,
    these defaults) and the final one (`peaks.causal`, `FAST_FINAL`)."""

    window: int = 100
    min_peak: float = 0.0
    pre: int = 5
    fall: int = 1
    min_gap: int = 15
    locate: Literal["max", "centroid"] = "max"
    drop: float = 0.0
    shift: int = 6


FAST_FINAL = CausalPeaksConfig(window=70, min_peak=2.0, pre=10, fall=8, min_gap=20, locate="max", drop=4.0,
                               shift=2)  # chosen by `python bench/tune_segmenter.py --only causal` (seeds 1-4)


@dataclass(frozen=True)
class PeaksConfig:
    method: Literal["threshold", "extrema", "causal"] = "causal"
    window: int = 100
    min_peak: float = 2.0
    prune: float = 32.0
    provisional: bool = True
    provisional_scale: float = 0.5
    locate: Literal["max", "centroid"] = "centroid"
    min_gap: int = 30
    provisional_method: Literal["same", "causal"] = "causal"
    causal: CausalPeaksConfig = FAST_FINAL
    causal_provisional: CausalPeaksConfig = field(default_factory=CausalPeaksConfig)


@dataclass(frozen=True)
class PhrasesConfig:
    enabled: bool = True
    window: int = 60
    threshold: float = 0.5
    radius: int = 60
    min_gap: int = 60
    snap: int = 15
    scale_frames: int = 30


@dataclass(frozen=True)
class OscConfig:
    targets: list[str] = field(default_factory=lambda: ["udp://127.0.0.1:9000"])
    prefix: str = "/livelaban"
    status_interval_s: float = 1.0


@dataclass(frozen=True)
class Config:
    source: SourceConfig = field(default_factory=SourceConfig)
    markers: MarkersConfig = field(default_factory=MarkersConfig)
    resample: ResampleConfig = field(default_factory=ResampleConfig)
    normalize: NormalizeConfig = field(default_factory=NormalizeConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    scorer: ScorerConfig = field(default_factory=ScorerConfig)
    peaks: PeaksConfig = field(default_factory=PeaksConfig)
    phrases: PhrasesConfig = field(default_factory=PhrasesConfig)
    osc: OscConfig = field(default_factory=OscConfig)


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin is Literal:
        return " | ".join(repr(a) for a in typing.get_args(tp))
    if origin is not None:
        return str(tp).replace("typing.", "")
    return getattr(tp, "__name__", str(tp))


def _convert(value: Any, tp: Any, path: str) -> Any:
    """Check `value` against the annotation `tp`, returning it (ints widen to floats)."""
    origin = typing.get_origin(tp)
    bad = ConfigError(f"{path}: expected {_type_name(tp)}, got {value!r}")
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise bad
        return _build(typing.cast(type, tp), value, path)
    if origin is Literal:
        if value not in typing.get_args(tp):
            raise bad
        return value
    if origin in (typing.Union, types.UnionType):
        for arg in typing.get_args(tp):
            try:
                return _convert(value, arg, path)
            except ConfigError:
                pass
        raise bad
    if origin is list:
        if not isinstance(value, list):
            raise bad
        (item,) = typing.get_args(tp)
        return [_convert(v, item, f"{path}[{i}]") for i, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, dict):
            raise bad
        key_tp, val_tp = typing.get_args(tp)
        return {
            _convert(k, key_tp, f"{path}.{k}"): _convert(v, val_tp, f"{path}.{k}") for k, v in value.items()
        }
    if tp is type(None):
        if value is not None:
            raise bad
        return None
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad
        return value
    if tp is bool or tp is str:
        if not isinstance(value, tp):
            raise bad
        return value
    raise ConfigError(f"{path}: unsupported setting type {tp!r}")  # a programming error, named clearly


def _build(cls: type, data: dict, path: str) -> Any:
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for key in data:
        if key not in names:
            where = f"{path}.{key}" if path else str(key)
            raise ConfigError(f"{where}: unknown key; known keys here: {sorted(names)}")
    kwargs = {k: _convert(v, hints[k], f"{path}.{k}" if path else k) for k, v in data.items()}
    return cls(**kwargs)


def config_from_dict(data: dict | None) -> Config:
    """Build a `Config` from a plain dict (missing keys take their defaults)."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"config: expected a mapping at the top level, got {type(data).__name__}")
    return _build(Config, data, "")


def command_config(path: str | Path | None) -> tuple[Config, Path | None]:
    """What a command runs with: the config file `path` (--config), else ./config.yaml if present, else the
    defaults; with the folder relative paths in it are read from (None for the defaults)."""
    if path:
        return load_config(path), Path(path).resolve().parent
    if Path("config.yaml").is_file():
        return load_config("config.yaml"), Path.cwd()
    return Config(), None


def load_config(path: str | Path) -> Config:
    """Read a YAML file into a `Config`; unknown keys and wrong types raise `ConfigError`."""
    import yaml

    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read config {str(path)!r}: {exc.strerror}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from None
    return config_from_dict(data)


def replace_in(cfg: Config, dotted: str, value: Any) -> Config:
    """A copy of `cfg` with one setting changed, ``replace_in(cfg, "source.url", "replay:x.c3d")``."""
    *path, key = dotted.split(".")
    if not path:
        raise ConfigError(f"{dotted}: expected section.key")
    data = dataclasses.asdict(cfg)
    node = data
    for part in path:
        if not isinstance(node.get(part), dict):
            raise ConfigError(f"{dotted}: unknown key")
        node = node[part]
    if key not in node:
        raise ConfigError(f"{dotted}: unknown key")
    node[key] = value
    return config_from_dict(data)
