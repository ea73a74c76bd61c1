"""Shared test set-up. The helper modules of tests/ are importable by name through pyproject's
``pythonpath = ["tests", "."]`` (no test edits `sys.path`); the CI skip policy is loaded here once."""

from cipolicy import pytest_make_collect_report, pytest_runtest_makereport  # noqa: F401 (hooks, by name)
