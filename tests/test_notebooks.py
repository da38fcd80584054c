"""Every notebook in notebooks/ runs top to bottom in fast mode, and is committed stripped.

Executed with nbclient on the ``python3`` kernel of the interpreter running the tests (the
venv's ipykernel), with ``CSC_FAST=1`` (coarse grids, few trials; the same code path), by
:class:`notebook_client.HeadlessClient`: nbclient minus the ``Output``-widget echo on the shell
channel that used to stall notebook 04 for the whole cell timeout (notebook_client.py says why).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat", reason="notebook extra not installed")
nbclient = pytest.importorskip("nbclient", reason="notebook extra not installed")

from notebook_client import HeadlessClient  # noqa: E402  (needs nbclient)

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))
EXPECTED = ("01_paper_reproduction", "02_derivations_and_errata", "03_bounds_vs_de",
            "04_sensitivity_maps", "05_queue_model", "06_fleet_allocation",
            "07_designs_that_converge")

# Limits that turn a stall into a failure with a stack dump instead of idling. The slowest
# fast-mode cell takes about 15 s on a quiet 2-core machine and 40 s on a loaded one.
CELL_TIMEOUT_S = 120      # nbclient: one cell, from execute_request to execute_reply
STARTUP_TIMEOUT_S = 60    # nbclient: the kernel's first kernel_info_reply
IOPUB_TIMEOUT_S = 30      # nbclient: the outputs and the idle status after the reply
NOTEBOOK_TIMEOUT_S = 300  # pytest-timeout: the whole notebook (the suite's default is 120 s)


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


@pytest.mark.timeout(NOTEBOOK_TIMEOUT_S)
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_executes_without_error(path, tmp_path, monkeypatch):
    monkeypatch.setenv("CSC_FAST", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("CSC_SWEEP_STORE", str(tmp_path))
    monkeypatch.setenv("CSC_REPRO_OUT", str(tmp_path))
    monkeypatch.setenv("PYTHONWARNINGS", "ignore::DeprecationWarning")
    nb = nbformat.read(path, as_version=4)
    client = HeadlessClient(
        nb, kernel_name="python3", timeout=CELL_TIMEOUT_S, startup_timeout=STARTUP_TIMEOUT_S,
        iopub_timeout=IOPUB_TIMEOUT_S, raise_on_iopub_timeout=True, shutdown_kernel="immediate",
        resources={"metadata": {"path": str(tmp_path)}})
    client.execute()  # raises CellExecutionError with the cell and traceback on error
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs
              if o.get("output_type") == "error"]
    assert not errors
    # Nothing may be sent on the shell channel while a reply is awaited: such a send can hide
    # the reply from the poller until the cell timeout (notebook_client.py).
    assert client.sends_while_waiting == []
    if path.stem == "01_paper_reproduction":  # the verdict table is shown and written
        text = json.dumps([c.get("outputs", []) for c in nb.cells])
        assert "C11" in text and (tmp_path / "claims.json").exists()


@pytest.mark.timeout(NOTEBOOK_TIMEOUT_S)
@pytest.mark.parametrize("echo", [True, False], ids=["nbclient-echo", "headless"])
def test_output_widget_echo_is_what_stalled_the_notebooks(tmp_path, echo):
    """nbclient's own ``Output`` mimic sends a ``comm_msg`` on the shell channel while the
    cell's reply is awaited (the send that can hide the reply until the cell timeout); the
    headless client sends nothing and still records what the widget captured."""
    from nbformat.v4 import new_code_cell, new_notebook

    nb = new_notebook(cells=[
        new_code_cell("import ipywidgets as w\n\n\ndef f(x=1):\n    print('captured', x)\n"),
        new_code_cell("w.interact(f, x=w.IntSlider(min=0, max=3, value=2))"),
        new_code_cell("1 + 1")])
    client = HeadlessClient(nb, echo_widgets=echo, kernel_name="python3",
                            timeout=20 if echo else CELL_TIMEOUT_S,
                            startup_timeout=STARTUP_TIMEOUT_S, shutdown_kernel="immediate",
                            resources={"metadata": {"path": str(tmp_path)}})
    client.execute()
    if echo:
        assert "comm_msg" in client.sends_while_waiting
    else:
        assert client.sends_while_waiting == []
    captured = [o for state in client.widget_state.values() for o in state.get("outputs", [])]
    assert any("captured 2" in o.get("text", "") for o in captured)
