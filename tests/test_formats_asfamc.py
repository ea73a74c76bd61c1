from pathlib import Path

import numpy as np
import pytest
from livelaban.drivers.formats.asfamc import (
    AMC_RATE_HZ,
    Skeleton,
    find_skeleton,
    read_amc,
    read_asf,
)

from livelaban.errors import ConfigError, FormatError

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "cmu86"
ASF = DATA / "86.asf"
AMC = DATA / "86_01.amc"
INCH = 0.0254


def _need(path):
    if not path.is_file():
        pytest.skip(f"shared data file {path} is absent")
    return path


@pytest.fixture(scope="module")
def take():
    _need(ASF)
    return read_amc(_need(AMC))  # the skeleton is found beside it: 86.asf


def _at(rec, name):
    return rec.positions[:, rec.marker_names.index(name)].astype(np.float64)


def test_cmu86_counts_names_rate(take):
    rec = take
    assert rec.n_frames == 4579 and rec.rate_hz == AMC_RATE_HZ == 120.0
    assert rec.first_frame == 1 and rec.up_axis == "y"  # AMC frame k is stored at index k - 1
    skel = read_asf(ASF)
    assert rec.marker_names == ("root", *skel.bones) and len(skel.bones) == 30
    assert rec.meta["skeleton"] == str(ASF) and rec.meta["units"] == "in" and rec.meta["asf_length"] == 0.45
    assert rec.meta["angle_unit"] == "deg" and rec.meta["n_missing_frames"] == 0
    assert np.isfinite(rec.positions).all()


def test_cmu86_figure_tall_upright_feet_on_floor(take):
    rec = take
    head = _at(rec, "head")  # the head bone's distal end: the top of the head
    feet = np.stack([_at(rec, b) for b in ("lfoot", "rfoot", "ltoes", "rtoes")], axis=1)
    lowest = feet[:, :, 1].min(axis=1)
    height = head[:, 1] - lowest
    # the first half second is standing: 1.640-1.644 m from the head top to the lowest foot point
    assert np.all((height[:60] > 1.6) & (height[:60] < 1.7)), height[:60]
    assert np.all(height < 1.7)  # 1.687 m at most (stretched, frame 1821), whatever the motion
    # upright along +y: head above root above both feet
    root = _at(rec, "root")
    assert np.all(head[:120, 1] > root[:120, 1] + 0.4)
    assert np.all(root[:120, 1] > feet[:120, :, 1].max(axis=1) + 0.5)
    # feet near the floor: the lowest foot point is at -0.018 m in frame 1, -0.080 m at worst over the take;
    # its median is 0.028 m, its 95th percentile 0.043 m (y = 0 is the floor of the CMU lab)
    assert abs(lowest[0] - lowest.min()) < 0.1
    assert -0.1 < lowest.min() < 0.0 and np.abs(np.median(lowest)) < 0.04
    assert np.percentile(lowest, 95) < 0.1


def test_cmu86_bone_lengths_constant(take):
    rec = take
    skel = read_asf(ASF)
    lengths = rec.meta["bone_lengths_m"]
    worst = 0.0
    for k, parent in enumerate(rec.meta["parents"]):
        if parent is None:
            continue
        name = rec.marker_names[k]
        assert lengths[name] == pytest.approx(skel.bones[name].length / 0.45 * INCH)
        dist = np.linalg.norm(_at(rec, name) - _at(rec, parent), axis=1)
        worst = max(worst, float(np.abs(dist - lengths[name]).max()))
    assert worst < 1e-4
    # and the arm chain the model uses: shoulder (rclavicle) -> elbow (rhumerus) -> wrist (rradius)
    upper = np.linalg.norm(_at(rec, "rhumerus") - _at(rec, "rclavicle"), axis=1)
    assert upper == pytest.approx(5.8712 / 0.45 * INCH, abs=1e-4)


