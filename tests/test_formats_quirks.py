"""What real tools write, each quirk in a small file the test writes: the readers take it and read its values.

OpenSim ends TRC files with tab-only lines; Windows tools write CRLF and a BOM; Excel's "Unicode text" is UTF-16;
a spreadsheet or QTM in a European locale writes decimal commas (semicolons between cells in a CSV-like TRC);
headers miscount their frames; marker names carry spaces.
"""

from __future__ import annotations

import logging

import numpy as np
import pytest
from livelaban.drivers.formats import read_recording
from livelaban.drivers.formats.asfamc import read_amc
from livelaban.drivers.formats.bvh import read_bvh
from livelaban.drivers.formats.trc import read_trc
from livelaban.drivers.formats.tsv import read_tsv

from livelaban.errors import FormatError

# Three frames of two markers, millimetres; every value exact in binary so that text round trips are exact.
NAMES = ("R ASIS", "L.ASIS")
MM = np.array(
    [
        [[1.5, 2.25, -3.0], [400.0, 5.5, 6.125]],
        [[1.75, 2.5, -3.25], [401.0, 5.75, 6.25]],
        [[2.0, 2.75, -3.5], [402.5, 6.0, 6.375]],
    ]
)
TIMES = (0.0, 0.01, 0.02)


def _num(x: float, comma: bool) -> str:
    text = f"{x:g}"
    return text.replace(".", ",") if comma else text


def _trc(sep: str = "\t", eol: str = "\n", *, comma: bool = False, num_frames: int = 3, tail: str = "") -> str:
    """An OpenSim-style TRC: 5 header lines, a blank line, the rows; `tail` follows the last row."""
    lines = [
        sep.join(["PathFileType", "4", "(X/Y/Z)", "quirk.trc"]),
        sep.join(["DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units", "OrigDataRate",
                  "OrigDataStartFrame", "OrigNumFrames"]),
        sep.join([_num(100.0, comma), "100", str(num_frames), "2", "mm", "100", "1", str(num_frames)]),
        sep.join(["Frame#", "Time", NAMES[0], "", "", NAMES[1], "", ""]),
        sep.join(["", "", "X1", "Y1", "Z1", "X2", "Y2", "Z2"]),
        "",
    ]  # fmt: skip
    for k in range(3):
        cells = [str(k + 1), _num(TIMES[k], comma)] + [_num(v, comma) for v in MM[k].ravel()]
        lines.append(sep.join(cells))
    return eol.join(lines) + eol + tail


def _write(tmp_path, name: str, data: str | bytes, encoding: str = "utf-8"):
    path = tmp_path / name
    path.write_bytes(data if isinstance(data, bytes) else data.encode(encoding))
    return path


def _assert_values(rec, n_frames: int = 3) -> None:
    assert rec.marker_names == NAMES and rec.n_frames == n_frames and rec.first_frame == 1
    np.testing.assert_array_equal(rec.positions, (MM[:n_frames] / 1000.0).astype(np.float32))
    if rec.times_s is not None:
        np.testing.assert_allclose(rec.times_s, TIMES[:n_frames])


@pytest.mark.parametrize(
    "tail",
    ["\t\t\t\t\t\t\t\t\n\t\t\t\t\t\t\t\t\n", "\t\t\t", "\n\n\n", "   \n \t \n", "\t \t\r\n"],
    ids=["tab-only lines", "tab-only last line", "blank lines", "white space", "mixed"],
)
def test_trc_opensim_tab_only_and_blank_trailing_lines(tmp_path, tail):
    rec = read_trc(_write(tmp_path, "a.trc", _trc(tail=tail)))
    _assert_values(rec)
    assert rec.meta["discrepancies"] == [] and rec.meta["dropped_partial_rows"] == 0


def test_trc_crlf_bom_and_names_with_spaces(tmp_path):
    rec = read_recording(_write(tmp_path, "a.trc", "\ufeff" + _trc(eol="\r\n", tail="\t\t\r\n")))
    _assert_values(rec)
    assert rec.marker_names[0] == "R ASIS" and rec.meta["delimiter"] == "\t"


def test_trc_bom_before_latin1_text(tmp_path):
    text = _trc().replace("L.ASIS", "Épaule")
    rec = read_trc(_write(tmp_path, "a.trc", b"\xef\xbb\xbf" + text.encode("latin-1")))
    assert rec.marker_names == ("R ASIS", "Épaule")  # not "ï»¿PathFileType", not U+FFFD
    np.testing.assert_array_equal(rec.positions, (MM / 1000.0).astype(np.float32))


