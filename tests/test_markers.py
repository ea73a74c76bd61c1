from pathlib import Path

import numpy as np
import pytest
from livelaban.drivers.formats import read_recording

from livelaban.capture.frame import MODEL_POINTS
from livelaban.capture.markers import (
    PRESET_NAMES,
    PRESETS,
    MarkerMap,
    name_key,
    preset_alternatives,
)
from livelaban.errors import BadFrame, ConfigError, LivelabanError, MarkerMapError

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def load(rel: str) -> tuple[list[str], np.ndarray]:
    """Marker names and `[n, n_markers, 3]` float32 metres of a shared file."""
    path = DATA / rel
    if not path.is_file():
        pytest.skip(f"shared data file {path} is absent")
    rec = read_recording(path)
    return list(rec.marker_names), rec.positions


def arm_lengths(points: np.ndarray) -> tuple[float, float]:
    upper = np.linalg.norm(points[:, 2] - points[:, 1], axis=1)
    fore = np.linalg.norm(points[:, 1] - points[:, 0], axis=1)
    return float(np.nanmedian(upper)), float(np.nanmedian(fore))


# file, preset, the names expected behind (wrist, elbow, shoulder, sternum), after the prefix.
CASES = [
    ("c3d/ktk_kinematics_tennis_serve.c3d", "plug-in-gait",
     (("RWRA", "RWRB"), ("RELB",), ("RSHO",), ("CLAV", "STRN"))),
    ("c3d/ktk_kinematics_racing_full.c3d", "isb",
     (("RadialStyloidR", "UlnarStyloidR"), ("LateralEpicondyleR", "MedialEpicondyleR"), ("AcromionR",),
      ("Sternum",))),
    ("c3d/pyomeca_markers_analogs.c3d", "isb",
     (("STYLr", "STYLu"), ("EPICl", "EPICm"), ("ACRO_tip",), ("STER",))),
    ("trc/pyomeca_markers.trc", "isb",
     (("STYLr", "STYLu"), ("EPICl", "EPICm"), ("ACRO_tip",), ("STER",))),
    ("bvh/bvhpython_test_mocapbank.bvh", "bvh",
     (("RightWrist",), ("RightElbow",), ("RightShoulder",), ("LeftCollar", "RightCollar"))),
    ("bvh/pymo_AV_8Walk_Meredith_HVHA_Rep1.bvh", "bvh",
     (("RightHand",), ("RightForeArm",), ("RightArm",), ("LeftShoulder", "RightShoulder"))),
    ("cmu86/86_01.amc", "cmu-asf", (("rradius",), ("rhumerus",), ("rclavicle",), ("thorax",))),
]  # fmt: skip


@pytest.mark.parametrize("rel, preset, expected", CASES, ids=[c[0].split("/")[1] for c in CASES])
def test_auto_picks_the_right_preset_and_plausible_arm(rel, preset, expected):
    names, pos = load(rel)
    m = MarkerMap.from_names(names)
    assert m.preset == preset and not m.mirrored
    got = tuple(tuple(n.split(":")[-1] for n in m.sources[p]) for p in MODEL_POINTS[:4])
    assert got == expected
    pts = m.apply_all(pos)
    assert pts.shape == (pos.shape[0], 5, 3) and pts.dtype == np.float32
    upper, fore = arm_lengths(pts)
    assert 0.2 <= upper <= 0.4, upper
    assert 0.15 <= fore <= 0.35, fore
    shoulder_width = np.nanmedian(np.linalg.norm(pts[:, 2] - pts[:, 3], axis=1))
    assert 0.1 <= shoulder_width <= 0.35, shoulder_width  # sternum to shoulder


def test_tennis_serve_by_hand():
    names, pos = load("c3d/ktk_kinematics_tennis_serve.c3d")
    col = {n.split(":")[1]: i for i, n in enumerate(names)}
    pts = MarkerMap.from_names(names).apply_all(pos)
    wrist = (pos[:, col["RWRA"]] + pos[:, col["RWRB"]]) / 2
    sternum = (pos[:, col["CLAV"]] + pos[:, col["STRN"]]) / 2
    np.testing.assert_allclose(pts[:, 0], wrist, atol=1e-6)
    np.testing.assert_array_equal(pts[:, 1], pos[:, col["RELB"]])
    np.testing.assert_array_equal(pts[:, 2], pos[:, col["RSHO"]])
    np.testing.assert_allclose(pts[:, 3], sternum, atol=1e-6)
    np.testing.assert_allclose(pts[:, 4], (pts[:, 0] + pts[:, 1] + pts[:, 2]) / 3, atol=1e-6)


