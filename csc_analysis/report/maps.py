"""Sensitivity maps: heatmaps of sweep results over two axes, drawn so they can be trusted
at a glance. The report and the notebooks draw with these functions only.

* Each map is drawn on the grid's cells (index coordinates, axis values as tick labels, so
  uneven axes such as rho = 0.99, 0.999, 0.9999 get equal cells), one panel per value of
  an optional facet axis (each r, for instance).
* Cells where DE found no feasible design are **masked**: grey with a hatch and the legend
  entry "no feasible design", never painted with a value of the colour scale. Cells
  without a value at a feasible design are white ("no value").
* One colour scale is shared by all panels of a map (``MapSpec.shared_scale``; per-panel
  scales only on request, and then the title says so), with its units on the colour bar.
* Contours at the thresholds that decide something (:data:`THRESHOLDS`: mean-square rate
  1, loss 0.5, gap 1 %), in the legend.
* Colour-blind-safe colours: ``cividis`` (sequential) and the Okabe-Ito palette
  (categorical).
* Optional **marks** (``MapSpec.marks``, a variable of status codes of
  :data:`csc_analysis.bounds.global_opt.STATUSES` on the same grid, NaN where not run):
  cells the global solver certified get a marker (:data:`MARKS`, told apart by shape,
  with a legend entry each, and "unmarked: convex bound only"); the gap map uses it for
  the certified sub-grid.

:func:`caption` says whether the quantity is exact, a bound or an estimate (the ``kind``
attribute the sweep wrote); :func:`reading` is a one-sentence reading computed from the
data (where the feasibility edge lies, the range of the quantity).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import xarray as xr

from ..errors import InvalidArgumentError
from ..model.design import ALL_CONSTRAINTS, CONSTRAINT_LABELS

KIND_TEXT = {
    "exact": "exact (closed forms of the model evaluated at the design, no approximation)",
    "bound": "a bound (its direction is stated in the description above)",
    "estimate": "a Monte-Carlo estimate",
}

#: short labels of common axes, with units
AXIS_LABELS = {"control.rho": "rho [1 per step]", "network.d_max_s": "D_c,max [s]",
               "sensing.bits": "r [bit]", "uplink.snr_db": "SNR_u [dB]",
               "downlink.snr_db": "SNR_d [dB]", "network.total_bandwidth_hz": "W_0 [Hz]",
               "uplink.theta": "theta_u [1/bit]", "downlink.theta": "theta_d [1/bit]",
               "network.c_d": "c_d [1]"}

#: colour-bar labels (with units) of the mapped variables
VARIABLE_LABELS = {
    "cost": "J at the design [1]", "packet_loss": "eps_c [1]",
    "ms_rate": "mean-square rate r(T_K) [1 per step]",
    "best_rate_upper": "certified best rate [1 per step]",
    "conservatism": "Theorem 4 bound / exact rate [1]", "gap": "certified gap (J-LB)/J [1]",
    "split": "W_u / W_0 [1]", "rate_bound": "Theorem 4 bound [1 per step]",
    "theorem4_worst_direction": "Theorem 4 bound, worst direction [1 per step]",
    "max_loss_lower": "largest tolerable loss [1]", "lower_bound": "lower bound on J* [1]",
    "optimum_cost": "J of the certified optimum's design [1]",
    "de_certified_gap": "DE's certified gap (J_DE-lower)/J_DE [1]",
    "ms_optimum_cost": "J* with the exact mean-square condition [1]",
    "theorem4_cost": "J(theorem4)/J(mean_square) - 1 [1]",
    "both_extra_cost": "J(both)/J(theorem4) - 1 [1]",
}

#: the thresholds that decide something: rate 1 (mean-square stability), loss 0.5, gap 1 %
THRESHOLDS = {"ms_rate": 1.0, "best_rate_upper": 1.0, "conservatism": 1.0, "rate_bound": 1.0,
              "theorem4_worst_direction": 1.0, "packet_loss": 0.5, "gap": 0.01,
              "de_certified_gap": 0.01}

#: Okabe & Ito (2008), "Color universal design": distinguishable with any colour vision
OKABE_ITO = ("#E69F00", "#56B4E9", "#009E73", "#0072B2", "#D55E00", "#CC79A7", "#F0E442")
SEQUENTIAL = "cividis"
MASK_FACE, MASK_EDGE, MASK_HATCH = "#bdbdbd", "#636363", "///"
NO_FEASIBLE = "no feasible design"

#: status code (index into bounds.global_opt.STATUSES) -> (marker, face, edge, gid, label)
MARKS = {
    0: ("o", "white", "black", "mark-optimal", "certified optimal (global solver)"),
    2: ("^", "white", "black", "mark-time_limit",
        "global solver: time limit (valid bracket, wider)"),
    1: ("X", "black", "white", "mark-infeasible", "certified infeasible (global solver)"),
}
MARKS[3] = ("s", "black", "white", "mark-error", "certificate failed (no bound)")
#: how the captions name the markers of MARKS
MARKER_NAMES = {"o": "white circle", "^": "white triangle", "X": "black cross",
                "s": "black square", "P": "black plus"}
UNMARKED = "unmarked: convex bound only"
#: the marker of values outside a clipped colour scale (MapSpec.clip_outliers)
OUTLIER_MARK = ("P", "black", "white", "mark-outlier")
OUTLINE_COLOUR = OKABE_ITO[4]


@dataclass(frozen=True)
class MapSpec:
    """One map: a variable over (x, y), faceted by ``facet``.

    ``threshold``: contour level (default :data:`THRESHOLDS` of the variable; ``nan`` for
    none). ``shared_scale``: one colour scale for every panel (default) or one per panel
    (said in the title). ``mask_infeasible``: mask the cells without a feasible design.
    """

    variable: str
    x: str
    y: str
    facet: str | None = None
    threshold: float | None = None
    log: bool = False
    title: str = ""
    shared_scale: bool = True
    mask_infeasible: bool = True
    marks: str | None = None
    #: status codes of ``marks`` to draw (None: every code of :data:`MARKS`)
    mark_codes: tuple[int, ...] | None = None
    #: the legend's text for unmarked cells
    unmarked: str = ""
    #: clip the colour scale to the robust extent of the values (:func:`robust_extent`)
    #: and mark the cells outside it
    clip_outliers: bool = False
    #: outline the cells whose value exceeds this (None: none)
    outline_above: float | None = None

    @property
    def level(self) -> float | None:
        t = self.threshold if self.threshold is not None else THRESHOLDS.get(self.variable)
        return None if t is None or not np.isfinite(t) else float(t)


@dataclass(frozen=True)
class Panel:
    """What one panel plots: ``values`` a masked array (y, x), masked where ``infeasible``
    (and, when ``mask_infeasible`` is off, nowhere but NaN cells); ``marks`` the status
    codes of :attr:`MapSpec.marks` (y, x), NaN where the global solver did not run."""

    facet_value: float | None
    values: np.ma.MaskedArray
    infeasible: np.ndarray
    x_values: np.ndarray
    y_values: np.ndarray
    marks: np.ndarray | None = None


def _pyplot():
    import matplotlib

    if not os.environ.get("MPLBACKEND"):  # keep a chosen backend (a notebook's inline one)
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _label(d: str) -> str:
    return AXIS_LABELS.get(d, d)


def caption(ds: xr.Dataset, variable: str, threshold: float | None = None) -> str:
    """What the map shows, its units and whether it is exact, a bound or an estimate."""
    if variable == "binding":
        return ("Feasible region of P1 at the design and the constraint that binds there "
                "(colour: the tightest scaled residual, Okabe-Ito palette); grey hatched "
                "cells: no feasible design. This is exact: the residuals of P1 evaluated at "
                "the design that DE returned; DE is a heuristic, so 'no feasible design' "
                "means DE found none.")
    var = ds[variable]
    kind = var.attrs.get("kind", "")
    text = f"{var.attrs.get('long_name', variable)} [{var.attrs.get('units', '')}]. "
    text += f"This is {KIND_TEXT.get(kind, kind or 'of unstated kind')}."
    text += (" Grey hatched cells: no feasible design (masked, not coloured); one colour "
             "scale for all panels.")
    level = threshold if threshold is not None else THRESHOLDS.get(variable)
    if level is not None and np.isfinite(level):
        text += f" Black contour: where the quantity crosses {level:g}."
    n_nan = int(np.isnan(var.values).sum())
    if n_nan:
        text += f" {n_nan} cell(s) without a value."
    return text


def _sub(ds: xr.Dataset, spec: MapSpec):
    for dim in (spec.x, spec.y) + ((spec.facet,) if spec.facet else ()):
        if dim not in ds.dims:
            raise InvalidArgumentError(f"map axis {dim!r} is not a dimension of the sweep; "
                                       f"dimensions: {', '.join(map(str, ds.dims))}")
    if spec.variable not in ds:
        raise InvalidArgumentError(f"map variable {spec.variable!r} is not in the sweep")
    if spec.marks is not None and spec.marks not in ds:
        raise InvalidArgumentError(f"map marks {spec.marks!r} are not in the sweep")
    keep = {spec.x, spec.y} | ({spec.facet} if spec.facet else set())
    extra = {d: ds.sizes[d] // 2 for d in ds[spec.variable].dims if d not in keep}
    sub = ds.isel(extra) if extra else ds
    fixed = {d: float(ds[d].values[i]) for d, i in extra.items()}
    return sub, fixed


def panels(ds: xr.Dataset, spec: MapSpec) -> tuple[list[Panel], dict[str, float]]:
    """The arrays a map plots, one :class:`Panel` per facet value, and the fixed values of
    the other dimensions (their middle value)."""
    sub, fixed = _sub(ds, spec)
    facets = list(sub[spec.facet].values) if spec.facet else [None]
    out = []
    for fv in facets:
        p = sub.sel({spec.facet: fv}) if spec.facet else sub
        z = p[spec.variable].transpose(spec.y, spec.x).values.astype(float)
        feas = p["feasible"].transpose(spec.y, spec.x).values.astype(float) if "feasible" in p \
            else np.ones_like(z)
        if "done" in p:  # cells not computed yet are not "infeasible"
            feas = np.where(p["done"].transpose(spec.y, spec.x).values, feas, np.nan)
        infeasible = feas < 0.5
        mask = ~np.isfinite(z) | (infeasible if spec.mask_infeasible else False)
        marks = (None if spec.marks is None else
                 p[spec.marks].transpose(spec.y, spec.x).values.astype(float))
        out.append(Panel(None if fv is None else float(fv), np.ma.masked_array(z, mask=mask),
                         infeasible, p[spec.x].values, p[spec.y].values, marks))
    return out, fixed


def robust_extent(values: np.ndarray, log: bool) -> tuple[float, float]:
    """The robust extent of ``values`` (finite ones): [q25 - 3 IQR, q75 + 3 IQR] (in log10
    where ``log``), intersected with [min, max]. A value outside it is an outlier: on a
    shared scale one cell such as J = 3.7e10 among J ~ 2e6 would otherwise compress every
    other cell into one colour."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v) & ((v > 0) if log else True)]
    if not v.size:
        return np.nan, np.nan
    t = np.log10(v) if log else v
    q25, q75 = np.quantile(t, [0.25, 0.75])
    iqr = q75 - q25
    lo, hi = max(float(t.min()), q25 - 3 * iqr), min(float(t.max()), q75 + 3 * iqr)
    return (10**lo, 10**hi) if log else (lo, hi)


