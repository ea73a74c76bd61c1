"""Faults during the NatNet soak (`python bench/soak.py natnet --faults all`), each injected, counted and survived.

Run on a thread beside the loop, one after the other, each reported when injected, with what the counters said
and whether (and how soon) frames resumed:
- ``osc``: the OSC target goes away (its socket closed) for `down_s`, then comes back (rebound on its port);
  resumed when the rebound socket receives a datagram again;
- ``garbage``: a burst of garbage datagrams to the driver (`NatNetSoakServer.garbage`); resumed when every
  performer's chain has taken a frame sent after the burst (its source time, not a frame queued before);
- ``restart``: the NatNet server goes away for `down_s` and comes back counting from frame 0 (a restarted
  Motive); resumed when every performer's chain has started its new take (the loop's `restarts`);
- ``vanish``: performer 0 is left out of the frames for `vanish_s`; resumed when its chain takes a frame sent
  after its return;
- ``disk``: a ``livelaban record`` of performer 0 of the stream in a child process whose file size limit
  (RLIMIT_FSIZE, as a full disk) stops its journal; reported: its exit code and error, the frames its journal
  kept, and ``record --recover`` writing them to a C3D.
"""

from __future__ import annotations

import os
import resource
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

FAULTS = ("osc", "garbage", "restart", "vanish", "disk")
RESUME_TIMEOUT_S = 60.0


def parse_faults(text: str) -> tuple[str, ...]:
    """``all`` or a comma list of `FAULTS`."""
    names = FAULTS if text == "all" else tuple(t.strip() for t in text.split(",") if t.strip())
    bad = [n for n in names if n not in FAULTS]
    if bad:
        raise SystemExit(f"soak: unknown fault(s) {bad}; choose from {FAULTS} or all")
    return names


def file_size_limit(n_bytes: int):
    """A `preexec_fn` giving the child a file size limit: a write past it fails with EFBIG, as a full disk's."""

    def limit() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (n_bytes, n_bytes))

    return limit