@pytest.mark.parametrize("encoding", ["utf-16", "utf-16-be"])
def test_trc_utf16_with_bom_as_excel_unicode_text(tmp_path, encoding):
    text = ("\ufeff" if encoding == "utf-16-be" else "") + _trc(eol="\r\n")
    _assert_values(read_trc(_write(tmp_path, "a.trc", text, encoding)))


def test_trc_decimal_commas_tab_separated(tmp_path):
    rec = read_trc(_write(tmp_path, "a.trc", _trc(comma=True)))
    _assert_values(rec)
    assert rec.meta["decimal_comma"] and rec.rate_hz == 100.0


def test_trc_semicolons_and_decimal_commas_european_spreadsheet(tmp_path):
    rec = read_trc(_write(tmp_path, "a.trc", _trc(sep=";", eol="\r\n", comma=True, tail=";;;;;;;;\r\n")))
    _assert_values(rec)
    assert rec.meta["delimiter"] == ";" and rec.meta["decimal_comma"]


def test_trc_frame_count_disagreeing_rows_taken_and_said_once(tmp_path, caplog):
    path = _write(tmp_path, "a.trc", _trc(num_frames=900))
    with caplog.at_level(logging.WARNING, logger="livelaban.drivers.formats"):
        rec = read_trc(path)
    _assert_values(rec)
    said = ["NumFrames says 900, the file holds 3 frames (3 rows)"]
    assert rec.meta["discrepancies"] == said and rec.meta["header_num_frames"] == 900
    assert [r.getMessage() for r in caplog.records] == [f"{str(path)!r}: {said[0]}"]


def test_trc_frame_numbers_as_spreadsheets_write_them(tmp_path):
    text = _trc().replace("\n1\t", "\n1.0\t").replace("\n2\t", "\n2.0\t")
    _assert_values(read_trc(_write(tmp_path, "a.trc", text)))
    with pytest.raises(FormatError, match=r"line 8: Frame# is not a whole number: '2.5'"):
        read_trc(_write(tmp_path, "b.trc", _trc().replace("\n2\t", "\n2.5\t")))


# A QTM 3D TSV export of the same three frames (QTM ends the Frame/Time row and data rows with a tab).
def _tsv(eol: str = "\n", *, comma: bool = False, frames: int = 3, tail: str = "") -> str:
    head = [
        f"NO_OF_FRAMES\t{frames}", "NO_OF_CAMERAS\t6", "NO_OF_MARKERS\t2", "FREQUENCY\t100", "NO_OF_ANALOG\t0",
        "ANALOG_FREQUENCY\t0", "DESCRIPTION\t--", "TIME_STAMP\t2026-01-19, 10:19:43.755\t2063631.96175450",
        "DATA_INCLUDED\t3D", "MARKER_NAMES\t" + "\t".join(NAMES), "TRAJECTORY_TYPES\tMeasured\tMeasured",
        "Frame\tTime\t" + "\t".join(f"{n} {a}" for n in NAMES for a in "XYZ") + "\t",
    ]  # fmt: skip
    for k in range(3):
        values = [_num(v, comma) for v in MM[k].ravel()]
        head.append("\t".join([str(k + 1), _num(TIMES[k], comma), *values]) + "\t")
    return eol.join(head) + eol + tail


def test_tsv_decimal_commas_as_qtm_writes_them_in_a_european_locale(tmp_path):
    rec = read_tsv(_write(tmp_path, "a.tsv", _tsv(comma=True)))
    _assert_values(rec)
    assert rec.meta["decimal_comma"] and rec.rate_hz == 100.0
    assert "2026-01-19, 10:19:43.755" in rec.meta["header"]["TIME_STAMP"]  # header text keeps its commas


def test_tsv_crlf_bom_trailing_white_space_and_names_with_spaces(tmp_path):
    rec = read_recording(_write(tmp_path, "a.tsv", "\ufeff" + _tsv(eol="\r\n", tail="\t\t\r\n  \r\n\r\n")))
    _assert_values(rec)
    assert not rec.meta["decimal_comma"] and rec.meta["discrepancies"] == []


