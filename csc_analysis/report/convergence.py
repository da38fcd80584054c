"""The side-by-side figure: designs simulated together, each against its floor.

:func:`side_by_side_figure` draws a :class:`csc_analysis.experiments.side_by_side.SideBySide`
in two panels, (a) the state distance X_t'QX_t and (b) the accumulated cost, Monte-Carlo
mean with its confidence band (solid, shaded), the floor of
:mod:`csc_analysis.simulate.floor` (dashed, same colour) and the white-noise model's expected
state distance (dotted), on the simulated range two decades either side. Colours: the
Okabe-Ito palette of :mod:`.maps`, one per design, named in the legend.
:func:`side_by_side_caption` says, per design, how fast it converges (steps to within the
tolerance of its level, fitted against exact mean-square rate) and where it ends up (tail
level against the floor).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .maps import OKABE_ITO

_TIME = "time step t  [T_d]"
#: values above this are not drawn (a divergent loop's model curve reaches 1e300)
_Y_MAX = 1e100


def _positive(y):
    y = np.asarray(y, dtype=float)
    return np.where((y > 0) & (y < _Y_MAX), y, np.nan)


def _design_sentence(r, tolerance: float) -> str:
    name = r.spec.name
    if not r.converges:
        text = (f"{name}: does not converge (exact mean-square rate {r.rate:.4f} >= 1, no floor"
                f"; fitted rate {r.fitted_rate:.4f} over the run")
        if r.saturation_share > 0:
            text += f", {r.saturation_share:.0%} of quantizer samples saturated"
        return text + ")"
    settle = ("never within the run" if r.settle_step is None
              else f"at t = {r.settle_step}")
    model = ("never" if r.model_settle_step is None else f"t = {r.model_settle_step}")
    text = (f"{name}: within {tolerance:.0%} of its tail level {settle} (model: of its floor at "
            f"{model}); fitted rate {r.fitted_rate:.4f} (the model's, same fit: "
            f"{r.model_fitted_rate:.4f}) against the exact mean-square rate {r.rate:.4f}; "
            f"tail level {r.tail_mean:.4g} +- {r.tail_std_error:.2g} (SE) against the floor "
            f"{r.floor:.4g} (x{r.tail_over_floor:.2f})")
    if r.saturation_share > 0:
        text += f"; {r.saturation_share:.1%} of quantizer samples saturated"
    return text


def side_by_side_caption(result) -> str:
    """The figure's caption: the protocol, then one sentence per design (how fast, where)."""
    opt = result.options
    at = f"{result.scenario_name} ({result.point})" if result.point else result.scenario_name
    head = (f"{len(result.runs)} designs at {at}, {opt.trials} trials x "
            f"{opt.steps} steps each under the same random draws"
            f"{' with subtractive dither' if opt.dither else ''}: Monte-Carlo mean with its "
            f"{opt.confidence:.0%} band (solid), the floor E[X'QX] of the white-noise model "
            "(dashed; exact for white quantization noise, the deterministic quantizer differs "
            "where the state sits within a few cells) and that model's expected curves "
            "(dotted); in (b) the dashed line over the tail window has the floor's cost per "
            "step as its slope. "
            f"Tail level: steps t >= {result.tail_start}, mean over trials +- its standard error. ")
    return head + "; ".join(_design_sentence(r, result.tolerance) for r in result.runs) + "."


def side_by_side_figure(result, path: str | Path | None = None):
    """Two panels (state distance, accumulated cost), one colour per design; saved to
    ``path`` (PNG or SVG by suffix) when given. Returns the figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8))
    fig.subplots_adjust(left=0.07, right=0.99, bottom=0.11, top=0.93, wspace=0.2)  # fixed: fast
    ranges: list[list[float]] = [[], []]
    for k, r in enumerate(result.runs):
        colour = OKABE_ITO[k % len(OKABE_ITO)]
        sd, ac = r.state_distance, r.accumulated_cost
        t1 = np.arange(sd.mean.shape[0])
        t = np.arange(1, ac.mean.shape[0] + 1)
        tag = (f"r(T_K) = {r.rate:.4f}" if not r.converges else
               f"r(T_K) = {r.rate:.3f}, floor {r.floor:.3g}")
        axes[0].plot(t1, _positive(sd.mean), color=colour, label=f"{r.spec.name} ({tag})")
        axes[0].fill_between(t1, _positive(sd.ci_low), _positive(sd.ci_high), color=colour,
                             alpha=0.25, linewidth=0)
        axes[0].plot(t1, _positive(r.model_state_distance), ":", color=colour, linewidth=1.2)
        axes[1].plot(t, _positive(r.model_accumulated_cost), ":", color=colour, linewidth=1.2)
        if r.converges:
            axes[0].axhline(r.floor, color=colour, linestyle="--", linewidth=1.0)
            # the asymptote over the tail window: slope = the floor's cost per step
            tt = t[t >= max(result.tail_start, 1)]
            end = r.model_accumulated_cost[-1]
            axes[1].plot(tt, _positive(end + r.floor_cost_rate * (tt - t[-1])), "--",
                         color=colour, linewidth=1.0)
        axes[1].plot(t, _positive(ac.mean), color=colour, label=r.spec.name)
        axes[1].fill_between(t, _positive(ac.ci_low), _positive(ac.ci_high), color=colour,
                             alpha=0.25, linewidth=0)
        for j, y in enumerate((np.append(sd.mean, r.floor), ac.mean)):
            y = _positive(y)
            if np.isfinite(y).any():
                ranges[j] += [float(np.nanmin(y)), float(np.nanmax(y))]
    # a divergent loop's model curve leaves the simulated range by tens of decades: show the
    # simulated range (and the floors), two decades either side
    for ax, rng in zip(axes, ranges, strict=True):
        if rng:
            ax.set_ylim(min(rng) / 100.0, max(rng) * 100.0)
    axes[0].set_title("(a) state distance: mean (solid), floor (dashed), model (dotted)",
                      fontsize=10)
    axes[0].set_ylabel("X_t' Q X_t  [state units^2]")
    axes[1].set_title("(b) accumulated cost: mean (solid), model (dotted), floor slope "
                      "(dashed)", fontsize=10)
    axes[1].set_ylabel("sum_s X_s'QX_s + U_s'RU_s  [1]")
    for ax in axes:
        ax.set_yscale("log")
        ax.set_xlabel(_TIME)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig
