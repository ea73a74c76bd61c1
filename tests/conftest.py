"""Shared test set-up. The helper modules of tests/ are importable by name through pyproject's
``pythonpath = ["tests", "."]`` (no test edits `sys.path`); the CI skip policy is loaded here once."""

import pytest
from cipolicy import pytest_make_collect_report, pytest_runtest_makereport  # noqa: F401 (hooks, by name)


@pytest.fixture
def session_calls(monkeypatch):
    """The training pipeline's calls of `session.session_points`, as (session id, keywords), each still made."""
    from livelaban.train import pipeline
    from livelaban.train.session import session_points

    calls: list = []

    def spy(sid, **kw):
        calls.append((sid, kw))
        return session_points(sid, **kw)

    monkeypatch.setattr(pipeline, "session_points", spy)
    return calls