def test_tsv_frame_count_disagreeing_rows_taken_and_said_once(tmp_path, caplog):
    path = _write(tmp_path, "a.tsv", _tsv(frames=7))
    with caplog.at_level(logging.WARNING, logger="livelaban.drivers.formats"):
        rec = read_tsv(path)
    _assert_values(rec)
    assert rec.meta["discrepancies"] == ["NO_OF_FRAMES says 7, the file holds 3 rows"]
    assert len(caplog.records) == 1 and "NO_OF_FRAMES says 7" in caplog.records[0].getMessage()


def test_tsv_decimal_comma_frequency_and_fractional_frame_refused(tmp_path):
    rec = read_tsv(_write(tmp_path, "a.tsv", _tsv(comma=True).replace("FREQUENCY\t100", "FREQUENCY\t59,94")))
    assert rec.rate_hz == 59.94
    with pytest.raises(FormatError, match=r"line 13: Frame is not a whole number: '1.5'"):
        read_tsv(_write(tmp_path, "b.tsv", _tsv().replace("\n1\t0\t", "\n1.5\t0\t")))


_BVH = """HIERARCHY
ROOT Hips
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT Left Up Leg
\t{
\t\tOFFSET 10 0 0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 -40 0
\t\t}
\t}
}
MOTION
Frames: {frames}
Frame Time: 0.0333333
1 90 3 0 0 0 0 0 0
1 90 3 0 0 0 90 0 0
"""


def test_bvh_crlf_bom_tabs_trailing_spaces_and_a_joint_name_with_spaces(tmp_path):
    text = "\ufeff" + _BVH.replace("{frames}", "2").replace("\n", " \r\n") + "  \r\n\t\r\n"
    rec = read_bvh(_write(tmp_path, "a.bvh", text), units="cm")
    assert rec.marker_names == ("Hips", "Left Up Leg", "Left Up Leg_End") and rec.rate_hz == 30.0
    expect = np.array(
        [[[1, 90, 3], [11, 90, 3], [11, 50, 3]], [[1, 90, 3], [11, 90, 3], [51, 90, 3]]], dtype=np.float64
    )  # frame 2: the leg turned 90° about z, so its end points along +x
    np.testing.assert_allclose(rec.positions, expect / 100.0, atol=1e-6)
    assert rec.meta["discrepancies"] == [] and rec.meta["dropped_partial_rows"] == 0


@pytest.mark.parametrize("frames", ["1", "5"])
def test_bvh_frame_count_disagreeing_rows_taken_and_said_once(tmp_path, caplog, frames):
    path = _write(tmp_path, "a.bvh", _BVH.replace("{frames}", frames))
    with caplog.at_level(logging.WARNING, logger="livelaban.drivers.formats"):
        rec = read_bvh(path, units="cm")
    assert rec.n_frames == 2
    np.testing.assert_allclose(rec.positions[1, 2], [0.51, 0.90, 0.03], atol=1e-6)
    assert rec.meta["discrepancies"] == [f"Frames says {frames}, the file holds 2 rows"]
    assert [r.getMessage() for r in caplog.records] == [f"{path}: Frames says {frames}, the file holds 2 rows"]


_ASF = """# a one-bone skeleton as the CMU files lay it out
:version 1.10
:name tiny
:units
  mass 1.0
  length 1.0
  angle deg
:documentation
   written by a test
:root
   order TX TY TZ RX RY RZ
   axis XYZ
   position 0 0 0
   orientation 0 0 0
:bonedata
  begin
     id 1
     name arm
     direction 1 0 0
     length 10
     axis 0 0 0  XYZ
    dof rz
    limits (-180.0 180.0)
  end
:hierarchy
  begin
    root arm
  end
"""

_AMC = """# a comment
:FULLY-SPECIFIED
:DEGREES
1
root 1 2 3 0 0 0
arm 90
2
root 1 2 3 0 0 0
arm 0
"""


def test_asf_amc_crlf_bom_tabs_and_trailing_blank_lines(tmp_path):
    asf = _write(tmp_path, "tiny.asf", "\ufeff" + _ASF.replace("\n", "\r\n").replace("  ", "\t") + "\r\n \r\n")
    amc = _write(tmp_path, "tiny_01.amc", "\ufeff" + _AMC.replace("\n", "\r\n").replace(" ", "\t") + "\t\r\n\r\n")
    rec = read_amc(amc, skeleton=asf)
    assert rec.marker_names == ("root", "arm") and rec.n_frames == 2 and rec.first_frame == 1
    inch = 0.0254
    expect = np.array([[[1, 2, 3], [1, 12, 3]], [[1, 2, 3], [11, 2, 3]]]) * inch  # arm turned 90° about z, then 0°
    np.testing.assert_allclose(rec.positions, expect, atol=1e-6)
    assert read_recording(amc).marker_names == rec.marker_names  # found beside it: the only .asf there


