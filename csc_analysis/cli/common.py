"""Options shared by every ``csc`` command and the JSON/table printers."""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Any

import numpy as np

from ..errors import DimensionError
from ..jsonutil import to_jsonable
from ..model.design import CONSTRAINT_LABELS
from ..scenario import Scenario, load, parse_override, preset
from ..variants import VARIANTS, check_variant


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
    over = {key: value for key, value in (("control.rho", args.rho),
                                          ("network.d_max_s", args.d_max),
                                          ("sensing.bits", args.r),
                                          ("control.stability", stability))
            if value is not None}
    return sc.with_overrides(over) if over else sc


def add_variant_argument(parser: argparse.ArgumentParser) -> None:
    """``--variant printed|derived|exact`` (default ``derived``; checked by
    :func:`csc_analysis.variants.check_variant` so that a bad value exits 2 with its name)."""
    parser.add_argument("--variant", default="derived", help=f"one of {', '.join(VARIANTS)} "
                        "(default: derived)")


def variant_from_args(args: argparse.Namespace) -> str:
    return check_variant(args.variant)


def parse_gain(text: str) -> list[float]:
    """``--gain K1,K2,...``: comma-separated numbers (argparse reports a bad value, exit 2)."""
    try:
        return [float(v) for v in text.split(",")]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--gain must be comma-separated numbers such as "
                                         f"'0.1,0.2,0.01', got {text!r}") from exc


def gain_matrix(values: list[float], sc: Scenario) -> np.ndarray:
    """The ``--gain`` entries as K of shape (m, n) for the scenario's plant (row-major)."""
    m, n = sc.plant.n_inputs, sc.n_states
    if len(values) != m * n:
        raise DimensionError(f"--gain: expected m*n = {m * n} entries for this plant but "
                             f"found {len(values)}")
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
