"""Options shared by every ``csc`` command and the JSON/table printers."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DimensionError, InvalidArgumentError
from ..jsonutil import to_jsonable
from ..model.design import CONSTRAINT_LABELS
from ..scenario import Scenario, load, parse_override, preset
from ..validation import check_choice
from ..variants import REQUESTS


def add_scenario_arguments(parser: argparse.ArgumentParser, *, json_flag: bool = True) -> None:
    """``--scenario FILE.toml`` (default: the Table II preset), repeated ``--set k=v``,
    and ``--json``."""
    parser.add_argument("--scenario", metavar="FILE.toml", default=None,
                        help="scenario file (default: the paper's Table II preset)")
    parser.add_argument("--set", metavar="SECTION.KEY=VALUE", action="append", default=[],
                        dest="overrides", help="override one scenario field (repeatable), "
                        "e.g. --set control.rho=0.99 --set network.d_max_s=0.08")
    if json_flag:
        parser.add_argument("--json", action="store_true", help="print JSON instead of a table")


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    sc = load(args.scenario) if args.scenario else preset("table2")
    if args.overrides:
        sc = sc.with_overrides(dict(parse_override(o) for o in args.overrides))
    return sc


def add_operating_point_arguments(parser: argparse.ArgumentParser) -> None:
    """``--rho``, ``--d-max`` and ``--r``: shortcuts for the three ``--set`` overrides that
    the paper's experiments vary (``control.rho``, ``network.d_max_s``, ``sensing.bits``)."""
    parser.add_argument("--rho", type=float, default=None,
                        help="target convergence rate rho (default: the scenario's)")
    parser.add_argument("--d-max", type=float, default=None, metavar="S",
                        help="loss threshold D_c,max [s] (default: the scenario's)")
    parser.add_argument("--r", type=int, default=None, metavar="BITS",
                        help="quantization bits r (default: the scenario's)")
    parser.add_argument("--stability", default=None, metavar="CONDITION",
                        help="convergence condition of the design problem: theorem4 (P1 as "
                        "printed), mean_square (the exact rate r(T_K) <= rho instead of "
                        "P1c) or both (default: the scenario's control.stability)")


def operating_point_scenario(args: argparse.Namespace) -> Scenario:
    """:func:`scenario_from_args`, then ``--rho``/``--d-max``/``--r`` where given (validated
    by the scenario, like any ``--set``)."""
    from ..errors import InvalidArgumentError
    from ..model.stability import STABILITY_CONDITIONS

    stability = getattr(args, "stability", None)
    if stability is not None and stability not in STABILITY_CONDITIONS:
        raise InvalidArgumentError(f"--stability must be one of "
                                   f"{', '.join(STABILITY_CONDITIONS)}, got {stability!r}")
    sc = scenario_from_args(args)
    for flag, key, value in (("--rho", "control.rho", args.rho),
                             ("--d-max", "network.d_max_s", args.d_max),
                             ("--r", "sensing.bits", args.r),
                             ("--stability", "control.stability", stability)):
        if value is not None:  # one at a time, so that a refusal names the flag typed
            try:
                sc = sc.with_overrides({key: value})
            except InvalidArgumentError as exc:
                raise type(exc)(f"{flag} {value}: {exc}") from exc
    return sc


def check_seed(flag: str, value) -> int:
    """A seed given on the command line: an integer >= 0 (one-line error naming ``flag``)."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise InvalidArgumentError(f"{flag} must be an integer >= 0, got {value!r}")
    return value


def check_number(flag: str, value: float, low: float, high: float, *, low_open: bool = True,
                 high_open: bool = False, unit: str = "") -> float:
    """A float flag within [low, high] (ends open as asked), finite: one-line error naming
    ``flag``, the range and the value."""
    lb, hb = "(" if low_open else "[", ")" if high_open else "]"
    ok = (np.isfinite(value) and (value > low if low_open else value >= low)
          and (value < high if high_open else value <= high))
    if not ok:
        u = f" {unit}" if unit else ""
        raise InvalidArgumentError(f"{flag} must lie in {lb}{low:g}, {high:g}{hb}{u}, "
                                   f"got {value!r}")
    return float(value)


def check_output_dir(flag: str, path) -> Path:
    """An output folder, checked before any work: an existing directory we can write into,
    or one that can be created (it is created here; one-line error naming ``flag`` else)."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise InvalidArgumentError(f"{flag} {str(p)!r} exists and is not a directory; give a "
                                   f"folder (new or existing)")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InvalidArgumentError(f"{flag} {str(p)!r} cannot be created: "
                                   f"{exc.strerror or exc}") from exc
    if not os.access(p, os.W_OK | os.X_OK):
        raise InvalidArgumentError(f"{flag} {str(p)!r} is a directory without write "
                                   f"permission")
    return p


