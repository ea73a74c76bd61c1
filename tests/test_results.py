"""What the README promises, with the SHIPPED model and the shipped config.yaml on the demo session.

Every other CLI and pipeline test runs a tiny model fitted in the test, so a change that ruins the shipped
model's segmentation would pass them all: these tests are the guard. The demo is segmented once per run
(`livelaban segment` and `livelaban eval` as the README runs them, side by side in two processes).

- The byte digest: `livelaban segment replay/demo.c3d` prints exactly what `tests/golden/demo_segment.sha256`
  holds. The boundaries: exactly `tests/golden/demo_boundaries.csv`. When a change is MEANT to move the
  output, regenerate both (the commands are in `tests/golden/README.md`) and say why in the commit.
- Against the truth (`replay/demo.boundaries.csv`, 41 boundaries) the README says F1 0.94 at ±0.5 s and a
  mean error of matched pairs of 5.0 frames at ±1 s. MARGIN: F1@0.5s >= 0.90 and mean error <= 6.0 frames;
  a change that moves them beyond that is a change of results and must update the README's numbers.
- `livelaban eval`'s printed numbers against values worked out by hand for a truth of four boundaries.
"""

from __future__ import annotations

import csv
import hashlib
import io
import re
import subprocess
import sys
from pathlib import Path

import pytest

from livelaban.evaluate import boundary_scores

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = Path(__file__).resolve().parent / "golden"
DEMO = "replay/demo.c3d"
TRUTH = ROOT / "replay" / "demo.boundaries.csv"
CLI = [sys.executable, "-c", "import sys; from livelaban.cli import main; sys.exit(main())"]

# The README's figures and the margin this test allows them (see the module docstring).
README_F1_05 = 0.94
README_MAE_1 = 5.0
F1_FLOOR, MAE_CEILING = 0.90, 6.0

# A small truth for `livelaban eval`: four boundaries at known distances from boundaries the shipped model
# finds (37, 70, 94, 134: the first four rows of the golden file, checked below).
SMALL_TRUTH = [35, 76, 103, 149]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """stdout of `livelaban segment replay/demo.c3d` (bytes) and of `livelaban eval` with SMALL_TRUTH (text),
    run from the repository root (so the shipped config.yaml and the shipped model are used)."""
    truth = tmp_path_factory.mktemp("truth") / "small.csv"
    truth.write_text("frame\n" + "".join(f"{f}\n" for f in SMALL_TRUTH))
    seg = subprocess.Popen([*CLI, "segment", DEMO], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    ev = subprocess.Popen([*CLI, "eval", DEMO, "--truth", str(truth)], cwd=ROOT, stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE)
    seg_out, seg_err = seg.communicate(timeout=600)
    ev_out, ev_err = ev.communicate(timeout=600)
    assert seg.returncode == 0, seg_err.decode()
    assert ev.returncode == 0, ev_err.decode()
    return {"segment": seg_out, "eval": ev_out.decode()}


def _final_boundaries(segment_csv: bytes) -> list[dict]:
    rows = csv.DictReader(io.StringIO(segment_csv.decode()))
    return [{k: r[k] for k in ("frame", "t_s", "strength", "decided_at")} for r in rows if r["kind"] == "boundary"]


def _golden() -> list[dict]:
    with open(GOLDEN / "demo_boundaries.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def test_segment_output_digest(runs):
    want = (GOLDEN / "demo_segment.sha256").read_text().split()[0]
    assert hashlib.sha256(runs["segment"]).hexdigest() == want


def test_final_boundaries_equal_the_golden_file(runs):
    got, golden = _final_boundaries(runs["segment"]), _golden()
    assert len(golden) == 42
    assert got == golden


def test_shipped_model_scores_what_the_readme_says(runs):
    pred = [int(r["frame"]) for r in _final_boundaries(runs["segment"])]
    with open(TRUTH, newline="") as fh:
        truth = [int(r["frame"]) for r in csv.DictReader(fh)]
    assert len(truth) == 41
    s = boundary_scores(pred, truth, fps=30.0, n_frames=2250)["tolerances"]
    f1, mae = s[0.5]["f1"], s[1.0]["mae_frames"]
    assert round(f1, 2) == README_F1_05 and round(mae, 1) == README_MAE_1  # the README is current
    assert f1 >= F1_FLOOR and mae <= MAE_CEILING


def test_readme_quotes_the_figures_this_test_checks():
    text = (ROOT / "README.md").read_text()
    assert f"F1 {README_F1_05:.2f} at ±0.5 s" in text
    assert f"mean error of matched pairs {README_MAE_1:.1f} frames" in text


def _value(text: str, key: str) -> float:
    (m,) = re.findall(rf"^{re.escape(key)}: (\S+)$", text, re.M)
    return float(m)


def test_eval_numbers_equal_a_hand_computation(runs):
    text = runs["eval"]
    found = [int(r["frame"]) for r in _golden()]
    assert found[:4] == [37, 70, 94, 134] and found[4] - 149 > 30  # the premise of the numbers below
    # 42 found, 4 true. Distances to the nearest found: |37-35| 2, |70-76| 6, |94-103| 9, |134-149| 15.
    # ±0.25 s = 7.5 frames: 2 pairs (2, 6); ±0.5 s = 15 frames (inclusive) and ±1 s: all 4 (2, 6, 9, 15).
    # P = k / 42, R = k / 4, F1 = 2PR / (P + R) = 2k / (42 + 4).
    assert _value(text, "n_pred") == 42 and _value(text, "n_true") == 4
    assert _value(text, "pred_per_min") == 33.6 and _value(text, "true_per_min") == 3.2  # 75 s
    for tol, k, mae in (("0.25", 2, 4.0), ("0.5", 4, 8.0), ("1", 4, 8.0)):
        assert _value(text, f"P@{tol}s") == round(k / 42, 3)
        assert _value(text, f"R@{tol}s") == round(k / 4, 3)
        assert _value(text, f"F1@{tol}s") == round(2 * k / 46, 3)
        assert _value(text, f"MAE@{tol}s") == mae
    assert "Mean difference 8.00 frames; unmatched predictions 38 (tolerance 30 frames)." in text
    assert "| Causal Difference | 2 | 6 | 9 | 15 |" in text
    # Final decision latency (decided_at - frame) of the 42 golden boundaries, sorted: 54 (the last, decided
    # at the end of the stream), 109 x 4, 110 x 11, 111 x 5, 112 x 7, 113 x 4, 114 x 3, 115, 116 x 2, 117 x 4
    # (111 frames = the peak bin's finality, minus `shift` 2; the rest within `fall` 8 bins: the resting left
    # arm votes nothing but the bound on the votes still to come counts both arms, decision 31).
    # p50 (linear, rank 0.5 * 41 = 20.5) = 111.5 frames = 3.72 s; p95 (rank 38.95) = 117 frames = 3.90 s;
    # max 117 frames = 3.90 s.
    lags = sorted(int(r["decided_at"]) - int(r["frame"]) for r in _golden())
    assert lags == ([54] + [109] * 4 + [110] * 11 + [111] * 5 + [112] * 7 + [113] * 4 + [114] * 3 + [115]
                    + [116] * 2 + [117] * 4)
    assert "latency final: n 42, p50 3.72 s, p95 3.90 s, max 3.90 s" in text
    (prov,) = re.findall(r"^latency provisional: n (\d+), p50 ([\d.]+) s, p95 ([\d.]+) s", text, re.M)
    assert int(prov[0]) >= 30 and float(prov[1]) < 3.67  # provisional ones come earlier than the final ones
