"""TRC reading: the shared pyomeca file against its own header and rows, variants, bad files."""

import csv
from pathlib import Path

import numpy as np
import pytest
from livelaban.drivers.formats import read_recording
from livelaban.drivers.formats.trc import read_trc

from livelaban.errors import FormatError, LivelabanError

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
TRC = DATA / "trc" / "pyomeca_markers.trc"


@pytest.fixture(scope="module")
def trc_text() -> str:
    if not TRC.is_file():
        pytest.skip(f"shared data file {TRC} is absent")
    return TRC.read_text()


def _rows(text: str, delimiter: str = ",") -> list[list[str]]:
    return list(csv.reader(text.splitlines(), delimiter=delimiter))


def test_shared_trc_against_its_header_and_rows(trc_text):
    rec = read_recording(TRC)
    rows = _rows(trc_text)
    header = dict(zip(rows[1], rows[2]))
    assert header["NumFrames"] == "652" and header["NumMarkers"] == "51" and header["Units"] == "mm"
    data = [r for r in rows[5:] if any(c.strip() for c in r)]
    assert len(data) == 93
    # the rows are trusted, the lie is recorded
    assert rec.n_frames == 93 and rec.meta["header_num_frames"] == 652 and rec.meta["n_rows"] == 93
    assert rec.meta["discrepancies"] == ["NumFrames says 652, the file holds 93 frames (93 rows)"]
    assert rec.rate_hz == float(header["DataRate"]) == 100.0
    assert rec.meta["units"] == "mm" and rec.meta["delimiter"] == ","
    names = tuple(c for c in rows[3][2:] if c)
    assert rec.marker_names == names and len(names) == 51
    assert names[:5] == ("ASISl", "ASISr", "PSISl", "PSISr", "STER") and names[-1] == "boite_arriere_gauche"
    assert rec.first_frame == int(data[0][0]) == 1
    np.testing.assert_allclose(rec.times_s, [float(r[1]) for r in data])
    assert rec.times_s[0] == 0.0 and rec.times_s[-1] == pytest.approx(0.92)
    values = np.array([[float(c) for c in r[2 : 2 + 153]] for r in data]).reshape(93, 51, 3)
    np.testing.assert_allclose(rec.positions, values / 1000.0, rtol=1e-6)
    assert rec.positions.dtype == np.float32
    np.testing.assert_allclose(rec.positions[0, 4], [0.6997365, 0.2228357, 0.6186591], rtol=1e-6)  # STER
    assert not np.isnan(rec.positions).any()


def test_tab_variant_gives_the_same(tmp_path, trc_text):
    path = tmp_path / "tab.trc"
    path.write_text(trc_text.replace(",", "\t"))
    tab, comma = read_trc(path), read_trc(TRC)
    assert tab.meta["delimiter"] == "\t" and tab.marker_names == comma.marker_names
    np.testing.assert_array_equal(tab.positions, comma.positions)


@pytest.mark.parametrize("unit,per_m", [("m", 1.0), ("cm", 100.0), ("in", 1 / 0.0254), ("mm", 1000.0)])
def test_units(tmp_path, trc_text, unit, per_m):
    rows = _rows(trc_text)
    rows[2][4] = unit
    for r in rows[6:]:
        r[2:] = [f"{float(c) / 1000.0 * per_m:.9g}" if c else c for c in r[2:]]
    path = tmp_path / f"{unit}.trc"
    path.write_text("\n".join(",".join(r) for r in rows) + "\n")
    rec = read_trc(path)
    assert rec.meta["units"] == unit
    np.testing.assert_allclose(rec.positions, read_trc(TRC).positions, rtol=1e-6)


def test_blank_cells_are_gaps_and_skipped_frames_stay_gaps(tmp_path, trc_text):
    rows = _rows(trc_text)
    rows[6][2:5] = ["", "", ""]  # frame 1, ASISl occluded
    rows[10][2 + 3 * 50 :] = []  # frame 5: the last marker's cells missing at the end of the line
    del rows[20]  # frame 15 not in the file
    path = tmp_path / "gaps.trc"
    path.write_text("\n".join(",".join(r) for r in rows) + "\n")
    rec, ref = read_trc(path), read_trc(TRC)
    assert rec.n_frames == 93 and rec.meta["n_rows"] == 92
    assert np.isnan(rec.positions[0, 0]).all() and not np.isnan(rec.positions[0, 1]).any()
    assert np.isnan(rec.positions[4, 50]).all() and not np.isnan(rec.positions[4, 49]).any()
    assert np.isnan(rec.positions[14]).all()
    assert rec.times_s[14] == pytest.approx(0.14)
    ok = ~np.isnan(rec.positions)
    np.testing.assert_array_equal(rec.positions[ok], ref.positions[ok])
    assert int(np.isnan(rec.positions[..., 0]).sum()) == 1 + 1 + 51


def test_last_row_cut_while_written_is_dropped(tmp_path, trc_text):
    path = tmp_path / "cut.trc"
    path.write_text(trc_text[: len(trc_text) - 400])  # ends in the middle of row 93, no line end
    rec = read_trc(path)
    assert rec.n_frames == 92 and rec.meta["dropped_partial_rows"] == 1


def _bad(path: Path, match: str) -> None:
    for reader in (read_recording, read_trc):
        with pytest.raises(FormatError, match=match) as info:
            reader(path)
        assert isinstance(info.value, LivelabanError) and str(path) in str(info.value)


def test_empty_trc(tmp_path):
    path = tmp_path / "empty.trc"
    path.write_text("")
    _bad(path, "is empty")


def test_truncated_trc(tmp_path, trc_text):
    path = tmp_path / "cut.trc"
    path.write_text("\n".join(trc_text.splitlines()[:2]) + "\n")
    _bad(path, "truncated: a TRC header has 5 lines, the file has 2")
    path.write_text("\n".join(trc_text.splitlines()[:6]) + "\n")
    _bad(path, "no data rows")


def test_random_bytes_trc(tmp_path):
    path = tmp_path / "noise.trc"
    path.write_bytes(np.random.default_rng(3).integers(0, 256, 3000, dtype=np.uint8).tobytes())
    _bad(path, "binary data|not a TRC file")
    path.write_bytes(b"PathFileType\t4\t(X/Y/Z)\tx.trc\n" + bytes(range(1, 255)) * 8)
    _bad(path, "TRC")


def test_malformed_trc_cells_and_units(tmp_path, trc_text):
    rows = _rows(trc_text)
    rows[8][7] = "12.3abc"
    path = tmp_path / "cell.trc"
    path.write_text("\n".join(",".join(r) for r in rows) + "\n")
    _bad(path, r"line 9: not a number: '12.3abc'")
    rows = _rows(trc_text)
    rows[2][4] = "furlong"
    path.write_text("\n".join(",".join(r) for r in rows) + "\n")
    _bad(path, "unknown length unit 'furlong'")
    rec = read_recording(path, units="mm")  # the option rescues a file that names its unit wrongly
    assert rec.meta["units"] == "furlong" and rec.meta["units_used"] == "mm"
