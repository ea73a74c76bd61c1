"""The monitor (`livelaban/output/monitor/`): the feed's handoff, the state it renders against the events and
the segmenter's own histogram, the server over real HTTP and WebSocket, and the page in headless Chromium."""

import asyncio
import json
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
from livelaban.drivers.base import open_driver

from livelaban.config import Config
from livelaban.control import LoopTap
from livelaban.errors import ConfigError
from livelaban.output.events import Boundary, Segment, Status
from livelaban.output.monitor import MonitorFeed, MonitorServer, parse_listen
from livelaban.output.monitor.state import StateText, decode_bins, render, thresholds
from livelaban.pipeline import Pipeline
from livelaban.segment.peaks import dynamic_threshold
from livelaban.wiring import chain_factory, load_model

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "replay" / "demo.c3d"
CHROMIUM, CHROMEDRIVER = shutil.which("chromium"), shutil.which("chromedriver")
OSCSEND = shutil.which("oscsend")
CHROME_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                "--disable-background-networking", "--disable-component-update", "--disable-sync"]


class Collect:
    def __init__(self) -> None:
        self.events: list = []

    def send(self, event) -> None:
        self.events.append(event)

    def close(self) -> None:
        pass


def get(url: str):
    with urllib.request.urlopen(url, timeout=10) as resp:
        return resp.status, resp.headers.get("Content-Type", ""), resp.read()


def test_parse_listen():
    assert parse_listen("8765") == ("127.0.0.1", 8765)
    assert parse_listen("0.0.0.0:80") == ("0.0.0.0", 80)
    assert parse_listen("[::1]:0") == ("::1", 0)
    for bad in ("", "host:", "host:http", "1:70000"):
        with pytest.raises(ConfigError, match=r"\[HOST:\]PORT"):
            parse_listen(bad)


def test_thresholds_are_the_pickers_dynamic_threshold():
    rng = np.random.default_rng(3)
    bins = np.round(rng.gamma(2.0, 20.0, 900))
    window, min_peak, half = 100, 20.0, 50
    ref = dynamic_threshold(bins, window=window)
    upper, lower = thresholds(0, bins, window, min_peak)
    done = np.arange(bins.size) + half < bins.size  # bins the online picker has judged
    np.testing.assert_allclose(upper[done], ref[done] + 10.0, rtol=0, atol=1e-9)
    np.testing.assert_allclose(lower[done], ref[done] - 10.0, rtol=0, atol=1e-9)
    assert np.isnan(upper[~done]).all() and (~done).sum() == half
    # the newest 400 bins of the stream, the older ones dropped: the first `half` cannot be known
    upper, _ = thresholds(500, bins[500:], window, min_peak)
    np.testing.assert_allclose(upper[half:-half], ref[500 + half:-half] + 10.0, rtol=0, atol=1e-9)
    assert np.isnan(upper[:half]).all() and np.isnan(upper[-half:]).all()


def test_the_fast_pickers_threshold_is_its_past_mean():
    """The fast final picker (`CausalPicker`): its threshold is the mean of the last `window` bins + min_peak / 2,
    known up to the newest bin; every boundary it finds rises above it; it has no lower threshold."""
    from livelaban.output.monitor.feed import picker_thresholds
    from livelaban.segment.peaks import CausalPicker, causal_peaks

    rng = np.random.default_rng(4)
    bins = np.round(rng.gamma(2.0, 20.0, 900))
    assert picker_thresholds(CausalPicker(window=70, min_peak=8.0)) == (70, 8.0, False)
    upper, lower = thresholds(0, bins, 70, 8.0, centred=False)
    past = np.array([bins[max(0, j - 69) : j + 1].mean() for j in range(bins.size)])
    np.testing.assert_allclose(upper, past + 4.0, rtol=0, atol=1e-9)
    assert np.isnan(lower).all()
    found = causal_peaks(bins, window=70, min_peak=8.0, pre=5, fall=3, min_gap=10)
    assert len(found) > 10 and all(h > upper[f] for f, h, _ in found)
    upper, _ = thresholds(500, bins[500:], 70, 8.0, centred=False)  # older bins dropped: the first 69 unknown
    assert np.isnan(upper[:69]).all()
    np.testing.assert_allclose(upper[69:], past[569:] + 4.0, rtol=0, atol=1e-9)


