"""`bench_live.py --monitor`: the live loop's per-frame time without and with the monitor page in a browser.

Each run replays the file in real time (``speed=1``, as a live source delivers) through the loop of
`livelaban run` (`Pipeline` behind a `LoopTap`); a run "server, no page" also has the monitor's feed and
server, and "with page" headless Chromium too (Debian's ``chromium`` and ``chromedriver``, driven by
selenium) showing the page throughout, on the same machine. The figure is the loop's own: a frame's receive to the end of its processing, p50/p99/max over
every frame of the run. Runs alternate (without, server, with page, without, ...) so that a machine shared with other
work loads both kinds alike.

With ``--pin`` the loop's process is held to CPU 0 and the browser's processes to CPU 1 (`sched_setaffinity`,
every thread), as on a rig where the page is opened on a laptop beside it or the browser has a core of its
own: the comparison then shows what the monitor's feed and server cost the loop, without the browser's
rendering competing for the loop's core. Without it, both share both cores as the scheduler likes.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time

import numpy as np

CHROME_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                "--disable-background-networking", "--disable-component-update", "--disable-sync",
                "--window-size=1200,900"]


def _chromium(url: str, profile: str):
    from selenium import webdriver
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    options = Options()
    options.binary_location = shutil.which("chromium")
    for flag in [*CHROME_FLAGS, f"--user-data-dir={profile}"]:
        options.add_argument(flag)
    browser = webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=options)
    browser.get(url)
    return browser


def _descendants(root: int) -> list[int]:
    """Process `root` and its descendants (Linux /proc)."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as fh:
                    children.setdefault(int(fh.read().rsplit(")", 1)[1].split()[1]), []).append(int(entry))
            except OSError:
                continue
    out, todo = [], [root]
    while todo:
        pid = todo.pop()
        out.append(pid)
        todo += children.get(pid, [])
    return out


def _pin_tree(root: int, cpus: set[int]) -> int:
    """Hold every thread of `root` and its descendants to `cpus`; returns the threads pinned."""
    n = 0
    for pid in _descendants(root):
        try:
            tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
        except OSError:
            continue
        for tid in tids:
            try:
                os.sched_setaffinity(tid, cpus)
                n += 1
            except OSError:
                continue
    return n


def _run(args, cfg, model, *, server_on: bool, page: bool,
         screenshot: str | None = None) -> tuple[np.ndarray, dict]:
    from livelaban.drivers.base import open_driver

    from livelaban.control import LoopTap
    from livelaban.output.monitor import MonitorFeed, MonitorServer
    from livelaban.pipeline import Pipeline
    from livelaban.wiring import chain_factory

    feed = server = browser = None
    sinks: list = []
    counters: dict = {}
    try:
        if server_on:
            feed = MonitorFeed()
            server = MonitorServer(feed).start()
            sinks.append(feed)
        if page:
            browser = _chromium(server.url, tempfile.mkdtemp(prefix="livelaban-bench-chromium-"))
            if args.pin:
                _pin_tree(browser.service.process.pid, {1})
            deadline = time.monotonic() + 30
            while server.counters["clients"] < 1 and time.monotonic() < deadline:
                time.sleep(0.05)
        with open_driver(f"replay:{args.file}?speed=1&end_s={args.seconds}") as driver:
            tap = LoopTap(driver)
            pipe = Pipeline(tap, chain_factory(cfg, model), sinks, status_interval_s=1.0)
            if feed is not None:
                feed.attach(pipe, tap)
            marks, t0 = _cpu_marks(server, browser), time.monotonic()
            for _ in pipe.run():  # the sinks have the events
                pass
            cpu = {k: v1 - v0 for (k, v0), v1 in zip(marks.items(), _cpu_marks(server, browser).values())}
            cpu.update(wall_s=time.monotonic() - t0, frames=pipe.counters["frames"])
        if server_on:
            feed.tick(force=True)
            time.sleep(1.0)  # the server's next update reaches the page
            if screenshot:
                browser.save_screenshot(screenshot)
            counters.update(server.counters, replaced=feed.counters["dropped"], snapshot=feed.snapshot())
    finally:
        if browser is not None:
            browser.quit()
        if server is not None:
            server.stop()
    return np.asarray(pipe.latencies_ms), counters | {"cpu": cpu}


def _tree_cpu_s(root: int) -> float:
    """CPU seconds (user + system) of process `root` and its descendants so far (Linux /proc)."""
    tick = os.sysconf("SC_CLK_TCK")
    total = 0.0
    for pid in _descendants(root):
        try:
            with open(f"/proc/{pid}/stat") as fh:
                fields = fh.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        total += (int(fields[11]) + int(fields[12])) / tick
    return total


