from pathlib import Path

import numpy as np
import pytest
from livelaban.drivers.formats.bvh import guess_length_unit, read_bvh, rotation_matrices
from scipy.spatial.transform import Rotation

from livelaban.errors import ConfigError, FormatError, LivelabanError

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "bvh"
MOCAPBANK = DATA / "bvhpython_test_mocapbank.bvh"
WALK = DATA / "pymo_AV_8Walk_Meredith_HVHA_Rep1.bvh"


def _need(path):
    if not path.is_file():
        pytest.skip(f"shared data file {path} is absent")
    return path


def _write(tmp_path, text, name="t.bvh", newline="\n"):
    path = tmp_path / name
    path.write_bytes(text.replace("\n", newline).encode())
    return path


def _bone_length_errors(rec):
    """Largest relative (absolute for zero-length offsets) deviation of joint distances from offset norms."""
    names, parents = rec.marker_names, rec.meta["parents"]
    offsets = np.array(rec.meta["offsets_m"])
    worst_rel, worst_zero, checked = 0.0, 0.0, 0
    for k, parent in enumerate(parents):
        if parent is None or any("position" in c for c in rec.meta["channels"].get(names[k], ())):
            continue
        dist = np.linalg.norm(rec.positions[:, k] - rec.positions[:, names.index(parent)], axis=1)
        length = np.linalg.norm(offsets[k])
        if length > 0:
            worst_rel = max(worst_rel, float(np.abs(dist - length).max() / length))
        else:
            worst_zero = max(worst_zero, float(dist.max()))
        checked += 1
    return worst_rel, worst_zero, checked


def test_mocapbank_counts_names_rate_units():
    rec = read_bvh(_need(MOCAPBANK))  # CRLF file
    assert rec.n_frames == 455
    assert rec.rate_hz == 30.0 and rec.meta["frame_time_s"] == pytest.approx(1 / 30, abs=1e-6)
    assert rec.up_axis == "y" and rec.first_frame == 0
    joints = ["Hips", "Chest", "Chest2", "LeftCollar", "LeftShoulder", "LeftElbow", "LeftWrist", "RightCollar",
              "RightShoulder", "RightElbow", "RightWrist", "Neck", "Head", "LeftHip", "LeftKnee", "LeftAnkle",
              "RightHip", "RightKnee", "RightAnkle"]  # fmt: skip
    ends = ["LeftWrist_End", "RightWrist_End", "Head_End", "LeftAnkle_End", "RightAnkle_End"]
    assert [n for n in rec.marker_names if not n.endswith("_End")] == joints
    assert sorted(n for n in rec.marker_names if n.endswith("_End")) == sorted(ends)
    assert rec.positions.dtype == np.float32 and np.isfinite(rec.positions).all()
    # rest-pose size 167.3 units: centimetres; the standing figure is 1.62 m from ankle ends to head end
    assert rec.meta["units"] == "cm" and "guessed" in rec.meta["units_rule"]
    first = rec.positions[0]
    height = first[rec.marker_names.index("Head_End"), 1] - first[:, 1].min()
    assert 1.5 < height < 1.8
    assert -0.05 < first[:, 1].min() < 0.1  # feet on the floor


def test_walk_counts_names_rate_units():
    rec = read_bvh(_need(WALK))
    assert rec.n_frames == 1064 and rec.rate_hz == 120.0
    sides = ["Shoulder", "Arm", "ForeArm", "Hand", "HandThumb1", "Hand_End"]
    legs = ["UpLeg", "Leg", "Foot", "ToeBase"]
    joints = ["Hips", "Spine", "Head", *("Left" + s for s in sides), *("Right" + s for s in sides),
              *("Left" + s for s in legs), *("Right" + s for s in legs)]  # fmt: skip
    assert len(joints) == 23
    assert [n for n in rec.marker_names if n in joints] == joints
    # End Sites: `<parent>_End`, also under a joint that is itself called LeftHand_End
    assert "LeftHand_End_End" in rec.marker_names and "LeftToeBase_End" in rec.marker_names
    assert len(rec.marker_names) == 23 + 7
    # offsets like 3.9370 (= 10 cm) and a 60.9-unit rest pose: inches, a 1.55 m figure
    assert rec.meta["units"] == "in"
    assert rec.meta["rest_size"] * 0.0254 == pytest.approx(1.547, abs=0.01)
    # the root carries its absolute position (channels replace the root OFFSET): feet stay near y = 0
    lowest = rec.positions[:, :, 1].min(axis=1)
    assert np.abs(lowest).max() < 0.1
    # a figure-8 walk covers metres on the floor
    hips = rec.positions[:, 0]
    assert np.ptp(hips[:, 0]) > 1.0 and np.ptp(hips[:, 2]) > 1.0