def test_read_asf_fields():
    skel = read_asf(_need(ASF))
    assert isinstance(skel, Skeleton)
    assert (skel.mass, skel.length, skel.angle) == (1.0, 0.45, "deg")
    assert skel.root_order == ("tx", "ty", "tz", "rx", "ry", "rz") and skel.root_axis == "xyz"
    lfemur = skel.bones["lfemur"]
    assert lfemur.length == 7.95556 and lfemur.dofs == ("rx", "ry", "rz") and lfemur.id == 2
    assert lfemur.axis_rad == pytest.approx((0, 0, np.radians(20))) and lfemur.axis_order == "xyz"
    assert lfemur.limits == ((-160.0, 20.0), (-70.0, 70.0), (-60.0, 70.0))
    assert skel.bones["lhipjoint"].dofs == () and skel.bones["lfoot"].dofs == ("rx", "rz")
    assert skel.parents["rhumerus"] == "rclavicle" and skel.parents["lowerback"] == "root"
    order = skel.order()
    assert sorted(order) == sorted(skel.bones)
    assert all(order.index(b) > order.index(p) for b, p in skel.parents.items() if p != "root")


_ASF = """# a tiny skeleton with known answers
:version 1.10
:name tiny
:units
  mass 1.0
  length {length}
  angle deg
:root
   order {root_order}
   axis XYZ
   position 0 0 0
   orientation 0 0 0
:bonedata
  begin
     id 1
     name a
     direction 2 0 0
     length 1
     axis 0 0 90 XYZ
    dof rx
    limits (-180 180)
  end
  begin
     id 2
     name b
     direction 0 1 0
     length 2
     axis 0 0 0 XYZ
    dof rz
  end
  begin
     id 3
     name c
     direction 0 1 0
     length 1
     axis 0 0 0 XYZ
    dof {c_dofs}
    limits (-inf inf)
           (-inf inf)
  end
  begin
     id 4
     name fixed
     direction 0 0 1
     length 0.5
     axis 0 0 0 XYZ
  end
:hierarchy
  begin
    root a fixed
    a b
    b c
  end
"""


def _tiny(tmp_path, frames, *, length="1.0", root_order="TX TY TZ RX RY RZ", c_dofs="rx rz", header=":DEGREES"):
    asf = tmp_path / "tiny.asf"
    asf.write_text(_ASF.format(length=length, root_order=root_order, c_dofs=c_dofs))
    lines = [":FULLY-SPECIFIED", header]
    for number, frame in frames:
        lines.append(str(number))
        lines += [f"{name} {values}" for name, values in frame.items()]
    amc = tmp_path / "tiny_01.amc"
    amc.write_text("\r\n".join(lines) + "\r\n")
    return asf, amc


def _frame(root="1 2 3 0 0 0", a="0", b="0", c="0 0"):
    return {"root": root, "a": a, "b": b, "c": c}


def test_known_answers_axis_and_dof_order(tmp_path):
    # a: C = Rz(90), M = Rx(90): L = C M C^-1 turns about C x = +y by 90°, sending (1, 0, 0) to (0, 0, -1)
    # b: world Ry(90) Rz(rz); c: M = Rz(rz) Rx(rx) for "dof rx rz" (rx first), Rx Rz for "dof rz rx"
    frames = [(1, _frame()), (2, _frame(a="90")), (3, _frame(a="90", b="90")), (4, _frame(c="90 90"))]
    _, amc = _tiny(tmp_path, frames)
    rec = read_amc(amc, units="m")
    assert rec.marker_names == ("root", "a", "b", "c", "fixed") and rec.first_frame == 1
    p = rec.positions.astype(np.float64)
    root = np.array([1, 2, 3])
    rest = root + np.array([[0, 0, 0], [1, 0, 0], [1, 2, 0], [1, 3, 0], [0, 0, 0.5]])
    np.testing.assert_allclose(p[0], rest, atol=1e-6)
    np.testing.assert_allclose(p[1, 1:4] - root, [[0, 0, -1], [0, 2, -1], [0, 3, -1]], atol=1e-6)
    # b turned 90° about its z inside a's Ry(90): (0, 2, 0) -> Rz (-2, 0, 0) -> Ry (0, 0, 2)
    np.testing.assert_allclose(p[2, 2:4] - root, [[0, 0, 1], [0, 0, 2]], atol=1e-6)
    # c with rx = rz = 90, rx applied first: (0, 1, 0) -> Rx (0, 0, 1) -> Rz (0, 0, 1)
    np.testing.assert_allclose(p[3, 3] - p[3, 2], [0, 0, 1], atol=1e-6)
    np.testing.assert_allclose(p[:, 4], np.broadcast_to(root + [0, 0, 0.5], (4, 3)), atol=1e-6)

    _, amc = _tiny(tmp_path, [(1, _frame(c="90 90"))], c_dofs="rz rx")  # rz first: (0,1,0) -> (-1,0,0) -> (-1,0,0)
    np.testing.assert_allclose(read_amc(amc, units="m").positions[0, 3] - [2, 4, 3], [-1, 0, 0], atol=1e-6)