def test_windows_1252_text_with_an_ellipsis_is_one_line_not_two(tmp_path):
    """Found by the fuzz: byte 0x85 ("…" in Windows-1252, NEL once decoded) and \\x0b, \\x0c split lines for
    `str.splitlines`; a file's lines end only at CR, LF or CRLF."""
    text = _trc().replace("quirk.trc", "C:\\essais…\\quirk.trc").replace("L.ASIS", "Épaule…")
    rec = read_trc(_write(tmp_path, "a.trc", text, "cp1252"))
    assert rec.marker_names == ("R ASIS", "Épaule…")
    np.testing.assert_array_equal(rec.positions, (MM / 1000.0).astype(np.float32))
    tsv = _tsv().replace("DESCRIPTION\t--", "DESCRIPTION\tessai 3…\x0bvue\x0cface")
    rec = read_tsv(_write(tmp_path, "a.tsv", tsv, "cp1252"))
    assert rec.meta["header"]["DESCRIPTION"] == "essai 3…\x0bvue\x0cface"
    _assert_values(rec)


def test_old_mac_cr_only_line_ends(tmp_path):
    _assert_values(read_trc(_write(tmp_path, "a.trc", _trc(eol="\r"))))
    _assert_values(read_tsv(_write(tmp_path, "a.tsv", _tsv(eol="\r"))))
    rec = read_bvh(_write(tmp_path, "a.bvh", _BVH.replace("{frames}", "2").replace("\n", "\r")), units="cm")
    np.testing.assert_allclose(rec.positions[1, 2], [0.51, 0.90, 0.03], atol=1e-6)


@pytest.mark.parametrize("cell", ["1e3086759", "-inf", "Infinity", "1e42"])
def test_infinite_coordinates_refused_with_their_line(tmp_path, cell):
    """Found by the fuzz: a coordinate too large for a float (or for float32 metres) read as inf."""
    text = _trc().replace("\t400\t", f"\t{cell}\t")
    with pytest.raises(FormatError, match=r"a.trc' line 7: a coordinate is not finite"):
        read_trc(_write(tmp_path, "a.trc", text))
    text = _tsv().replace("\t400\t", f"\t{cell}\t")
    with pytest.raises(FormatError, match=r"a.tsv' line 13: a coordinate is not finite"):
        read_tsv(_write(tmp_path, "a.tsv", text))


def test_trc_marker_names_sit_above_their_x_columns(tmp_path):
    """A name out of its column would hand its neighbours' columns to the wrong markers: refused, with its column."""
    text = _trc().replace("R ASIS\t\t\tL.ASIS\t\t", "R ASIS\t\tL.ASIS\t\t\t")
    with pytest.raises(FormatError, match=r"line 4: marker name 'L.ASIS' in column 5 is not above an X column"):
        read_trc(_write(tmp_path, "a.trc", text))
    packed = _trc().replace("R ASIS\t\t\tL.ASIS\t\t", "R ASIS\tL.ASIS")  # names only, one cell each
    rec = read_trc(_write(tmp_path, "b.trc", packed))
    _assert_values(rec)
    assert rec.meta["names_packed"]


def test_amc_skipped_frame_numbers_are_gaps_up_to_a_bound(tmp_path):
    asf = _write(tmp_path, "tiny.asf", _ASF)
    rec = read_amc(_write(tmp_path, "gap.amc", _AMC.replace("\n2\n", "\n5\n")), skeleton=asf)
    assert rec.n_frames == 5 and rec.meta["n_missing_frames"] == 3 and np.isnan(rec.positions[1:4]).all()
    np.testing.assert_allclose(rec.positions[4, 1], np.array([11, 2, 3]) * 0.0254, atol=1e-6)
    with pytest.raises(FormatError, match=r"frame numbers run from 1 to 100000002 over 2 frames"):
        read_amc(_write(tmp_path, "far.amc", _AMC.replace("\n2\n", "\n100000002\n")), skeleton=asf)