@pytest.mark.parametrize("path", [MOCAPBANK, WALK], ids=["mocapbank", "walk"])
def test_bone_lengths_constant(path):
    rec = read_bvh(_need(path))
    worst_rel, worst_zero, checked = _bone_length_errors(rec)
    assert checked == len(rec.marker_names) - 1
    assert worst_rel < 1e-4 and worst_zero < 1e-6


_ONE_JOINT = """HIERARCHY
ROOT Root
{{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition {rot}
  JOINT Up
  {{
    OFFSET 0 1 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {{
      OFFSET 0 0 0
    }}
  }}
  JOINT Side
  {{
    OFFSET 1 0 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {{
      OFFSET 0 0 0
    }}
  }}
}}
MOTION
Frames: 1
Frame Time: 0.0333333
0 0 0 90 90 90 0 0 0 0 0 0
"""

# R = R_a · R_b · R_c for channel order abc (the last listed acts first), all three 90°:
# Rx: (x, y, z) -> (x, -z, y); Ry: -> (z, y, -x); Rz: -> (-y, x, z). Where do (0,1,0) and (1,0,0) go?
_ORDERS = {
    "XYZ": ((0, -1, 0), (0, 0, 1)),
    "XZY": ((-1, 0, 0), (0, 1, 0)),
    "YXZ": ((0, 0, 1), (1, 0, 0)),
    "YZX": ((1, 0, 0), (0, 1, 0)),
    "ZXY": ((0, 0, 1), (-1, 0, 0)),
    "ZYX": ((0, 1, 0), (0, 0, -1)),
}


@pytest.mark.parametrize("order", sorted(_ORDERS))
def test_rotation_order_hand_computed(tmp_path, order):
    rot = " ".join(f"{a}rotation" for a in order)
    rec = read_bvh(_write(tmp_path, _ONE_JOINT.format(rot=rot)), units="m")
    up, side = _ORDERS[order]
    np.testing.assert_allclose(rec.positions[0, rec.marker_names.index("Up")], up, atol=1e-6)
    np.testing.assert_allclose(rec.positions[0, rec.marker_names.index("Side")], side, atol=1e-6)
    assert rec.marker_names == ("Root", "Up", "Up_End", "Side", "Side_End")
    assert rec.meta["units_rule"].startswith("given")


def test_bom_and_latin1_text_read_as_utf8_text_does(tmp_path):
    text = _ONE_JOINT.format(rot="Zrotation Xrotation Yrotation")
    plain = read_bvh(_write(tmp_path, text, "plain.bvh"), units="m")
    (tmp_path / "bom.bvh").write_bytes(b"\xef\xbb\xbf" + text.encode())  # Windows editors write a BOM
    bom = read_bvh(tmp_path / "bom.bvh", units="m")
    assert bom.marker_names == plain.marker_names
    np.testing.assert_array_equal(bom.positions, plain.positions)
    (tmp_path / "latin1.bvh").write_bytes(text.replace("JOINT Side", "JOINT C\u00f4t\u00e9").encode("latin-1"))
    latin1 = read_bvh(tmp_path / "latin1.bvh", units="m")
    assert latin1.marker_names == ("Root", "Up", "Up_End", "C\u00f4t\u00e9", "C\u00f4t\u00e9_End")
    np.testing.assert_array_equal(latin1.positions, plain.positions)


def test_rotation_order_zxy_differs_from_xyz(tmp_path):
    # the same three numbers under two orders put the same joint in two places
    zxy = read_bvh(_write(tmp_path, _ONE_JOINT.format(rot="Zrotation Xrotation Yrotation"), "a.bvh"), units="m")
    xyz = read_bvh(_write(tmp_path, _ONE_JOINT.format(rot="Xrotation Yrotation Zrotation"), "b.bvh"), units="m")
    assert np.linalg.norm(zxy.positions[0, 1] - xyz.positions[0, 1]) == pytest.approx(np.sqrt(2), abs=1e-6)


