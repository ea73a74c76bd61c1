"""CI never skips for a reason it should not have: under ``LIVELABAN_CI=1`` (set by `.ci/run`), a test that
skips because something CI always has is missing fails instead.

CI has the shared recordings (`../shared/data`), liblo's oscdump/oscsend, socat, Pure Data, chromium and every
Python package of the ``test`` extra. A skip whose reason names one of them is a broken CI, not a test to leave
out; any other skip (no multicast on loopback, no PM QoS interface without root) stays a skip. The rule lives
here, once, as a pytest plugin that `conftest.py` loads; tests skip as they always did, with a clear reason.
"""

from __future__ import annotations

import os
import re

import pytest

ENV = "LIVELABAN_CI"

# What CI always has, as the skip reasons name it (the reasons are the tests' own; keep them naming the thing).
CI_HAS = re.compile(
    r"shared[ /]|\.\./shared|shared data|shared CMU|natnet traffic not found|natnet packets not found"
    r"|oscdump|oscsend|liblo|socat|pure ?data|puredata|chromium|could not import",
    re.IGNORECASE,
)


def enforced() -> bool:
    return os.environ.get(ENV, "") not in ("", "0")


def ci_must_not_skip(reason: str) -> bool:
    """True when a skip for `reason` means CI lacks something it always has."""
    return CI_HAS.search(reason) is not None


def _reason(longrepr) -> str:
    if isinstance(longrepr, tuple) and len(longrepr) == 3:  # (path, line, "Skipped: reason")
        return str(longrepr[2])
    return str(longrepr)


def _fail(report) -> None:
    reason = _reason(report.longrepr)
    if report.skipped and enforced() and ci_must_not_skip(reason):
        report.outcome = "failed"
        report.longrepr = f"{ENV} is set and this skip names something CI always has: {reason}"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    _fail(outcome.get_result())


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector):
    outcome = yield
    _fail(outcome.get_result())
