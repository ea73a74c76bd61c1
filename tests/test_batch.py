"""`livelaban batch` on a folder of real recordings (../shared/data, referenced in place by symlinks) plus a
truncated C3D and a non-motion file written here: good files segmented exactly as `livelaban segment` does
it, bad ones as failed rows; the process pool and a local Ray give the same bytes; a run killed mid-way is
finished by a rerun that redoes only the unfinished files."""

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from livelaban.batch import run_batch
from livelaban.batch.discover import discover, output_names
from livelaban.batch.job import Job, input_sha256, settings_sha256
from livelaban.batch.store import STATE, OutputStore, atomic_write
from livelaban.batch.summary import TOTAL, FileStats, pooled, score
from livelaban.cli import main
from livelaban.config import Config, load_config, replace_in

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
GOOD = {  # output name -> (shared file, frames in the file)
    "pyomeca_markers.trc": ("trc/pyomeca_markers.trc", 93),
    "bvh/pymo_AV_8Walk_Meredith_HVHA_Rep1.bvh": ("bvh/pymo_AV_8Walk_Meredith_HVHA_Rep1.bvh", 1064),
    "bvh/bvhpython_test_mocapbank.bvh": ("bvh/bvhpython_test_mocapbank.bvh", 455),
}
BAD = {  # output name -> words of its error
    "ktk_c3d_sample_BTS.c3d": "no marker preset fits",
    "truncated.c3d": "truncated",
    "notes.bvh": "no MOTION section",
}

pytestmark = pytest.mark.skipif(not DATA.is_dir(), reason="../shared/data is absent (the shared recordings)")


@pytest.fixture(scope="module")
def archive(tmp_path_factory):
    """The folder: three good recordings and one whose markers fit no preset (symlinks into the shared data),
    a C3D cut after 3000 bytes, a text file named .bvh, and a README that is no motion file at all."""
    root = tmp_path_factory.mktemp("archive")
    (root / "bvh").mkdir()
    for name, (rel, _) in GOOD.items():
        (root / name).symlink_to(DATA / rel)
    (root / "ktk_c3d_sample_BTS.c3d").symlink_to(DATA / "c3d" / "ktk_c3d_sample_BTS.c3d")
    (root / "truncated.c3d").write_bytes((DATA / "c3d" / "ktk_kinematics_racing_full.c3d").read_bytes()[:3000])
    (root / "notes.bvh").write_text("take 3 was the good one\n")
    (root / "README.txt").write_text("not a recording\n")
    cfg_file = tmp_path_factory.mktemp("cfg") / "config.yaml"
    cfg_file.write_text("osc:\n  targets: []\n")
    return root, cfg_file


@pytest.fixture(scope="module")
def pool_run(archive, tmp_path_factory):
    root, cfg_file = archive
    out = tmp_path_factory.mktemp("pool") / "out"
    report = run_batch([str(root)], out, load_config(cfg_file), jobs=2, progress=False)
    return out, report


def _rows(report) -> dict:
    return {r["file"]: r for r in report.rows}


def test_good_files_equal_segment_and_bad_ones_are_failed_rows(archive, pool_run, tmp_path):
    root, cfg_file = archive
    out, report = pool_run
    rows = _rows(report)
    assert set(rows) == set(GOOD) | set(BAD) | {TOTAL}  # README.txt is not a motion file: not an input
    for name, words in BAD.items():
        assert rows[name]["status"] == "failed" and words in rows[name]["error"]
        assert not (out / f"{name}.json").exists()
    for name, (_, frames) in GOOD.items():
        ref = tmp_path / "ref.json"
        assert main(["segment", str(root / name), "--format", "json", "-o", str(ref), "--config", str(cfg_file)]) == 0
        got = (out / f"{name}.json").read_bytes()
        assert got == ref.read_bytes(), name
        doc = json.loads(got)
        row = rows[name]
        assert row["status"] == "ok" and row["error"] is None and row["frames"] == frames
        assert row["boundaries"] == len(doc["boundaries"]) and row["segments"] == len(doc["segments"])
        assert row["seconds"] > 0
    walk = rows["bvh/pymo_AV_8Walk_Meredith_HVHA_Rep1.bvh"]
    assert walk["boundaries"] >= 2  # a real file with real boundaries, not an empty document
    assert walk["duration_s"] == pytest.approx(1064 / 120, abs=1 / 30)
    assert walk["segments_per_min"] == pytest.approx(walk["segments"] / walk["duration_s"] * 60)
    doc = json.loads((out / "bvh/pymo_AV_8Walk_Meredith_HVHA_Rep1.bvh.json").read_text())
    space = [s["effort"][0] for s in doc["segments"] if s["effort"][0] is not None]
    assert walk["effort_space"] == pytest.approx(sum(space) / len(space))
    total = rows[TOTAL]
    assert total["frames"] == sum(f for _, f in GOOD.values())
    assert total["boundaries"] == sum(rows[n]["boundaries"] for n in GOOD)
    assert report.count("ok") == 3 and report.count("failed") == 3