def test_chain_matches_scipy_intrinsic_rotations(tmp_path):
    """A 3-joint chain with random angles and per-joint channel orders against scipy's intrinsic Euler angles."""
    rng = np.random.default_rng(1234567890)
    orders = ["YZX", "XZY", "ZYX"]
    offsets = rng.normal(size=(3, 3)) * 10
    n_frames = 7
    angles = rng.uniform(-180, 180, size=(n_frames, 3, 3))
    root_pos = rng.normal(size=(n_frames, 3)) * 50
    lines = ["HIERARCHY"]
    for k, name in enumerate(["A", "B", "C"]):
        lines += [("ROOT " if k == 0 else "JOINT ") + name, "{", "OFFSET " + " ".join(map(str, offsets[k]))]
        # the root's position channels come after its rotations: channels in any order
        chans = [f"{a}rotation" for a in orders[k]] + (["Xposition", "Yposition", "Zposition"] if k == 0 else [])
        lines.append(f"CHANNELS {len(chans)} " + " ".join(chans))
    lines += ["End Site", "{", "OFFSET 0 0 2.5", "}", "}", "}", "}", "MOTION", f"Frames: {n_frames}", "Frame Time: 0.01"]
    for f in range(n_frames):
        row = [*angles[f, 0], *root_pos[f], *angles[f, 1], *angles[f, 2]]
        lines.append(" ".join(repr(float(v)) for v in row))
    rec = read_bvh(_write(tmp_path, "\n".join(lines)), units="cm")
    assert rec.rate_hz == 100.0
    for f in range(n_frames):
        r, p = np.eye(3), root_pos[f] / 100
        expect = [p]
        for k in range(3):
            if k:
                p = p + r @ offsets[k] / 100
                expect.append(p)
            r = r @ Rotation.from_euler(orders[k], angles[f, k], degrees=True).as_matrix()
        expect.append(p + r @ [0, 0, 0.025])
        np.testing.assert_allclose(rec.positions[f], np.array(expect), atol=2e-6)


def test_position_channels_on_a_child_joint_replace_its_offset(tmp_path):
    text = """HIERARCHY
ROOT R
{
  OFFSET 5 5 5
  CHANNELS 1 Zrotation
  JOINT Slider
  {
    OFFSET 1 0 0
    CHANNELS 4 Yposition Xposition Zrotation Zposition
    End Site
    {
      OFFSET 1 0 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.5
0   0 1 0 0
90  2 3 90 4
"""
    rec = read_bvh(_write(tmp_path, text, newline="\r\n"), units="m")  # CRLF too
    assert rec.rate_hz == 2.0
    # frame 0: no rotation, Slider at R + (1, 0, 0) with Y from its channel (0): offset's Y replaced
    np.testing.assert_allclose(rec.positions[0], [[5, 5, 5], [6, 5, 5], [7, 5, 5]], atol=1e-6)
    # frame 1: R turned 90° about z; Slider local (3, 2, 4) -> (-2, 3, 4); its own 90° turns (1,0,0) to (0,1,0),
    # then R's turn makes that (-1, 0, 0)
    np.testing.assert_allclose(rec.positions[1], [[5, 5, 5], [3, 8, 9], [2, 8, 9]], atol=1e-6)


def test_units_override_and_spellings(tmp_path):
    path = _write(tmp_path, _ONE_JOINT.format(rot="Zrotation Xrotation Yrotation"))
    metres = read_bvh(path, units="m").positions
    np.testing.assert_allclose(read_bvh(path, units="cm").positions, metres * 0.01, atol=1e-7)
    np.testing.assert_allclose(read_bvh(path, units="mm").positions, metres * 0.001, atol=1e-8)
    np.testing.assert_allclose(read_bvh(path, units="inches").positions, metres * 0.0254, atol=1e-7)
    assert read_bvh(path, units="inches").meta["units"] == "in"
    with pytest.raises(ConfigError, match="furlong"):
        read_bvh(path, units="furlong")


def test_guess_length_unit_thresholds():
    assert guess_length_unit(1.8) == "m"
    assert guess_length_unit(60.9) == "in"
    assert guess_length_unit(170.0) == "cm"
    assert guess_length_unit(1750.0) == "mm"
    assert guess_length_unit(0.0) == "cm"
    assert guess_length_unit(10.0) == "m" and guess_length_unit(11.0) == "in"
    assert guess_length_unit(106.0) == "in" and guess_length_unit(108.0) == "cm"


