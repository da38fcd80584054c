"""Execute the notebooks for the documentation: fast mode, outputs kept, widgets made static.

Each ``notebooks/*.ipynb`` is run top to bottom with ``CSC_FAST=1`` by the tests' executor
(``tests/notebook_client.py``: nbclient without the ``Output``-widget echo that stalled
notebook 04) and written with its outputs to ``docs/generated/notebooks/``, which MyST-NB then
renders without executing again (``nb_execution_mode = "off"``). ``csc_docs`` runs them two
at a time (the machine has two cores), each in its own process and kernel, under ``nice``.

A static page cannot run a widget, and the widget scripts would come from a CDN (the site must
work offline), so the widget views are replaced by what their ``Output`` widgets captured at
execution (the text and figures of the interactive cell at its initial values) and the widget
state is dropped.

A failing cell is returned as the error's last lines and the cell's number; ``csc_docs`` turns
it into a Sphinx error at ``notebooks/NAME.ipynb:cell N`` (no stack trace of the builder).
So is a run that breaks one of the executor's own checks: a message sent on the shell channel
while a cell's reply was awaited (the send that stalled notebook 04), or a notebook that does
not leave what :data:`EXPECTED` names. This execution is the notebooks' check in CI (the docs
step); ``tests/test_notebooks.py`` runs the same function (``pytest -m notebooks``).
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
NOTEBOOKS = ROOT / "notebooks"
CELL_TIMEOUT_S = 300      # one cell (the slowest fast-mode cell: ~40 s on a loaded machine)
STARTUP_TIMEOUT_S = 60
IOPUB_TIMEOUT_S = 30
WIDGET_VIEW = "application/vnd.jupyter.widget-view+json"
#: per notebook (stem): texts its outputs must contain and files it must write into its working
#: directory (``CSC_REPRO_OUT``); 01 shows the claims' verdict table and writes claims.json
EXPECTED = {"01_paper_reproduction": {"texts": ("C11",), "files": ("claims.json",)}}


def _expectations(stem: str, nb, work: str) -> str | None:
    """The first unmet expectation of :data:`EXPECTED` for notebook ``stem``, or None."""
    want = EXPECTED.get(stem, {})
    text = json.dumps([c.get("outputs", []) for c in nb.cells if c.cell_type == "code"])
    for t in want.get("texts", ()):
        if t not in text:
            return f"no output contains {t!r}"
    for f in want.get("files", ()):
        if not (Path(work) / f).exists():
            return f"the notebook did not write {f}"
    return None


def _static_widgets(nb, widget_state: dict) -> int:
    """Replace widget views by the outputs their ``Output`` widgets captured; drop the state.

    Returns the number of views replaced."""
    def captured(model_id: str, seen: set[str]) -> list:
        if model_id in seen or model_id not in widget_state:
            return []
        seen.add(model_id)
        state = widget_state[model_id]
        outs = list(state.get("outputs", []))
        for child in state.get("children", []):
            if isinstance(child, str) and child.startswith("IPY_MODEL_"):
                outs += captured(child[len("IPY_MODEL_"):], seen)
        return outs

    replaced = 0
    for cell in nb.cells:
        if cell.cell_type != "code":
            continue
        new = []
        for out in cell.outputs:
            view = out.get("data", {}).get(WIDGET_VIEW) if out.get("output_type") in (
                "display_data", "execute_result") else None
            if view is None:
                new.append(out)
                continue
            replaced += 1
            from nbformat import from_dict

            new += [from_dict(o) for o in captured(view["model_id"], set())]
        cell.outputs = new
    nb.metadata.pop("widgets", None)
    return replaced


def execute_one(src: str, dst: str) -> dict:
    """Execute notebook ``src`` in fast mode, write it with outputs to ``dst``.

    Runs in a worker process. Returns ``{"name", "seconds", "error", "cell"}``; ``error`` is
    None on success, else the error's name and value and the failing line's head; ``cell``
    is the failing cell's number, counted from 1 over all cells."""
    import nbformat
    from nbclient.exceptions import CellExecutionError, CellTimeoutError

    sys.path.insert(0, str(ROOT / "tests"))
    from notebook_client import HeadlessClient

    try:
        os.nice(10)
    except OSError:  # already at the lowest priority
        pass
    work = tempfile.mkdtemp(prefix="csc-docs-nb-")
    os.environ.update({"CSC_FAST": "1", "CSC_SWEEP_STORE": work, "CSC_REPRO_OUT": work,
                       "PYTHONWARNINGS": "ignore::DeprecationWarning"})
    os.environ.pop("MPLBACKEND", None)  # the kernel's inline backend: figures become outputs
    nb = nbformat.read(src, as_version=4)
    client = HeadlessClient(nb, kernel_name="python3", timeout=CELL_TIMEOUT_S,
                            startup_timeout=STARTUP_TIMEOUT_S, iopub_timeout=IOPUB_TIMEOUT_S,
                            raise_on_iopub_timeout=True, shutdown_kernel="immediate",
                            resources={"metadata": {"path": work}})
    t0 = time.perf_counter()
    error, cell = None, None
    try:
        client.execute()
    except CellExecutionError as exc:  # the error's name and value, not its traceback
        error = f"{exc.ename}: {exc.evalue}"
        cell = next((i + 1 for i, c in enumerate(nb.cells) if c.cell_type == "code"
                     and any(o.get("output_type") == "error" for o in c.outputs)), None)
        if cell is not None:
            first = next((t for t in nb.cells[cell - 1].source.splitlines() if t.strip()), "")
            error += f" (the cell begins {first.strip()[:80]!r})"
    except CellTimeoutError as exc:
        error = " ".join(str(exc).split())[:300]
    except Exception as exc:  # kernel died, timeout at start-up: still one line, no trace
        error = f"{type(exc).__name__}: {exc}"
    if error is None and client.sends_while_waiting:
        error = ("the executor sent " + ", ".join(client.sends_while_waiting) + " on the shell "
                 "channel while a reply was awaited (tests/notebook_client.py says why not)")
    if error is None:
        error = _expectations(Path(src).stem, nb, work)
    replaced = _static_widgets(nb, client.widget_state)
    shutil.rmtree(work, ignore_errors=True)
    nb.metadata.setdefault("csc_docs", {}).update(
        {"executed_fast": True, "seconds": round(time.perf_counter() - t0, 1),
         "widget_views_made_static": replaced})
    Path(dst).parent.mkdir(parents=True, exist_ok=True)
    if error is None:
        nbformat.write(nb, dst)
    else:  # no page from a failed run, and nothing for CSC_DOCS_REUSE to keep
        Path(dst).unlink(missing_ok=True)
    return {"name": Path(src).name, "seconds": time.perf_counter() - t0, "error": error,
            "cell": cell}


def notebook_jobs(out_dir: Path, *, reuse: bool = False) -> list[tuple[str, str]]:
    """(source, destination) of every notebook to execute into ``out_dir``, slowest first
    (so that two workers finish together); ``reuse`` keeps executed copies newer than their
    source. Copies of notebooks no longer in ``notebooks/`` are removed."""
    out_dir.mkdir(parents=True, exist_ok=True)
    for stale in out_dir.glob("*.ipynb"):
        if not (NOTEBOOKS / stale.name).exists():
            stale.unlink()
    jobs = []
    for src in sorted(NOTEBOOKS.glob("*.ipynb")):
        dst = out_dir / src.name
        if reuse and dst.exists() and dst.stat().st_mtime >= src.stat().st_mtime:
            continue
        jobs.append((str(src), str(dst)))
    order = {"01": 0, "03": 1, "04": 2, "02": 3, "05": 4, "06": 5}
    return sorted(jobs, key=lambda j: order.get(Path(j[0]).name[:2], -1))


if __name__ == "__main__":  # python docs/_ext/csc_notebooks.py SRC DST RESULT.json
    Path(sys.argv[3]).write_text(json.dumps(execute_one(sys.argv[1], sys.argv[2])))
