"""The `livelaban` command end to end on a short replay, as madmom's tests call each program's main()."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from oscpeer import Dump, needs_oscdump
from tinymodel import demo_setup

from livelaban.cli import main, read_truth
from livelaban.errors import FormatError

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "replay" / "demo.c3d"
TRUTH = ROOT / "replay" / "demo.boundaries.csv"


@pytest.fixture(scope="module")
def config_file(tmp_path_factory):
    """A config for a tiny fitted model (the shipped model's tests live with the model)."""
    cfg = demo_setup(tmp_path_factory.mktemp("model"), end_s=24.0)["cfg"]
    path = tmp_path_factory.mktemp("cfg") / "config.yaml"
    path.write_text(yaml.safe_dump({
        "markers": {"limbs": ["right_arm"]},  # the tiny model is an arm's
        "model": {"path": cfg.model.path},
        "scorer": {"max_shift": 1, "confidence": cfg.scorer.confidence},
        "peaks": {"min_peak": cfg.peaks.min_peak},
        "osc": {"targets": []},
    }))
    return path


def _short_demo(tmp_path, seconds=20.0):
    """The first seconds of the demo as a C3D of their own (record replays and writes it)."""
    out = tmp_path / "short.c3d"
    assert main(["record", f"replay:{DEMO}?speed=0&end_s={seconds}", str(out)]) == 0
    return out


def test_drivers_lists_installed_schemes(capsys):
    assert main(["drivers"]) == 0
    out = capsys.readouterr().out
    assert "replay:" in out and "speed=1.0" in out


def test_segment_csv_and_json(tmp_path, config_file, capsys):
    short = _short_demo(tmp_path)
    out_csv = tmp_path / "out.csv"
    assert main(["segment", str(short), "-o", str(out_csv), "--config", str(config_file)]) == 0
    rows = list(csv.DictReader(out_csv.open()))
    bounds = [r for r in rows if r["kind"] == "boundary"]
    assert len(bounds) >= 2 and all(int(r["frame"]) < 600 for r in bounds)
    assert [int(r["frame"]) for r in bounds] == sorted(int(r["frame"]) for r in bounds)
    out_json = tmp_path / "out.json"
    assert main(["segment", str(short), "-o", str(out_json), "--config", str(config_file)]) == 0
    doc = json.loads(out_json.read_text())
    assert [b["frame"] for b in doc["boundaries"]] == [int(r["frame"]) for r in bounds]
    assert len(doc["segments"]) == len(bounds) - 1


def test_segment_json_all_events_lists_what_run_sends(tmp_path, config_file):
    """--all-events: provisional, final and retracted boundaries and segments, in the order they were decided,
    each with frame, t_s, decided_at and status; the final boundaries are those of the default output."""
    short = _short_demo(tmp_path)
    plain, every = tmp_path / "plain.json", tmp_path / "all.json"
    assert main(["segment", str(short), "-o", str(plain), "--config", str(config_file)]) == 0
    assert main(["segment", str(short), "-o", str(every), "--all-events", "--config", str(config_file)]) == 0
    events = json.loads(every.read_text())["events"]
    for e in events:
        assert {"kind", "frame", "t_s", "decided_at", "status"} <= set(e) and e["decided_at"] >= e["frame"]
    kinds = {(e["kind"], e["status"]) for e in events}
    assert {("boundary", "provisional"), ("boundary", "final"), ("segment", "final")} <= kinds
    assert [e["decided_at"] for e in events] == sorted(e["decided_at"] for e in events)
    finals = [e for e in events if e["kind"] == "boundary" and e["status"] == "final"]
    assert finals == [{"kind": "boundary", **b} for b in json.loads(plain.read_text())["boundaries"]]
    retracted = [e["frame"] for e in events if e["status"] == "retracted"]
    provisional = [e["frame"] for e in events if e["status"] == "provisional"]
    assert set(retracted) <= set(provisional)
    rows = list(csv.DictReader(_segment_csv(tmp_path, short, config_file).open()))
    assert [(r["kind"], int(r["frame"]), r["status"]) for r in rows] == [
        (e["kind"], e["frame"], e["status"]) for e in events]


def _segment_csv(tmp_path, short, config_file):
    out = tmp_path / "all.csv"
    assert main(["segment", str(short), "-o", str(out), "--all-events", "--config", str(config_file)]) == 0
    return out


def test_eval_prints_table5_and_f1(tmp_path, config_file, capsys):
    assert main(["eval", f"replay:{DEMO}?speed=0&end_s=20", "--truth", str(TRUTH), "--config", str(config_file)]) == 0
    out = capsys.readouterr().out
    assert "boundaries found" in out and "| Manual Boundaries |" in out and "F1@0.5s: " in out
    assert "latency final: n " in out and "latency provisional: n " in out
    assert "provisional F1@0.25s: " in out and "F1@0.5s: " in out and "retracted share: " in out


def test_plot_writes_a_png(tmp_path, config_file):
    png = tmp_path / "hist.png"
    assert main(["plot", f"replay:{DEMO}?speed=0&end_s=15", "-o", str(png), "--truth", str(TRUTH),
                 "--config", str(config_file)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


@needs_oscdump
def test_run_sends_to_osc_and_prints_boundaries(tmp_path, config_file):
    dump = Dump("udp")
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "livelaban.cli", "run", f"replay:{DEMO}?speed=10&end_s=20",
             "--config", str(config_file), "--osc", f"udp://127.0.0.1:{dump.port}"],
            capture_output=True, text=True, timeout=120,
        )
        assert proc.returncode == 0, proc.stderr
        printed = [line for line in proc.stdout.splitlines() if line.startswith("boundary final")]
        assert printed and "status:" in proc.stderr and "done:" in proc.stderr
        first = proc.stderr.splitlines()[0]  # the model it loaded, named with its accuracy, comes first
        assert "models arm: " in first and "tiny.onnx, accuracy unknown" in first  # a test model has no report
        got = dump.messages(len(printed), timeout_s=3.0)
        finals = [m for m in got if m[0] == "/livelaban/boundary" and m[2][-1] == "final"]
        while len(finals) < len(printed):
            m = dump.messages(1)[0]
            if m[0] == "/livelaban/boundary" and m[2][-1] == "final":
                finals.append(m)
        assert [int(m[2][1]) for m in finals] == [int(line.split("frame")[1].split()[0]) for line in printed]
    finally:
        dump.close()


def test_errors_are_one_line_and_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("peaks:\n  min_peak: high\n")
    assert main(["segment", str(DEMO), "--config", str(bad)]) == 2
    assert "livelaban: error: peaks.min_peak: expected float, got 'high'" in capsys.readouterr().err
    junk = tmp_path / "junk.c3d"
    junk.write_bytes(b"\x00" * 100)
    assert main(["segment", str(junk)]) == 2
    assert capsys.readouterr().err.startswith("livelaban: error: ")


def test_a_file_whose_markers_do_not_fit_is_an_error(tmp_path, capsys):
    bts = ROOT.parent / "shared" / "data" / "c3d" / "ktk_c3d_sample_BTS.c3d"
    if not bts.exists():
        pytest.skip("../shared/data is absent")
    assert main(["segment", str(bts)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("livelaban: error: ") and "wrist" in err and "r should" in err


def test_read_truth_columns(tmp_path):
    assert read_truth(str(TRUTH))[:2] == [30, 101]
    t = tmp_path / "t.csv"
    t.write_text("t_s\n1.0\n2.5\n")
    assert read_truth(str(t)) == [30, 75]
    t.write_text("when\n1\n")
    with pytest.raises(FormatError, match="needs a 'frame' or 't_s' column"):
        read_truth(str(t))
