"""One contract, every stage (river's `checks`, run over every estimator): each stage of a performer's chain is
fed a real stream (the demo session through the stages before it) and must

- be a `livelaban.stage.Stage` (process, flush, reset, lag);
- give identical outputs after `reset()` and a replay of the same inputs;
- drain on `flush()` without resetting: a second flush gives nothing, and the frames it numbers go on from
  where they were (a reset would start them at 0 again);
- show its `lag`: no output describes a frame less than `lag` inputs before the input that made it, and the
  fixed-lag stages hit it exactly;
- survive a pickle round trip mid-stream: the clone and the original go on to give identical outputs;
- take NaN (occluded) input as the policy says: never an error; NaN out where the input is NaN, and finite
  output again once the input is.
"""

from __future__ import annotations

import math
import pickle
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import pytest
from livelaban.drivers.formats import read_recording
from tinymodel import DEMO, fitted_tiny_ensemble

from livelaban.capture.frame import Frame, StreamInfo
from livelaban.capture.markers import MarkerMap
from livelaban.capture.normalize import Normalizer
from livelaban.capture.resample import Resampler
from livelaban.config import config_from_dict
from livelaban.effort.features import FeatureStream
from livelaban.effort.kinematics import Kinematics
from livelaban.effort.model import EffortModel
from livelaban.errors import InvariantError
from livelaban.segment.scorer import IncrementalScorer, ScoredFrame
from livelaban.stage import Stage
from livelaban.wiring import build_segmenter, chain_factory

N_SOURCE = 60 * 24  # the first 24 s of the demo (60 Hz): 720 model frames
OCCLUDED = slice(300, 330)  # source frames whose wrist is occluded in the NaN check (0.5 s: a long gap)


@pytest.fixture(scope="module")
def demo():
    rec = read_recording(DEMO)
    return rec, rec.positions[:N_SOURCE].astype(np.float32)


@pytest.fixture(scope="module")
def model(demo):
    rec, positions = demo
    mm = MarkerMap.from_names(rec.marker_names, preset="auto")
    nm = Normalizer(up_axis=rec.up_axis)
    points = np.stack([nm.apply(p) for p in mm.apply_all(positions[::2])])  # about 30 Hz is enough here
    return EffortModel.from_bytes(fitted_tiny_ensemble(points, seed=5))


@pytest.fixture(scope="module")
def cfg():
    # confidence 0.45: the tiny model rates every segment above 0.3, a flat histogram with no peak at all
    return config_from_dict({"scorer": {"max_shift": 1, "confidence": 0.45}, "peaks": {"min_peak": 4.0}})


@dataclass
class Case:
    """A stage, how to make it, its inputs, and what its outputs say about frames."""

    make: Callable[[], Any]
    inputs: list
    frame_of: Callable[[Any], int] | None = None  # the frame an output describes
    input_frame: Callable[[int], int] = lambda i: i  # the frame of input i, on the outputs' scale
    exact_lag: bool = False  # every output is exactly `lag` behind the input that made it
    nan_inputs: list | None = None  # the inputs with an occluded stretch
    is_nan: Callable[[Any], bool] | None = None  # an output that carries the occlusion
    is_finite: Callable[[Any], bool] | None = None  # an output of clean input