def test_the_handoff_keeps_the_newest_and_counts_what_it_replaced():
    now = [0.0]
    feed = MonitorFeed(rate_hz=5.0, clock=lambda: now[0])
    feed.tick()
    now[0] = 0.1
    feed.tick()  # not due yet
    assert feed.counters == {"snapshots": 1, "dropped": 0}
    now[0] = 0.2
    feed.tick()  # the server has not taken the first: it is replaced, counted
    assert feed.counters == {"snapshots": 2, "dropped": 1}
    assert feed.take()["seq"] == 2 and feed.take() is None
    feed.tick(force=True)
    assert feed.take()["seq"] == 3 and render(None)["performers"] == []


@pytest.fixture(scope="module")
def demo_run():
    """The loop on the demo's first 25 s with a feed attached (and the final histogram traced)."""
    cfg = Config()
    driver = open_driver(f"replay:{DEMO}?speed=0&end_s=25")
    tap = LoopTap(driver)
    feed, sink = MonitorFeed(rate_hz=1000.0), Collect()
    pipe = Pipeline(tap, chain_factory(cfg, load_model(cfg), keep_trace=True), [sink, feed],
                    status_interval_s=0.5)
    feed.attach(pipe, tap)
    with driver:
        list(pipe.run())
    feed.tick(force=True)  # the events of the final flush
    return {"cfg": cfg, "pipe": pipe, "feed": feed, "events": sink.events, "snap": feed.take()}


def test_the_state_holds_the_events_and_the_segmenters_histogram(demo_run):
    events, cfg = demo_run["events"], demo_run["cfg"]
    state = render(demo_run["snap"], window_s=20.0)
    json.dumps(state, allow_nan=False)
    perf, = state["performers"]
    assert perf["id"] == "0" and perf["rate_hz"] == 30.0
    boundaries = [asdict(e) for e in events if isinstance(e, Boundary)]
    assert perf["boundaries"] == boundaries and {b["status"] for b in boundaries} == {"provisional", "final",
                                                                                        "retracted"}
    segments = [e for e in events if isinstance(e, Segment)]
    assert [(s["start"], s["end"]) for s in perf["segments"]] == [(s.start, s.end) for s in segments]
    assert [list(s["effort"].values()) for s in perf["segments"]] == [
        [None if x != x else x for x in s.effort] for s in segments]
    last = [e for e in events if isinstance(e, Status)][-1]
    assert state["status"] == {**asdict(last), "reconnects": 0}
    # the histogram: the segmenter's final bins of the last 20 s, with the picker's thresholds
    trace = np.asarray(demo_run["pipe"].chains["0"].segmenter.trace)
    hist = perf["hist"]
    votes, upper = decode_bins(hist["votes"]), decode_bins(hist["upper"])
    n = hist["n"]
    assert votes.size == upper.size == n and hist["dt_s"] == 1 / 30
    now_s = perf["now_s"]
    assert hist["t0_s"] >= now_s - 20.0 > hist["t0_s"] - 1 / 30  # 20 s before the newest model frame
    np.testing.assert_array_equal(votes, trace[-n:].astype(np.float32))
    origin = demo_run["pipe"].chains["0"].segmenter.time_origin_s
    assert hist["t0_s"] == pytest.approx(origin + (trace.size - n) / 30.0)
    # the default final picker (the fast one): the mean of its last `window` bins + min_peak / 2, known to
    # the newest bin; no lower threshold
    fast = cfg.peaks.causal
    assert cfg.peaks.method == "causal"
    ref = np.array([trace[max(0, j - fast.window + 1) : j + 1].mean() for j in range(trace.size)])[-n:]
    assert not np.isnan(upper).any() and np.isnan(decode_bins(hist["lower"])).all()
    np.testing.assert_allclose(upper, (ref + fast.min_peak / 2).astype(np.float32), rtol=1e-6)
    assert perf["now_s"] == pytest.approx(origin + (demo_run["pipe"].chains["0"].n_model_frames - 1) / 30.0)
    assert state["counts"]["boundary"] == len(boundaries) and state["feed"]["snapshots"] > 100


@pytest.fixture
def server(demo_run):
    srv = MonitorServer(demo_run["feed"], "127.0.0.1", 0, rate_hz=50.0).start()
    try:
        yield srv
    finally:
        srv.stop()