def test_summary_csv_and_parquet_hold_the_rows(pool_run):
    out, report = pool_run
    with open(out / "summary.csv", newline="") as fh:
        table = list(csv.DictReader(fh))
    assert [r["file"] for r in table] == [r["file"] for r in report.rows]
    by = {r["file"]: r for r in table}
    assert by["truncated.c3d"]["status"] == "failed" and by["truncated.c3d"]["boundaries"] == ""
    assert int(by[TOTAL]["frames"]) == _rows(report)[TOTAL]["frames"]
    pq = pytest.importorskip("pyarrow.parquet")
    parquet = pq.read_table(out / "summary.parquet").to_pylist()
    assert [r["file"] for r in parquet] == [r["file"] for r in table]
    assert [r["boundaries"] for r in parquet] == [int(r["boundaries"]) if r["boundaries"] else None for r in table]


def test_ray_gives_the_pool_s_outputs(archive, pool_run, tmp_path):
    ray = pytest.importorskip("ray", reason="pip install 'livelaban[ray]'")
    root, cfg_file = archive
    pool_out, pool_report = pool_run
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        report = run_batch([str(root)], tmp_path / "out", load_config(cfg_file), jobs=2, ray="", progress=False)
    finally:
        ray.shutdown()
    assert "Ray" in report.backend
    assert {r["file"]: r["status"] for r in report.rows} == {r["file"]: r["status"] for r in pool_report.rows}
    for name in GOOD:
        assert (tmp_path / "out" / f"{name}.json").read_bytes() == (pool_out / f"{name}.json").read_bytes()


def test_a_killed_run_is_finished_by_a_rerun_that_redoes_only_the_rest(archive, pool_run, tmp_path):
    root, cfg_file = archive
    pool_out, _ = pool_run
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "livelaban.cli", "batch", str(root), "-o", str(out), "--jobs", "1",
         "--no-progress", "--config", str(cfg_file)],
        start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )
    records = out / STATE
    deadline = time.monotonic() + 120
    try:
        while not list(records.glob("**/*.json")) and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the batch and its worker, at once, as a power cut would
        proc.wait()
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read()
    done = {p.relative_to(records).as_posix()[: -len(".json")]: p.stat().st_mtime_ns
            for p in records.glob("**/*.json")}
    assert 1 <= len(done) < len(GOOD) and set(done) <= set(GOOD)
    assert not (out / "summary.csv").exists()
    for path in out.glob("**/*.json"):  # atomic writes: whatever exists is whole
        json.loads(path.read_text())
    (out / ".pyomeca_markers.trc.json.abc123.tmp").write_text('{"boundar')  # a write cut mid-way

    report = run_batch([str(root)], out, load_config(cfg_file), jobs=1, progress=False)
    status = {r["file"]: r["status"] for r in report.rows}
    assert {n for n in GOOD if status[n] == "cached"} == set(done)
    assert {n for n in GOOD if status[n] == "ok"} == set(GOOD) - set(done)
    assert all(status[n] == "failed" for n in BAD)  # failures are tried again: they may have been transient
    for name, mtime in done.items():
        assert (records / f"{name}.json").stat().st_mtime_ns == mtime  # not rewritten
    for name in GOOD:
        assert (out / f"{name}.json").read_bytes() == (pool_out / f"{name}.json").read_bytes()
    assert not list(out.glob("**/*.tmp"))


