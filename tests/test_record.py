"""`livelaban record` loses nothing it received: the journal (format, torn tails, fsync), stop signals during a live
NatNet recording, kill -9 then --recover, a refused write; `livelaban run` ending cleanly on SIGINT and SIGTERM."""

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from livelaban.drivers import natnet_decode as nd
from livelaban.drivers import natnet_messages as nm
from livelaban.drivers.formats.c3d import read_c3d
from livelaban.drivers.journal import (
    JournalError,
    JournalWriter,
    journal_path,
    read_journal,
)
from livelaban.drivers.record import recover
from natnet_peer import MotivePeer, capture_frames, need_traffic

from livelaban.capture.frame import StreamInfo
from livelaban.cli import main

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "replay" / "demo.c3d"
INFO = StreamInfo("anna", ("a", "b", "c"), 120.0, "y", "test")
FIRST = 162734  # the capture's first frame number


def _frames(n: int, seed: int = 3) -> np.ndarray:
    pos = np.random.default_rng(seed).normal(size=(n, 3, 3)).astype(np.float32)
    pos[5, 1] = np.nan  # an occluded marker survives as NaN
    return pos


class _Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


# ------------------------------------------------------------------------------------------------ the journal


def test_journal_gives_back_every_frame_and_stops_at_a_torn_or_damaged_record(tmp_path):
    path = tmp_path / "take.c3d.journal"
    pos = _frames(40)
    with JournalWriter(path) as j:
        j.stream(INFO)
        for k in range(40):
            j.frame(100 + k, k / 120.0, pos[k])
    back = read_journal(path)
    assert back.info == INFO and sorted(back.rows) == list(range(100, 140)) and back.torn_bytes == 0
    np.testing.assert_array_equal(np.stack([back.rows[100 + k] for k in range(40)]), pos)
    assert [back.times[100 + k] for k in range(40)] == [k / 120.0 for k in range(40)]

    raw = path.read_bytes()
    record = 9 + 16 + 3 * 12  # head, index and time, three markers
    for cut in (1, record // 2, record - 1):  # the machine stopped while the last record was written
        (tmp_path / "cut.journal").write_bytes(raw[:-cut])
        torn = read_journal(tmp_path / "cut.journal")
        assert sorted(torn.rows) == list(range(100, 139)) and torn.torn_bytes == record - cut
    damaged = bytearray(raw)
    damaged[len(raw) - 20 * record + 30] ^= 0x01  # a bit of frame 120's positions: its CRC fails, the journal ends
    (tmp_path / "mid.journal").write_bytes(bytes(damaged))
    mid = read_journal(tmp_path / "mid.journal")
    assert sorted(mid.rows) == list(range(100, 120)) and mid.torn_bytes == 20 * record


def test_journal_fsyncs_at_least_once_a_second_while_frames_come(tmp_path):
    clock = _Clock()
    j = JournalWriter(tmp_path / "j.journal", clock=clock)
    assert j.syncs == 1  # the header is on disk before any frame
    j.stream(INFO)
    for k in range(300):  # 3 s of frames at 100 Hz
        clock.t = k / 100.0
        j.frame(k, clock.t, np.zeros((3, 3), np.float32))
    assert j.syncs == 1 + 2  # at 1.00 s and at 2.00 s
    clock.t = 3.5
    j.tick()  # no frame for a while: the recorder's idle poll syncs what is pending
    assert j.syncs == 4
    j.tick()
    assert j.syncs == 4  # nothing new: no fsync
    j.close()
    j.close()
    assert j.syncs == 4 and len(read_journal(j.path).rows) == 300


def test_journal_of_an_earlier_take_is_never_overwritten(tmp_path):
    out = tmp_path / "take.c3d"
    with JournalWriter(journal_path(out)) as j:
        j.stream(INFO)
        j.frame(1, 0.0, np.zeros((3, 3), np.float32))
    with pytest.raises(JournalError, match=r"a journal of an earlier take .*--recover"):
        JournalWriter(journal_path(out))
    assert len(read_journal(journal_path(out)).rows) == 1


def test_recover_refuses_what_is_not_a_journal(tmp_path):
    from livelaban.errors import FormatError

    (tmp_path / "x.journal").write_bytes(b"not a journal at all")
    with pytest.raises(FormatError, match="not a livelaban journal"):
        recover(tmp_path / "x.journal")
    JournalWriter(tmp_path / "empty.journal").close()
    with pytest.raises(FormatError, match="holds no frame"):
        recover(tmp_path / "empty.journal")


def test_record_then_recover_gives_the_same_c3d(tmp_path):
    """A replayed recording, recorded with its journal kept aside and recovered: the same frames either way."""
    out = tmp_path / "take.c3d"
    assert main(["record", f"replay:{DEMO}?speed=0&end_s=5", str(out), "--journal", str(tmp_path / "keep.journal")]) == 0
    assert not (tmp_path / "keep.journal").exists()  # a take written whole leaves no journal behind
    whole = read_c3d(out)
    with JournalWriter(tmp_path / "again.c3d.journal") as j:  # the same frames journaled, then recovered
        j.stream(StreamInfo("0", whole.marker_names, whole.rate_hz, whole.up_axis, "demo"))
        for k in range(whole.n_frames):
            j.frame(whole.first_frame + k, k / whole.rate_hz, whole.positions[k])
    assert main(["record", "--recover", str(tmp_path / "again.c3d")]) == 0
    back = read_c3d(tmp_path / "again.c3d")
    assert not (tmp_path / "again.c3d.journal").exists()
    assert back.marker_names == whole.marker_names and back.first_frame == whole.first_frame
    np.testing.assert_array_equal(back.positions, whole.positions)


# ------------------------------------------------------------------------------------ a live NatNet recording


def _livelaban(*args: str, **kwargs) -> subprocess.Popen:
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1", PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", "livelaban.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, **kwargs)


@pytest.fixture()
def motive():
    capture = need_traffic()
    peer = MotivePeer(capture)
    yield peer, capture_frames(capture)
    peer.stop()


def _wait_journal(path: Path, n: int, timeout_s: float = 20.0) -> int:
    t_end = time.monotonic() + timeout_s
    got = 0
    while time.monotonic() < t_end:
        if path.exists() and path.stat().st_size > 8:
            got = len(read_journal(path).rows)
            if got >= n:
                break
        time.sleep(0.05)
    return got


def _truth(packets: list[bytes]) -> np.ndarray:
    return np.stack([nd.decode(p, nm.Version(3, 0)).labeled_markers.positions[:5] for p in packets])


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP], ids=lambda s: s.name)
def test_stop_signal_during_a_live_recording_writes_every_frame_sent(motive, tmp_path, signum):
    peer, packets = motive
    out = tmp_path / "take.c3d"
    proc = _livelaban("record", f"natnet://127.0.0.1:{peer.port}?mode=unicast&data_port=0", str(out))
    try:
        peer.wait_client(timeout_s=30.0)
        peer.send(packets, rate_hz=4 * 120.0)
        assert _wait_journal(journal_path(out), len(packets)) == len(packets)
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=20)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert f"recorded {len(packets)} frames of 'RaceQuad' (0 dropped" in err and "stopped by a signal" in err
    rec = read_c3d(out)
    assert rec.n_frames == len(packets) == 518 and rec.first_frame == FIRST
    assert rec.marker_names == tuple(f"RaceQuad:Marker{k}" for k in range(1, 6))
    np.testing.assert_array_equal(rec.positions, _truth(packets))
    assert not journal_path(out).exists()


