"""Qualisys QTM TSV: written by our code from real recordings in QTM's layout, read back; QTM's own variants."""

from pathlib import Path

import numpy as np
import pytest
from livelaban.drivers.formats import read_recording
from livelaban.drivers.formats.c3d import read_c3d
from livelaban.drivers.formats.tsv import read_tsv, write_tsv

from livelaban.errors import FormatError, LivelabanError

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
TENNIS = DATA / "c3d" / "ktk_kinematics_tennis_serve.c3d"
RACING = DATA / "c3d" / "ktk_kinematics_racing_full.c3d"

# three decimals of a millimetre, plus float32 rounding of metres
TOL_M = 0.0005e-3 + 1e-7

# The head of a real QTM 3D export (format before FILE_VERSION 2.0.0), as QTM writes it: note the tab that
# ends the Frame/Time row; values in mm.
QTM_HEAD = (
    "NO_OF_FRAMES\t3\nNO_OF_CAMERAS\t10\nNO_OF_MARKERS\t2\nFREQUENCY\t100\nNO_OF_ANALOG\t0\n"
    "ANALOG_FREQUENCY\t0\nDESCRIPTION\t--\nTIME_STAMP\t2026-01-19, 10:19:43.755\t2063631.96175450\n"
    "DATA_INCLUDED\t3D\nMARKER_NAMES\tNew 0000\tNew 0002\nTRAJECTORY_TYPES\tMeasured\tMeasured\n"
)


def _need(path: Path) -> Path:
    if not path.is_file():
        pytest.skip(f"shared data file {path} is absent")
    return path


def test_tennis_serve_written_in_qtm_layout_and_read_back(tmp_path):
    rec = read_c3d(_need(TENNIS))
    path = tmp_path / "serve.tsv"
    write_tsv(path, rec, n_cameras=8)
    lines = path.read_text().splitlines()
    keys = [line.split("\t")[0] for line in lines[:12]]
    assert keys == [
        "NO_OF_FRAMES", "NO_OF_CAMERAS", "NO_OF_MARKERS", "FREQUENCY", "NO_OF_ANALOG", "ANALOG_FREQUENCY",
        "DESCRIPTION", "TIME_STAMP", "DATA_INCLUDED", "MARKER_NAMES", "TRAJECTORY_TYPES", "Frame",
    ]  # fmt: skip
    assert lines[0] == "NO_OF_FRAMES\t1092" and lines[2] == "NO_OF_MARKERS\t39" and lines[3] == "FREQUENCY\t50"
    assert lines[9].split("\t")[1:3] == ["Derrick:C7", "Derrick:CLAV"]
    assert lines[11].startswith("Frame\tTime\tDerrick:C7 X\tDerrick:C7 Y\tDerrick:C7 Z\t")
    assert len(lines) == 12 + 1092 and lines[12].split("\t")[0] == "1"
    first_c7_mm = [float(v) for v in lines[12].split("\t")[2:5]]
    np.testing.assert_allclose(first_c7_mm, rec.positions[0, 0] * 1000.0, atol=0.0005 + 1e-4)

    back = read_recording(path)
    assert back.meta["format"] == "qualisys-tsv" and back.meta["units"] == "mm"
    assert back.marker_names == rec.marker_names and back.rate_hz == 50.0
    assert back.n_frames == 1092 and back.first_frame == 1 and back.up_axis == "z"
    assert back.meta["discrepancies"] == [] and back.meta["header"]["NO_OF_CAMERAS"] == "8"
    np.testing.assert_allclose(back.positions, rec.positions, atol=TOL_M, rtol=0)
    np.testing.assert_allclose(back.times_s, (1 + np.arange(1092)) / 50.0, atol=5e-6)


def test_gaps_and_non_integer_rate_survive(tmp_path):
    rec = read_c3d(_need(RACING))
    path = tmp_path / "racing.tsv"
    write_tsv(path, rec)
    back = read_tsv(path)
    assert back.rate_hz == rec.rate_hz == 69.99261474609375
    np.testing.assert_array_equal(np.isnan(back.positions), np.isnan(rec.positions))
    assert back.meta["n_missing_zeros"] == int(np.isnan(rec.positions[..., 0]).sum()) == 6384
    np.testing.assert_allclose(back.positions, rec.positions, atol=TOL_M, rtol=0, equal_nan=True)