def outliers(pans: list[Panel], spec: MapSpec) -> list[np.ndarray]:
    """Per panel, the cells (boolean (y, x)) outside the robust extent of the plotted
    values (all False unless ``spec.clip_outliers``)."""
    if not spec.clip_outliers:
        return [np.zeros(p.values.shape, bool) for p in pans]
    data = np.concatenate([p.values.compressed() for p in pans]) if pans else np.array([])
    lo, hi = robust_extent(data, spec.log)
    out = []
    for p in pans:
        z = np.ma.filled(p.values.astype(float), np.nan)
        with np.errstate(invalid="ignore"):
            # the ends are the data's own values where the fence lies beyond them: a
            # relative tolerance keeps the rounding of 10**log10(v) from flagging them
            out.append(np.isfinite(z) & ((z > hi * (1 + 1e-9)) | (z < lo * (1 - 1e-9)
                                                                 if lo > 0 else z < lo)))
    return out


def _norm(values: list[np.ma.MaskedArray], log: bool, extent=None):
    from matplotlib.colors import LogNorm, Normalize

    data = np.concatenate([v.compressed() for v in values]) if values else np.array([])
    if not data.size:
        return Normalize(0.0, 1.0)
    lo, hi = float(data.min()), float(data.max())
    if extent is not None and np.all(np.isfinite(extent)):
        lo, hi = float(extent[0]), float(extent[1])
    if log and lo > 0:
        return LogNorm(lo, max(hi, lo * 1.0001))
    return Normalize(lo, hi if hi > lo else lo + max(abs(lo), 1.0) * 1e-9)