def test_kill_9_then_recover_gives_every_frame_up_to_a_second_before_the_kill(motive, tmp_path):
    peer, packets = motive
    out = tmp_path / "take.c3d"
    proc = _livelaban("record", f"natnet://127.0.0.1:{peer.port}?mode=unicast&data_port=0", str(out))
    sent_at: list[float] = []
    try:
        to = peer.wait_client(timeout_s=30.0)

        def send() -> None:  # Motive's pace: 120 frames a second, each send time kept
            t0 = time.monotonic()
            for k, p in enumerate(packets):
                while (wait := t0 + k / 120.0 - time.monotonic()) > 0:
                    time.sleep(min(wait, 0.002))
                peer.sock.sendto(p, to)
                sent_at.append(time.monotonic())

        sender = threading.Thread(target=send, daemon=True)
        sender.start()
        time.sleep(2.5)
        proc.send_signal(signal.SIGKILL)
        t_kill = time.monotonic()
        proc.wait(10)
        sender.join()
    finally:
        proc.kill()
        proc.communicate()
    assert proc.returncode == -signal.SIGKILL and not out.exists()
    due = sum(1 for t in sent_at if t <= t_kill - 1.0)  # every frame sent up to a second before the kill
    assert due >= 120
    assert main(["record", "--recover", str(out)]) == 0
    rec = read_c3d(out)
    assert rec.first_frame == FIRST and rec.n_frames >= due
    np.testing.assert_array_equal(rec.positions[:due], _truth(packets[:due]))
    assert not np.isnan(rec.positions[:due]).all(axis=(1, 2)).any()  # no frame of those is a gap
    assert not journal_path(out).exists()