def test_a_finished_archive_reruns_without_work_and_scores_against_truth(archive, pool_run, tmp_path, capsys):
    root, cfg_file = archive
    pool_out, _ = pool_run
    walk, bank = "bvh/pymo_AV_8Walk_Meredith_HVHA_Rep1.bvh", "bvh/bvhpython_test_mocapbank.bvh"
    found = {n: [b["frame"] for b in json.loads((pool_out / f"{n}.json").read_text())["boundaries"]]
             for n in (walk, bank)}
    truth = tmp_path / "truth"
    (truth / "bvh").mkdir(parents=True)
    # the walk: every boundary 3 frames later, plus one far from any; the bank: its own boundaries
    (truth / "bvh" / "pymo_AV_8Walk_Meredith_HVHA_Rep1.boundaries.csv").write_text(
        "frame\n" + "".join(f"{f + 3}\n" for f in found[walk]) + "5000\n")
    (truth / "bvhpython_test_mocapbank.csv").write_text("frame\n" + "".join(f"{f}\n" for f in found[bank]))
    inputs = [str(root / n) for n in GOOD]  # the good files only: everything is finished, no worker starts
    assert main(["batch", *inputs, "-o", str(pool_out), "--truth-dir", str(truth), "--no-progress",
                 "--config", str(cfg_file)]) == 0
    assert "0 segmented, 3 already done, 0 failed" in capsys.readouterr().err
    with open(pool_out / "summary.csv", newline="") as fh:
        rows = {r["file"]: r for r in csv.DictReader(fh)}
    n = len(found[walk])
    assert float(rows[walk]["P@0.25s"]) == 1.0 and float(rows[walk]["R@0.25s"]) == pytest.approx(n / (n + 1))
    assert float(rows[walk]["MAE@0.25s"]) == 3.0 and int(rows[walk]["n_true"]) == n + 1
    assert float(rows[bank]["F1@0.25s"]) == 1.0 and float(rows[bank]["MAE@0.25s"]) == 0.0
    assert rows["pyomeca_markers.trc"]["truth"] == ""  # no truth file: no scores
    m = len(found[bank])
    assert int(rows[TOTAL]["n_true"]) == n + 1 + m
    assert float(rows[TOTAL]["R@0.25s"]) == pytest.approx((n + m) / (n + 1 + m))
    assert float(rows[TOTAL]["MAE@0.25s"]) == pytest.approx(3.0 * n / (n + m))


def test_pooled_scores_are_the_scores_of_the_files_put_end_to_end():
    a = FileStats(model_frames=900, boundary_frames=[82, 162, 400])
    b = FileStats(model_frames=600, boundary_frames=[50, 300])
    sa, sb = score(a, [91, 170, 298], 30.0), score(b, [52, 310, 500], 30.0)
    joined = score(FileStats(model_frames=1500, boundary_frames=[82, 162, 400, 950, 1200]),
                   [91, 170, 298, 952, 1210, 1400], 30.0)
    pool = pooled([sa, sb], 30.0)
    for key in ("n_pred", "n_true", "duration_s", "pred_per_min"):
        assert pool[key] == pytest.approx(joined[key])
    for tol, s in joined["tolerances"].items():
        for key in ("n_matched", "precision", "recall", "f1", "mae_frames"):
            assert pool["tolerances"][tol][key] == pytest.approx(s[key]), (tol, key)


def test_outputs_are_current_only_for_the_same_input_settings_and_bytes(tmp_path):
    take = tmp_path / "take.trc"
    take.write_bytes((DATA / "trc" / "pyomeca_markers.trc").read_bytes())
    cfg, model = Config(), {"arm": (b"model bytes", "a"), "leg": (b"leg bytes", "l")}
    other = {"arm": (b"model bytes", "a"), "leg": (b"other leg", "l")}
    key = settings_sha256(cfg, model)
    assert settings_sha256(replace_in(cfg, "osc.targets", []), model) == key  # not read offline
    assert settings_sha256(replace_in(cfg, "peaks.min_peak", 3.0), model) != key
    assert settings_sha256(cfg, other) != key
    from livelaban.batch.job import JobResult

    job = Job(str(take), "take.trc", input_sha256(take))
    with OutputStore(tmp_path / "out", key) as store:
        store.save(job, JobResult("take.trc", True, text='{"boundaries": [], "segments": []}\n'))
        assert store.finished(job) is not None
        with open(take, "ab") as fh:
            fh.write(b"\n")
        assert store.finished(Job(str(take), "take.trc", input_sha256(take))) is None  # new content
    with OutputStore(tmp_path / "out", settings_sha256(cfg, other)) as store:
        assert store.finished(job) is None
    with OutputStore(tmp_path / "out", key) as store:
        assert store.finished(job) is not None
        atomic_write(store.output_path("take.trc"), '{"boundaries": [], "segments": [{}]}\n')  # edited by hand
        assert store.finished(job) is None


def test_one_batch_at_a_time_per_outdir(tmp_path):
    from livelaban.errors import ConfigError

    with OutputStore(tmp_path / "out", "k"):
        with pytest.raises(ConfigError, match="another livelaban batch"):
            OutputStore(tmp_path / "out", "k")


