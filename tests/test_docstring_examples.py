"""The usage examples in the docstrings run, so the documentation cannot drift from the code.

Every module of ``csc_analysis`` and ``derivations`` whose source holds a ``>>>`` example is
found by scanning (a new ``Examples`` section is picked up without touching this file) and
its examples are run by :mod:`doctest`; the same examples are rendered in the API reference
(``bash scripts/docs.sh``).
"""

from __future__ import annotations

import doctest
import importlib
import io
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _modules_with_examples() -> list[str]:
    names = []
    for pkg in ("csc_analysis", "derivations"):
        for path in sorted((ROOT / pkg).rglob("*.py")):
            if ">>>" in path.read_text() and path.name != "__main__.py":
                rel = path.relative_to(ROOT).with_suffix("")
                parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
                names.append(".".join(parts))
    return names


MODULES = _modules_with_examples()


def test_some_modules_have_examples():
    assert {"csc_analysis.model.links", "csc_analysis.model.queues"} <= set(MODULES)


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples_run(name):
    mod = importlib.import_module(name)
    tests = [t for t in doctest.DocTestFinder().find(mod, name) if t.examples]
    assert tests, f"{name} has '>>>' but no doctest was found"
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    out = io.StringIO()
    for t in tests:
        runner.run(t, out=out.write)
    assert runner.failures == 0, out.getvalue()