# ------------------------------------------------------------------------------------------- refused writes


def _file_size_limit(n_bytes: int):
    import resource

    def limit() -> None:  # a write past the limit fails with EFBIG, as a full disk's fails with ENOSPC
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (n_bytes, n_bytes))

    return limit


def test_a_refused_journal_write_is_a_clear_error_and_the_journal_is_kept(tmp_path):
    out = tmp_path / "take.c3d"
    proc = _livelaban("record", f"replay:{DEMO}?speed=0", str(out), preexec_fn=_file_size_limit(64 * 1024))
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 2, err
    m = re.search(r"cannot write the journal '.*take\.c3d\.journal': File too large; the (\d+) frames written "
                  r"before are kept there \(`livelaban record --recover .*`", err)
    assert m, err
    assert journal_path(out).stat().st_size <= 64 * 1024 and not out.exists()
    assert main(["record", "--recover", str(journal_path(out))]) == 0
    rec, demo = read_c3d(out), read_c3d(DEMO)
    assert rec.n_frames == int(m[1]) > 100
    np.testing.assert_array_equal(rec.positions, demo.positions[: rec.n_frames])


def test_a_c3d_that_cannot_be_written_leaves_the_journal_to_recover(tmp_path, capsys):
    (tmp_path / "afile").write_text("")
    bad = tmp_path / "afile" / "take.c3d"  # its directory is a file: the write fails
    journal = tmp_path / "take.journal"
    assert main(["record", f"replay:{DEMO}?speed=0&end_s=2", str(bad), "--journal", str(journal)]) == 2
    err = capsys.readouterr().err
    n = len(read_journal(journal).rows)
    assert f"cannot write {bad}" in err and f"the take ({n} frames) is kept in the journal {journal}" in err
    demo = read_c3d(DEMO)
    assert n == round(2 * demo.rate_hz)  # the window [0, 2 s)
    assert main(["record", "--recover", str(journal), str(tmp_path / "saved.c3d")]) == 0
    np.testing.assert_array_equal(read_c3d(tmp_path / "saved.c3d").positions, demo.positions[:n])
    assert not journal.exists()


# ------------------------------------------------------------------------------------------------ run's end


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=lambda s: s.name)
def test_run_ends_cleanly_on_a_stop_signal(tmp_path, signum):
    osc = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    osc.bind(("127.0.0.1", 0))
    osc.settimeout(30.0)
    proc = _livelaban("run", f"replay:{DEMO}?speed=1", "--osc", f"udp://127.0.0.1:{osc.getsockname()[1]}",
                      cwd=tmp_path)
    try:
        osc.recv(65536)  # it runs: the first OSC message came
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=20)
    finally:
        proc.kill()
        osc.close()
    assert proc.returncode == 0, err
    done = [line for line in err.splitlines() if line.startswith("livelaban: done: ")]
    assert len(done) == 1 and re.search(r"\bframes [1-9]\d*", done[0]), err
