"""Every derivation module runs, every errata row passes its checks and points somewhere real.

Runs ALL modules of :mod:`derivations` through :func:`derivations.framework.run_all` (once per
session: conftest's ``derivation_rows``, which the report test reuses) and checks the table's
integrity: each module has a row, each row a check, each ``function`` imports, each ``test``
exists, each label is a ``\\label`` of the paper, and the committed ``derivations/README.md``
is what :mod:`derivations._make_readme` renders.
"""

from __future__ import annotations

import ast
import importlib
import re
from pathlib import Path

import pytest

from derivations import _make_readme
from derivations.framework import VERDICTS, derivation_modules, load_module

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT.parent / "shared" / "paper" / "paper.tex"


@pytest.fixture(scope="module")
def rows(derivation_rows):  # run_all() once per session (conftest; the report reuses it)
    return derivation_rows


def test_every_row_passes(rows):
    failed = [(r["label"], [c["name"] + ": " + c["detail"][:300] for c in r["checks"]
                            if not c["passed"]]) for r in rows if r["check"] != "passed"]
    assert not failed, failed


def test_every_module_has_rows_and_every_row_checks(rows):
    mods = derivation_modules()
    assert {"theorem1_effective_capacity", "theorem2_tandem_queue",
            "theorem3_arrival_limit"} <= set(mods)
    for name in mods:
        mod = load_module(name)
        assert len(mod.ERRATA) >= 1, name
        assert callable(mod.checks), name
        assert any(r["derivation"] == f"derivations/{name}.py" for r in rows), name
    for r in rows:
        real = [c for c in r["checks"] if c["name"] != "no check for this label"]
        assert len(real) >= 1, r["label"]
        assert r["verdict"] in VERDICTS


def test_every_function_imports(rows):
    for r in rows:
        mod_name, _, attr = r["function"].rpartition(".")
        mod = importlib.import_module(mod_name)
        assert callable(getattr(mod, attr)), r["function"]


def _test_functions(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    return {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef)
            and n.name.startswith("test")}


def test_every_test_exists(rows):
    cache: dict[str, set[str]] = {}
    for r in rows:
        file, sep, name = r["test"].partition("::")
        assert sep, f"{r['label']}: test must be 'tests/file.py::name', got {r['test']!r}"
        path = ROOT / file
        assert path.is_file(), f"{r['label']}: {file} does not exist"
        if file not in cache:
            cache[file] = _test_functions(path)
        assert name in cache[file], f"{r['label']}: no test {name} in {file}"


def test_every_label_is_in_the_paper(rows):
    if not PAPER.is_file():
        pytest.skip(f"paper source not found at {PAPER}")
    labels = set(re.findall(r"\\label\{([^}]*)\}", PAPER.read_text()))
    missing = sorted({r["label"] for r in rows} - labels)
    assert not missing, missing


def test_effects_are_numbers_or_declared_undefined(rows):
    for r in rows:
        assert r["effect"] is None or isinstance(r["effect"], float), r["label"]
        assert not str(r["effect_note"]).startswith("effect failed"), (r["label"],
                                                                       r["effect_note"])


def test_readme_is_up_to_date(rows):
    readme = ROOT / "derivations" / "README.md"
    assert readme.is_file(), "run: python -m derivations._make_readme"
    assert readme.read_text() == _make_readme.render(rows), (
        "derivations/README.md is stale; run: python -m derivations._make_readme")