def test_reads_qtm_export_head_and_variants(tmp_path):
    path = tmp_path / "qtm.tsv"
    cols = "Frame\tTime\tNew 0000 X\tNew 0000 Y\tNew 0000 Z\tNew 0002 X\tNew 0002 Y\tNew 0002 Z\t\n"
    body = (
        "1\t0.00000\t819.834\t277.770\t22.421\t694.169\t-183.362\t97.003\n"
        "2\t0.01000\t0.000\t0.000\t0.000\t694.163\t-183.351\t96.985\n"
        "3\t0.02000\t819.851\t277.778\t22.400\t\t\t\n"
    )
    path.write_text(QTM_HEAD + cols + body)
    rec = read_tsv(path)
    assert rec.marker_names == ("New 0000", "New 0002") and rec.rate_hz == 100.0 and rec.n_frames == 3
    np.testing.assert_allclose(rec.positions[0], [[0.819834, 0.277770, 0.022421], [0.694169, -0.183362, 0.097003]])
    assert np.isnan(rec.positions[1, 0]).all() and np.isnan(rec.positions[2, 1]).all()
    assert rec.meta["n_missing_zeros"] == 1

    # FILE_VERSION 2.0.0 with an EVENT line, no Frame/Time columns, a header that counts 5 frames
    plain = "\n".join(line.split("\t", 2)[2] for line in body.splitlines()) + "\n"
    head = "FILE_VERSION\t2.0.0\n" + QTM_HEAD.replace("NO_OF_FRAMES\t3", "NO_OF_FRAMES\t5")
    head = head.replace("MARKER_NAMES", "EVENT\tstart\t1\t0.000\nMARKER_NAMES")
    path.write_text(head + plain)
    rec2 = read_tsv(path)
    assert rec2.meta["file_version"] == "2.0.0" and rec2.meta["events"] == [["start", "1", "0.000"]]
    assert rec2.times_s is None and rec2.first_frame == 1
    assert rec2.meta["discrepancies"] == ["NO_OF_FRAMES says 5, the file holds 3 rows"]
    np.testing.assert_array_equal(rec2.positions, rec.positions)


def _bad(path: Path, match: str) -> None:
    for reader in (read_recording, read_tsv):
        with pytest.raises(FormatError, match=match) as info:
            reader(path)
        assert isinstance(info.value, LivelabanError) and str(path) in str(info.value)


def test_empty_tsv(tmp_path):
    path = tmp_path / "empty.tsv"
    path.write_text("\n\n")
    _bad(path, "is empty")


def test_truncated_tsv(tmp_path):
    path = tmp_path / "cut.tsv"
    path.write_text(QTM_HEAD[:60])  # cut inside the header
    _bad(path, "not a QTM 3D TSV export")
    path.write_text(QTM_HEAD)  # header only
    _bad(path, "no data rows")
    cols = "Frame\tTime\ta X\ta Y\ta Z\tb X\tb Y\tb Z\t\n"
    row = "1\t0.00000\t819.834\t277.770\t22.421\t694.169\t-183.362\t97.003\n"
    path.write_text(QTM_HEAD + cols + row + "2\t0.01000\t819.8")  # cut while written: rows are trusted
    rec = read_tsv(path)
    assert rec.n_frames == 1 and rec.meta["dropped_partial_rows"] == 1
    assert rec.meta["discrepancies"] == ["NO_OF_FRAMES says 3, the file holds 1 rows"]
    path.write_text(QTM_HEAD + cols + "2\t0.01000\t819.8\n" + row)  # a short row inside the file
    _bad(path, r"line 13: 3 cells, 8 expected")


def test_random_bytes_tsv(tmp_path):
    path = tmp_path / "noise.tsv"
    path.write_bytes(np.random.default_rng(4).integers(0, 256, 3000, dtype=np.uint8).tobytes())
    _bad(path, "binary data|not a QTM")
    path.write_bytes(bytes(range(1, 256)) * 10)
    _bad(path, "not a QTM 3D TSV export")


def test_2d_export_and_bad_cells(tmp_path):
    path = tmp_path / "2d.tsv"
    path.write_text(QTM_HEAD.replace("DATA_INCLUDED\t3D", "DATA_INCLUDED\t2D") + "1\t2\t3\t4\t5\t6\n")
    _bad(path, "DATA_INCLUDED is '2D'")
    path.write_text(QTM_HEAD + "1\t0.0\t1\t2\tthree\t4\t5\t6\n")
    _bad(path, "line 12: a coordinate is not a number: 'three'")
