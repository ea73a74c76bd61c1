"""Training runs on one BLAS thread, so that a seed rebuilds the same bytes on any machine's core count.

numpy and scipy each bring an OpenBLAS that splits a large matrix product over its threads and adds the
partial sums in an order that depends on how many there are. The float64 fits of training (L-BFGS-B over
thousands of rows) amplify those last-bit differences into other selected inputs and other weights: three
two-thread builds of `livelaban train --seed 0 --methods emote,warp,dynamics` gave three different files on
this machine, while builds on one BLAS thread (pinned to a core, or not) were always the same (decisions 41,
43, 44). `one_blas_thread` wraps the library entries of training and distillation (`train`; `distill_set` and
`distill_on`, the two steps of `distill`) in threadpoolctl's limit for the time of the call, so the CLI, the bench scripts and the API
all build the same bytes; the limit is lifted when the call returns.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import ParamSpec, TypeVar

from livelaban.train.extras import require

P = ParamSpec("P")
R = TypeVar("R")


def blas_threads() -> dict[str, int]:
    """The thread count of every BLAS library loaded now, by its file name (what a report records)."""
    threadpoolctl = require("threadpoolctl")
    return {info["filepath"].rsplit("/", 1)[-1]: int(info["num_threads"])
            for info in threadpoolctl.threadpool_info() if info["user_api"] == "blas"}


def one_blas_thread(fn: Callable[P, R]) -> Callable[P, R]:
    """`fn` run with every BLAS library limited to one thread."""

    @functools.wraps(fn)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        threadpoolctl = require("threadpoolctl")
        with threadpoolctl.threadpool_limits(limits=1, user_api="blas"):
            return fn(*args, **kwargs)

    return wrapper