def _cases(demo, model, cfg) -> dict[str, Case]:
    rec, positions = demo
    mm = MarkerMap.from_names(rec.marker_names, preset="auto")
    occluded = positions.copy()
    wrist = list(mm.indices["wrist"])
    occluded[OCCLUDED, wrist] = np.nan
    times = [rec.time_of(k) for k in range(N_SOURCE)]
    mapped = [mm.apply(p) for p in positions]
    mapped_nan = [mm.apply(p) for p in occluded]
    rs = Resampler(source_rate_hz=rec.rate_hz)
    model_frames = [kp for t, p in zip(times, mapped) for kp in rs.process((t, p))] + rs.flush()
    rs.reset()
    model_frames_nan = [kp for t, p in zip(times, mapped_nan) for kp in rs.process((t, p))] + rs.flush()
    nm = Normalizer(up_axis=rec.up_axis)
    normal = [nm.apply(p) for _, p in model_frames]
    nm.reset()
    normal_nan = [nm.apply(p) for _, p in model_frames_nan]
    n_model = len(normal)
    scorer = IncrementalScorer(model=model, min_len=20, max_len=100, vote="hard", confidence=0.3)

    def features():
        return FeatureStream(select=model.feature_index, min_len=scorer.feature_min_len,
                             max_len=scorer.feature_max_len)

    fs = features()
    rows = [r for p in normal for r in fs.process(p)]
    fs.reset()
    rows_nan = [r for p in normal_nan for r in fs.process(p)]
    frames = [Frame(k, t, t, p) for k, (t, p) in enumerate(zip(times, positions))]
    frames_nan = [Frame(k, t, t, p) for k, (t, p) in enumerate(zip(times, occluded))]
    info = _info(rec)
    src_per_model = rec.rate_hz / 30.0
    nan_row = lambda out: bool(np.isnan(out).any())  # noqa: E731
    ok_row = lambda out: bool(np.isfinite(out).all())  # noqa: E731
    return {
        "marker_map": Case(lambda: MarkerMap.from_names(rec.marker_names, preset="auto"), list(positions),
                           nan_inputs=list(occluded), is_nan=nan_row, is_finite=ok_row),
        "resampler": Case(lambda: Resampler(source_rate_hz=rec.rate_hz), list(zip(times, mapped)),
                          frame_of=lambda out: out[0], input_frame=lambda i: int(i / src_per_model),
                          nan_inputs=list(zip(times, mapped_nan)), is_nan=lambda out: nan_row(out[1]),
                          is_finite=lambda out: ok_row(out[1])),
        "normalizer": Case(lambda: Normalizer(up_axis=rec.up_axis), [p for _, p in model_frames],
                           nan_inputs=[p for _, p in model_frames_nan], is_nan=nan_row, is_finite=ok_row),
        "kinematics": Case(Kinematics, normal, frame_of=lambda out: out[0], exact_lag=True,
                           nan_inputs=normal_nan, is_nan=lambda out: nan_row(out[1]),
                           is_finite=lambda out: ok_row(out[1])),
        "features": Case(features, normal, frame_of=lambda out: out[0], exact_lag=True, nan_inputs=normal_nan,
                         is_nan=lambda out: bool(np.isnan(out[1]).all(axis=1).all()),
                         is_finite=lambda out: bool(np.isfinite(out[1]).all())),
        "scorer": Case(lambda: IncrementalScorer(model=model, min_len=20, max_len=100, vote="hard",
                                                 confidence=0.3),
                       rows, frame_of=lambda out: out.end, input_frame=lambda i: rows[i][0], exact_lag=True,
                       nan_inputs=rows_nan, is_nan=lambda out: len(out.starts) == 0 and out.n_skipped > 0,
                       is_finite=lambda out: len(out.starts) == 81),
        "segmenter": Case(lambda: build_segmenter(cfg, model), list(enumerate(normal)),
                          frame_of=lambda ev: ev.frame if hasattr(ev, "frame") else ev.start,
                          nan_inputs=list(enumerate(normal_nan))),
        "chain": Case(lambda: chain_factory(cfg, model)(info), frames,
                      frame_of=lambda ev: ev.frame if hasattr(ev, "frame") else ev.start,
                      input_frame=lambda i: int(i / src_per_model), nan_inputs=frames_nan),
    } | {"_n_model": n_model}  # type: ignore[operator]


def _info(rec):
    return StreamInfo("0", tuple(rec.marker_names), rec.rate_hz, rec.up_axis, str(DEMO))


@pytest.fixture(scope="module")
def cases(demo, model, cfg):
    out = _cases(demo, model, cfg)
    out.pop("_n_model")
    return out


STAGES = ["marker_map", "resampler", "normalizer", "kinematics", "features", "scorer", "segmenter", "chain"]


