"""Every notebook in notebooks/ runs top to bottom in fast mode, and is committed stripped.

Executed with nbclient on the ``python3`` kernel of the interpreter running the tests (the
venv's ipykernel), with ``CSC_FAST=1`` (coarse grids, few trials; the same code path).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat", reason="notebook extra not installed")
nbclient = pytest.importorskip("nbclient", reason="notebook extra not installed")

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))
EXPECTED = ("01_paper_reproduction", "02_derivations_and_errata", "03_bounds_vs_de",
            "04_sensitivity_maps", "05_queue_model", "06_fleet_allocation")


def test_notebooks_present():
    have = {p.stem for p in NOTEBOOKS}
    missing = [n for n in EXPECTED if n not in have]
    assert not missing, f"notebooks missing: {', '.join(missing)}"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_outputs_are_stripped(path):
    nb = nbformat.read(path, as_version=4)
    for i, cell in enumerate(nb.cells):
        if cell.cell_type == "code":
            assert cell.outputs == [], f"{path.name} cell {i} has outputs: strip them"
            assert cell.execution_count is None, f"{path.name} cell {i} has an execution count"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_executes_without_error(path, tmp_path, monkeypatch):
    monkeypatch.setenv("CSC_FAST", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("CSC_SWEEP_STORE", str(tmp_path))
    monkeypatch.setenv("CSC_REPRO_OUT", str(tmp_path))
    monkeypatch.setenv("PYTHONWARNINGS", "ignore::DeprecationWarning")
    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()  # raises CellExecutionError with the cell and traceback on error
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs
              if o.get("output_type") == "error"]
    assert not errors
    if path.stem == "01_paper_reproduction":  # the verdict table is shown and written
        text = json.dumps([c.get("outputs", []) for c in nb.cells])
        assert "C11" in text and (tmp_path / "claims.json").exists()
