"""One source for every default: the config dataclasses (`livelaban/config.py`).

The shipped `config.yaml` says exactly what the dataclasses say, key by key, and every stage's constructor
default that mirrors a setting is that setting's default (the constructors take them from the dataclasses),
so a stage built without arguments behaves as `livelaban segment` with the shipped config does.
"""

from __future__ import annotations

import dataclasses
import inspect
from pathlib import Path

import pytest
import yaml

from livelaban import cli
from livelaban.capture.markers import MarkerMap
from livelaban.capture.normalize import Normalizer, normalize_offline
from livelaban.capture.resample import Resampler, resample_offline
from livelaban.config import Config, config_from_dict, load_config
from livelaban.effort.model import EffortModel
from livelaban.output import osc
from livelaban.output.printing import PrintSink
from livelaban.segment import peaks
from livelaban.segment.phrases import PhrasePicker, PhraseSettings
from livelaban.segment.scorer import IncrementalScorer, score_offline
from livelaban.segment.segmenter import Segmenter
from livelaban.segment.wholebody import BodyDescriptor, CloudSampler

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "config.yaml"


def _leaves(data: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in data.items():
        if isinstance(v, dict) and v and prefix == "":
            out |= _leaves(v, f"{k}.")
        else:
            out[f"{prefix}{k}"] = v
    return out


def test_shipped_config_yaml_equals_the_dataclass_defaults_key_by_key():
    raw = yaml.safe_load(SHIPPED.read_text(encoding="utf-8"))
    shipped, defaults = _leaves(raw), _leaves(dataclasses.asdict(Config()))
    assert sorted(shipped) == sorted(defaults)  # every key written out, none extra
    differ = {k: (shipped[k], defaults[k]) for k in defaults if shipped[k] != defaults[k]}
    assert differ == {}
    # and the types too: 30.0 not 30 for a float, as config_from_dict would convert them
    assert {k: type(v) for k, v in _leaves(dataclasses.asdict(load_config(SHIPPED))).items()} == {
        k: type(v) for k, v in defaults.items()}
    assert load_config(SHIPPED) == Config() == config_from_dict({})


# (callable, parameter) -> the setting whose default it takes
MIRRORS = [
    (IncrementalScorer, "min_len", "scorer.min_len"),
    (IncrementalScorer, "max_len", "scorer.max_len"),
    (IncrementalScorer, "vote", "scorer.vote"),
    (IncrementalScorer, "confidence", "scorer.confidence"),
    (score_offline, "min_len", "scorer.min_len"),
    (score_offline, "max_len", "scorer.max_len"),
    (score_offline, "vote", "scorer.vote"),
    (score_offline, "confidence", "scorer.confidence"),
    (Segmenter, "start_weight", "scorer.start_weight"),
    (Segmenter, "rate_hz", "resample.rate_hz"),
    (peaks.ThresholdPicker, "window", "peaks.window"),
    (peaks.ThresholdPicker, "min_peak", "peaks.min_peak"),
    (peaks.ThresholdPicker, "locate", "peaks.locate"),
    (peaks.threshold_peaks, "window", "peaks.window"),
    (peaks.threshold_peaks, "min_peak", "peaks.min_peak"),
    (peaks.threshold_peaks, "locate", "peaks.locate"),
    (peaks.dynamic_threshold, "window", "peaks.window"),
    (peaks.ExtremaPicker, "prune", "peaks.prune"),
    (peaks.ExtremaPicker, "locate", "peaks.locate"),
    (peaks.extrema_peaks, "prune", "peaks.prune"),
    (peaks.extrema_peaks, "locate", "peaks.locate"),
    (peaks.pruned_extrema, "prune", "peaks.prune"),
    (peaks.make_picker, "window", "peaks.window"),
    (peaks.make_picker, "min_peak", "peaks.min_peak"),
    (peaks.make_picker, "prune", "peaks.prune"),
    (peaks.make_picker, "locate", "peaks.locate"),
    (peaks.make_picker, "min_gap", "peaks.min_gap"),
    (Resampler, "rate_hz", "resample.rate_hz"),
    (Resampler, "max_gap_s", "resample.max_gap_s"),
    (resample_offline, "rate_hz", "resample.rate_hz"),
    (resample_offline, "max_gap_s", "resample.max_gap_s"),
    (Normalizer, "scale_frames", "normalize.scale_frames"),
    (normalize_offline, "scale_frames", "normalize.scale_frames"),
    (EffortModel, "threads", "model.threads"),
    (EffortModel.load, "threads", "model.threads"),
    (EffortModel.from_bytes, "threads", "model.threads"),
    (MarkerMap.from_names, "preset", "markers.preset"),
    (MarkerMap.from_names, "side", "markers.side"),
    (osc.encode, "prefix", "osc.prefix"),
    (osc.OscSink, "prefix", "osc.prefix"),
    (PrintSink, "rate_hz", "resample.rate_hz"),
    (cli.read_truth, "rate_hz", "resample.rate_hz"),
    (PhraseSettings, "window", "phrases.window"),
    (PhraseSettings, "threshold", "phrases.threshold"),
    (PhraseSettings, "radius", "phrases.radius"),
    (PhraseSettings, "min_gap", "phrases.min_gap"),
    (PhraseSettings, "snap", "phrases.snap"),
    (PhrasePicker, "rate_hz", "resample.rate_hz"),
    (BodyDescriptor, "rate_hz", "resample.rate_hz"),
    (BodyDescriptor, "scale_frames", "phrases.scale_frames"),
    (CloudSampler, "rate_hz", "resample.rate_hz"),
]


@pytest.mark.parametrize(("fn", "param", "key"), MIRRORS, ids=[f"{f.__qualname__}.{p}" for f, p, _ in MIRRORS])
def test_constructor_default_is_the_settings_default(fn, param, key):
    section, name = key.split(".")
    want = getattr(getattr(Config(), section), name)
    got = inspect.signature(fn).parameters[param].default
    assert got == want and type(got) is type(want), f"{fn.__qualname__}({param}={got!r}) but {key} is {want!r}"


def test_the_extrema_pickers_reach_is_what_make_picker_gives():
    cfg = Config().peaks
    assert inspect.signature(peaks.ExtremaPicker).parameters["reach"].default == max(1, cfg.window // 2)
    assert peaks.make_picker("extrema").picker.reach == peaks.ExtremaPicker().reach


def test_pickers_built_from_defaults_equal_the_shipped_config():
    """make_pickers(config) and make_picker() with no arguments build the same final picker."""
    cfg = dataclasses.replace(Config().peaks, method="threshold")  # make_picker builds the paper's pickers
    built, _ = peaks.make_pickers(cfg)
    bare = peaks.make_picker(cfg.method)
    assert type(built) is type(bare) and built.min_gap == bare.min_gap == cfg.min_gap
    assert vars(built.picker).keys() == vars(bare.picker).keys()
    for k in ("window", "min_peak", "locate", "half", "lag"):
        assert getattr(built.picker, k) == getattr(bare.picker, k)