def test_discovery_of_files_folders_and_globs(archive, tmp_path):
    root, _ = archive
    every = discover([str(root)])
    assert {p.relative_to(root).as_posix() for p in every} == set(GOOD) | set(BAD)  # recursive; README.txt not
    assert every == sorted(every) and all(p.is_absolute() for p in every)
    assert [p.name for p in discover([str(root / "bvh" / "*.bvh")])] == [
        "bvhpython_test_mocapbank.bvh", "pymo_AV_8Walk_Meredith_HVHA_Rep1.bvh"]
    assert discover([str(root / "README.txt"), str(root / "missing.c3d")]) == [
        root / "README.txt", root / "missing.c3d"]  # named on their own: kept, to fail as rows
    top = discover([str(root), str(root / "truncated.c3d")], exclude=root / "bvh")
    assert {p.name for p in top} == {"pyomeca_markers.trc", *BAD}  # each once, nothing under the excluded
    names = output_names([root / "a.c3d", root / "x" / "a.c3d"])
    assert names == {root / "a.c3d": "a.c3d", root / "x" / "a.c3d": "x/a.c3d"}
    assert output_names([root / "x" / "a.c3d"]) == {root / "x" / "a.c3d": "a.c3d"}


def test_a_missing_input_is_a_failed_row_and_ray_needs_its_address_spelled(tmp_path, capsys):
    from livelaban.errors import ConfigError

    report = run_batch([str(tmp_path / "gone.c3d")], tmp_path / "out", Config(), jobs=1, progress=False)
    row = _rows(report)["gone.c3d"]
    assert row["status"] == "failed" and "No such file" in row["error"]
    assert main(["batch", str(tmp_path / "gone.c3d"), "-o", str(tmp_path / "out"), "--no-progress"]) == 1
    assert "0 segmented, 0 already done, 1 failed" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="--ray=ADDRESS"):
        run_batch([str(tmp_path)], tmp_path / "out", Config(), ray=str(tmp_path), progress=False)
    with pytest.raises(ConfigError, match="--jobs must be >= 1"):
        run_batch([str(tmp_path)], tmp_path / "out", Config(), jobs=0, progress=False)


def test_progress_shows_files_failed_and_rate_and_runs_without_tqdm(monkeypatch, capsys):
    from livelaban.batch.job import JobResult
    from livelaban.batch.runner import Progress

    pytest.importorskip("tqdm")
    bar = Progress(3, 1, 300, enabled=True)
    bar.update(Job("/a.c3d", "a.c3d", "0", 100), JobResult("a.c3d", True, frames=500))
    bar.update(Job("/b.c3d", "b.c3d", "0", 100), JobResult("b.c3d", False, error="bad"))
    bar.close()
    err = capsys.readouterr().err
    assert "3/3 files" in err and "1 failed" in err and "frames/s" in err and "s left" in err
    monkeypatch.setitem(sys.modules, "tqdm", None)  # tqdm not installed: no bar, the batch goes on
    quiet = Progress(1, 0, 1, enabled=True)
    quiet.update(Job("/a.c3d", "a.c3d", "0", 1), JobResult("a.c3d", True, frames=5))
    quiet.close()
    assert quiet.bar is None and capsys.readouterr().err == "" and quiet.frames == 5


def _spawned_workers() -> list[int]:
    """PIDs of this process's pool workers (spawned children running `spawn_main`, not the resource tracker)."""
    pids = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            ppid = int((proc / "stat").read_text().rsplit(")", 1)[1].split()[1])
            cmdline = (proc / "cmdline").read_bytes()
        except (OSError, IndexError, ValueError):
            continue
        if ppid == os.getpid() and b"spawn_main" in cmdline:
            pids.append(int(proc.name))
    return pids


def test_a_worker_killed_mid_run_loses_no_file(archive, pool_run, tmp_path):
    """SIGKILL one worker (as the OOM killer would) while it segments: the files it had are retried in a fresh
    pool, and every file ends as it does in an undisturbed run, byte for byte."""
    import threading

    root, cfg_file = archive
    pool_out, pool_report = pool_run
    killed: list[int] = []

    def kill_one_busy_worker() -> None:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not killed:
            workers = _spawned_workers()
            if workers:
                time.sleep(1.5)  # past start-up: the worker has a file in hand
                os.kill(workers[0], signal.SIGKILL)
                killed.append(workers[0])
            time.sleep(0.05)

    killer = threading.Thread(target=kill_one_busy_worker, daemon=True)
    killer.start()
    report = run_batch([str(root)], tmp_path / "out", load_config(cfg_file), jobs=2, progress=False)
    killer.join()
    assert killed, "no worker was seen"
    assert {r["file"]: r["status"] for r in report.rows} == {r["file"]: r["status"] for r in pool_report.rows}
    for name in GOOD:
        assert (tmp_path / "out" / f"{name}.json").read_bytes() == (pool_out / f"{name}.json").read_bytes()
