"""C3D reading (cross-checked against ezc3d itself), writing, and bad files."""

import random
from pathlib import Path

import numpy as np
import pytest
from livelaban.drivers.formats import read_recording
from livelaban.drivers.formats.c3d import read_c3d, write_c3d

from livelaban.capture.frame import Recording
from livelaban.errors import FormatError, LivelabanError

ezc3d = pytest.importorskip("ezc3d")

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
C3D = DATA / "c3d"
FILES = sorted(C3D.glob("*.c3d")) if C3D.is_dir() else []
TENNIS = C3D / "ktk_kinematics_tennis_serve.c3d"


def _need(path: Path) -> Path:
    if not path.is_file():
        pytest.skip(f"shared data file {path} is absent")
    return path


# What MANIFEST.md says of each file: frames, markers, rate, units, markers with gaps, up axis.
EXPECTED = {
    "ktk_kinematics_tennis_serve.c3d": (1092, 39, 50.0, "m", 0, "z"),
    "pyomeca_markers_analogs.c3d": (580, 51, 100.0, "mm", 13, "z"),
    "ktk_c3d_sample_BTS.c3d": (675, 22, 100.0, "mm", 22, "y"),
    "ktk_kinematics_racing_full.c3d": (700, 46, 69.99261474609375, "m", 19, "z"),
    "c3dorg_Sample01_Eb015pr.c3d": (450, 26, 50.0, "mm", None, "z"),
    "c3dorg_Sample01_Eb015pi.c3d": (450, 26, 50.0, "mm", None, "z"),
}


def test_shared_c3d_files_are_there():
    if not C3D.is_dir():
        pytest.skip(f"shared data directory {C3D} is absent")
    assert {p.name for p in FILES} == set(EXPECTED)


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.name)
def test_c3d_matches_ezc3d_directly(path):
    rec = read_recording(path)
    c = ezc3d.c3d(str(path))
    params = c["parameters"]["POINT"]
    raw = c["data"]["points"]
    n_points, n_frames = raw.shape[1], raw.shape[2]
    assert rec.n_frames == n_frames == int(params["FRAMES"]["value"][0])
    assert rec.marker_names == tuple(s.strip() for s in params["LABELS"]["value"][:n_points])
    assert rec.rate_hz == float(params["RATE"]["value"][0]) == c["header"]["points"]["frame_rate"]
    assert rec.first_frame == c["header"]["points"]["first_frame"] + 1  # the file counts from 1
    assert rec.meta["units"] == params["UNITS"]["value"][0].strip()
    scale = {"mm": 1e-3, "m": 1.0}[rec.meta["units"]]
    res = c["data"]["meta_points"]["residuals"][0]
    want = np.transpose(raw[:3], (2, 1, 0)) * scale
    want[(res < 0).T] = np.nan
    assert rec.positions.dtype == np.float32 and rec.positions.shape == (n_frames, n_points, 3)
    np.testing.assert_array_equal(np.isnan(rec.positions), np.isnan(want))
    np.testing.assert_allclose(rec.positions, want, rtol=1e-6, atol=1e-7, equal_nan=True)


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_c3d_numbers_as_the_manifest_says(name):
    rec = read_c3d(_need(C3D / name))
    n_frames, n_markers, rate, units, n_gappy, up = EXPECTED[name]
    assert (rec.n_frames, len(rec.marker_names), rec.rate_hz, rec.meta["units"], rec.up_axis) == (
        n_frames, n_markers, rate, units, up)  # fmt: skip
    gappy = int(np.isnan(rec.positions).any(axis=2).any(axis=0).sum())
    if n_gappy is not None:
        assert gappy == n_gappy
    assert rec.first_frame == 1


