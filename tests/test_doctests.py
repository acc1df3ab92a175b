"""The examples in the docstrings are tests: each module of the package is run through doctest.

The modules are imported by name, so the examples run against the ajcli that is installed
(CI installs it non-editable; pytest's --doctest-modules would import the source files a
second time under the same names and refuse the mismatch).
"""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

import ajcli

MODULES = sorted(m.name for m in pkgutil.walk_packages(ajcli.__path__, "ajcli."))


@pytest.mark.parametrize("name", ["ajcli", *MODULES])
def test_docstring_examples_hold(name):
    result = doctest.testmod(importlib.import_module(name), verbose=False, report=True)
    assert result.failed == 0, f"{result.failed} docstring example(s) of {name} failed (printed above)"


def test_the_package_docstring_has_examples():
    assert doctest.testmod(ajcli, verbose=False).attempted >= 3
