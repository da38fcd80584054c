"""Stored per-point bisections for test_bounds_loss_table (slow to recompute on every run).

``tests/data/loss_table_references.json`` holds, for each plant of the test module (``agv``:
Table II; ``two_input``: its second plant), the matrices (as ``repr`` of the floats) and, at
each rho of ``test_bounds_loss_table.MAX_LOSS_RHOS``, what
:func:`csc_analysis.bounds.lmi.max_tolerable_loss` returns: the certified loss, its interval
and whether its certificate was verified in numpy. That bisection (1.5-4.5 s a point) is
the reference the loss table's brackets are held against; the test recomputes one point of
``two_input`` in every run (the stored values must still be what the function gives) and
holds every stored ``agv`` interval against the closed form rho^2. :func:`load` refuses a
stored plant or rho grid that differs from the test's current one, so a changed case fails
until it is regenerated::

    PYTHONPATH=. python tests/loss_table_references.py

(about 15 s; rewrites the JSON file).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

PATH = Path(__file__).resolve().parent / "data" / "loss_table_references.json"


def _reprs(x):
    import numpy as np

    x = np.asarray(x, dtype=float)
    return [_reprs(v) for v in x] if x.ndim else repr(float(x))


def load(case: str, a, b, rhos) -> list[dict]:
    """The stored bisections of plant ``case``, one dict per rho (``loss``,
    ``loss_interval``, ``certificate_verified``), after checking that they were computed for
    exactly these ``a``, ``b`` and ``rhos``."""
    data = json.loads(PATH.read_text())[case]
    if data["inputs"] != {"a": _reprs(a), "b": _reprs(b), "rhos": _reprs(rhos)}:
        raise AssertionError(f"{PATH.name}: case {case!r} was stored for other inputs; "
                             f"regenerate: PYTHONPATH=. python tests/loss_table_references.py")
    return data["points"]


def _compute() -> dict:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import test_bounds_loss_table as t

    from csc_analysis.bounds import lmi

    out = {}
    for case, (a, b) in t.PLANTS.items():
        points = []
        for rho in t.MAX_LOSS_RHOS[case]:
            ref = lmi.max_tolerable_loss(a, b, rho)
            points.append({"loss": float(ref.loss),
                           "loss_interval": [float(v) for v in ref.loss_interval],
                           "certificate_verified": bool(ref.certificate_verified)})
        out[case] = {"method": "csc_analysis.bounds.lmi.max_tolerable_loss(a, b, rho)",
                     "inputs": {"a": _reprs(a), "b": _reprs(b),
                                "rhos": _reprs(t.MAX_LOSS_RHOS[case])},
                     "points": points}
    return out


if __name__ == "__main__":
    PATH.parent.mkdir(exist_ok=True)
    PATH.write_text(json.dumps(_compute(), indent=1) + "\n")
    print(f"wrote {PATH}")