def test_root_order_rotation_and_radians(tmp_path):
    # root values in a permuted order; its rotation turns the whole figure: Ry(90) sends a's (1,0,0) to (0,0,-1)
    _, amc = _tiny(tmp_path, [(1, _frame(root="90 5 0 0 6 7"))], root_order="RY TX RX RZ TY TZ")
    p = read_amc(amc, units="m").positions[0].astype(np.float64)
    np.testing.assert_allclose(p[0], [5, 6, 7], atol=1e-6)
    np.testing.assert_allclose(p[1] - p[0], [0, 0, -1], atol=1e-6)
    _, amc = _tiny(tmp_path, [(1, _frame(root=f"{np.pi / 2!r} 5 0 0 6 7"))], root_order="RY TX RX RZ TY TZ",
                   header=":RADIANS")  # fmt: skip
    rec = read_amc(amc, units="m")
    assert rec.meta["angle_unit"] == "rad"
    np.testing.assert_allclose(rec.positions[0], p, atol=1e-6)


def test_length_units(tmp_path):
    frames = [(1, _frame())]
    _, amc = _tiny(tmp_path, frames, length="0.45")
    rec = read_amc(amc)  # CMU convention: metres = value / 0.45 * 0.0254
    np.testing.assert_allclose(rec.positions[0, 0], np.array([1, 2, 3]) / 0.45 * INCH, rtol=1e-6)
    assert rec.meta["units"] == "in" and "0.45" in rec.meta["units_rule"]
    assert read_amc(amc, units="cm").positions[0, 0] == pytest.approx(np.array([1, 2, 3]) / 0.45 * 0.01)
    with pytest.raises(ConfigError):
        read_amc(amc, units="parsec")


def test_gaps_in_frame_numbers_become_nan_frames(tmp_path):
    _, amc = _tiny(tmp_path, [(10, _frame()), (11, _frame()), (14, _frame(a="90"))])
    rec = read_amc(amc, units="m")
    assert rec.first_frame == 10 and rec.n_frames == 5 and rec.meta["n_missing_frames"] == 2
    assert np.isnan(rec.positions[2:4]).all() and np.isfinite(rec.positions[[0, 1, 4]]).all()


def test_skeleton_given_as_object_or_path(tmp_path):
    asf, amc = _tiny(tmp_path, [(1, _frame(a="30"))])
    by_lookup = read_amc(amc).positions
    np.testing.assert_array_equal(read_amc(amc, skeleton=asf).positions, by_lookup)
    np.testing.assert_array_equal(read_amc(amc, skeleton=read_asf(asf)).positions, by_lookup)


def test_skeleton_lookup(tmp_path):
    asf_text = _ASF.format(length="1.0", root_order="TX TY TZ RX RY RZ", c_dofs="rx rz")
    amc_text = ":FULLY-SPECIFIED\n:DEGREES\n1\nroot 0 0 0 0 0 0\na 0\nb 0\nc 0 0\n"
    folder = tmp_path / "subject"
    folder.mkdir()
    (folder / "86_01.amc").write_text(amc_text)
    with pytest.raises(FormatError, match=r"looked in .*'86\.asf'.*found no \.asf"):
        read_amc(folder / "86_01.amc")
    (folder / "other.asf").write_text(asf_text)
    assert find_skeleton(folder / "86_01.amc") == folder / "other.asf"  # the only one there
    (folder / "12.asf").write_text(asf_text)
    with pytest.raises(FormatError, match=r"'86\.asf'.*\['12\.asf', 'other\.asf'\]"):
        read_amc(folder / "86_01.amc")
    (folder / "86.asf").write_text(asf_text)
    assert find_skeleton(folder / "86_01.amc") == folder / "86.asf"  # named by the subject number
    assert read_amc(folder / "86_01.amc").meta["skeleton"] == str(folder / "86.asf")
    with pytest.raises(FormatError, match="no such ASF file"):
        read_amc(folder / "86_01.amc", skeleton=tmp_path / "missing.asf")