def test_the_page_and_its_files_come_from_the_package(server):
    status, ctype, page = get(server.url)
    assert status == 200 and ctype.startswith("text/html")
    refs = re.findall(r'(?:src|href)="([^"]+)"', page.decode())
    assert refs and all(not re.match(r"[a-z]+:", r) and not r.startswith("//") for r in refs), refs
    for ref in refs:
        assert get(server.url + ref)[0] == 200
    js = get(server.url + "static/monitor.js")[2].decode()
    assert "fetch(" not in js and "http" not in js.replace("https:", "")  # nothing from elsewhere
    assert b"MIT License" in get(server.url + "static/LICENSE.uPlot")[2]


def test_state_over_http_and_websocket_agree(server, demo_run):
    demo_run["feed"].tick(force=True)
    deadline = time.monotonic() + 5
    while server.counters["updates"] == 0 and time.monotonic() < deadline:
        time.sleep(0.02)
    status, ctype, body = get(server.url + "state")
    state = json.loads(body)
    assert state == json.loads(StateText().text(demo_run["snap"], monitor=state["monitor"])) | {
        "seq": state["seq"], "wall_s": state["wall_s"], "feed": state["feed"]}
    assert ctype.startswith("application/json") and state["performers"][0]["boundaries"]
    expected = render(demo_run["snap"])
    assert state["performers"] == expected["performers"] and state["status"] == expected["status"]

    async def first_messages(n):
        import aiohttp

        async with aiohttp.ClientSession() as session, session.ws_connect(server.url + "ws") as ws:
            out = [json.loads((await ws.receive(timeout=5)).data)]  # the current state, at once
            for _ in range(n - 1):
                demo_run["feed"].tick(force=True)
                out.append(json.loads((await ws.receive(timeout=5)).data))
            return out

    got = asyncio.run(first_messages(3))
    assert got[0]["seq"] == state["seq"] and got[2]["seq"] > got[1]["seq"] > got[0]["seq"]
    assert got[2]["performers"] == state["performers"]


def test_a_stalled_page_drops_updates_counted_while_others_get_them(server, demo_run):
    feed = demo_run["feed"]
    stop = threading.Event()

    def loop():  # the live loop's side: snapshots at 200 Hz, never waiting
        while not stop.is_set():
            feed.tick(force=True)
            time.sleep(0.005)

    host, port = server.url[7:-1].rsplit(":", 1)
    stalled = socket.socket()
    stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    stalled.connect((host, int(port)))
    stalled.sendall(b"GET /ws HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                    b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n")
    ticker = threading.Thread(target=loop)
    ticker.start()

    async def live_page(seconds):
        import aiohttp

        seqs = []
        async with aiohttp.ClientSession() as session, session.ws_connect(server.url + "ws") as ws:
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                seqs.append(json.loads((await ws.receive(timeout=5)).data)["seq"])
        return seqs

    try:
        deadline = time.monotonic() + 30
        while server.counters["client_dropped"] < 20 and time.monotonic() < deadline:
            time.sleep(0.1)
        seqs = asyncio.run(live_page(1.0))
    finally:
        stop.set()
        ticker.join()
        stalled.close()
    assert server.counters["client_dropped"] >= 20  # the stalled page's updates, dropped and counted
    assert len(seqs) >= 10 and seqs == sorted(seqs)  # a reading page still gets its updates
    assert feed.counters["snapshots"] > server.counters["updates"]  # the server takes the newest only


# --------------------------------------------------------------------------------------------------------
# The command, end to end

LINE = re.compile(r"boundary (\w+) +performer (\S+) +frame +(\d+) +t +(-?[\d.]+) s +strength +(-?[\d.]+) "
                  r"+decided at (\d+)")


def printed_boundaries(out: str) -> list[tuple]:
    return [(m[1], m[2], int(m[3]), float(m[4]), float(m[5]), int(m[6])) for m in map(LINE.match, out.splitlines())
            if m]


def state_boundaries(state: dict) -> list[tuple]:
    return [(b["status"], p["id"], b["frame"], round(b["t_s"], 2), round(b["strength"], 2), b["decided_at"])
            for p in state["performers"] for b in p["boundaries"]]


