"""Stress the notebook executor with ``ipywidgets.interact`` cells: does any cell stall?

Executes a generated notebook of ``--cells`` ``interact`` cells (each prints ``--lines`` lines
into its ``Output`` widget, followed by a trivial cell) ``--runs`` times, with nbclient's own
``Output`` mimic (``--echo``: it sends a ``comm_msg`` on the shell channel for every captured
output) or with the tests' :class:`HeadlessClient` (the default: it sends nothing back). A cell
that takes longer than ``--stall-s`` counts as a stall; with the echo, a stalled cell takes the
whole cell timeout and then succeeds (tests/notebook_client.py explains why).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/stress_notebook_widgets.py --runs 50 --echo
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/stress_notebook_widgets.py --runs 200

Load makes the race likelier; the figures in benchmarks/README.md were taken with the other
core busy.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from nbformat.v4 import new_code_cell, new_notebook

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from notebook_client import HeadlessClient


def widget_notebook(cells: int, lines: int):
    src = [new_code_cell("import ipywidgets as w\n\n\ndef f(x=1):\n"
                         f"    for i in range({lines}):\n        print('line', i, x)\n")]
    for k in range(cells):
        src.append(new_code_cell(f"w.interact(f, x=w.IntSlider(min=0, max=10, value={k}))"))
        src.append(new_code_cell(f"{k} + 1"))
    return new_notebook(cells=src)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=50)
    ap.add_argument("--cells", type=int, default=6)
    ap.add_argument("--lines", type=int, default=30)
    ap.add_argument("--cell-timeout-s", type=int, default=20)
    ap.add_argument("--stall-s", type=float, default=10.0)
    ap.add_argument("--echo", action="store_true", help="nbclient's own Output mimic")
    args = ap.parse_args(argv)
    stalled_runs = stalled_cells = 0
    t_all = time.perf_counter()
    for i in range(args.runs):
        nb = widget_notebook(args.cells, args.lines)
        client = HeadlessClient(nb, echo_widgets=args.echo, kernel_name="python3",
                                timeout=args.cell_timeout_s, startup_timeout=60,
                                resources={"metadata": {"path": tempfile.mkdtemp()}})
        marks = []
        run_cell = client.async_execute_cell

        async def timed(cell, index, _run=run_cell, _marks=marks, **kw):
            t = time.perf_counter()
            try:
                return await _run(cell, index, **kw)
            finally:
                _marks.append((index, time.perf_counter() - t))

        client.async_execute_cell = timed
        t0 = time.perf_counter()
        client.execute()
        slow = [(c, round(s, 1)) for c, s in marks if s > args.stall_s]
        stalled_runs += bool(slow)
        stalled_cells += len(slow)
        print(f"run {i}: {time.perf_counter() - t0:6.1f} s; stalled cells {slow}; shell sends "
              f"while a reply was awaited: {len(client.sends_while_waiting)}", flush=True)
    mimic = "nbclient's own Output mimic (echo)" if args.echo else "HeadlessClient (no echo)"
    print(f"{mimic}: {stalled_runs} of {args.runs} runs stalled ({stalled_cells} cells), "
          f"{time.perf_counter() - t_all:.0f} s in all")
    return 0


if __name__ == "__main__":
    sys.exit(main())
