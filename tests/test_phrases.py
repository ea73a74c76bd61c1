"""The phrase level: whole-body descriptor, online phrase picker against its offline reference, the chain."""

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest
from tinymodel import demo_setup

from livelaban.capture.frame import Frame
from livelaban.config import config_from_dict
from livelaban.errors import ConfigError, InvariantError
from livelaban.output.events import Boundary, Phrase, Segment
from livelaban.segment.phrases import (
    PhrasePicker,
    PhraseSettings,
    novelty,
    pick_phrases_offline,
)
from livelaban.segment.wholebody import (
    N_COLUMNS,
    BodyDescriptor,
    CloudSampler,
    describe_offline,
)
from livelaban.wiring import build_phrase_level, chain_factory

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from bench.phrase_sessions import RATE_HZ, SHARED, make_sessions  # noqa: E402

needs_shared = pytest.mark.skipif(not (SHARED / "bvh").exists(), reason=f"{SHARED} (real recordings) is absent")


@pytest.fixture(scope="module")
def session():
    sessions = make_sessions(3, n_sessions=1)
    if not sessions:
        pytest.skip(f"{SHARED}: fewer than two usable recordings")
    sess = sessions[0]
    sampler = CloudSampler(rate_hz=30.0)
    clouds = np.array([c for i, p in enumerate(sess.positions) for _, c in sampler.process((i / RATE_HZ, p))])
    return sess, clouds


def _online(rows, settings, gestures=(), settled=None):
    """The picker fed frame by frame: gestures (frame, known at) and settled[k] told before frame k."""
    pk = PhrasePicker(settings, snap_to_gestures=settled is not None)
    out = []
    for k, row in enumerate(rows):
        for g, known in gestures:
            if known == k:
                pk.gesture(g)
        if settled is not None:
            pk.settle(settled[k])
        out += pk.process((k, row))
    return out + pk.flush()


@needs_shared
def test_descriptor_ignores_marker_order_and_heading(session):
    _, clouds = session
    rows = describe_offline(clouds)
    rng = np.random.default_rng(0)
    a = 1.1
    rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    moved = clouds[:, rng.permutation(clouds.shape[1])] @ rot.T + np.array([3.0, -2.0, 0.0])
    np.testing.assert_allclose(describe_offline(moved), rows, rtol=1e-6, atol=1e-6)
    assert rows.shape == (len(clouds), N_COLUMNS) and np.isfinite(rows[3:]).all()
    # a standing body: its centroid about a body size above the floor; speeds of a few body sizes per s at most
    assert 0.5 < np.median(rows[:, 0]) < 3.0 and np.nanmax(rows[:, 5]) < 20


@needs_shared
def test_phrases_fall_on_the_joins_of_a_spliced_session(session):
    sess, clouds = session
    rows = describe_offline(clouds)
    finals = [p.frame for p in pick_phrases_offline(rows, PhraseSettings(window=60, threshold=0.5, radius=60))
              if p.status == "final"]
    truth = [t * 30 for t in sess.truth_s]
    hits = sum(any(abs(f - t) <= 15 for f in finals) for t in truth)
    assert hits >= len(truth) - 1, (finals, truth)
    assert len(finals) <= len(truth) + 2


@needs_shared
def test_online_equals_offline_with_and_without_gestures(session):
    _, clouds = session
    rows = describe_offline(clouds)
    settings = PhraseSettings(window=45, threshold=0.5, radius=30, min_gap=60, snap=15)
    assert _online(rows, settings) == pick_phrases_offline(rows, settings)
    # gesture boundaries every ~1.3 s, each known 190 frames later, so the gesture level has settled 190 back
    rng = np.random.default_rng(1)
    g = np.cumsum(rng.integers(25, 55, size=200))
    g = g[g < len(rows)]
    gestures = [(int(f), int(min(f + 190, len(rows) - 1))) for f in g]
    settled = [k - 190 for k in range(len(rows))]
    online = _online(rows, settings, gestures, settled)
    assert online == pick_phrases_offline(rows, settings, gestures=gestures, settled=settled)
    prov = [p for p in online if p.status == "provisional"]
    fin = [p for p in online if p.status == "final"]
    assert len(prov) == len(fin) >= 3
    assert [p.index for p in fin] == list(range(1, len(fin) + 1))
    for p, f in zip(prov, fin):
        assert abs(f.frame - p.frame) <= settings.snap and f.decided_at >= p.decided_at
        assert f.frame in set(g.tolist()) or not any(abs(x - p.frame) <= settings.snap for x in g)
        assert p.decided_at == p.frame + settings.window - 1 + settings.radius or p.decided_at == len(rows) - 1


