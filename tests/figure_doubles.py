"""A stand-in for the Section IV figure functions (experiments/figures.py), for tests that
run the reproduction end to end but need not pay for matplotlib's layout and text of all six
4-panel PNG + SVG figures (~10 s of CPU).

:func:`stand_in` wraps ``experiment_figure`` or ``baseline_figure``: it records each call
``(function, experiment, configurations)`` in ``drawn``, draws the ``real`` (function,
experiment) pairs for real, and for the others writes a small valid PNG (noise, 240 x 160
pixels, so that a browser shows it and size checks see an image) and an SVG. The six
figures are drawn in full by notebook 01 (executed by the docs step), by ``csc reproduce``
and by the report for users.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def write_png(path: Path, seed: int = 0) -> None:
    from PIL import Image

    rng = np.random.default_rng(seed)
    Image.fromarray(rng.integers(0, 255, (160, 240, 3), dtype=np.uint8)).save(path)


def stand_in(real_fn, drawn: list, real: tuple[tuple[str, str], ...] = ()):
    """``real_fn``'s stand-in (same signature and return value: the file names written)."""
    def figure(exp, results, out_dir, *args, **kwargs):
        drawn.append((real_fn.__name__, exp.name, len(results)))
        if (real_fn.__name__, exp.name) in real:
            return real_fn(exp, results, out_dir, *args, **kwargs)
        stem = exp.name + ("_baseline" if real_fn.__name__ == "baseline_figure" else "")
        write_png(Path(out_dir) / f"{stem}.png", seed=len(drawn))
        (Path(out_dir) / f"{stem}.svg").write_text(
            "<svg xmlns='http://www.w3.org/2000/svg' width='240' height='160'/>")
        return [f"{stem}.png", f"{stem}.svg"]
    return figure
