"""Every module's Examples run as doctests, imported by their installed names (livelaban.drivers.*, never
`drivers.*`), so that what the docstrings show is what the package does."""

import doctest
import importlib
import pkgutil

import livelaban.drivers
import pytest

import livelaban


def _modules():
    for pkg in (livelaban, livelaban.drivers):
        for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
            if info.name.startswith("livelaban.drivers.") and pkg is livelaban:
                continue  # walked as its own package below
            yield info.name


MODULES = sorted(set(_modules()))


def test_every_module_is_collected():
    assert "livelaban.segment.scorer" in MODULES and "livelaban.drivers.replay" in MODULES
    assert not any(m.startswith("drivers.") for m in MODULES)


@pytest.mark.parametrize("name", MODULES)
def test_module_examples(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE, verbose=False)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples failed in {name}"