def _cpu_marks(server, browser) -> dict[str, float]:
    """CPU seconds so far of the loop's thread (this one), the server's thread and the browser's processes."""
    marks = {"loop": time.thread_time()}
    if server is not None:
        marks["server"] = time.clock_gettime(time.pthread_getcpuclockid(server._thread.ident))
    if browser is not None:
        marks["browser"] = _tree_cpu_s(browser.service.process.pid)
    return marks


def _row(label: str, ms: np.ndarray) -> str:
    return (f"  {label:<26} p50 {np.percentile(ms, 50):6.2f}  p99 {np.percentile(ms, 99):6.2f}  "
            f"max {ms.max():7.2f} ms  ({ms.size} frames)")


def _cpu_row(cpu: dict) -> str:
    per_frame = cpu["loop"] / max(1, cpu["frames"]) * 1e3
    text = f"  loop thread CPU {per_frame:.3f} ms/frame"
    for part in ("server", "browser"):
        if part in cpu:
            text += f", {part} {cpu[part] / cpu['wall_s'] * 100:.1f} % of a core"
    return text


def compare(args) -> int:
    from livelaban.config import Config, replace_in
    from livelaban.wiring import load_models

    if shutil.which("chromium") is None or shutil.which("chromedriver") is None:
        print("bench_live --monitor needs chromium and chromedriver (Debian: chromium chromium-driver)")
        return 1
    if args.pin:  # before any thread of ours starts (the model's, the server's): they inherit it
        os.sched_setaffinity(0, {0})
    cfg = replace_in(replace_in(Config(), "model.path", args.model), "model.threads", args.threads)
    model = load_models(cfg)
    print(f"{args.file}: first {args.seconds:g} s replayed in real time, {args.rounds} rounds; {model!r}; "
          f"onnxruntime threads {args.threads}")
    print(f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at the start (and after each run, below)"
          + ("; the loop held to CPU 0, the browser to CPU 1" if args.pin else ""))
    print("per driver frame, its receive to the end of its processing (the loop's p99 in /status):")
    modes = {"without page": (False, False), "server, no page": (True, False), "with page": (True, True)}
    runs: dict[str, list] = {mode: [] for mode in modes}
    cpus: dict[str, list] = {mode: [] for mode in modes}
    counters: dict = {}
    for k in range(args.rounds):
        for mode, (server_on, page) in modes.items():
            shot = args.screenshot if page and k == args.rounds - 1 else None
            ms, got = _run(args, cfg, model, server_on=server_on, page=page, screenshot=shot)
            counters = got if page else counters
            runs[mode].append(ms)
            cpus[mode].append(got["cpu"])
            print(_row(f"round {k + 1} {mode}", ms) + f"  load {os.getloadavg()[0]:.1f}", flush=True)
            print(_cpu_row(got["cpu"]), flush=True)
    every = {mode: np.concatenate(r) for mode, r in runs.items()}
    for mode, ms in every.items():
        print(_row(f"all, {mode}", ms))
        print(_cpu_row({k: sum(c[k] for c in cpus[mode]) for k in cpus[mode][0]}))
    a, b = every["without page"], every["with page"]
    per_round = [np.percentile(w, 99) / np.percentile(o, 99) for o, w in zip(runs["without page"], runs["with page"])]
    print("p99 with the page / without, per round: " + ", ".join(f"{r:.2f}" for r in per_round))
    ratio = np.percentile(b, 99) / np.percentile(a, 99)
    print(f"p99 with the page / without: {ratio:.3f} (target <= 1.10: {'met' if ratio <= 1.10 else 'NOT met'})")
    print(f"monitor, last run: {counters.get('updates', 0)} updates, {counters.get('client_dropped', 0)} dropped "
          f"for a slow page, {counters.get('replaced', 0)} snapshots replaced before the server took them")
    _encoding(counters["snapshot"])
    if args.screenshot:
        print(f"wrote {args.screenshot}")
    return 0


def _encoding(snap: dict) -> None:
    """The server's encoding of the last run's final state, per update: as it runs (`StateText`, each event
    encoded once) and encoding every event again (`json.dumps(render(...))`)."""
    import json

    from livelaban.output.monitor.state import StateText, render

    def per_call_ms(fn, n: int = 50) -> float:
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        return (time.perf_counter() - t0) / n * 1e3

    text = StateText()
    size = len(text.text(snap))
    cached = per_call_ms(lambda: text.text(snap))
    fresh = per_call_ms(lambda: json.dumps(render(snap), allow_nan=False))
    n = sum(len(p["boundaries"]) + len(p["segments"]) for p in snap["events"].values())
    print(f"state encoding per update ({size} characters, {n} events): {cached:.2f} ms as served "
          f"(events encoded once), {fresh:.2f} ms encoding every event again")