def add_variant_argument(parser: argparse.ArgumentParser) -> None:
    """``--variant auto|printed|derived|exact`` (default ``auto``: Theorem 1's derived
    closed form where it is within 1e-3 of the exact capacity, the exact capacity elsewhere;
    checked so that a bad value exits 2 with its name)."""
    parser.add_argument("--variant", default="auto", help=f"one of {', '.join(REQUESTS)} "
                        "(default: auto, the derived closed forms where Theorem 1's is "
                        "within 1e-3 of the exact capacity, else the exact capacity)")


def variant_from_args(args: argparse.Namespace) -> str:
    """The requested variant (``auto`` or one of the three), checked before any work."""
    return check_choice("--variant", args.variant, REQUESTS)


def resolve_variant(args: argparse.Namespace, sc: Scenario, w_u=None, w_d=None):
    """``--variant`` resolved for scenario ``sc``
    (:func:`csc_analysis.model.links.scenario_variant`, at ``w_u``/``w_d`` or the even
    split): the :class:`~csc_analysis.model.links.VariantChoice`; its warning, if any, goes
    to stderr (never stdout, which ``--json`` keeps for the JSON)."""
    from ..model.links import scenario_variant

    choice = scenario_variant(sc, variant_from_args(args), w_u, w_d)
    if choice.warning:
        print(f"csc: warning: {choice.warning}", file=sys.stderr)
    return choice


def variant_fields(choice, scenario: Scenario | None = None, w_u=None, w_d=None) -> dict:
    """The JSON keys every command that resolves ``--variant`` reports: ``variant`` (what
    the numbers use), ``variant_requested``, ``closed_form_error`` (the closed form's largest
    relative error against the exact capacity where it was checked) and, given a design's
    bandwidths, ``closed_form_error_at_design``."""
    out = {"variant": choice.variant, "variant_requested": choice.requested,
           "closed_form_error": choice.closed_form_error}
    if scenario is not None and w_u is not None and w_d is not None:
        from ..model.links import design_capacity_error

        err = float(design_capacity_error(scenario, [w_u], [w_d], choice.variant)[0])
        out["closed_form_error_at_design"] = err
        if choice.variant != "exact" and err > choice.tolerance:
            print(f"csc: warning: Theorem 1's {choice.variant} closed form is off by "
                  f"{err:.2g} (relative) against the exact capacity at the design's "
                  f"bandwidths (tolerance {choice.tolerance:g}); --variant exact uses the "
                  f"exact capacity", file=sys.stderr)
    return out


def parse_gain(text: str) -> list[float]:
    """``--gain K1,K2,...``: comma-separated numbers (argparse reports a bad value, exit 2)."""
    try:
        return [float(v) for v in text.split(",")]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--gain must be comma-separated numbers such as "
                                         f"'0.1,0.2,0.01', got {text!r}") from exc


MAX_GAIN = 1e50  # |K_ij| accepted by --gain


def gain_matrix(values: list[float], sc: Scenario) -> np.ndarray:
    """The ``--gain`` entries as K of shape (m, n) for the scenario's plant (row-major)."""
    m, n = sc.plant.n_inputs, sc.n_states
    if len(values) != m * n:
        raise DimensionError(f"--gain: expected m*n = {m * n} entries for this plant but "
                             f"found {len(values)}")
    for v in values:  # beyond, the cost's and F_e's squares of K x leave float64
        check_number("--gain entries", v, -MAX_GAIN, MAX_GAIN, low_open=False)
    return np.array(values, dtype=float).reshape(m, n)


def add_dask_arguments(parser: argparse.ArgumentParser, what: str) -> None:
    """``--workers N | --scheduler ADDRESS`` (mutually exclusive): where ``what`` runs."""
    g = parser.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, default=None, metavar="N",
                   help=f"run {what} on a local Dask cluster of N worker processes")
    g.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help=f"run {what} on an existing Dask scheduler, e.g. tcp://127.0.0.1:8786")


def fast_requested(args: argparse.Namespace) -> bool:
    """``--fast`` given, or the environment variable ``CSC_FAST`` set (and not ``0``)."""
    return bool(args.fast) or os.environ.get("CSC_FAST", "") not in ("", "0")


def print_json(obj: Any) -> None:
    json.dump(to_jsonable(obj), sys.stdout, indent=2)
    sys.stdout.write("\n")


def print_table(rows: list[tuple[str, Any, str]], title: str | None = None) -> None:
    """Print (name, value, unit) rows aligned."""
    if title:
        print(title)
    width = max(len(r[0]) for r in rows) if rows else 0
    for name, value, unit in rows:
        if isinstance(value, float | np.floating):
            text = f"{float(value):.6g}"
        else:
            text = str(value)
        print(f"  {name:<{width}}  {text} {unit}".rstrip())


def print_residuals(residuals: dict[str, float]) -> None:
    """Print P1's constraint residuals with their paper labels (``<= 0`` is met)."""
    print("  residuals (<= 0 is satisfied):")
    for name, value in residuals.items():
        print(f"    {name:<17} {CONSTRAINT_LABELS[name]:<10} {value:.6g}")