def _fmt(dim: str, v) -> str:
    return f"{v:.6g}" if dim == "control.rho" else f"{v:.4g}"  # rho needs its 9s


def _ticks(ax, xs, ys, x, y):
    sx, sy = max(1, -(-len(xs) // 8)), max(1, -(-len(ys) // 8))
    ax.set_xticks(np.arange(len(xs))[::sx], [_fmt(x, v) for v in xs[::sx]], rotation=45)
    ax.set_yticks(np.arange(len(ys))[::sy], [_fmt(y, v) for v in ys[::sy]])
    ax.set_xlabel(_label(x))
    ax.set_ylabel(_label(y))


def _mask_cells(ax, infeasible: np.ndarray) -> None:
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Rectangle

    yy, xx = np.nonzero(infeasible)
    if not xx.size:
        return
    rects = [Rectangle((x - 0.5, y - 0.5), 1, 1) for x, y in zip(xx, yy, strict=True)]
    ax.add_collection(PatchCollection(rects, facecolor=MASK_FACE, edgecolor=MASK_EDGE,
                                      hatch=MASK_HATCH, linewidth=0.0, zorder=2))


def _draw_marks(ax, marks: np.ndarray | None, codes=None) -> set[int]:
    """One scatter per status code of :data:`MARKS` (gid ``mark-<status>``) at the cells
    holding it (only ``codes``, when given); returns the codes drawn."""
    if marks is None:
        return set()
    drawn = set()
    for code, (marker, face, edge, gid, _) in MARKS.items():
        if codes is not None and code not in codes:
            continue
        yy, xx = np.nonzero(marks == code)
        if xx.size:
            ax.scatter(xx, yy, marker=marker, s=28, facecolors=face, edgecolors=edge,
                       linewidths=0.8, zorder=4, gid=gid)
            drawn.add(code)
    return drawn


def marked_cells(fig, status: str) -> list[list[tuple[float, float]]]:
    """Per panel of a :func:`heatmap` figure, the (x, y) cell indices of the markers drawn
    for ``status`` (a name of bounds.global_opt.STATUSES), as plotted."""
    gid = f"mark-{status}"
    out = []
    for ax in fig.axes:
        if not ax.images:  # colour bars
            continue
        pts = [tuple(map(float, xy)) for c in ax.collections if c.get_gid() == gid
               for xy in c.get_offsets()]
        out.append(sorted(pts))
    return out


def marks_text(ds: xr.Dataset, spec: MapSpec) -> str:
    """What the marks say, counted from the plotted panels ('' without marks)."""
    if spec.marks is None:
        return ""
    pans, _ = panels(ds, spec)
    counts = {code: sum(int(np.sum(p.marks == code)) for p in pans) for code in MARKS}
    n_cells = sum(p.infeasible.size for p in pans)
    if spec.mark_codes is not None:  # a fully certified map: only the exceptions marked
        return (f"Of the {n_cells} cells, {counts[0]} are certified optimal, "
                f"{counts[1]} certified infeasible, {counts[2]} stopped on the time limit "
                f"(marked; their bracket is valid but wider) and {counts[3]} failed")
    parts = [f"{counts[0]} certified by the global solver",
             f"{counts[2]} with a global-solver bracket stopped on the time limit",
             f"{counts[1]} certified infeasible"]
    return (f"Of the {n_cells} cells, {', '.join(parts)}; the other "
            f"{n_cells - sum(counts.values())} rest on the convex bound only")


def heatmap(ds: xr.Dataset, spec: MapSpec, out: str | Path | None = None):
    """Draw one map (a figure with one panel per facet value); save it when ``out`` is
    given. Dimensions other than x, y and facet are fixed at their middle value (stated in
    the title). Returns the matplotlib figure; each panel's image holds the masked array
    of :func:`panels` (``fig.axes[k].images[0].get_array()``)."""
    plt = _pyplot()
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    pans, fixed = panels(ds, spec)
    n = len(pans)
    cols = min(n, 3)
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.7 * cols + 1.2, 3.2 * rows + 0.9),
                             squeeze=False, constrained_layout=True)
    binding = spec.variable == "binding"
    outs = outliers(pans, spec)
    extent = None
    if spec.clip_outliers:
        data = np.concatenate([p.values.compressed() for p in pans]) if pans else np.array([])
        extent = robust_extent(data, spec.log)
    norm = _norm([p.values for p in pans], spec.log, extent) if spec.shared_scale else None
    cmap = plt.get_cmap(SEQUENTIAL).copy()
    cmap.set_bad("white")
    level = spec.level
    contour_drawn = any_nan = any_masked = any_outlier = any_outline = False
    marks_drawn: set[int] = set()
    im = None
    for k, p in enumerate(pans):
        ax = axes[k // cols][k % cols]
        if binding:
            _draw_binding(ax, p)
        else:
            pn = norm if norm is not None else _norm([p.values], spec.log)
            im = ax.imshow(p.values, origin="lower", aspect="auto", cmap=cmap, norm=pn,
                           interpolation="nearest")
            if norm is None:
                fig.colorbar(im, ax=ax, shrink=0.85,
                             label=VARIABLE_LABELS.get(spec.variable, spec.variable))
            vals = p.values.compressed()
            if not vals.size:
                ax.text(0.5, 0.5, "no value", transform=ax.transAxes, ha="center")
            if (level is not None and min(p.values.shape) >= 2 and vals.size
                    and vals.min() < level < vals.max()):
                ax.contour(np.arange(p.values.shape[1]), np.arange(p.values.shape[0]),
                           p.values, levels=[level], colors="k", linewidths=1.4, zorder=3)
                contour_drawn = True
            any_nan |= bool(np.any(~np.isfinite(p.values.data) & ~p.infeasible))
        if spec.mask_infeasible or binding:
            _mask_cells(ax, p.infeasible)
            any_masked |= bool(p.infeasible.any())
        marks_drawn |= _draw_marks(ax, p.marks, spec.mark_codes)
        if outs[k].any():
            yy, xx = np.nonzero(outs[k])
            ax.scatter(xx, yy, marker=OUTLIER_MARK[0], s=34, facecolors=OUTLIER_MARK[1],
                       edgecolors=OUTLIER_MARK[2], linewidths=0.6, zorder=5,
                       gid=OUTLIER_MARK[3])
            any_outlier = True
        if spec.outline_above is not None and not binding:
            z = np.ma.filled(p.values.astype(float), np.nan)
            with np.errstate(invalid="ignore"):
                sel = np.isfinite(z) & (z > spec.outline_above)
            if sel.any():
                _outline_cells(ax, sel)
                any_outline = True
        _ticks(ax, p.x_values, p.y_values, spec.x, spec.y)
        if spec.facet:
            ax.set_title(f"{_label(spec.facet).split(' [')[0]} = {p.facet_value:g}", fontsize=9)
    for k in range(n, rows * cols):
        axes[k // cols][k % cols].set_visible(False)
    if norm is not None and im is not None:
        fig.colorbar(im, ax=axes.ravel().tolist(), shrink=0.85,
                     label=VARIABLE_LABELS.get(spec.variable, spec.variable),
                     extend="max" if any_outlier else "neither")
    handles = []
    if any_masked:
        handles.append(Patch(facecolor=MASK_FACE, edgecolor=MASK_EDGE, hatch=MASK_HATCH,
                             label=NO_FEASIBLE))
    if any_nan:
        handles.append(Patch(facecolor="white", edgecolor="0.5", label="no value"))
    if contour_drawn:
        name = VARIABLE_LABELS.get(spec.variable, spec.variable).split(" [")[0]
        handles.append(Line2D([], [], color="k", lw=1.4, label=f"contour: {name} = {level:g}"))
    if spec.marks is not None:
        handles += [Line2D([], [], ls="", marker=MARKS[c][0], markerfacecolor=MARKS[c][1],
                           markeredgecolor=MARKS[c][2], color=MARKS[c][2], label=MARKS[c][4])
                    for c in sorted(marks_drawn)]
        handles.append(Line2D([], [], ls="", label=spec.unmarked or UNMARKED))
    if any_outlier:
        handles.append(Line2D([], [], ls="", marker=OUTLIER_MARK[0],
                              markerfacecolor=OUTLIER_MARK[1],
                              markeredgecolor=OUTLIER_MARK[2], color=OUTLIER_MARK[1],
                              label="outside the colour scale (robust extent; values in "
                                    "the reading)"))
    if any_outline:
        handles.append(Patch(facecolor="none", edgecolor=OUTLINE_COLOUR, lw=1.6,
                             label=f"outlined: above {spec.outline_above:g}"))
    if binding:
        used = sorted({int(c) for p in pans for c in p.values.compressed()})
        handles = [Patch(color=OKABE_ITO[c], label=f"{ALL_CONSTRAINTS[c]} "
                         f"({CONSTRAINT_LABELS[ALL_CONSTRAINTS[c]]})") for c in used] + handles
    if handles:
        fig.legend(handles=handles, loc="outside lower center",
                   ncol=min(len(handles), 2 if spec.marks is not None else 4),
                   fontsize=7, frameon=False)
    title = spec.title or spec.variable
    if fixed:
        title += " (" + ", ".join(f"{_label(d)} = {v:g}" for d, v in fixed.items()) + ")"
    if not spec.shared_scale and not binding:
        title += " - colour scale per panel"
    fig.suptitle(title, fontsize=10)
    if out is not None:
        fig.savefig(out, dpi=90)
        plt.close(fig)
    return fig


def _outline_cells(ax, sel: np.ndarray) -> None:
    """A thick Okabe-Ito vermilion frame (gid ``outline``) around each selected cell."""
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Rectangle

    yy, xx = np.nonzero(sel)
    rects = [Rectangle((x - 0.45, y - 0.45), 0.9, 0.9) for x, y in zip(xx, yy, strict=True)]
    ax.add_collection(PatchCollection(rects, facecolor="none", edgecolor=OUTLINE_COLOUR,
                                      linewidth=1.6, zorder=4.5, gid="outline"))


def outlined_cells(fig) -> list[list[tuple[float, float]]]:
    """Per panel of a :func:`heatmap` figure, the (x, y) cell indices of the outlines."""
    out = []
    for ax in fig.axes:
        if not ax.images:
            continue
        cells = []
        for c in ax.collections:
            if c.get_gid() == "outline":
                for path in c.get_paths():
                    v = path.vertices
                    cells.append((float(np.round(v[:, 0].mean())),
                                  float(np.round(v[:, 1].mean()))))
        out.append(sorted(cells))
    return out


def _draw_binding(ax, p: Panel) -> None:
    from matplotlib.colors import ListedColormap

    cmap = ListedColormap(OKABE_ITO[:len(ALL_CONSTRAINTS)])
    cmap.set_bad("white")
    ax.imshow(p.values, origin="lower", aspect="auto", cmap=cmap, vmin=-0.5,
              vmax=len(ALL_CONSTRAINTS) - 0.5, interpolation="nearest")


def _split_label(d: str) -> tuple[str, str]:
    lab = _label(d)
    name, unit = (lab.split(" [")[0], lab.split(" [")[1].rstrip("]")) if " [" in lab \
        else (lab, "")
    return name, ("" if unit in ("1", "1 per step") else f" {unit}")


def _edge_text(pans: list[Panel], spec: MapSpec) -> str:
    """Where the feasibility edge lies: along x, the first feasible x per row (over rows
    with a feasible cell); along y, the lowest y with a feasible cell, per panel."""
    firsts, lowest = [], []
    for p in pans:
        feas = ~p.infeasible
        for j in range(feas.shape[0]):
            idx = np.flatnonzero(feas[j])
            if idx.size:
                firsts.append(float(p.x_values[idx[0]]))
        rows = np.flatnonzero(feas.any(axis=1))
        lowest.append(float(np.min(p.y_values[rows])) if rows.size else None)
    name, unit = _split_label(spec.x)
    parts = []
    if firsts:
        lo, hi = min(firsts), max(firsts)
        x0 = float(pans[0].x_values[0])
        if lo == hi == x0:
            parts.append(f"where a row has a feasible design it has one from the grid's first "
                         f"{name} = {x0:g}{unit} on (no edge along {name} inside the grid)")
        elif lo == hi:
            parts.append(f"the feasibility edge lies at {name} = {lo:g}{unit}")
        else:
            parts.append(f"the feasibility edge lies between {name} = {lo:g} and "
                         f"{hi:g}{unit}")
    y_name, y_unit = _split_label(spec.y)
    y_min = float(np.min(pans[0].y_values))
    shown = [(p, v) for p, v in zip(pans, lowest, strict=True) if v is None or v > y_min]
    if shown:
        f_name = _split_label(spec.facet)[0] if spec.facet else ""
        items = [("none" if v is None else f"{v:g}")
                 + (f" at {f_name} = {p.facet_value:g}" if spec.facet else "")
                 for p, v in shown[:6]]
        parts.append(f"the lowest {y_name} with a feasible design is " + ", ".join(items)
                     + ("..." if len(shown) > 6 else "") + y_unit)
    return "; ".join(parts)


def reading(ds: xr.Dataset, spec: MapSpec) -> str:
    """A one-sentence reading of the map, computed from the plotted arrays: how many cells
    have a feasible design, where the feasibility edge lies along x, and the range of the
    quantity over the unmasked cells (with the share on the good side of the threshold)."""
    pans, _ = panels(ds, spec)
    n_cells = sum(p.infeasible.size for p in pans)
    n_feas = n_cells - sum(int(p.infeasible.sum()) for p in pans)
    if spec.variable == "binding":
        edge = _edge_text(pans, spec)
        head = f"A feasible design exists at {n_feas} of {n_cells} cells"
        codes = np.concatenate([p.values.compressed() for p in pans]).astype(int)
        bad = ds["binding"].values[ds["feasible"].values < 0.5].astype(int)
        tail = ""
        if codes.size:
            tail += (f"; at feasible cells the tightest constraint is most often "
                     f"{ALL_CONSTRAINTS[int(np.bincount(codes).argmax())]}")
        if bad.size:
            tail += (f"; at the others the violated one is most often "
                     f"{ALL_CONSTRAINTS[int(np.bincount(bad).argmax())]}")
        return head + (f"; {edge}" if edge else "") + tail + "."
    vals = np.concatenate([p.values.compressed() for p in pans])
    label = VARIABLE_LABELS.get(spec.variable, spec.variable).split(" [")[0]
    label = label[0].upper() + label[1:]
    if not vals.size:
        return f"{label} has no value at any of the {n_feas} cells with a feasible design."
    text = (f"{label} ranges from {vals.min():.4g} to {vals.max():.4g} (median "
            f"{np.median(vals):.4g}) over the {vals.size} cells with a value")
    level = spec.level
    if level is not None:
        text += f", below {level:g} at {int(np.sum(vals < level))} of {vals.size} cells"
    if spec.outline_above is not None:
        text += (f"; {int(np.sum(vals > spec.outline_above))} cells above "
                 f"{spec.outline_above:g} (outlined)")
    outs = outliers(pans, spec)
    n_out = sum(int(o.sum()) for o in outs)
    if n_out:
        big = sorted(float(np.ma.filled(p.values.astype(float), np.nan)[o].max())
                     for p, o in zip(pans, outs, strict=True) if o.any())
        lo, hi = robust_extent(vals, spec.log)
        text += (f"; the colour scale is clipped to the robust extent {lo:.4g} to {hi:.4g}, "
                 f"{n_out} cell(s) outside it are marked (largest {big[-1]:.4g})")
    return text + "."
