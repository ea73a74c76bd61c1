"""The optional extras of training: onnx (export), matplotlib (plots), tqdm (progress), threadpoolctl (one BLAS
thread, `train/threads.py`), from `livelaban[train]`.

They are imported where they are used, through `require`, so that the runtime (segmenting with the shipped
model) never needs them; a missing one is a `LivelabanError` that names what to install.
"""

from __future__ import annotations

import importlib
from types import ModuleType

from livelaban.errors import LivelabanError

EXTRA = {"onnx": "train", "matplotlib": "train", "tqdm": "train", "threadpoolctl": "train"}  # top-level module -> the extra that brings it


def require(module: str) -> ModuleType:
    """Import `module` (e.g. "onnx", "matplotlib.pyplot"), or raise a LivelabanError naming its extra."""
    top = module.split(".")[0]
    if top not in EXTRA:
        raise LivelabanError(f"{module!r} is not an optional extra of livelaban; known: {sorted(EXTRA)}")
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise LivelabanError(
            f"{module} is needed here and is not installed ({exc}); install it with: pip install 'livelaban[{EXTRA[top]}]'"
        ) from exc
