"""Every notebook in notebooks/ runs top to bottom in fast mode, and is committed stripped.

Executed with nbclient on the ``python3`` kernel of the interpreter running the tests (the
venv's ipykernel), with ``CSC_FAST=1`` (coarse grids, few trials; the same code path), by
:class:`notebook_client.HeadlessClient`: nbclient minus the ``Output``-widget echo on the shell
channel that used to stall notebook 04 for the whole cell timeout (notebook_client.py says why).

The execution itself is the documentation's (docs/_ext/csc_notebooks.py), which the docs build
runs in CI; ``test_notebook_executes_without_error`` (marker ``notebooks``) runs that same
executor, for a check without building the site: ``CSC_FAST=1 pytest -m notebooks``. The README's
test command deselects it, so CI executes each notebook once.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat", reason="notebook extra not installed")
nbclient = pytest.importorskip("nbclient", reason="notebook extra not installed")

from notebook_client import HeadlessClient  # noqa: E402  (needs nbclient)

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
EXECUTOR = ROOT / "docs" / "_ext" / "csc_notebooks.py"
EXPECTED = ("01_paper_reproduction", "02_derivations_and_errata", "03_bounds_vs_de",
            "04_sensitivity_maps", "05_queue_model", "06_fleet_allocation",
            "07_designs_that_converge")

# Limits that turn a stall into a failure with a stack dump instead of idling. The slowest
# fast-mode cell takes about 15 s on a quiet 2-core machine and 40 s on a loaded one.
CELL_TIMEOUT_S = 120      # nbclient: one cell, from execute_request to execute_reply
STARTUP_TIMEOUT_S = 60    # nbclient: the kernel's first kernel_info_reply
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


@pytest.mark.notebooks
@pytest.mark.timeout(NOTEBOOK_TIMEOUT_S)
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_executes_without_error(path, tmp_path):
    """The documentation's executor (docs/_ext/csc_notebooks.py, in its own process as the
    docs build runs it): no cell fails, nothing is sent on the shell channel while a reply is
    awaited, and each notebook leaves what ``EXPECTED`` names (01: the verdict table shown and
    claims.json written). CI runs this check once, in the docs step (scripts/docs.sh); the
    README's test command leaves it out (``-m "not notebooks"``)."""
    dst, res = tmp_path / path.name, tmp_path / "result.json"
    env = {**os.environ, "PYTHONWARNINGS": "ignore::DeprecationWarning"}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    proc = subprocess.run([sys.executable, str(EXECUTOR), str(path), str(dst), str(res)],
                          env=env, cwd=ROOT, capture_output=True, text=True,
                          timeout=NOTEBOOK_TIMEOUT_S - 10, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(res.read_text())
    assert result["error"] is None, f"cell {result['cell']}: {result['error']}"
    executed = nbformat.read(dst, as_version=4)
    assert [c.source for c in executed.cells] == [c.source for c in nbformat.read(
        path, as_version=4).cells]
    assert all(c.execution_count is not None for c in executed.cells if c.cell_type == "code")


def test_executor_checks_catch_a_missing_output(tmp_path):
    """The executor's expectations fail a notebook that leaves neither the text nor the file
    it must (the check the docs step relies on)."""
    from nbformat.v4 import new_code_cell, new_notebook, new_output

    sys.path.insert(0, str(EXECUTOR.parent))
    from csc_notebooks import EXPECTED, _expectations

    want = EXPECTED["01_paper_reproduction"]
    nb = new_notebook(cells=[new_code_cell("x", outputs=[new_output("stream", text="C10")])])
    assert "C11" in _expectations("01_paper_reproduction", nb, str(tmp_path))
    nb.cells[0].outputs = [new_output("stream", text="... C11 ...")]
    assert "claims.json" in _expectations("01_paper_reproduction", nb, str(tmp_path))
    for f in want["files"]:
        (tmp_path / f).write_text("[]")
    assert _expectations("01_paper_reproduction", nb, str(tmp_path)) is None
    assert _expectations("02_derivations_and_errata", nb, str(tmp_path)) is None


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
