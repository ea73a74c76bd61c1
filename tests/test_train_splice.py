"""Spliced arm sessions (`livelaban.train.splice`, `livelaban train --spliced SHARE`): pieces of different
recordings, each stylised with a known Effort, joined without a hold and without a jump; the default build
unchanged (issue 13 item 3)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from livelaban.cli import main
from livelaban.errors import LivelabanError
from livelaban.train import miscut, pipeline
from livelaban.train.body import sample_performer
from livelaban.train.corpus import effort_level
from livelaban.train.export import shift_grid
from livelaban.train.realdata import Base
from livelaban.train.session import recording_points, session_points, transitions
from livelaban.train.settings import FULL, QUICK
from livelaban.train.splice import join, pick, recording_of, splice_session, spliced, spliced_points
from livelaban.train.stylise import synthetic_base

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason="../shared/data (real recordings) is absent")


def _bases(recordings: tuple[str, ...] = ("recA", "recB", "recC"), per: int = 3) -> list[Base]:
    """Neutral EMOTE strokes standing in for real pieces, `per` of each named recording."""
    performer = sample_performer(np.random.default_rng(3), index=0)
    out = []
    for r, name in enumerate(recordings):
        for k in range(per):
            pts = synthetic_base((4 * r + k) % 12, performer, np.random.default_rng([3, r, k]))
            out.append(Base(f"{name}.c3d:right:{10 * k}-{10 * k + len(pts) - 1}", pts))
    return out


def _ramp(n: int, start: float, step: float) -> np.ndarray:
    return (start + step * np.arange(n))[:, None, None] * np.ones((1, 2, 3))


def test_join_starts_each_stroke_where_the_last_one_is_and_ends_on_its_own():
    a, b = _ramp(30, 0.0, 0.01), _ramp(40, 5.0, -0.02)  # b starts 5 away from where a ends (0.29)
    out, starts, ends = join([a, b], overlaps=[4], blends=[10])
    assert starts == [0, 25] and ends == [29, 64] and len(out) == 65
    np.testing.assert_allclose(out[:25], a[:25])  # a alone before the overlap
    # through the overlap: a's rest of its movement plus b's own (both ramps: 0.01 - 0.02 per frame)
    np.testing.assert_allclose(out[25:30, 0, 0], a[25:30, 0, 0] + b[:5, 0, 0] - b[0, 0, 0])
    np.testing.assert_allclose(out[25 + 4 + 10 :], b[14:])  # b's own positions once the fade is over
    steps = np.abs(np.diff(out[:, 0, 0]))
    # no jump: the 4.71 between a's end and b's start is spread over the fade, the largest step b's own plus
    # the minimum-jerk fade's peak (1.875 * 4.71 / 10 frames), where butting b onto a would step 4.71 at once
    jump = abs(a[-1, 0, 0] - b[0, 0, 0])
    assert steps.max() <= 0.02 + 1.875 * jump / 10 + 1e-9 and steps.max() < 0.2 * jump
    with pytest.raises(ValueError, match="overlaps and blends"):
        join([a, b], overlaps=[], blends=[10])
    with pytest.raises(ValueError, match="do not fit"):
        join([a, b], overlaps=[4], blends=[36])  # the fade would outlast b


def test_pick_takes_the_next_piece_from_another_recording():
    names = [b.name for b in _bases()]
    rng = np.random.default_rng(0)
    seq = [pick(names, None, rng)]
    for _ in range(200):
        seq.append(pick(names, names[seq[-1]], rng))
    recs = [recording_of(names[i]) for i in seq]
    assert all(x != y for x, y in zip(recs, recs[1:]))
    assert set(seq) == set(range(len(names)))  # every piece is drawn
    one = [b.name for b in _bases(("solo",))]  # one recording: the same one again is all there is
    assert {pick(one, one[0], rng) for _ in range(50)} == {0, 1, 2}
    with pytest.raises(LivelabanError, match="none given"):
        pick([], None, rng)


def test_spliced_sessions_take_turns_with_flowing_ones():
    assert FULL.arm_spliced == QUICK.arm_spliced == 0.0
    assert not any(spliced(FULL, i) for i in range(FULL.miscut_sessions))
    for share, want in ((0.25, [0, 4]), (0.5, [0, 2, 4, 6]), (1.0, list(range(8)))):
        assert [i for i in range(8) if spliced(replace(FULL, arm_spliced=share), i)] == want
    both = replace(FULL, arm_spliced=0.5, arm_flowing=0.5)
    assert [i for i in range(8) if pipeline.flows(both, i)] == [1, 3, 5, 7]
    everything = replace(FULL, arm_spliced=1.0, arm_flowing=0.5)  # a spliced session does not also flow
    assert not any(pipeline.flows(everything, i) for i in range(8))


def test_a_spliced_session_is_seeded_labelled_and_joined_without_a_jump():
    bases = _bases()
    rec, trans, strokes = splice_session(bases, seed=5, duration_s=30.0)
    again = splice_session(bases, seed=5, duration_s=30.0)
    assert np.array_equal(rec.positions, again[0].positions) and trans == again[1] and strokes == again[2]
    other = splice_session(bases, seed=6, duration_s=30.0)[0]
    assert not np.array_equal(rec.positions[: len(other.positions)], other.positions[: len(rec.positions)])
    assert rec.rate_hz == 30.0 and rec.n_frames <= 30 * 30 and rec.meta["transitions"] == trans
    assert len(trans) == len(strokes) + 1 >= 8 and np.all(np.diff(trans) > 0)
    recs = [recording_of(s["base"]) for s in strokes]
    assert all(x != y for x, y in zip(recs, recs[1:]))
    assert {s["method"] for s in strokes} == {"warp", "dynamics"}
    for s in strokes:  # the label is the rating corpus's: one factor at its level, the others neutral
        lv = effort_level(s["efforts"])
        assert lv[s["factor"]] == s["level"] and all(lv[f] == 1 for f in range(4) if f != s["factor"])
    for prev, nxt, t in zip(strokes, strokes[1:], trans[1:-1]):  # no hold: each piece starts before the last ends
        assert 2 <= prev["end"] - nxt["start"] <= 8 and t == (prev["end"] + nxt["start"]) // 2
    points = recording_points(rec)
    wrist = np.linalg.norm(np.diff(points[:, 0], axis=0), axis=1) * 30.0  # arm lengths per second
    t = np.array(trans[1:-1])
    at_joins = np.abs(np.arange(len(wrist))[:, None] - t[None]).min(axis=1) <= 10
    # the joins move about as fast as the pieces themselves, and the wrist never jumps (butted pieces would
    # move it by the distance between two poses in one frame)
    assert np.percentile(wrist[at_joins], 95) < 1.5 * np.percentile(wrist[~at_joins], 95) and wrist.max() < 10.0
    # ... and it does not stop there: nine in ten frames near a join move faster than 0.05 arm lengths/s
    assert np.percentile(wrist[at_joins], 10) > 0.05
    with pytest.raises(LivelabanError, match="none given"):
        splice_session([], seed=0)


def test_the_arm_rows_come_from_spliced_sessions_only_when_asked(session_calls):
    """`arm_spliced` 0 (the default, the shipped model): the calls and rows of before; 1: the spliced session's
    gestures and mis-cut candidates, from the pieces given."""
    calls = session_calls  # (session id, keywords) of each call, still made
    s = replace(QUICK, miscut_sessions=2, miscut_per_session=10)
    shifts, union = shift_grid(1), np.arange(0, 40, 3)
    bases = _bases()
    sid = pipeline.SESSION_SEEDS

    def rows(i, points, t, strokes):
        return miscut.session_samples(points, t, strokes, shifts=shifts, select=union,
                                      rng=np.random.default_rng([0, 4, i]), boundary_error=s.boundary_error,
                                      n_miscut=s.miscut_per_session, gap=s.miscut_gap)

    held = []
    for i in range(2):
        points, bounds, strokes = session_points(sid + i, duration_s=s.session_s)
        held.append(rows(i, points, transitions(bounds), strokes))
    x, y = pipeline._session_rows(s, 0, shifts, union, "arm", bases)  # share 0: the pieces are not used
    assert calls == [(sid, {"duration_s": s.session_s}), (sid + 1, {"duration_s": s.session_s})]
    np.testing.assert_array_equal(x, np.concatenate([h[0] for h in held], axis=1))
    np.testing.assert_array_equal(y, np.concatenate([h[1] for h in held]))

    calls.clear()
    x, y = pipeline._session_rows(replace(s, arm_spliced=0.5), 0, shifts, union, "arm", bases)  # session 0
    assert calls == [(sid + 1, {"duration_s": s.session_s})]
    sp = rows(0, *spliced_points(bases, sid, duration_s=s.session_s))
    np.testing.assert_array_equal(x, np.concatenate([sp[0], held[1][0]], axis=1))
    np.testing.assert_array_equal(y, np.concatenate([sp[1], held[1][1]]))
    assert np.sum(sp[1][:, 0] != miscut.MISCUT) >= 5  # the spliced session's gestures, with their levels
    with pytest.raises(ValueError, match="real pieces to splice"):
        pipeline.train(quick=True, settings=replace(QUICK, arm_spliced=0.5))


def test_train_spliced_refuses_what_it_cannot_do(tmp_path, capsys):
    out = tmp_path / "x.onnx"
    for bad in (["--spliced", "1.5"], ["--spliced", "0.5", "--limb", "leg"]):
        assert main(["train", "--quick", *bad, "-o", str(out)]) == 2
        assert "--spliced takes the share in [0, 1]" in capsys.readouterr().err
    assert main(["train", "--quick", "--spliced", "0.5", "--data", str(tmp_path / "nowhere"), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--spliced needs the real recordings" in err and "nowhere" in err
    assert main(["train", "--quick", "--miscut-sessions", "-1", "-o", str(out)]) == 2
    assert "--miscut-sessions takes a count >= 0" in capsys.readouterr().err
    assert not out.exists()


@needs_data
def test_spliced_sessions_of_the_shared_recordings_never_use_86_01():
    from livelaban.train.realdata import real_arms, real_bases

    bases = real_bases(real_arms(DATA))
    points, trans, strokes = spliced_points(bases, 50_000, duration_s=40.0)
    recs = [recording_of(s["base"]) for s in strokes]
    assert not any(r.startswith("cmu86") for r in recs) and len(set(recs)) >= 3
    assert all(x != y for x, y in zip(recs, recs[1:]))
    assert np.isfinite(points).all() and len(trans) == len(strokes) + 1 >= 10


@needs_data
def test_train_spliced_flag(tmp_path):
    """`livelaban train --quick --spliced 0.5 --miscut-sessions 2`: one of the two arm sessions is spliced from
    the shared recordings, the report says so and checks the arm on sessions with holds and spliced ones apart."""
    out = tmp_path / "s.onnx"
    assert main(["train", "--quick", "--seed", "0", "--spliced", "0.5", "--miscut-sessions", "2", "--data", str(DATA),
                 "-o", str(out)]) == 0
    rep = json.loads((tmp_path / "s-report.json").read_text())
    assert rep["settings"]["arm_spliced"] == 0.5 and rep["settings"]["miscut_sessions"] == 2
    assert rep["spliced_sessions"] == [0]  # of the two sessions, the first is spliced, the second has holds
    assert [c.get("spliced", False) for c in rep["check_sessions"]] == [False, True]
    assert set(rep["check_auc"]) == {"holds", "spliced"} and "flowing_sessions" not in rep
    assert rep["spliced_from"]["pieces"] > 20 and not any("cmu86" in r for r in rep["spliced_from"]["recordings"])
    assert rep["n_session_rows"]["gestures"] >= 5