def test_left_arm_is_the_mirrored_names():
    names, pos = load("c3d/ktk_kinematics_tennis_serve.c3d")
    left = MarkerMap.from_names(names, side="left")
    assert left.mirrored and left.preset == "plug-in-gait"
    assert left.sources["wrist"] == ("Derrick:LWRA", "Derrick:LWRB")
    assert left.sources["shoulder"] == ("Derrick:LSHO",)
    assert left.sources["sternum"] == ("Derrick:CLAV", "Derrick:STRN")  # midline: both sides
    upper, _ = arm_lengths(left.apply_all(pos))
    assert 0.2 <= upper <= 0.4
    bvh = [n for n in load("bvh/pymo_AV_8Walk_Meredith_HVHA_Rep1.bvh")[0]]
    assert MarkerMap.from_names(bvh, side="left").sources["shoulder"] == ("LeftArm",)
    assert preset_alternatives("cmu-asf", "left")["elbow"] == [["lhumerus"]]
    assert preset_alternatives("isb", "left")["shoulder"][0] == ["AcromionL"]


def test_single_arm_names_are_never_mirrored():
    names, _ = load("c3d/pyomeca_markers_analogs.c3d")  # ACRO_tip, EPICl, STYLr: one (right) arm
    with pytest.raises(MarkerMapError, match="left arm"):
        MarkerMap.from_names(names, side="left")


def test_racing_left_arm_lacks_landmarks():
    names, _ = load("c3d/ktk_kinematics_racing_full.c3d")  # only LateralEpicondyleL on the left
    with pytest.raises(MarkerMapError) as err:
        MarkerMap.from_names(names, side="left", preset="isb")
    msg = str(err.value)
    assert "isb: no wrist, shoulder" in msg and "AcromionL" in msg and "'LateralEpicondyleL'" in msg


def test_bts_file_names_what_is_missing_and_what_it_has():
    names, _ = load("c3d/ktk_c3d_sample_BTS.c3d")
    with pytest.raises(MarkerMapError) as err:
        MarkerMap.from_names(names)
    msg = str(err.value)
    for preset in PRESET_NAMES:
        assert f"  {preset}: no wrist, elbow" in msg
    assert "RWRA+RWRB" in msg and "RadialStyloidR+UlnarStyloidR" in msg
    assert "the stream has 22 names: 'c7', 'r should', 'l should'" in msg
    assert isinstance(err.value, LivelabanError)


def test_lower_body_file_does_not_fit():
    names, _ = load("c3d/c3dorg_Sample01_Eb015pr.c3d")  # 26 leg and pelvis markers
    with pytest.raises(MarkerMapError, match=r"(?s)plug-in-gait: no wrist, elbow, shoulder, sternum.*'RFT1', 'RFT2'"):
        MarkerMap.from_names(names)


def test_unknown_preset_and_side_are_clear_errors():
    names = ["RWRA", "RWRB", "RELB", "RSHO", "CLAV", "STRN"]
    with pytest.raises(LivelabanError, match=r"unknown marker preset 'vicon'; known presets: auto, plug-in-gait"):
        MarkerMap.from_names(names, preset="vicon")
    with pytest.raises(ConfigError, match="side must be one of"):
        MarkerMap.from_names(names, side="both")
    with pytest.raises(ConfigError, match="unknown marker preset"):
        preset_alternatives("nope")


def test_a_named_preset_that_does_not_fit():
    names = ["RWRA", "RWRB", "RELB", "RSHO", "CLAV", "STRN"]
    with pytest.raises(MarkerMapError, match=r"tried bvh\):\n  bvh: no wrist, elbow, shoulder, sternum"):
        MarkerMap.from_names(names, preset="bvh")