class Command:
    """`livelaban ...` as a subprocess, stdout collected by a thread, the monitor's URL read from stderr."""

    def __init__(self, *argv: str) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "livelaban.cli", *argv], stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True, bufsize=1)
        self.out: list[str] = []
        self.err: list[str] = []
        threading.Thread(target=self._read, args=(self.proc.stdout, self.out), daemon=True).start()
        threading.Thread(target=self._read, args=(self.proc.stderr, self.err), daemon=True).start()
        self.url = self.wait_err(r"monitor at (http://\S+)").group(1)

    @staticmethod
    def _read(stream, into) -> None:
        for line in stream:
            into.append(line)

    def wait_err(self, pattern: str, timeout_s: float = 60.0):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for line in list(self.err):
                if m := re.search(pattern, line):
                    return m
            if self.proc.poll() is not None and not re.search(pattern, "".join(self.err)):
                time.sleep(0.2)
                pytest.fail(f"livelaban ended ({self.proc.returncode}): {''.join(self.err)}")
            time.sleep(0.05)
        pytest.fail(f"no {pattern!r} on stderr in {timeout_s} s: {''.join(self.err)}")

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            return self.proc.wait(30)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()


@pytest.mark.skipif(CHROMIUM is None or CHROMEDRIVER is None,
                    reason="chromium and chromedriver are not installed (Debian: chromium chromium-driver)")
def test_the_page_in_headless_chromium_shows_boundaries_and_status(tmp_path):
    pytest.importorskip("selenium")
    from selenium import webdriver
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        control_port = s.getsockname()[1]
    cmd = Command("run", f"replay:{DEMO}?speed=2", "--monitor", "127.0.0.1:0",
                  "--control", f"udp://127.0.0.1:{control_port}")
    options = Options()
    options.binary_location = CHROMIUM
    for flag in [*CHROME_FLAGS, f"--user-data-dir={tempfile.mkdtemp(dir=tmp_path)}", "--window-size=1200,900"]:
        options.add_argument(flag)
    browser = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
    try:
        browser.get(cmd.url)
        deadline = time.monotonic() + 90
        rows = []
        while time.monotonic() < deadline:
            rows = browser.find_elements("css selector", "table.boundaries tr.boundary.final")
            if rows and browser.find_element("id", "status").text.startswith("fps"):
                break
            time.sleep(0.25)
        status = browser.find_element("id", "status").text
        assert rows, f"no final boundary on the page after 90 s; status {status!r}"
        assert re.match(r"fps +[\d.]+ · frames \d+ · dropped 0 · malformed 0 · skipped 0 · reconnects 0 · "
                        r"latency p99 [\d.]+ ms · performers 1", status), status
        assert browser.find_element("id", "conn").text == "live"
        assert browser.find_elements("css selector", "section.performer canvas")  # uPlot drew its chart
        if OSCSEND is not None:  # a cue from show control reaches the page
            subprocess.run([OSCSEND, "127.0.0.1", str(control_port), "/livelaban/control/mark", "s", "cue <7>"],
                           check=True, timeout=10)
            deadline = time.monotonic() + 10
            while not browser.find_elements("css selector", "#marks li.mark") and time.monotonic() < deadline:
                time.sleep(0.1)
            assert browser.find_element("css selector", "#marks li.mark").text.startswith("cue <7> at ")
        shot = tmp_path / "monitor.png"
        browser.save_screenshot(str(shot))
        print(f"\nscreenshot of the monitor page: {shot}")
        assert shot.stat().st_size > 10_000
        # /state agrees with the events printed on stdout so far (the page's state, at most 0.2 s old)
        state = json.loads(get(cmd.url + "state")[2])
        time.sleep(0.3)
        shown, printed = state_boundaries(state), printed_boundaries("".join(cmd.out))
        assert shown and printed[:len(shown)] == shown
        page = browser.execute_script("return window.lastState.performers[0].boundaries.length")
        assert page >= 1
    finally:
        browser.quit()
        rc = cmd.stop()
    assert rc == 0, "".join(cmd.err)


def test_replay_view_serves_the_whole_session_until_ctrl_c():
    cmd = Command("replay-view", f"replay:{DEMO}?speed=0&end_s=20", "--monitor", "127.0.0.1:0")
    try:
        cmd.wait_err(r"the stream ended", timeout_s=180)
        state = json.loads(get(cmd.url + "state")[2])
        for _ in range(20):  # the final state is published as the stream ends; the server takes it in 0.2 s
            if state["counts"]["boundary"] == len(printed_boundaries("".join(cmd.out))):
                break
            time.sleep(0.1)
            state = json.loads(get(cmd.url + "state")[2])
        assert state_boundaries(state) == printed_boundaries("".join(cmd.out))
        segments = [ln for ln in cmd.out if ln.startswith("segment")]
        assert len(state["performers"][0]["segments"]) == len(segments) > 0
        assert get(cmd.url)[0] == 200  # still serving after the end
    finally:
        rc = cmd.stop()
    assert rc == 0, "".join(cmd.err)
