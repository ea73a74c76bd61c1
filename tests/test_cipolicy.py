"""The CI skip policy (`cipolicy.py`): under LIVELABAN_CI a skip for something CI always has fails, others stay."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import cipolicy

TESTS = Path(__file__).resolve().parent

CASES = '''
import pytest

needs_socat = pytest.mark.skipif(True, reason="socat is not installed (apt-get install socat)")

def test_shared_data():
    pytest.skip("shared data file ../shared/data/trc/x.trc is absent")

@needs_socat
def test_socat():
    pass

def test_pd():
    pytest.skip("Pure Data is not installed (Debian package puredata-core)")

def test_extra():
    pytest.importorskip("no_such_module_livelaban")

def test_multicast():
    pytest.skip("multicast on the loopback interface does not work here")

def test_passes():
    assert 1 + 1 == 2
'''


def _outcomes(tmp_path: Path, ci: str | None) -> dict[str, str]:
    """Run CASES in a fresh pytest with the policy plugin; each test's outcome by name (a failed set-up,
    as a failed skipif mark is, reads ERROR)."""
    (tmp_path / "test_cases.py").write_text(textwrap.dedent(CASES))
    env = {k: v for k, v in os.environ.items() if k != cipolicy.ENV}
    if ci is not None:
        env[cipolicy.ENV] = ci
    env["PYTHONPATH"] = os.pathsep.join([str(TESTS), env.get("PYTHONPATH", "")])
    out = subprocess.run(
        [sys.executable, "-m", "pytest", "-p", "cipolicy", "-v", "-p", "no:cacheprovider", "--rootdir",
         str(tmp_path), str(tmp_path / "test_cases.py")],
        capture_output=True, text=True, cwd=tmp_path, env=env, timeout=120,
    ).stdout
    got = dict(re.findall(r"::(test_\w+) (PASSED|FAILED|SKIPPED|ERROR)", out))
    assert len(got) == 6, out
    return got


MUST = {"test_shared_data", "test_socat", "test_pd", "test_extra"}


def test_without_ci_every_skip_stays_a_skip(tmp_path):
    got = _outcomes(tmp_path, None)
    assert got == {**{name: "SKIPPED" for name in MUST}, "test_multicast": "SKIPPED", "test_passes": "PASSED"}


def test_under_ci_a_skip_for_what_ci_has_fails_and_others_stay_skips(tmp_path):
    got = _outcomes(tmp_path, "1")
    assert {name for name, v in got.items() if v in ("FAILED", "ERROR")} == MUST
    assert got["test_multicast"] == "SKIPPED" and got["test_passes"] == "PASSED"


def test_ci_zero_is_off(tmp_path):
    assert "FAILED" not in _outcomes(tmp_path, "0").values()


def test_the_suites_own_skip_reasons_are_classified():
    """The reasons the suite's tests give today, each on the side it belongs to."""
    must_not = [
        "../shared/data is absent",
        "shared data absent: /work/shared/data/cmu86/86_01.amc",
        "shared data file /work/shared/data/trc/a.trc is absent",
        "shared data directory /work/shared/data/c3d is absent",
        "shared CMU data absent (/work/shared/data/cmu86)",
        "real NatNet traffic not found at /work/shared/data/natnet/test_data",
        "real NatNet packets not found at /work/shared/data/natnet/test_data",
        "liblo's oscdump is not installed (Debian package liblo-tools)",
        "liblo's oscsend is not installed (apt-get install liblo-tools)",
        "socat is not installed (apt-get install socat)",
        "Pure Data is not installed (Debian package puredata-core)",
        "chromium is not installed",
        "could not import 'dpkt': No module named 'dpkt'",
    ]
    may = [
        "/dev/full (every write fails) is not available",
        "/proc/net/igmp not available: cannot observe group membership",
        "multicast on the loopback interface does not work here: nothing came back from 239.0.0.1:1511",
        "cannot bind 127.0.0.2 (loopback has no second address here): [Errno 99]",
        "/dev/cpu_dma_latency is absent or not writable by this user (the PM QoS interface needs Linux and root)",
        "the descriptor is read on Linux only (elsewhere pyserial reads the port)",
    ]
    assert [r for r in must_not if not cipolicy.ci_must_not_skip(r)] == []
    assert [r for r in may if cipolicy.ci_must_not_skip(r)] == []