@needs_shared
def test_an_occluded_body_for_seconds_does_not_crash_and_phrases_go_on(session):
    _, clouds = session
    gone = clouds.copy()
    gone[300:420] = np.nan  # 4 s with no marker at all
    gone[500:560, :9] = np.nan  # 2 s with only 3 markers left
    rows = describe_offline(gone)
    assert np.isnan(rows[300:420]).all() and np.isfinite(rows[430]).all()
    settings = PhraseSettings(window=60, threshold=0.5, radius=60)
    online = _online(rows, settings)
    assert online == pick_phrases_offline(rows, settings)
    assert any(p.frame > 600 for p in online if p.status == "final")
    assert novelty(np.full((10, N_COLUMNS), np.nan), rows[:10]) != novelty(rows[:10], rows[10:20])


def test_picker_contract_and_settings():
    with pytest.raises(ConfigError, match="phrases.window"):
        PhraseSettings(window=1)
    with pytest.raises(ConfigError, match="phrases.min_gap"):  # checked where the chain is built
        build_phrase_level(config_from_dict({"phrases": {"min_gap": 0}}), "z")
    pk = PhrasePicker(PhraseSettings(window=5, radius=2))
    pk.process((0, np.zeros(N_COLUMNS)))
    with pytest.raises(InvariantError):
        pk.process((2, np.zeros(N_COLUMNS)))
    with pytest.raises(InvariantError):
        pk.process((1, np.zeros(3)))
    assert pk.lag == 6
    bd = BodyDescriptor()
    assert np.isnan(bd.process(np.full((4, 3), np.nan))[0]).all()


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return demo_setup(tmp_path_factory.mktemp("model"), end_s=40.0)


def _run_chain(tiny, positions, *, phrases=None):
    rec = tiny["rec"]
    cfg = tiny["cfg"]
    if phrases:
        cfg = dataclasses.replace(cfg, phrases=dataclasses.replace(cfg.phrases, **phrases))
    chain = chain_factory(cfg, tiny["model"])(rec.info())
    log = {"gestures": [], "settled": [], "rows": []}
    pk = chain.phrases
    orig_gesture, orig_process = pk.gesture, pk.process
    state = {"k": 0}

    def gesture(frame):
        log["gestures"].append((frame, state["k"]))
        orig_gesture(frame)

    def process(item):
        log["settled"].append(pk._gesture_settled)
        log["rows"].append(item[1])
        state["k"] = item[0] + 1
        return orig_process(item)

    pk.gesture, pk.process = gesture, process
    events = []
    for i, p in enumerate(positions):
        events += chain.process(Frame(i, rec.time_of(i), 0.0, p))
    events += chain.flush()
    return chain, events, log


def test_chain_segments_carry_their_phrase_and_the_picker_equals_its_offline_reference(tiny):
    rec = tiny["rec"]
    chain, events, log = _run_chain(tiny, rec.positions, phrases={"window": 30, "radius": 15, "min_gap": 45,
                                                                   "threshold": 0.3})
    phrases = [e for e in events if isinstance(e, Phrase)]
    finals = [e for e in phrases if e.status == "final"]
    gesture = [e.frame for e in events if isinstance(e, Boundary) and e.status == "final"]
    segments = [e for e in events if isinstance(e, Segment)]
    assert len(finals) >= 2 and len(segments) >= 3
    for s in segments:
        assert s.phrase == sum(f.frame <= s.start for f in finals)
    assert any(f.frame in gesture for f in finals)
    rows = np.array(log["rows"])
    # what the picker knew at each frame; the last frames knew everything (the gesture level flushed)
    settled = log["settled"]
    gestures = [(g, min(k, len(rows) - 1)) for g, k in log["gestures"]]
    offline = pick_phrases_offline(rows, chain.phrases.settings, gestures=gestures, settled=settled,
                                   rate_hz=30.0)
    shift = rec.time_of(0)
    assert [dataclasses.replace(p, t_s=round(p.t_s - shift, 9)) for p in phrases] == \
        [dataclasses.replace(p, t_s=round(p.t_s, 9)) for p in offline]


def test_chain_survives_a_performer_occluded_for_seconds(tiny):
    rec = tiny["rec"]
    pos = rec.positions.copy()
    n = int(rec.rate_hz * 3)
    pos[300:300 + n] = np.nan
    _, events, _ = _run_chain(tiny, pos, phrases={"window": 30, "radius": 15, "threshold": 0.3})
    assert any(isinstance(e, Segment) for e in events)
    assert all(not isinstance(e, Phrase) or np.isfinite(e.strength) for e in events)
