"""Every limb votes: the limbs a stream has, their aligned model frames, and their votes summed by weight."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from livelaban.drivers.formats import read_recording
from tinymodel import DEMO, demo_setup, feature_rows, model_lag

from livelaban.capture.frame import Frame, StreamInfo
from livelaban.capture.limbs import LIMBS, Limb, LimbStreams, limb_overrides, map_limbs
from livelaban.capture.markers import MarkerMap
from livelaban.capture.normalize import Normalizer, normalize_offline
from livelaban.capture.resample import Resampler, resample_offline
from livelaban.config import config_from_dict
from livelaban.errors import ConfigError, MarkerMapError
from livelaban.output.events import Boundary
from livelaban.pipeline import Pipeline
from livelaban.segment.histogram import histogram_offline
from livelaban.segment.scorer import score_offline
from livelaban.wiring import build_segmenter, chain_factory

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
TENNIS = DATA / "c3d" / "ktk_kinematics_tennis_serve.c3d"
PYOMECA = DATA / "c3d" / "pyomeca_markers_analogs.c3d"
needs_data = pytest.mark.skipif(not TENNIS.exists(), reason="../shared/data (real recordings) is absent")


@needs_data
def test_a_full_body_capture_maps_all_four_limbs():
    rec = read_recording(TENNIS)
    maps, missing = map_limbs(rec.marker_names, limbs=LIMBS, preset="auto")
    assert [m.limb for m in maps] == list(LIMBS) and missing == []
    leg = maps[3]  # left leg: LANK, LKNE, LASI+LPSI, the four pelvis markers
    assert leg.sources["ankle"] == ("Derrick:LANK",) and leg.sources["hip"] == ("Derrick:LASI", "Derrick:LPSI")
    assert len(leg.sources["pelvis"]) == 4 and leg.mirrored


# Plug-in-Gait marker -> the Motive Baseline marker on the same landmark (WRA/WRB and WristOut/WristIn are
# the wrist's two sides, ASI/PSI and Waist*Front/Back the pelvis's); markers Baseline has no match for dropped.
_MOTIVE = {"STRN": "Chest", "C7": "BackTop", "ANK": "AnkleOut", "KNE": "KneeOut", "ELB": "ElbowOut",
           "SHO": "ShoulderTop", "WRA": "WristOut", "WRB": "WristIn", "TOE": "ToeOut", "THI": "Thigh",
           "TIB": "Shin", "UPA": "UArmHigh", "FIN": "HandOut"}


def _motive_name(pig: str) -> str | None:
    code = pig.split(":")[-1]
    if code in _MOTIVE:
        return "Skeleton:" + _MOTIVE[code]
    side, rest = code[0], code[1:]
    if rest in ("ASI", "PSI"):
        return f"Skeleton:Waist{side}{'Front' if rest == 'ASI' else 'Back'}"
    return f"Skeleton:{side}{_MOTIVE[rest]}" if side in "LR" and rest in _MOTIVE else None


@needs_data
def test_motive_baseline_labels_map_all_four_limbs_as_plug_in_gait_does():
    """The tennis serve's Plug-in-Gait markers relabelled as OptiTrack Motive's Baseline marker set names them
    (as NatNet streams them: the skeleton asset's name a prefix): every limb maps by the `motive` preset, and
    the legs' model frames are the Plug-in-Gait take's, number for number."""
    from livelaban.config import Config
    from livelaban.wiring import model_points

    rec = read_recording(TENNIS)
    keep = [i for i, n in enumerate(rec.marker_names) if _motive_name(n)]
    motive = dataclasses.replace(rec, marker_names=tuple(_motive_name(rec.marker_names[i]) for i in keep),
                                 positions=rec.positions[:, keep])
    assert "Skeleton:WaistRFront" in motive.marker_names and "Skeleton:LWristIn" in motive.marker_names
    maps, missing = map_limbs(motive.marker_names, limbs=LIMBS, preset="auto")
    assert missing == [] and {m.preset for m in maps} == {"motive"}
    right_arm, left_leg = maps[0].sources, maps[3].sources
    assert right_arm["wrist"] == ("Skeleton:RWristOut", "Skeleton:RWristIn") and right_arm["sternum"] == ("Skeleton:Chest",)
    assert left_leg["hip"] == ("Skeleton:WaistLFront", "Skeleton:WaistLBack") and len(left_leg["pelvis"]) == 4
    for side in ("right", "left"):
        np.testing.assert_array_equal(model_points(motive, Config(), side=side, kind="leg"),
                                      model_points(rec, Config(), side=side, kind="leg"))
        arm = model_points(motive, Config(), side=side)  # the sternum is STRN alone here, CLAV+STRN there
        assert np.isfinite(arm).all() and arm.shape == model_points(rec, Config(), side=side).shape


@needs_data
def test_a_single_arm_stream_has_fewer_voters_and_a_stream_of_no_limb_is_an_error_naming_its_markers():
    rec = read_recording(PYOMECA)
    maps, missing = map_limbs(rec.marker_names, limbs=LIMBS, preset="auto")
    assert [m.limb for m in maps] == ["right_arm"] and missing == ["left_arm", "right_leg", "left_leg"]
    with pytest.raises(MarkerMapError) as err:
        map_limbs(["boite:a", "boite:b", "Daphnee:T1"], limbs=LIMBS, preset="auto")
    text = str(err.value)
    assert "none of the limbs right_arm, left_arm, right_leg, left_leg" in text
    assert "'boite:a'" in text and "ankle needs" in text


def test_leg_presets_find_the_joints_of_bvh_asf_and_model_names():
    bvh = ["Hips", "LeftUpLeg", "LeftLeg", "LeftFoot", "RightUpLeg", "RightLeg", "RightFoot"]
    m = MarkerMap.from_names(bvh, side="left", kind="leg")
    assert (m.preset, m.sources["knee"], m.sources["pelvis"]) == ("bvh", ("LeftLeg",), ("LeftUpLeg", "RightUpLeg"))
    unity = ["Hips", "RightUpperLeg", "RightLowerLeg", "RightFoot", "LeftUpperLeg"]  # VMC's humanoid bones
    assert MarkerMap.from_names(unity, kind="leg").sources["knee"] == ("RightLowerLeg",)
    asf = ["root", "lhipjoint", "rhipjoint", "rfemur", "rtibia"]
    m = MarkerMap.from_names(asf, kind="leg")
    assert (m.preset, m.sources["ankle"], m.sources["hip"]) == ("cmu-asf", ("rtibia",), ("rhipjoint",))
    pos = np.arange(15, dtype=np.float32).reshape(5, 3)
    out = m.apply(pos)  # ankle = rtibia (row 4), pelvis = mean of the hip joints (rows 1, 2), centroid
    assert out[0].tolist() == pos[4].tolist() and out[3].tolist() == ((pos[1] + pos[2]) / 2).tolist()
    np.testing.assert_allclose(out[4], (pos[4] + pos[3] + pos[2]) / 3, rtol=1e-6)


def test_map_overrides_name_their_limb_and_plain_points_go_to_the_configured_side():
    over = {"wrist": ["A"], "left_arm.wrist": ["B"], "knee": ["C"]}
    assert limb_overrides(over, "right_arm", side="right") == {"wrist": ["A"]}
    assert limb_overrides(over, "left_arm", side="right") == {"wrist": ["B"]}
    assert limb_overrides(over, "right_leg", side="right") == {"knee": ["C"]}
    with pytest.raises(ConfigError, match="unknown point 'nose'"):
        limb_overrides({"nose": ["N"]}, "right_arm", side="right")
    with pytest.raises(ConfigError, match="markers.limbs: unknown limb 'trunk'"):
        config_from_dict({"markers": {"limbs": ["right_arm", "trunk"]}})
    with pytest.raises(ConfigError, match="markers.weights.left_leg"):
        config_from_dict({"markers": {"weights": {"left_leg": -1.0}}})


def _limb_streams(rec, limbs, max_gap_s=0.2):
    maps, _ = map_limbs(rec.marker_names, limbs=limbs, preset="auto")
    return LimbStreams([Limb(mm, Resampler(source_rate_hz=rec.rate_hz, max_gap_s=max_gap_s),
                             Normalizer(up_axis=rec.up_axis, mirror=mm.mirrored)) for mm in maps]), maps


def _offline(rec, mm, max_gap_s=0.2):
    times = np.array([rec.time_of(k) for k in range(rec.n_frames)])
    pts = resample_offline(times, mm.apply_all(rec.positions), rate_hz=30.0, max_gap_s=max_gap_s,
                           source_rate_hz=rec.rate_hz)
    return normalize_offline(pts, up_axis=rec.up_axis, mirror=mm.mirrored)


def test_limb_frames_stay_aligned_through_a_gap_and_equal_each_limbs_offline_chain():
    rec = read_recording(DEMO)
    n = int(12 * rec.rate_hz)
    pos = rec.positions[:n].copy()
    names = list(rec.marker_names)
    pos[300:315, names.index("LWRA")] = np.nan  # 0.15 s: bridged, the left arm holds its frames back meanwhile
    pos[300:315, names.index("LWRB")] = np.nan
    pos[600:900, names.index("RELB")] = np.nan  # 3 s: the right arm is NaN there
    rec = dataclasses.replace(rec, positions=pos)
    streams, maps = _limb_streams(rec, ["right_arm", "left_arm"])
    out = [item for k in range(n) for item in streams.process((rec.time_of(k), pos[k]))] + streams.flush()
    assert [k for k, _ in out] == list(range(len(out)))
    got = np.stack([p for _, p in out])  # [frames, 2, 5, 3]
    for i, mm in enumerate(maps):
        ref = _offline(rec, mm)
        assert got.shape[0] == len(ref)
        np.testing.assert_array_equal(got[:, i], ref)
    # the right elbow (and so its centroid) is NaN in the long gap, the left arm is whole
    assert np.isnan(got[200:260, 0, [1, 4]]).all() and np.isfinite(got[200:260, 1]).all()


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return demo_setup(tmp_path_factory.mktemp("limbs"))


@pytest.fixture(scope="module")
def both_arms(tiny):
    """The demo's two arms through `LimbStreams`, `[frames, 2, 5, 3]`, and each arm's offline ratings."""
    rec, cfg, model = tiny["rec"], tiny["cfg"], tiny["model"]
    streams, maps = _limb_streams(rec, ["right_arm", "left_arm"])
    out = [item for k in range(rec.n_frames) for item in streams.process((rec.time_of(k), rec.positions[k]))]
    points = np.stack([p for _, p in out + streams.flush()])
    rated = []
    for i in range(2):
        rows = feature_rows(points[:, i], model.feature_index, min_len=18, max_len=102)[:-model_lag(points)]
        rated.append((score_offline(rows, model, confidence=cfg.scorer.confidence)[1], len(rows)))
    return points, rated


def _votes_offline(points, rated, tiny, weight, min_extent=0.0):
    """One limb's votes from its offline ratings, weighted, with the min_extent rule applied by hand."""
    cfg = tiny["cfg"]
    ratings, n = rated
    votes = []
    for (s, e), r in ratings.items():
        if r.max(axis=1).min() < cfg.scorer.confidence:
            continue
        span = points[max(e - 100 - 1, 0):e + 1 + 1, 0]  # the frames the segments ending at e read (m = 1)
        span = span[np.isfinite(span).all(axis=1)]
        if min_extent > 0 and not np.linalg.norm(span.max(axis=0) - span.min(axis=0)) >= min_extent:
            continue
        votes += [(s, weight), (e, weight)]
    return votes, n


@pytest.mark.parametrize("min_extent", [0.0, 0.3])
def test_two_limbs_vote_into_one_histogram_by_weight_as_offline(tiny, both_arms, min_extent):
    points, rated = both_arms
    cfg = dataclasses.replace(tiny["cfg"], markers=dataclasses.replace(tiny["cfg"].markers, weights={"left_arm": 0.5}),
                              scorer=dataclasses.replace(tiny["cfg"].scorer, min_extent=min_extent))
    seg = build_segmenter(cfg, tiny["model"], keep_trace=True, limbs=("right_arm", "left_arm"))
    for k, p in enumerate(points):
        seg.process((k, p))
    seg.flush()
    right, n = _votes_offline(points[:, 0], rated[0], tiny, 1.0, min_extent)
    left, _ = _votes_offline(points[:, 1], rated[1], tiny, 0.5, min_extent)
    ref = histogram_offline(right + left, n)
    np.testing.assert_allclose(np.asarray(seg.trace)[:n], ref[:len(seg.trace)], atol=1e-9)
    if min_extent:  # the resting left arm spans a few millimetres: it casts no vote at all
        assert left == [] and right != []
    else:
        assert left != []


def test_an_occluded_limb_stops_voting_and_resumes(tiny, both_arms):
    points = both_arms[0].copy()
    points[200:350, 0] = np.nan  # the right arm gone for 5 s
    cfg = tiny["cfg"]
    seg = build_segmenter(cfg, tiny["model"], limbs=("right_arm", "left_arm"))
    voted: dict[str, list[int]] = {"right_arm": [], "left_arm": []}
    score = seg._score

    def spy(end, rows):  # what each limb's vote scorer gave, frame by frame
        out = score(end, rows)
        for i, v in enumerate(seg.voters):
            voted[v.name] += [f for f, _ in out[i, False].votes]
        return out

    seg._score = spy  # type: ignore[method-assign]
    for k, p in enumerate(points):
        seg.process((k, p))
    right = np.array(voted["right_arm"])
    assert right.size and not ((right > 200) & (right < 350)).any()  # no segment touching the gap votes
    assert (right > 350).any() and (right < 200).any()  # before and after it votes
    assert np.array(voted["left_arm"]).size


def test_limbs_of_one_model_scored_together_give_what_each_scored_alone_gives(tiny, both_arms):
    points = both_arms[0].copy()
    points[200:260, 1] = np.nan  # the left arm occluded for 2 s: the two limbs rate different segments there
    limbs = ("right_arm", "left_arm")
    together = build_segmenter(tiny["cfg"], tiny["model"], keep_trace=True, limbs=limbs)
    alone = build_segmenter(tiny["cfg"], tiny["model"], keep_trace=True, limbs=limbs)
    assert together._groups == [[(0, False), (1, False)]]  # one model: the arms' scorers together
    alone._groups = [[(0, False)], [(1, False)]]  # a model call per limb, as before score_together
    events = [[e for k, p in enumerate(points) for e in seg.process((k, p))] + seg.flush() for seg in (together, alone)]
    assert together.trace == alone.trace and len(together.trace) > 600 and max(together.trace) > 1
    assert events[0] == events[1] and sum(isinstance(e, Boundary) for e in events[0]) >= 5
    assert [v.scorer.n_rated for v in together.voters] == [v.scorer.n_rated for v in alone.voters]


def test_the_chain_says_once_which_limbs_vote(tiny):
    cfg = dataclasses.replace(tiny["cfg"], markers=dataclasses.replace(tiny["cfg"].markers, limbs=list(LIMBS)))
    rec = tiny["rec"]
    info = StreamInfo("p1", tuple(rec.marker_names), rec.rate_hz, rec.up_axis)

    class Two:  # a driver with two performers' streams, the demo arms each
        streams = {"p1": info, "p2": dataclasses.replace(info, performer="p2")}
        counters: dict = {}

        def __init__(self):
            self.frames = [Frame(k, rec.time_of(k), 0.0, rec.positions[k], who) for k in range(300) for who in ("p1", "p2")]

        def read(self, timeout):
            from livelaban.errors import EndOfStream
            if not self.frames:
                raise EndOfStream("end")
            return self.frames.pop(0)

    pipe = Pipeline(Two(), chain_factory(cfg, tiny["model"]), [], status_interval_s=1e9)
    events = list(pipe.run())
    assert pipe.notes == [
        "performer 'p1': fewer voters: watching right_arm, left_arm; no model for right_leg, left_leg",
        "performer 'p2': fewer voters: watching right_arm, left_arm; no model for right_leg, left_leg",
    ]
    assert pipe.chains["p1"].limbs.names == ("right_arm", "left_arm")
    assert any(isinstance(e, Boundary) for e in events)


def test_vmc_bones_map_all_four_limbs():
    from livelaban.drivers.vmc_skeleton import HUMAN_BONES

    maps, missing = map_limbs(HUMAN_BONES, limbs=LIMBS, preset="auto")
    assert missing == [] and {m.preset for m in maps} == {"bvh"}
    left_leg = maps[3].sources
    assert (left_leg["ankle"], left_leg["knee"], left_leg["hip"]) == (("LeftFoot",), ("LeftLowerLeg",), ("LeftUpperLeg",))
    assert left_leg["pelvis"] == ("LeftUpperLeg", "RightUpperLeg")