def test_rotation_matrices_are_rotations():
    rng = np.random.default_rng(7)
    r = rotation_matrices("zxyx", rng.uniform(-4, 4, size=(50, 4)))
    np.testing.assert_allclose(r @ np.swapaxes(r, 1, 2), np.broadcast_to(np.eye(3), (50, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-12)


def test_frame_time_not_snapped_to_a_whole_rate(tmp_path):
    text = _ONE_JOINT.format(rot="Zrotation Xrotation Yrotation").replace("0.0333333", "0.014288")
    rec = read_bvh(_write(tmp_path, text), units="m")
    assert rec.rate_hz == pytest.approx(1 / 0.014288)  # 69.99 Hz is not 70 Hz


def _bad_cases(tmp_path):
    good = _ONE_JOINT.format(rot="Zrotation Xrotation Yrotation")
    rng = np.random.default_rng(99)
    cases = {
        "empty": b"",
        "blank": b"  \r\n\n",
        "random bytes": rng.integers(0, 256, 4000, dtype=np.uint8).tobytes(),
        "random text": b"lorem ipsum dolor sit amet\n" * 20,
        "cut in hierarchy": good[: good.index("JOINT Side") + 12].encode(),
        "cut in motion row": good[:-8].encode(),
        "no frame time": good[: good.index("Frame Time")].encode(),
        "too many values": good.replace("0 0 0 0 0 0\n", "0 0 0 0 0 0 7\n").encode(),
        "not a number": good.replace("90 90 90", "90 ninety 90").encode(),
        "infinite": good.replace("90 90 90", "90 inf 90").encode(),
        "unknown channel": good.replace("CHANNELS 3 Zrotation", "CHANNELS 3 Wrotation").encode(),
        "bad channel count": good.replace("CHANNELS 3 Zrotation", "CHANNELS x Zrotation").encode(),
        "no rows": good[: good.index("Frame Time")].encode() + b"Frame Time: 0.01\n \n",
        "no offset": good.replace("    OFFSET 1 0 0\n", "").encode(),
        "duplicate joint": good.replace("JOINT Side", "JOINT Up").encode(),
        "unbalanced brace": good.replace("MOTION", "}\nMOTION").encode(),
        "no root": b"HIERARCHY\nMOTION\nFrames: 1\nFrame Time: 0.1\n0\n",
        "bad frame time": good.replace("0.0333333", "-1").encode(),
        "overflow": good.replace("0 0 0 90 90 90", "1e308 1e308 0 90 90 90").encode(),
    }
    return cases


def test_bad_inputs_give_one_clear_format_error(tmp_path):
    for name, data in _bad_cases(tmp_path).items():
        path = tmp_path / (name.replace(" ", "_") + ".bvh")
        path.write_bytes(data)
        with pytest.raises(FormatError) as info:
            read_bvh(path)
        assert str(path) in str(info.value), name


def test_truncated_real_file_gives_its_whole_rows_and_says_so(tmp_path, caplog):
    data = _need(MOCAPBANK).read_bytes()
    full = read_bvh(MOCAPBANK)
    motion = data.index(b"Frame Time")
    for cut in (len(data) // 2, len(data) - 100):
        path = tmp_path / f"cut{cut}.bvh"
        path.write_bytes(data[:cut])
        whole = data[motion:cut].count(b"\n") - 1  # the rows whose line end is inside the cut
        caplog.clear()
        rec = read_bvh(path)
        assert rec.n_frames == whole and rec.meta["dropped_partial_rows"] == 1
        np.testing.assert_array_equal(rec.positions, full.positions[:whole])
        assert rec.meta["discrepancies"] == [f"Frames says 455, the file holds {whole} rows"]
        assert [r.getMessage() for r in caplog.records] == [f"{path}: Frames says 455, the file holds {whole} rows"]
    for cut in (300, motion + 20):  # inside the hierarchy, before the first row
        path = tmp_path / f"cut{cut}.bvh"
        path.write_bytes(data[:cut])
        with pytest.raises(FormatError, match=str(path)):
            read_bvh(path)


def test_missing_file(tmp_path):
    with pytest.raises(FormatError, match="no such BVH file"):
        read_bvh(tmp_path / "nothing.bvh")
    with pytest.raises(LivelabanError):
        read_bvh(tmp_path)  # a folder
