"""The shared real recordings at training time: their arms as the live chain sees them, the base motions cut
from them, and the Effort model against the descriptors on them (livelaban.train.realdata)."""

from pathlib import Path

import numpy as np
import pytest
from livelaban.drivers.formats import read_recording

from livelaban.config import Config
from livelaban.train.realdata import (
    CHECKS,
    descriptor_check,
    movement_pieces,
    real_arms,
    real_bases,
    scan_arms,
)
from livelaban.wiring import load_model, model_points

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
TENNIS = "c3d/ktk_kinematics_tennis_serve.c3d"
PYOMECA = "c3d/pyomeca_markers_analogs.c3d"
pytestmark = pytest.mark.skipif(not DATA.is_dir(), reason="../shared/data (real recordings) is absent")


@pytest.fixture(scope="module")
def scan():
    return scan_arms(DATA)


@pytest.fixture(scope="module")
def arms(scan):
    return scan[0]


@pytest.fixture(scope="module")
def bases(arms):
    return real_bases(arms)


@pytest.fixture(scope="module")
def check(arms):
    return descriptor_check([a for a in arms if a.name in (TENNIS, PYOMECA)], load_model(Config()))


def test_the_loader_finds_every_arm_the_recordings_map_and_names_what_it_skips(scan):
    arms, skipped = scan
    assert [(a.name, a.side) for a in arms] == [
        ("bvh/bvhpython_test_mocapbank.bvh", "left"), ("bvh/bvhpython_test_mocapbank.bvh", "right"),
        ("bvh/pymo_AV_8Walk_Meredith_HVHA_Rep1.bvh", "left"), ("bvh/pymo_AV_8Walk_Meredith_HVHA_Rep1.bvh", "right"),
        ("c3d/ktk_kinematics_racing_full.c3d", "right"),
        (TENNIS, "left"), (TENNIS, "right"),
        (PYOMECA, "right"),
        ("trc/pyomeca_markers.trc", "right"),
    ]  # cmu86 (the segmentation check take) is left out by default
    assert dict(skipped) == {
        "c3d/c3dorg_Sample01_Eb015pi.c3d": "its marker names map no arm",  # lower body only
        "c3d/c3dorg_Sample01_Eb015pr.c3d": "its marker names map no arm",
        "c3d/ktk_c3d_sample_BTS.c3d": "its marker names map no arm",
        "c3d/ktk_kinematics_racing_full.c3d:left": "its marker names map no left arm",
        f"{PYOMECA}:left": "its marker names map no left arm",
        "trc/pyomeca_markers.trc:left": "its marker names map no left arm",
    }


def test_an_arm_is_the_live_chains_model_frames_at_30_hz_in_arm_lengths(arms):
    tennis = {a.side: a for a in arms if a.name == TENNIS}
    assert set(tennis) == {"left", "right"}
    rec = read_recording(DATA / TENNIS)
    for side, arm in tennis.items():
        assert arm.points.dtype == np.float32 and arm.points.shape == (655, 5, 3)  # 1092 frames at 50 Hz
        np.testing.assert_array_equal(arm.points, model_points(rec, Config(), side=side))
        p = arm.points.astype(np.float64)
        arm_length = np.linalg.norm(p[:, 2] - p[:, 1], axis=1) + np.linalg.norm(p[:, 1] - p[:, 0], axis=1)
        assert np.median(arm_length) == pytest.approx(1.0, abs=0.01)
        assert np.abs(p[:, 3]).max() < 1e-5  # the sternum is the origin
    assert not np.allclose(tennis["left"].points, tennis["right"].points)


def test_exclude_names_folders_and_cmu_86_01_gives_both_arms():
    names = {(a.name, a.side) for a in real_arms(DATA, exclude=("c3d", "bvh", "trc"))}
    assert names == {("cmu86/86_01.amc", "left"), ("cmu86/86_01.amc", "right")}


def test_bases_obey_their_contract_and_come_from_their_arms(arms, bases):
    frames = {(a.name, a.side): a.points for a in arms}
    assert len({b.name for b in bases}) == len(bases)
    for b in bases:
        assert b.points.dtype == np.float64 and b.points.shape[1:] == (4, 3)
        assert 24 <= len(b.points) <= 96 and np.isfinite(b.points).all()
        assert np.linalg.norm(np.diff(b.points[:, 0], axis=0), axis=1).sum() >= 0.3
        name, side, span = b.name.rsplit(":", 2)
        s, e = map(int, span.split("-"))
        np.testing.assert_array_equal(b.points, frames[name, side][s : e + 1, :4])
    per_arm: dict[str, int] = {}
    for b in bases:
        key = b.name.rsplit(":", 1)[0]
        per_arm[key] = per_arm.get(key, 0) + 1
    assert per_arm[f"{TENNIS}:left"] >= 12 and per_arm[f"{TENNIS}:right"] >= 12  # 16 and 17 when written
    assert per_arm[f"{PYOMECA}:right"] >= 3  # 4: a box lifted
    assert "c3d/ktk_kinematics_racing_full.c3d:right" not in per_arm  # 19 finite frames of 300
    assert "trc/pyomeca_markers.trc:right" not in per_arm  # 28 frames: too little motion for a piece
    again = real_bases(arms)
    assert [b.name for b in again] == [b.name for b in bases]
    assert all(np.array_equal(x.points, y.points) for x, y in zip(again, bases))


def test_pieces_take_their_lengths_and_never_cross_an_occlusion(arms):
    wrist = next(a for a in arms if a.name == TENNIS and a.side == "right").points[:, 0].copy()
    pieces = movement_pieces(wrist, min_frames=21, max_frames=101)
    assert len(pieces) >= 12 and all(21 <= e - s + 1 <= 101 for s, e in pieces)
    wrist[300:310] = np.nan
    assert all(e < 300 or s >= 310 for s, e in movement_pieces(wrist))
    with pytest.raises(ValueError, match="min_frames"):
        movement_pieces(wrist, min_frames=30, max_frames=40)


def test_the_descriptor_check_rates_real_segments(check):
    assert check["n_segments"] >= 30 and check["n_unrated"] == 0 and check["n_undescribed"] == 0
    assert set(check["pooled"]) == set(CHECKS)
    for r in check["pooled"].values():
        assert r["n"] == check["n_segments"] and np.isfinite(r["rho"]) and -1 <= r["rho"] <= 1
    # the shipped model on these 37 pieces: Space +0.70, Time +0.34 (Weight +0.16, Flow +0.19): it ranks them
    # as the descriptors do for Space and Time, its two strongest here
    assert check["pooled"]["space"]["rho"] > 0.5 and check["pooled"]["time"]["rho"] > 0.2
    assert list(check["per_recording"]) == [TENNIS]  # the box lift has fewer than 8 segments
    tennis = check["per_recording"][TENNIS]
    assert tennis["n"] >= 30 and all(np.isfinite(v) for v in tennis["rho"].values())
