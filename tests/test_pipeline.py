"""The whole live path: replay driver → marker map → resampler → normaliser → segmenter → sinks.

It must give what the offline path gives on the whole recording, send every boundary to a real OSC peer,
and keep running through NaN bursts, a silent source, and a dead OSC target, with the counts reported.
"""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from livelaban.drivers.base import open_driver
from livelaban.drivers.replay import ReplayDriver
from oscpeer import Dump, as_dumped, needs_oscdump
from tinymodel import DEMO, demo_setup

from livelaban.output.events import Boundary, Phrase, Segment, Status
from livelaban.output.osc import OscSink, encode
from livelaban.pipeline import Pipeline
from livelaban.segment.histogram import histogram_offline, segment_votes
from livelaban.segment.peaks import offline_peaks
from livelaban.segment.scorer import classify, score_offline
from livelaban.wiring import chain_factory

ROOT = Path(__file__).resolve().parents[1]
END_S = 24.0  # the first 24 s of the demo session: 720 model frames


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    return demo_setup(tmp_path_factory.mktemp("model"), end_s=END_S)


def _run(setup, url=None, sinks=(), driver=None, **kw):
    cfg = setup["cfg"]
    driver = driver or open_driver(url or f"replay:{DEMO}?speed=0&end_s={END_S}")
    with driver:
        pipe = Pipeline(driver, chain_factory(cfg, setup["model"], keep_trace=True), list(sinks), **kw)
        events = list(pipe.run())
    return pipe, events


def _finals(events):
    return [e for e in events if isinstance(e, Boundary) and e.status == "final"]


def test_streaming_pipeline_equals_offline_path(setup):
    pipe, events = _run(setup)
    (chain,) = pipe.chains.values()
    cfg = setup["cfg"]
    _, ratings = score_offline(setup["rows"], setup["model"], confidence=0.0)  # the start votes weigh start_weight
    keys = sorted(ratings)
    w = classify(np.stack([ratings[k] for k in keys]), vote=cfg.scorer.vote, confidence=cfg.scorer.confidence)
    starts, ends = [k[0] for k in keys], [k[1] for k in keys]
    full = histogram_offline(segment_votes(starts, ends, w, start_weight=1.0), len(setup["rows"]))
    np.testing.assert_array_equal(full, setup["hist"])  # the votes of the exhaustive search
    hist = histogram_offline(segment_votes(starts, ends, w, start_weight=cfg.scorer.start_weight), len(full))
    assert chain.n_model_frames == len(setup["points"])  # the resampler made the offline frames, no more
    np.testing.assert_array_equal(np.asarray(chain.segmenter.trace), hist)
    offline = offline_peaks(hist, cfg.peaks)  # the configured picker's offline reference
    assert [(b.frame, b.strength) for b in _finals(events)] == offline
    assert len(offline) >= 3
    assert classify(np.full((1, 4, 3), 0.9), vote="hard", confidence=cfg.scorer.confidence)[0] == 1.0
    segments = [e for e in events if isinstance(e, Segment)]
    assert len(segments) == len(offline) - 1
    for s in segments:  # mean Effort of the candidates inside; none fit inside a span shorter than 20 frames
        if s.end - s.start >= cfg.scorer.min_len + 2:
            assert np.isfinite(s.effort).all() and np.all(np.abs(s.effort) <= 1)
        elif s.end - s.start < cfg.scorer.min_len:
            assert np.isnan(s.effort).all()


def test_second_run_gives_identical_events(setup):
    _, first = _run(setup)
    _, second = _run(setup)
    assert repr(first) == repr(second)


@needs_oscdump
def test_oscdump_receives_every_boundary(setup):
    dump = Dump("udp")
    try:
        with OscSink([f"udp://127.0.0.1:{dump.port}"]) as sink:
            pipe, events = _run(setup, sinks=[sink], status_interval_s=0.05)
        sent = [e for e in events if isinstance(e, (Boundary, Segment, Phrase))]
        assert len(_finals(events)) >= 3
        got = dump.messages(len(sent) + 0, timeout_s=5.0) if sent else []
        got = [m for m in got if m[0] != "/livelaban/status"]
        while len(got) < len(sent):  # status messages interleave; read on until every event is in
            got += [m for m in dump.messages(1) if m[0] != "/livelaban/status"]
        assert got == [as_dumped(*encode(e)) for e in sent]
    finally:
        dump.close()


@needs_oscdump
def test_killed_osc_target_leaves_the_loop_running(setup):
    dump = Dump("udp")

    class KillAtFirstEvent:
        def send(self, event):
            if not isinstance(event, Status) and dump.proc.poll() is None:
                dump.close()

    with OscSink([f"udp://127.0.0.1:{dump.port}"]) as sink:
        pipe, events = _run(setup, sinks=[KillAtFirstEvent(), sink])
        counters = sink.counters[f"udp://127.0.0.1:{dump.port}"]
    assert len(_finals(events)) >= 3  # all boundaries still decided after the peer died
    assert counters["errors"] + counters["dropped"] >= 1  # the dead peer was noticed and counted
    assert pipe.counters["sink_errors"] == 0  # and never reached the loop as an exception