def _same(a, b) -> bool:
    """Deep equality with NaN equal to NaN: arrays, tuples, lists, dataclasses (events, scored frames)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True)
    if isinstance(a, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, ScoredFrame):
        return all(_same(getattr(a, f), getattr(b, f)) for f in ("end", "starts", "ratings", "votes", "n_skipped"))
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if hasattr(a, "__dataclass_fields__"):
        return type(a) is type(b) and all(_same(getattr(a, f), getattr(b, f)) for f in a.__dataclass_fields__)
    return a == b


def _run(stage, inputs) -> list[list]:
    return [stage.process(x) for x in inputs]


@pytest.mark.parametrize("name", STAGES)
def test_is_a_stage(cases, name):
    stage = cases[name].make()
    assert isinstance(stage, Stage)
    assert isinstance(stage.lag, int) and stage.lag >= 0


@pytest.mark.parametrize("name", STAGES)
def test_reset_then_replay_gives_identical_outputs(cases, name):
    case = cases[name]
    stage = case.make()
    first = _run(stage, case.inputs) + [stage.flush()]
    assert sum(len(o) for o in first) > 0, "the stage gave no output at all: the check would be vacuous"
    stage.reset()
    again = _run(stage, case.inputs) + [stage.flush()]
    assert _same(first, again)


@pytest.mark.parametrize("name", STAGES)
def test_flush_drains_without_resetting(cases, name):
    case = cases[name]
    stage = case.make()
    half = len(case.inputs) // 2
    _run(stage, case.inputs[:half])
    stage.flush()
    assert stage.flush() == []  # drained: nothing left the second time
    if case.frame_of is None:  # a stage without frame numbers holds nothing: its state must stay
        fresh = case.make()
        fresh_out = _run(fresh, case.inputs[:half] + case.inputs[half:half + 50])[half:]
        assert _same(_run(stage, case.inputs[half:half + 50]), fresh_out)
        return
    # numbering goes on: an output after the flush describes a frame past what came before, never frame 0;
    # or, where flush ends the stream (the segmenter makes every bin final), more input is refused
    if name in ("segmenter", "chain"):
        with pytest.raises(InvariantError, match="after flush"):
            _run(stage, case.inputs[half:])
        assert stage.flush() == []
        return
    later = [o for outs in _run(stage, case.inputs[half:]) for o in outs]
    assert later, "no output after the flush: the check would be vacuous"
    assert min(case.frame_of(o) for o in later) >= case.input_frame(half) - 200 > 0


@pytest.mark.parametrize("name", STAGES)
def test_lag_is_what_the_outputs_show(cases, name):
    case = cases[name]
    if case.frame_of is None:
        assert case.make().lag == 0  # one output per input, at once
        return
    stage = case.make()
    gaps = []
    for i, x in enumerate(case.inputs):
        for out in stage.process(x):
            if name in ("segmenter", "chain"):
                if getattr(out, "status", "final") != "final" and not hasattr(out, "start"):
                    continue  # provisional boundaries have their own, shorter lag
                gaps.append(out.decided_at - case.frame_of(out))
            else:
                gaps.append(case.input_frame(i) - case.frame_of(out))
    assert gaps, "no output: the check would be vacuous"
    if name == "chain":  # the chain's own lag counts the resampler's frames too
        assert min(gaps) >= stage.segmenter.lag
        return
    if name == "resampler":  # holds a frame only across a gap, and at most `lag` frames
        assert 0 <= min(gaps) and max(gaps) <= stage.lag + 1  # + 1: input_frame rounds the 60 Hz input down
        return
    assert min(gaps) >= stage.lag
    if case.exact_lag:
        assert set(gaps) == {stage.lag}


@pytest.mark.parametrize("name", STAGES)
def test_pickle_round_trip_mid_stream(cases, name):
    case = cases[name]
    stage = case.make()
    half = len(case.inputs) // 2
    _run(stage, case.inputs[:half])
    clone = pickle.loads(pickle.dumps(stage))
    rest = _run(stage, case.inputs[half:]) + [stage.flush()]
    rest_clone = _run(clone, case.inputs[half:]) + [clone.flush()]
    assert sum(len(o) for o in rest) > 0
    assert _same(rest, rest_clone)


@pytest.mark.parametrize("name", STAGES)
def test_nan_input_as_the_policy_says(cases, name):
    case = cases[name]
    stage = case.make()
    outs = [o for outs in _run(stage, case.nan_inputs) for o in outs] + stage.flush()  # never raises
    assert outs
    if case.is_nan is None:  # segmenter and chain: the occlusion mutes votes; events still come
        clean = case.make()
        clean_outs = [o for outs in _run(clean, case.inputs) for o in outs] + clean.flush()
        assert not _same(outs, clean_outs)  # the occlusion changed what it decided ...
        assert any(case.frame_of(o) > 200 for o in outs)  # ... and it decides again after (occluded: 150-165)
        return
    flags = [case.is_nan(o) for o in outs]
    assert any(flags), "the occlusion left no trace in the outputs"
    last_nan = max(i for i, f in enumerate(flags) if f)
    assert any(case.is_finite(o) for o in outs[last_nan + 1:]), "no clean output after the occlusion"