class FaultRunner:
    """Injects `faults` into a running soak (`pipe` reading `server` through `driver`, OSC to `hole`)."""

    def __init__(self, faults, server, pipe, driver, osc, hole, *, down_s: float = 3.0, vanish_s: float = 5.0,
                 gap_s: float = 10.0, fsize: int = 64 * 1024) -> None:
        self.faults, self.server, self.pipe, self.driver, self.osc, self.hole = faults, server, pipe, driver, osc, hole
        self.down_s, self.vanish_s, self.gap_s, self.fsize = down_s, vanish_s, gap_s, fsize
        self.t0 = time.monotonic()
        self.results: dict[str, bool] = {}

    def say(self, text: str) -> None:
        print(f"{time.monotonic() - self.t0:7.1f} s  fault {text}", flush=True)

    def counters(self) -> str:
        c, p = self.driver.counters, self.pipe.counters
        keys = ("frames", "malformed", "dropped", "rewinds", "overflow", "watchdog", "reconnects")
        return (", ".join(f"{k} {c.get(k, 0)}" for k in keys) + f"; loop frames {p['frames']}, skipped "
                f"{p['skipped']}, restarts {p['restarts']}, chain errors {p['chain_errors']}")

    def server_time(self) -> float:
        """The source time of the server's next frame: a chain past it has taken frames sent from now on."""
        return self.server.next_frame / self.server.rate_hz

    def wait_resumed(self, names, t_s: float) -> float | None:
        """Seconds until every chain in `names` took a frame of source time >= `t_s` (None: not within the
        timeout): frames sent after the fault reached the segmenter, not frames queued before it."""
        t = time.monotonic()
        while time.monotonic() - t < RESUME_TIMEOUT_S:
            chains = self.pipe.chains
            if all(n in chains and (chains[n].last_t_s or -1.0) >= t_s for n in names):
                return time.monotonic() - t
            time.sleep(0.05)
        return None

    def _resumed(self, fault: str, waited: float | None) -> None:
        self.results[fault] = waited is not None
        how = f"frames resumed {waited:.1f} s after" if waited is not None else "frames did NOT resume"
        self.say(f"{fault}: {how}; {self.counters()}")

    def run(self) -> None:
        time.sleep(self.gap_s)  # every performer's chain built and running
        for fault in self.faults:
            getattr(self, f"fault_{fault}")()
            time.sleep(self.gap_s)
        ok = [f for f, good in self.results.items() if good]
        self.say(f"summary: {len(ok)} of {len(self.results)} survived with frames resumed: "
                 + ", ".join(f"{f} {'yes' if g else 'NO'}" for f, g in self.results.items()))
        self.pipe.stop()

    # ---------------------------------------------------------------------------------------------- faults

    def fault_osc(self) -> None:
        port = self.hole.getsockname()[1]
        before = next(iter(self.osc.counters.values()))
        self.hole.close()
        self.say(f"osc: target 127.0.0.1:{port} closed for {self.down_s:g} s; OSC counters {before}")
        time.sleep(self.down_s)
        during = next(iter(self.osc.counters.values()))
        hole = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        hole.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        hole.bind(("127.0.0.1", port))
        hole.settimeout(RESUME_TIMEOUT_S)
        self.hole = hole
        t = time.monotonic()
        try:
            hole.recv(65536)
            waited: float | None = time.monotonic() - t
        except TimeoutError:
            waited = None
        self.say(f"osc: rebound; while away {during['errors'] - before['errors']} send errors, "
                 f"{during['dropped'] - before['dropped']} dropped; now {next(iter(self.osc.counters.values()))}")
        self.results["osc"] = waited is not None
        self.say(f"osc: datagrams resumed {waited:.1f} s after rebinding" if waited is not None
                 else "osc: datagrams did NOT resume")

    def fault_garbage(self) -> None:
        before = self.driver.counters.get("malformed", 0)
        n = self.server.garbage(2000)
        t_s = self.server_time()
        self.say(f"garbage: {n} datagrams sent; {self.counters()}")
        waited = self.wait_resumed(self.server.names, t_s)
        self.say(f"garbage: malformed +{self.driver.counters.get('malformed', 0) - before}")
        self._resumed("garbage", waited)

    def fault_restart(self) -> None:
        self.say(f"restart: server down for {self.down_s:g} s; {self.counters()}")
        restarts = self.pipe.counters["restarts"]
        self.server.restart(self.down_s)
        self.say(f"restart: server back on port {self.server.port}, from frame 0")
        t = time.monotonic()  # resumed: every performer's chain started its new take (the loop's restarts)
        while self.pipe.counters["restarts"] < restarts + len(self.server.names):
            if time.monotonic() - t > RESUME_TIMEOUT_S:
                self._resumed("restart", None)
                return
            time.sleep(0.05)
        self._resumed("restart", self.wait_resumed(self.server.names, 0.0))

    def fault_vanish(self) -> None:
        who = self.server.names[0]
        self.say(f"vanish: {who} out of the frames for {self.vanish_s:g} s; {self.counters()}")
        self.server.vanish(0, self.vanish_s)
        time.sleep(self.vanish_s)
        self._resumed("vanish", self.wait_resumed([who], self.server_time()))

    def fault_disk(self) -> None:
        from livelaban.drivers.journal import journal_path, read_journal

        tmp = Path(tempfile.mkdtemp(prefix="soak-disk-"))
        out = tmp / "take.c3d"
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        cmd = [sys.executable, "-m", "livelaban.cli", "record", self.server.url, str(out), "--performer",
               self.server.names[0], "--duration-s", "120"]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                                preexec_fn=file_size_limit(self.fsize))
        self.say(f"disk: `livelaban record` of {self.server.names[0]} with a {self.fsize} byte file size limit "
                 f"(pid {proc.pid})")
        try:
            _, err = proc.communicate(timeout=150)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate()
        last = err.strip().splitlines()[-1] if err.strip() else ""
        journal = journal_path(out)
        kept = len(read_journal(journal).rows) if journal.exists() else 0
        self.say(f"disk: record exited {proc.returncode}: {last}")
        self.say(f"disk: journal {journal.stat().st_size if journal.exists() else 0} bytes, {kept} frames")
        rec = subprocess.run([sys.executable, "-m", "livelaban.cli", "record", "--recover", str(journal)],
                             capture_output=True, text=True, env=env, timeout=120)
        self.say(f"disk: --recover exited {rec.returncode}: {rec.stderr.strip().splitlines()[-1:]}")
        waited = self.wait_resumed(self.server.names, self.server_time())
        self.results["disk"] = proc.returncode not in (0, None) and kept > 0 and rec.returncode == 0
        self._resumed("disk", waited)
        self.results["disk"] = self.results["disk"] and waited is not None


def start(faults, server, pipe, driver, osc, hole) -> FaultRunner:
    runner = FaultRunner(faults, server, pipe, driver, osc, hole)
    threading.Thread(target=runner.run, daemon=True, name="soak-faults").start()
    return runner
