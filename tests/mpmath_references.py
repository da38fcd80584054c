"""Stored mpmath references for the tests' largest grids (slow to recompute on every run).

``tests/data/mpmath_references.json`` holds, for each grid, its inputs (as ``repr`` of the
floats) and the 50-digit mpmath values (as 30-digit decimal strings), computed by the
reference functions of the test modules themselves (``test_special._mp_log_expectation``:
``ln(x e^x E_a(x))`` by ``mpmath.expint``; ``test_queues.ref_loss`` / ``ref_mean``: the
hypoexponential density integrated by mpmath quadrature), none of the package's code.
:func:`load` refuses a stored grid whose inputs differ from the test's current ones, so a
changed grid fails until it is regenerated::

    PYTHONPATH=. python tests/mpmath_references.py

(about 10 s; rewrites the JSON file).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

PATH = Path(__file__).resolve().parent / "data" / "mpmath_references.json"
DIGITS = 30


def load(name: str, inputs) -> list:
    """The stored values of grid ``name`` (nested lists of decimal strings), after checking
    that it was computed at exactly ``inputs`` (a nested list of floats)."""
    data = json.loads(PATH.read_text())[name]
    if data["inputs"] != _reprs(inputs):
        raise AssertionError(f"{PATH.name}: grid {name!r} was stored for other inputs; "
                             f"regenerate: PYTHONPATH=. python tests/mpmath_references.py")
    return data["values"]


def _reprs(x):
    return [_reprs(v) for v in x] if isinstance(x, list | tuple) else repr(float(x))


def _compute() -> dict:
    import mpmath

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import test_queues as tq
    import test_special as ts

    def s(v):
        return mpmath.nstr(v, DIGITS, strip_zeros=False)

    return {
        "special_expint": {
            "inputs": _reprs([ts.A_GRID, ts.X_GRID]),
            "values": [[s(ts._mp_log_expectation(a, x)) for x in ts.X_GRID] for a in ts.A_GRID]},
        "queues_loss": {"inputs": _reprs(tq.GRID),
                        "values": [s(tq.ref_loss(*p)) for p in tq.GRID]},
        "queues_mean": {"inputs": _reprs(tq.GRID),
                        "values": [s(tq.ref_mean(*p)) for p in tq.GRID]},
    }


if __name__ == "__main__":
    PATH.parent.mkdir(exist_ok=True)
    PATH.write_text(json.dumps(_compute(), indent=1) + "\n")
    print(f"wrote {PATH}")