def test_c3d_details_of_single_files():
    tennis = read_c3d(_need(TENNIS))
    assert tennis.marker_names[:3] == ("Derrick:C7", "Derrick:CLAV", "Derrick:LANK")
    assert tennis.meta["manufacturer"] == "OptiTrack" and tennis.meta["subjects"] == ["Derrick"]
    assert tennis.meta["up_axis_from"] == "default"
    # the head is 1.5-1.8 m above the floor of a Z-up lab, the ankle near it
    head = tennis.positions[0, tennis.marker_names.index("Derrick:RFHD")]
    ankle = tennis.positions[0, tennis.marker_names.index("Derrick:LANK")]
    assert 1.5 < head[2] < 1.8 and 0.0 < ankle[2] < 0.15

    bts = read_c3d(_need(C3D / "ktk_c3d_sample_BTS.c3d"))
    assert "r should" in bts.marker_names and "c7" in bts.marker_names
    assert bts.meta["up_axis_from"] == "POINT:Y_SCREEN"
    assert bts.meta["n_missing_residual"] == int(np.isnan(bts.positions[..., 0]).sum()) == 7661

    pyomeca = read_c3d(_need(C3D / "pyomeca_markers_analogs.c3d"))
    assert pyomeca.meta["manufacturer"] == "Vicon" and pyomeca.meta["subjects"] == ["boite", "Daphnee"]

    racing = read_c3d(_need(C3D / "ktk_kinematics_racing_full.c3d"))
    assert abs(racing.rate_hz - 69.9926) < 1e-4 and racing.rate_hz != 70.0
    assert {"Sternum", "AcromionR", "LateralEpicondyleR", "RadialStyloidR"} <= set(racing.marker_names)
    assert racing.meta["n_missing_nan"] == 6384  # stored as NaN floats, residual 0


def test_real_and_int_storage_give_the_same_points():
    real = read_c3d(_need(C3D / "c3dorg_Sample01_Eb015pr.c3d"))
    integer = read_c3d(_need(C3D / "c3dorg_Sample01_Eb015pi.c3d"))
    assert real.marker_names == integer.marker_names
    np.testing.assert_array_equal(np.isnan(real.positions), np.isnan(integer.positions))
    # the INT file stores multiples of its scale, 0.0833 mm
    np.testing.assert_allclose(real.positions, integer.positions, atol=0.09e-3, equal_nan=True)


def test_units_option_overrides_the_file():
    rec = read_recording(_need(TENNIS), units="mm")
    ref = read_recording(TENNIS)
    assert rec.meta["units"] == "m" and rec.meta["units_used"] == "mm"
    np.testing.assert_allclose(rec.positions, ref.positions * 1e-3, rtol=1e-6)
    with pytest.raises(FormatError, match="unknown length unit 'furlong'"):
        read_recording(TENNIS, units="furlong")


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.name)
def test_write_c3d_round_trip_of_every_shared_file(path, tmp_path):
    rec = read_c3d(path)
    out = tmp_path / "copy.c3d"
    write_c3d(out, rec)
    back = read_c3d(out)
    assert back.marker_names == rec.marker_names
    assert back.rate_hz == rec.rate_hz and back.first_frame == rec.first_frame and back.up_axis == rec.up_axis
    assert back.meta["units"] == "m"
    np.testing.assert_array_equal(np.isnan(back.positions), np.isnan(rec.positions))
    np.testing.assert_allclose(back.positions, rec.positions, rtol=2**-23, atol=0, equal_nan=True)


@pytest.mark.parametrize("first_frame", [0, 1, 1000, 65535, 65536, 3_000_000])
def test_write_c3d_keeps_first_frame_gaps_and_up_axis(tmp_path, first_frame):
    rng = np.random.default_rng(7)
    pos = rng.uniform(-2, 2, (40, 3, 3)).astype(np.float32)
    pos[5, 1] = np.nan
    pos[20:30, 2] = np.nan
    rec = Recording(("Anna:LWRA", "Anna:RWRA", "x"), pos, 119.88, first_frame, "y")
    out = tmp_path / "w.c3d"
    write_c3d(out, rec)
    back = read_c3d(out)
    assert back.first_frame == first_frame and back.rate_hz == pytest.approx(119.88, rel=1e-7)
    assert back.up_axis == "y" and back.marker_names == rec.marker_names
    np.testing.assert_array_equal(back.positions, pos)  # float32 in, float32 out, NaN where NaN
    # what the file itself says, through ezc3d: residual -1 exactly where the recording had NaN
    res = ezc3d.c3d(str(out))["data"]["meta_points"]["residuals"][0]
    np.testing.assert_array_equal(res.T < 0, np.isnan(pos).any(axis=2))