def test_bad_amc_inputs(tmp_path):
    asf, _ = _tiny(tmp_path, [(1, _frame())])
    good = ":FULLY-SPECIFIED\n:DEGREES\n1\nroot 0 0 0 0 0 0\na 0\nb 0\nc 0 0\n2\nroot 0 0 0 0 0 0\na 0\nb 0\nc 0 0\n"
    rng = np.random.default_rng(5)
    cases = {
        "empty": "",
        "random bytes": rng.integers(0, 256, 3000, dtype=np.uint8).tobytes(),
        "random text": "the quick brown fox\njumps over\n",
        "header only": ":FULLY-SPECIFIED\n:DEGREES\n",
        "truncated mid line": good[:-3],
        "truncated mid frame": good[: good.rindex("b 0")],
        "unknown bone": good.replace("b 0\n", "bogus 0\n", 1),
        "bone without dofs": good.replace("b 0\n", "b 0\nfixed 1\n", 1),
        "too many values": good.replace("a 0\n", "a 0 0\n", 1),
        "too few root values": good.replace("root 0 0 0 0 0 0\n", "root 0 0 0\n", 1),
        "not a number": good.replace("a 0\n", "a zero\n", 1),
        "infinite": good.replace("a 0\n", "a inf\n", 1),
        "bone twice": good.replace("a 0\n", "a 0\na 0\n", 1),
        "frames out of order": good.replace("\n2\n", "\n1\n"),
        "values before a frame": "root 0 0 0 0 0 0\n" + good,
        "overflow": good.replace("root 0 0 0 0 0 0\n", "root 1e308 1e308 0 0 0 0\n", 1),
    }
    for name, text in cases.items():
        path = tmp_path / (name.replace(" ", "_") + ".amc")
        path.write_bytes(text if isinstance(text, bytes) else text.encode())
        with pytest.raises(FormatError) as info:
            read_amc(path, skeleton=asf)
        assert str(path) in str(info.value), name
    with pytest.raises(FormatError, match="'bogus' is not in the skeleton"):
        read_amc(tmp_path / "unknown_bone.amc", skeleton=asf)
    with pytest.raises(FormatError, match="has 2 values, the skeleton gives it 1"):
        read_amc(tmp_path / "too_many_values.amc", skeleton=asf)


def test_bad_asf_inputs(tmp_path):
    good = _ASF.format(length="1.0", root_order="TX TY TZ RX RY RZ", c_dofs="rx rz")
    rng = np.random.default_rng(6)
    cases = {
        "empty": "",
        "random bytes": rng.integers(0, 256, 3000, dtype=np.uint8).tobytes(),
        "random text": "the quick brown fox\njumps over\n",
        "truncated in bonedata": good[: good.index("name c")],
        "truncated in hierarchy": good[: good.index("b c")],
        "no hierarchy": good[: good.index(":hierarchy")],
        "unknown bone in hierarchy": good.replace("b c\n", "b c ghost\n"),
        "two parents": good.replace("b c\n", "b c\n    a c\n"),
        "bone left out": good.replace("root a fixed", "root a"),
        "cycle": good.replace("root a fixed", "root fixed\n    c a"),
        "bad dof": good.replace("dof rz", "dof rw"),
        "bad axis order": good.replace("axis 0 0 90 XYZ", "axis 0 0 90 XXZ"),
        "not a number": good.replace("length 2", "length two"),
        "no length": good.replace("     length 2\n", ""),
        "bad angle unit": good.replace("angle deg", "angle grad"),
        "zero length unit": good.replace("length 1.0", "length 0"),
        "duplicate bone": good.replace("name b", "name a"),
    }
    for name, text in cases.items():
        path = tmp_path / (name.replace(" ", "_") + ".asf")
        path.write_bytes(text if isinstance(text, bytes) else text.encode())
        with pytest.raises(FormatError) as info:
            read_asf(path)
        assert str(path) in str(info.value), name


def test_truncated_real_files(tmp_path):
    amc = _need(AMC).read_bytes()[:20000]  # ends inside a frame
    asf = _need(ASF).read_bytes()
    (tmp_path / "86_01.amc").write_bytes(amc)
    (tmp_path / "86.asf").write_bytes(asf)
    with pytest.raises(FormatError, match="frame"):
        read_amc(tmp_path / "86_01.amc")
    (tmp_path / "86.asf").write_bytes(asf[: len(asf) // 2])
    with pytest.raises(FormatError, match="86.asf"):
        read_amc(tmp_path / "86_01.amc")
