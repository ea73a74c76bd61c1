from pathlib import Path

import numpy as np
import pytest
from livelaban.drivers.formats import read_recording

from livelaban.capture.markers import MarkerMap
from livelaban.capture.normalize import Normalizer, normalize_offline
from livelaban.errors import BadFrame, ConfigError

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def load(rel: str) -> tuple[list[str], np.ndarray, str]:
    """Marker names, `[n, n_markers, 3]` float32 metres and the up axis of a shared file."""
    path = DATA / rel
    if not path.is_file():
        pytest.skip(f"shared data file {path} is absent")
    rec = read_recording(path)
    return list(rec.marker_names), rec.positions, rec.up_axis


def mapped(rel: str, **kw) -> tuple[np.ndarray, str]:
    names, pos, up = load(rel)
    return MarkerMap.from_names(names, **kw).apply_all(pos), up


def stream(norm: Normalizer, pts: np.ndarray) -> np.ndarray:
    return np.stack([norm.apply(p) for p in pts])


def yaw_shift_scale(pts: np.ndarray, up: str, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    a = rng.uniform(-np.pi, np.pi)
    c, s = np.cos(a), np.sin(a)
    axes = [i for i in range(3) if i != "xyz".index(up)]
    rot = np.eye(3)
    rot[np.ix_(axes, axes)] = [[c, -s], [s, c]]
    return (pts.astype(np.float64) @ rot.T * rng.uniform(0.5, 2.0) + rng.uniform(-3, 3, 3)).astype(np.float32)


def z_up_to_y_up(pts: np.ndarray) -> np.ndarray:
    """The same right-handed scene with Y up: (x, y, z) -> (x, z, -y)."""
    return np.stack([pts[..., 0], pts[..., 2], -pts[..., 1]], axis=-1)


FILES = ["c3d/ktk_kinematics_tennis_serve.c3d", "c3d/pyomeca_markers_analogs.c3d",
         "c3d/ktk_kinematics_racing_full.c3d", "bvh/bvhpython_test_mocapbank.bvh",
         "bvh/pymo_AV_8Walk_Meredith_HVHA_Rep1.bvh", "cmu86/86_01.amc"]  # fmt: skip


@pytest.mark.parametrize("rel", FILES, ids=[f.split("/")[1] for f in FILES])
def test_streaming_equals_offline_and_reset(rel):
    pts, up = mapped(rel)
    for kw in ({}, {"scale_frames": 1}, {"scale_frames": 97, "mirror": True}):
        norm = Normalizer(up_axis=up, **kw)
        online = stream(norm, pts)
        offline = normalize_offline(pts, up_axis=up, **kw)
        np.testing.assert_allclose(online, offline, rtol=0, atol=1e-6)
        assert (np.isnan(online) == np.isnan(offline)).all()
        norm.reset()
        np.testing.assert_array_equal(stream(norm, pts), online)


@pytest.mark.parametrize("rel", ["c3d/ktk_kinematics_tennis_serve.c3d", "bvh/bvhpython_test_mocapbank.bvh"])
def test_yaw_translation_scale_and_up_axis_do_not_matter(rel):
    pts, up = mapped(rel)
    ref = normalize_offline(pts, up_axis=up)
    for seed in range(3):
        moved = yaw_shift_scale(pts, up, seed)
        np.testing.assert_allclose(normalize_offline(moved, up_axis=up), ref, atol=2e-5)
        if up == "z":  # the same take seen by a Y-up system
            other = z_up_to_y_up(moved)
            np.testing.assert_allclose(stream(Normalizer(up_axis="y"), other), ref, atol=2e-5)
        else:  # and a Y-up take seen by a Z-up system: (x, y, z) -> (x, -z, y)
            other = np.stack([moved[..., 0], -moved[..., 2], moved[..., 1]], axis=-1)
            np.testing.assert_allclose(stream(Normalizer(up_axis="z"), other), ref, atol=2e-5)


def test_units_and_axes_on_the_tennis_serve():
    names, pos, up = load("c3d/ktk_kinematics_tennis_serve.c3d")
    out = stream(Normalizer(up_axis=up), MarkerMap.from_names(names).apply_all(pos))
    assert np.abs(out[:, 3]).max() == 0  # the sternum is the origin
    arm = np.linalg.norm(out[:, 2] - out[:, 1], axis=1) + np.linalg.norm(out[:, 1] - out[:, 0], axis=1)
    assert abs(np.mean(arm) - 1.0) < 0.02 and np.std(arm) < 0.1  # the unit is the arm length
    assert np.median(out[:, 2, 0]) > 0.2 and np.median(out[:, 2, 1]) > 0  # shoulder: right, up
    # C7 is behind the sternum and above it; LSHO is on the performer's left
    back = MarkerMap.from_names(names, overrides={"wrist": ["C7"], "elbow": ["LSHO"]}).apply_all(pos)
    nb = stream(Normalizer(up_axis=up), back)
    assert np.median(nb[:, 0, 2]) < -0.1 and np.median(nb[:, 0, 1]) > 0
    assert np.median(nb[:, 1, 0]) < -0.2
    # the left arm, mirrored: its shoulder lands on +x, and C7 stays behind
    left = MarkerMap.from_names(names, side="left", overrides={"wrist": ["C7"], "elbow": ["RSHO"]})
    nl = stream(Normalizer(up_axis=up, mirror=left.mirrored), left.apply_all(pos))
    assert np.median(nl[:, 2, 0]) > 0.2 and np.median(nl[:, 0, 2]) < -0.1 and np.median(nl[:, 1, 0]) < -0.1


def test_forward_is_forward_in_a_y_up_rig():
    names, pos, up = load("bvh/bvhpython_test_mocapbank.bvh")
    assert up == "y"
    m = MarkerMap.from_names(names, overrides={"wrist": ["RightAnkle_End"], "elbow": ["RightAnkle"]})
    out = stream(Normalizer(up_axis=up), m.apply_all(pos))
    standing = pos[:, names.index("Hips"), 1] > 0.8  # the take kneels in between, toes pointing back
    assert standing.sum() > 200
    toe_ahead = out[standing, 0, 2] - out[standing, 1, 2]  # the toe's end site is in front of the ankle
    assert np.mean(toe_ahead > 0) > 0.95
    assert np.median(out[standing, 1, 1]) < -0.5  # the ankle is far below the sternum (unit: shoulder-toe)


def test_left_arm_mirrors_the_right_arm_of_a_mirror_image():
    pts, up = mapped("c3d/ktk_kinematics_tennis_serve.c3d")
    image = pts.copy()
    image[..., 0] *= -1  # the scene seen in a mirror: the right arm becomes a left arm
    np.testing.assert_allclose(
        normalize_offline(image, up_axis=up, mirror=True), normalize_offline(pts, up_axis=up), atol=1e-6
    )


def test_nan_frames_pass_through_without_disturbing_the_estimates():
    pts, up = mapped("c3d/ktk_kinematics_tennis_serve.c3d")
    clean = normalize_offline(pts, up_axis=up, scale_frames=10)
    holey = pts.copy()
    holey[:5, 2] = np.nan  # no shoulder at the start: nothing is known yet
    holey[100, 3] = np.nan  # no sternum: the whole frame is NaN
    holey[200:203, [0, 4]] = np.nan  # wrist gap: wrist (and centroid) NaN, the rest with the old estimate
    norm = Normalizer(up_axis=up, scale_frames=10)
    out = stream(norm, holey)
    assert np.isnan(out[:5]).all() and np.isnan(out[100]).all()
    assert np.isnan(out[200:203, 0]).all() and np.isnan(out[200:203, 4]).all()
    assert np.isfinite(out[200:203, 1:4]).all()
    # skipping the bad frames in the estimates = the same numbers as a take without them
    keep = np.ones(len(pts), dtype=bool)
    keep[[*range(5), 100, 200, 201, 202]] = False
    np.testing.assert_allclose(out[keep], normalize_offline(pts[keep], up_axis=up, scale_frames=10), atol=1e-6)
    np.testing.assert_allclose(out[203 + 10 :], clean[203 + 10 :], atol=1e-6)  # settled again


def test_parameters_are_checked():
    with pytest.raises(ConfigError, match="up_axis must be one of .* got 'auto'"):
        Normalizer(up_axis="auto")
    with pytest.raises(ConfigError, match="scale_frames must be an int >= 1, got 0"):
        Normalizer(scale_frames=0)
    with pytest.raises(BadFrame, match=r"points must be \[5, 3\]"):
        Normalizer().apply(np.zeros((4, 3), np.float32))
    assert np.isnan(Normalizer().scale_m)


def test_pickled_midstream_state_continues_identically():
    import pickle

    pts, up = mapped("c3d/pyomeca_markers_analogs.c3d")
    norm = Normalizer(up_axis=up)
    stream(norm, pts[:300])
    clone = pickle.loads(pickle.dumps(norm))
    np.testing.assert_array_equal(stream(clone, pts[300:]), stream(norm, pts[300:]))


def test_streaming_equals_offline_with_nan_bursts():
    pts, up = mapped("c3d/ktk_kinematics_tennis_serve.c3d")
    rng = np.random.default_rng(11)
    for scale_frames in (1, 7, 30):
        holey = pts.copy()
        for _ in range(40):
            j, s, n = rng.integers(5), rng.integers(len(holey)), rng.integers(1, 40)
            holey[s : s + n, j] = np.nan
        online = stream(Normalizer(up_axis=up, scale_frames=scale_frames), holey)
        offline = normalize_offline(holey, up_axis=up, scale_frames=scale_frames)
        np.testing.assert_allclose(online, offline, rtol=0, atol=1e-6)
        assert (np.isnan(online) == np.isnan(offline)).all()
        expect_nan = np.isnan(holey) | np.isnan(holey[:, 3:4])  # its own NaN points; all without sternum
        first_valid = np.flatnonzero(~np.isnan(holey[:, :4]).any(axis=(1, 2)))[0]
        expect_nan[:first_valid] = True  # nothing is known before the first valid frame
        assert (np.isnan(online) == expect_nan).all()