def test_write_c3d_refuses_what_c3d_cannot_hold(tmp_path):
    rec = Recording(("a",), np.zeros((3, 1, 3)), 30.0, -5)
    with pytest.raises(FormatError, match="first frame -5"):
        write_c3d(tmp_path / "neg.c3d", rec)
    with pytest.raises(FormatError, match="must end in .c3d"):
        write_c3d(tmp_path / "x.trc", Recording(("a",), np.zeros((3, 1, 3)), 30.0, 1))


# --- bad input: one clear FormatError (a LivelabanError), never another exception ---------------------------


def _bad(path: Path, match: str) -> None:
    for reader in (read_recording, read_c3d):
        with pytest.raises(FormatError, match=match) as info:
            reader(path)
        assert isinstance(info.value, LivelabanError)
        assert str(path) in str(info.value)


def test_empty_c3d(tmp_path):
    path = tmp_path / "empty.c3d"
    path.write_bytes(b"")
    _bad(path, "is empty")


def test_truncated_c3d(tmp_path):
    data = _need(TENNIS).read_bytes()
    path = tmp_path / "cut.c3d"
    path.write_bytes(data[:100_000])  # ezc3d alone would silently return 154 of 1092 frames
    _bad(path, r"truncated: its header promises 1092 frames .* \(154 whole frames\)")
    path.write_bytes(data[:1000])  # inside the parameter section
    _bad(path, "truncated in its parameter section")
    path.write_bytes(data[:300])  # inside the header
    _bad(path, "too short for a C3D header")


def test_random_bytes_c3d(tmp_path):
    rng = np.random.default_rng(1)
    path = tmp_path / "noise.c3d"
    noise = bytearray(rng.integers(0, 256, 4096, dtype=np.uint8).tobytes())
    noise[1] = 0x17
    path.write_bytes(bytes(noise))
    _bad(path, "not a C3D file")
    noise[0], noise[1] = 2, 0x50  # right key, random parameters: ezc3d would raise RuntimeError
    path.write_bytes(bytes(noise))
    _bad(path, "C3D")


def test_corrupted_parameters_never_crash(tmp_path):
    """Seeded corruption of the real file's parameter section: each read works or gives FormatError.

    (A parameter turned into a group once made ezc3d segfault; the parameter walk now refuses it.)
    """
    data = _need(TENNIS).read_bytes()
    rng = random.Random(2)
    path = tmp_path / "mutant.c3d"
    outcomes = {"read": 0, "refused": 0}
    for _ in range(40):
        b = bytearray(data)
        for _ in range(rng.randint(1, 20)):
            b[512 + rng.randrange(512 * b[514])] = rng.randrange(256)
        path.write_bytes(bytes(b))
        try:
            read_recording(path)
            outcomes["read"] += 1
        except FormatError:
            outcomes["refused"] += 1
    assert outcomes["refused"] > 0 and sum(outcomes.values()) == 40
    b = bytearray(data)
    b[1392] = 131  # POINT:DESCRIPTIONS's group id made negative: the case that crashed ezc3d
    path.write_bytes(bytes(b))
    _bad(path, "C3D")
    # without POINT:USED ezc3d reads 0 points and says nothing
    b = bytearray(data)
    at = data.index(b"USED", 512)
    b[at : at + 4] = b"USEX"
    path.write_bytes(bytes(b))
    _bad(path, "no POINT:USED parameter")