def test_nan_bursts_and_a_silent_source_keep_the_loop_running(setup):
    rec = setup["rec"]
    pos = rec.positions.copy()
    pos[300:330] = np.nan  # 0.3 s: bridged by the resampler
    pos[1000:1150, 5:7] = np.nan  # 1.5 s without the wrist markers: flagged, segments across it skipped
    times = np.array([rec.time_of(k) for k in range(rec.n_frames)])
    times[1500:] += 2.0  # the source stops for 2 s (0.5 s of wall clock at speed 4) then resumes
    gappy = dataclasses.replace(rec, positions=pos, times_s=times)
    statuses = []

    class Collect:
        def send(self, event):
            if isinstance(event, Status):
                statuses.append(event)

    driver = ReplayDriver("in-memory", recording=gappy, speed=4.0)
    pipe, events = _run(setup, driver=driver, sinks=[Collect()], status_interval_s=0.1, read_timeout_s=0.05)
    (chain,) = pipe.chains.values()
    # Status went on through the pause: some intervals saw no frame at all, the others the replay's 400 fps.
    assert min(st.fps for st in statuses) == 0.0 and max(st.fps for st in statuses) > 300
    assert pipe.counters["frames"] == rec.n_frames and pipe.counters["skipped"] == 0
    assert chain.segmenter.scorer.n_skipped > 0 and chain.segmenter.scorer.n_rated > 0
    assert chain.n_model_frames == len(setup["points"]) + 60  # the 2 s pause became 60 (NaN) model frames
    assert _finals(events)


class _WithBadFrames:
    """A real replay driver whose stream also carries, after its `at`-th frame, a frame of a performer it
    never announced and a frame of performer A with one marker too many: bad input, as a live rig sees it."""

    def __init__(self, driver, at: int):
        self.driver, self.at, self.n = driver, at, 0

    @property
    def streams(self):
        return self.driver.streams

    @property
    def counters(self):
        return self.driver.counters

    def __enter__(self):
        self.driver.__enter__()
        return self

    def __exit__(self, *exc):
        return self.driver.__exit__(*exc)

    def read(self, timeout_s):
        self.n += 1
        if self.n == self.at + 1:
            self._held = self.driver.read(timeout_s)
            return dataclasses.replace(self._held, performer="nobody")
        if self.n == self.at + 2:
            wide = np.vstack([self._held.positions, self._held.positions[:1]])
            return dataclasses.replace(self._held, performer="A", positions=wide)
        if self.n == self.at + 3:
            return self._held
        return self.driver.read(timeout_s)


def test_one_chain_per_performer_and_one_performers_failure_stops_no_other(setup):
    """Three performers in one stream: A and B move as the demo does, C's markers fit no preset. A and B each
    get their own chain and exactly the boundaries the single-performer run gives; C's chain cannot be built,
    which is counted for each of its frames; two bad frames are counted as skips; nothing stops the loop."""
    rec = setup["rec"]
    names = rec.marker_names
    both = np.concatenate([rec.positions, rec.positions, rec.positions[:, :2]], axis=1)
    multi = dataclasses.replace(
        rec, marker_names=(*(f"A:{n}" for n in names), *(f"B:{n}" for n in names), "C:hat", "C:shoe"),
        positions=both)
    driver = _WithBadFrames(ReplayDriver("in-memory", recording=multi, speed=0), at=3 * 700)
    pipe, events = _run(setup, driver=driver, status_interval_s=1e9)
    _, single = _run(setup)
    assert sorted(pipe.chains) == ["A", "B"]  # one chain per performer; C has none
    assert pipe.chains["A"] is not pipe.chains["B"] and pipe.chains["A"].segmenter is not pipe.chains["B"].segmenter
    n = rec.n_frames
    assert pipe.counters["frames"] == 3 * n + 2
    assert pipe.counters["chain_errors"] == n  # every frame of C, counted, none fatal
    assert pipe.counters["skipped"] == 2  # the unknown performer's frame and A's frame with a marker too many
    assert "no marker preset fits this stream" in pipe.errors[0] and "'hat', 'shoe'" in pipe.errors[0]

    want = repr([e for e in single if not isinstance(e, Status)])  # performer "0"
    for who in ("A", "B"):
        mine = [dataclasses.replace(e, performer="0") for e in events if not isinstance(e, Status) and e.performer == who]
        assert repr(mine) == want  # every boundary and segment, provisional and retracted ones too
        assert pipe.chains[who].n_model_frames == len(setup["points"])
    assert len(_finals(single)) >= 3


def test_a_source_restart_is_a_new_take_segmented_as_the_two_takes_apart(setup):
    """The source's clock goes back to 0 mid-stream (a restarted Motive): the first take is flushed, the chain
    starts again, and the final boundaries are those of the two takes each run on its own; nothing is skipped."""
    rec = setup["rec"]
    cut = 1200
    times = np.array([rec.time_of(k) for k in range(rec.n_frames)])
    times[cut:] -= times[cut]  # the second take's clock starts at 0 again
    restarted = dataclasses.replace(rec, times_s=times)
    first = dataclasses.replace(rec, positions=rec.positions[:cut])
    second = dataclasses.replace(rec, positions=rec.positions[cut:])
    pipe, events = _run(setup, driver=ReplayDriver("in-memory", recording=restarted, speed=0.0))
    apart = [_finals(_run(setup, driver=ReplayDriver("in-memory", recording=r, speed=0.0))[1]) for r in (first, second)]
    assert pipe.counters["restarts"] == 1 and pipe.counters["skipped"] == 0
    assert apart[0] and apart[1]
    assert [(b.frame, b.decided_at, b.strength) for b in _finals(events)] == [
        (b.frame, b.decided_at, b.strength) for b in apart[0] + apart[1]]
