"""The package's import graph: no cycles among module-level imports, and in the training code and the
features no import inside a function (the optional extras go through `livelaban.train.extras.require`,
whose missing module is a LivelabanError naming the extra)."""

import ast
import sys
from pathlib import Path

import pytest

from livelaban.errors import LivelabanError
from livelaban.train.export import tiny_ensemble
from livelaban.train.extras import require

ROOT = Path(__file__).resolve().parents[1]


def _modules() -> dict[str, Path]:
    mods = {}
    for base, pkg in (("livelaban", "livelaban"), ("drivers", "livelaban.drivers")):
        for p in (ROOT / base).rglob("*.py"):
            parts = [pkg, *p.relative_to(ROOT / base).with_suffix("").parts]
            mods[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = p
    return mods


def _graph(mods: dict[str, Path]) -> dict[str, set[str]]:
    graph = {}
    for m, p in mods.items():
        deps = set()
        for node in ast.parse(p.read_text(encoding="utf-8")).body:  # module level only
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            deps |= {n for n in names if n in mods and n != m}
        graph[m] = deps
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while (w := stack.pop()) != v:
                comp.append(w)
            if comp:
                out.append(sorted([v, *comp]))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycles():
    mods = _modules()
    assert "livelaban.train.pipeline" in mods and "livelaban.drivers.replay" in mods
    assert _cycles(_graph(mods)) == []


@pytest.mark.parametrize("folder", ["livelaban/train", "livelaban/effort/features", "livelaban/effort/descriptors.py"])
def test_imports_at_the_top(folder):
    path = ROOT / folder
    files = [path] if path.is_file() else sorted(path.rglob("*.py"))
    late = []
    for p in files:
        for fn in ast.walk(ast.parse(p.read_text(encoding="utf-8"))):
            if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                late += [f"{p.name}:{n.lineno}" for n in ast.walk(fn) if isinstance(n, (ast.Import, ast.ImportFrom))]
    assert late == []


def test_a_missing_extra_names_what_to_install(monkeypatch):
    assert require("onnx").__name__ == "onnx"
    monkeypatch.setitem(sys.modules, "tqdm", None)  # what Python does for a module that cannot be imported
    with pytest.raises(LivelabanError, match=r"tqdm .*pip install 'livelaban\[train\]'"):
        require("tqdm")
    with pytest.raises(LivelabanError, match="not an optional extra"):
        require("numpy")


def test_export_without_onnx_is_a_livelaban_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "onnx", None)
    with pytest.raises(LivelabanError, match=r"onnx .*livelaban\[train\]"):
        tiny_ensemble(5, n_variants=1)