def test_wrong_extension_and_missing_file(tmp_path):
    with pytest.raises(FormatError, match=r"unsupported file type '.xyz'.*\['.amc', '.bvh', '.c3d', '.trc', '.tsv'\]"):
        read_recording(tmp_path / "take.xyz")
    with pytest.raises(FormatError, match="no such file"):
        read_recording(tmp_path / "absent.c3d")
    with pytest.raises(FormatError, match="skeleton= applies to .amc files only"):
        read_recording(_need(TENNIS), skeleton="86.asf")


def _cut_with_header_frames(tmp_path, first: int, last: int, n_frames: int = 3) -> tuple[Path, Recording]:
    """The c3d.org INT sample cut to its first `n_frames` frames, the header's first and last frame words set."""
    import struct

    raw = _need(C3D / "c3dorg_Sample01_Eb015pi.c3d").read_bytes()
    out = bytearray(raw[: 10 * 512 + n_frames * (4 * 26 + 64) * 2])  # data from block 11, 26 points, 64 analog
    out[6:10] = struct.pack("<2H", first, last)
    path = tmp_path / f"cut_{first}_{last}.c3d"
    path.write_bytes(bytes(out))
    return path, read_c3d(C3D / "c3dorg_Sample01_Eb015pi.c3d")


def test_header_frames_are_read_even_when_the_data_holds_more(tmp_path, caplog):
    """ezc3d reads every frame the file's size allows (found by the fuzz): the header's frames are what is read."""
    path, full = _cut_with_header_frames(tmp_path, 2, 3)
    rec = read_c3d(path)
    assert rec.n_frames == 2 and rec.first_frame == 2
    np.testing.assert_array_equal(rec.positions, full.positions[:2])
    said = "the header holds frames 2..3 (2 frames), the data section 3 frames"
    assert rec.meta["discrepancies"] == [said] and said in caplog.text
    path, _ = _cut_with_header_frames(tmp_path, 1, 3)
    assert read_c3d(path).meta["discrepancies"] == []


def test_header_whose_last_frame_precedes_its_first_is_refused(tmp_path):
    path, _ = _cut_with_header_frames(tmp_path, 5, 3)
    with pytest.raises(FormatError, match=r"header's frames run from 5 to 3: no frame"):
        read_c3d(path)


@pytest.mark.parametrize("group_param", [b"\x06\x05LABELS", b"\x06\x02FORMAT", b"\x05\x02UNITS"])
def test_char_parameter_without_dimensions_is_refused_not_a_crash(tmp_path, group_param):
    """Found by the fuzz: ezc3d 1.x dies of a segmentation fault on a char parameter with 0 dimensions (a
    ROTATION:LABELS whose dimension count byte was hit); the parameter walk refuses it first."""
    path = tmp_path / "small.c3d"
    rec = read_c3d(_need(TENNIS))
    write_c3d(path, Recording(rec.marker_names[:3], rec.positions[:4, :3], rec.rate_hz))
    raw = bytearray(path.read_bytes())
    k = raw.index(group_param + b"\x07\x00\xff\x02") + len(group_param) + 3  # its dimension count: 2 -> 0
    raw[k] = 0
    path.write_bytes(bytes(raw))
    with pytest.raises(FormatError, match=r"C3D parameter '\w+' at byte \d+ is text without dimensions"):
        read_c3d(path)


@pytest.mark.parametrize("param", [b"\x06\x01LABELS", b"\x05\x01UNITS", b"\x08\x01Y_SCREEN", b"\x0c\x01DESCRIPTIONS"])
def test_text_parameter_stored_as_numbers_is_refused(tmp_path, param):
    """Found by the fuzz: POINT:LABELS stored as bytes (its type byte hit) gave a numpy ValueError."""
    path = tmp_path / "small.c3d"
    rec = read_c3d(_need(TENNIS))
    write_c3d(path, Recording(rec.marker_names[:3], rec.positions[:4, :3], rec.rate_hz))
    raw = bytearray(path.read_bytes())
    k = raw.index(param) + len(param) + 2  # its type: -1 (char) -> 1 (byte), the same size
    assert raw[k] == 0xFF
    raw[k] = 1
    path.write_bytes(bytes(raw))
    name = param[2:].decode()
    if name == "DESCRIPTIONS":  # not read: the file reads, with its labels
        assert read_c3d(path).marker_names == rec.marker_names[:3]
        return
    with pytest.raises(FormatError, match=rf"POINT:{name} is not text"):
        read_c3d(path)