def test_matching_ignores_case_blanks_and_subject_prefix():
    assert name_key("  Derrick:RWRA ") == "rwra" and name_key("a:b:LeftArm") == "leftarm"
    m = MarkerMap.from_names(["x:rwra", "x:rwrb", "x:relb", "X:Rsho", "x:clav ", "x:strn"])
    assert m.preset == "plug-in-gait" and m.indices["shoulder"] == (3,)
    m = MarkerMap.from_names(["wrist", "elbow", "shoulder", "sternum", "centroid"])
    assert m.preset == "model" and m.indices == {"wrist": (0,), "elbow": (1,), "shoulder": (2,), "sternum": (3,)}


def test_ambiguous_prefixed_names_are_an_error():
    names = ["A:RWRA", "A:RWRB", "A:RELB", "A:RSHO", "A:CLAV", "A:STRN", "B:RWRA"]
    with pytest.raises(MarkerMapError, match=r"'RWRA' is ambiguous.*\['A:RWRA', 'B:RWRA'\]"):
        MarkerMap.from_names(names)
    assert MarkerMap.from_names(names[:6] + ["RWRA"]).indices["wrist"] == (6, 1)  # exact name wins


def test_overrides_replace_points():
    names, pos = load("c3d/ktk_kinematics_tennis_serve.c3d")
    m = MarkerMap.from_names(names, overrides={"wrist": ["RFIN"], "sternum": ["STRN"]})
    assert m.preset == "plug-in-gait" and m.sources["wrist"] == ("Derrick:RFIN",)
    np.testing.assert_array_equal(m.apply_all(pos)[:, 3], pos[:, names.index("Derrick:STRN")])
    full = {"wrist": ["RFIN"], "elbow": ["RFRM"], "shoulder": ["RUPA"], "sternum": ["T10"]}
    assert MarkerMap.from_names(names, preset="bvh", overrides=full).preset == "map"
    with pytest.raises(ConfigError, match="unknown point 'centroid'"):
        MarkerMap.from_names(names, overrides={"centroid": ["RFIN"]})
    with pytest.raises(MarkerMapError, match=r"markers.map.wrist: the stream has no marker \['RHAND'\]"):
        MarkerMap.from_names(names, overrides={"wrist": ["RHAND"]})
    with pytest.raises(ConfigError, match="expected a non-empty list"):
        MarkerMap.from_names(names, overrides={"wrist": "RFIN"})


def test_mean_of_available_markers_and_nan_policy():
    names = ["RWRA", "RWRB", "RELB", "RSHO", "CLAV", "STRN", "C7"]
    m = MarkerMap.from_names(names)
    rng = np.random.default_rng(7)
    pos = rng.normal(size=(6, 7, 3)).astype(np.float32)
    pos[1, 1] = np.nan  # RWRB occluded: the wrist is RWRA
    pos[2, 0:2] = np.nan  # both wrist markers: the wrist and the centroid are NaN
    pos[3, 4] = np.nan  # CLAV: the sternum is STRN
    pos[4, 6] = np.nan  # an unused marker changes nothing
    pos[5, 4:6] = np.nan  # no sternum
    out = m.apply_all(pos)
    np.testing.assert_array_equal(out[1, 0], pos[1, 0])
    assert np.isnan(out[2, 0]).all() and np.isnan(out[2, 4]).all() and np.isfinite(out[2, 1:4]).all()
    np.testing.assert_array_equal(out[3, 3], pos[3, 5])
    np.testing.assert_allclose(out[4, 0], (pos[4, 0] + pos[4, 1]) / 2, atol=1e-6)
    assert np.isnan(out[5, 3]).all() and np.isfinite(out[5, [0, 1, 2, 4]]).all()
    for k in range(6):
        np.testing.assert_array_equal(m.apply(pos[k]), out[k])  # apply_all is apply per frame
    np.testing.assert_allclose(out[:, 4], out[:, :3].mean(axis=1), atol=1e-6)
    assert m.apply(pos[0].astype(np.float64)).dtype == np.float32
    with pytest.raises(BadFrame, match=r"positions must be \[7, 3\], got \(6, 3\)"):
        m.apply(pos[0, :6])


def test_presets_table():
    assert set(PRESETS) == {"plug-in-gait", "isb", "motive", "cmu-asf", "bvh", "model"}
    assert PRESETS["plug-in-gait"]["wrist"][0] == ["RWRA", "RWRB"]
    for preset, table in PRESETS.items():
        assert set(table) == set(MODEL_POINTS[:4]), preset
        assert all(alt and all(isinstance(n, str) for n in alt) for alts in table.values() for alt in alts)