def test_numeric_parameter_stored_as_text_is_refused(tmp_path):
    path = tmp_path / "small.c3d"
    rec = read_c3d(_need(TENNIS))
    write_c3d(path, Recording(rec.marker_names[:3], rec.positions[:4, :3], rec.rate_hz, first_frame=7))
    raw = bytearray(path.read_bytes())
    k = raw.index(b"\x12\x04ACTUAL_START_FIELD") + 22  # its type: 2 (int16) -> -1 (char), dims (4,)
    assert raw[k : k + 3] == b"\x02\x01\x02"
    raw[k : k + 3] = b"\xff\x01\x04"
    path.write_bytes(bytes(raw))
    with pytest.raises(FormatError, match=r"TRIAL:ACTUAL_START_FIELD is not a number"):
        read_c3d(path)


@pytest.mark.parametrize("param", [b"\x05\x02SCALE", b"\x06\x02OFFSET"])
def test_analog_channels_without_scale_or_offset_are_refused_not_a_crash(tmp_path, param):
    """Found by the fuzz: ezc3d dies of a segmentation fault reading analog channels whose ANALOG:SCALE or
    ANALOG:OFFSET is missing (a byte of the name hit); the parameter walk refuses the file first."""
    path, _ = _cut_with_header_frames(tmp_path, 1, 3)
    raw = bytearray(path.read_bytes())
    raw[raw.index(param, 512) + 2] = ord("5")  # "SCALE" -> "5CALE": the parameter is gone
    path.write_bytes(bytes(raw))
    name = param[2:].decode()
    with pytest.raises(FormatError, match=rf"64 analog samples a frame but no ANALOG:{name}"):
        read_c3d(path)


def test_parameter_running_past_the_section_is_refused(tmp_path):
    """Found by the fuzz: an entry whose offset and size both reach past the parameter section gave IndexError."""
    import struct

    path = tmp_path / "small.c3d"
    rec = read_c3d(_need(TENNIS))
    write_c3d(path, Recording(rec.marker_names[:3], rec.positions[:4, :3], rec.rate_hz))
    raw = bytearray(path.read_bytes())
    k = raw.index(b"\x04\x05RATE", 512)  # ROTATION:RATE, a float scalar near the section's end
    raw[k + 6 : k + 8] = struct.pack("<h", 0x7FFF)  # its offset: far past the section
    raw[k + 8 : k + 11] = b"\x04\x01\xff"  # float, one dimension of 255: 1020 bytes
    path.write_bytes(bytes(raw))
    with pytest.raises(FormatError, match=r"C3D parameter 'RATE' at byte \d+ holds more than its entry|parameter chain"):
        read_c3d(path)


@pytest.mark.parametrize("as_group", [False, True])
def test_description_length_byte_of_255_is_refused_not_a_crash(tmp_path, as_group):
    """Found by the fuzz: ezc3d reads a description's length as a signed byte and dies of a segmentation fault on
    255 (-1), whether the entry is a parameter or (its id byte hit) a group; lengths from 128 are refused."""
    path, _ = _cut_with_header_frames(tmp_path, 1, 3)
    raw = bytearray(path.read_bytes())
    k = raw.index(b"\x0c\x02DESCRIPTIONS", 1024)  # ANALOG:DESCRIPTIONS, 32 x 32 characters
    if as_group:
        raw[k + 1] = 222  # its id: 2 -> -34, a group whose description length is then the type byte, 0xff
    else:
        raw[k + 2 + 12 + 2 + 4 + 32 * 32] = 255  # its description's length
    path.write_bytes(bytes(raw))
    with pytest.raises(FormatError, match=r"C3D (group|parameter) 'DESCRIPTIONS' at byte \d+: description length 255"):
        read_c3d(path)
