"""Declarative sweep grids: named axes over scenario fields, validated once.

A grid is a base scenario plus an ordered set of axes, each naming a scenario field exactly as
a TOML file does (``control.rho``, ``network.d_max_s``, ``sensing.bits``,
``uplink.snr_db``, ...; :func:`csc_analysis.scenario.known_fields`). Vector fields
(``sensing.box_upper``, ``control.initial_state``, ...) are swept by a scale factor of the
base vector (``{scale = [0.5, 1, 2]}``), so every coordinate is a monotone number.

TOML layout::

    [sweep]                      # all optional
    name = "rho-dmax-r"
    chunk_size = 16              # points per batched DE call
    seed = 2023                  # base seed; each point's seed derives from its index
    design = "de"                # "de" (Algorithm 1, batched) or "lq_split"
    optimizer = "improved"       # Algorithm 1 variant: "paper", "improved" or "scipy"
    bounds = true                # certified LMI rates, lower bound and gap
    monte_carlo_trials = 0       # 0: no Monte-Carlo summary
    monte_carlo_steps = 200      # steps of T_d per Monte-Carlo trial
    certify = false              # SCIP's certified bracket on J* (bounds.global_opt)
    certify_gap = 1e-3           # relative gap at which a point's branch and bound stops
    certify_time_limit_s = 5.0   # branch-and-bound time limit per certificate [s]
    certify_solver = "scip"      # "scip", "gurobi", "both" (cross-checked) or "auto"
    variant = "auto"             # Theorem 1's capacity: "auto" (derived closed form where it
                                 # is within 1e-3 of the exact one at every point, else
                                 # exact), "printed", "derived" or "exact"
    gain_branch_nodes = 0        # > 0: tighten the lower bound by the McCormick relaxation
                                 # branched on K (bounds.gain_branch), at most this many boxes
    gain_branch_gap = 0.1        # ... stopping once (J - bound)/J <= this

    [scenario]                   # optional: a file and/or overrides of the base
    file = "my_scenario.toml"
    [scenario.set]
    "de.max_generations" = 200

    [axes]
    "control.rho" = [0.99, 0.999, 0.9999]
    "network.d_max_s" = {start = 0.06, stop = 0.1, num = 5}
    "sensing.bits" = [4, 5, 6, 7, 8]
    "sensing.box_upper" = {scale = [0.5, 1.0, 2.0]}

Points are numbered in C order over the axes as declared; a point's seed is derived from
that number and the base seed only (never from the order in which points run), so a
resumed or distributed sweep gives the same numbers as an uninterrupted one.
"""

from __future__ import annotations

import hashlib
import json
import tomllib
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ..errors import InvalidArgumentError, ScenarioError
from ..model.links import VariantChoice
from ..optimize.p1 import OPTIMIZERS
from ..scenario import Scenario, known_fields, load, preset, read_toml
from ..validation import (
    check_choice,
    check_in_range,
    check_nonnegative_int,
    check_positive,
    check_positive_int,
)
from ..variants import REQUESTS

Design = Literal["de", "lq_split"]
_CERTIFY_FIELDS = ("certify", "certify_gap", "certify_time_limit_s", "certify_solver")
#: solvers of the certificate (bounds.grid_certify): "auto" is Gurobi first (a short
#: limit) then SCIP where gurobipy is installed, SCIP alone otherwise
CERTIFY_SOLVERS: tuple[str, ...] = ("scip", "gurobi", "both", "auto")
_GAIN_BRANCH_FIELDS = ("gain_branch_nodes", "gain_branch_gap")
DESIGNS: tuple[str, ...] = ("de", "lq_split")
#: the largest axis and the largest grid accepted (checked before anything is allocated:
#: a store holds every variable at every point)
MAX_AXIS_VALUES = 1_000_000
MAX_POINTS = 1_000_000
#: grids of at most this many axes have every corner (each axis at its first or last value)
#: validated as a whole scenario up front, which catches limits that involve two fields
#: (e.g. D_c,max against the plant's T_d) when they are monotone in each
_MAX_CORNER_AXES = 8

#: fields whose change forbids sharing one batched P1 call (plant, weights, horizon, DE box
#: and DE settings are shared by every instance of a :class:`~csc_analysis.model.design.P1Problem`)
_SHARED_PREFIXES = ("plant.", "weights.", "de.")
_SHARED_FIELDS = ("control.horizon",)
#: the fields Theorem 1's capacity depends on (Grid.variant_choice checks their values)
_LINK_PREFIXES = ("uplink.", "downlink.")
_LINK_FIELDS = ("network.total_bandwidth_hz",)

#: units of the scenario fields, for the coordinates' attributes
FIELD_UNITS = {
    "plant.sample_time_s": "s", "network.d_max_s": "s", "network.total_bandwidth_hz": "Hz",
    "uplink.snr_db": "dB", "downlink.snr_db": "dB", "uplink.theta": "1/bit",
    "downlink.theta": "1/bit", "sensing.bits": "bit", "control.rho": "1",
    "network.c_d": "1", "control.horizon": "steps",
}


@dataclass(frozen=True)
class Axis:
    """One swept field: its name, its values and whether they scale a base vector."""

    name: str
    values: tuple[float, ...]
    scale: bool = False

    @property
    def units(self) -> str:
        return "1 (scale of the base vector)" if self.scale else FIELD_UNITS.get(self.name, "")

    def override(self, base: Scenario, value: float) -> Any:
        """The field value to put into ``base.with_overrides`` for coordinate ``value``."""
        if not self.scale:
            return value
        sec, _, fld = self.name.partition(".")
        return (np.asarray(getattr(getattr(base, sec), fld), float) * value).tolist()


@dataclass(frozen=True)
class SweepOptions:
    """What to compute at each point (see the module docstring for the TOML keys)."""

    name: str = "sweep"
    chunk_size: int = 16
    seed: int = 2023
    design: Design = "de"
    optimizer: str = "improved"
    bounds: bool = True
    monte_carlo_trials: int = 0
    monte_carlo_steps: int = 200
    certify: bool = False
    certify_gap: float = 1e-3
    certify_time_limit_s: float = 5.0
    certify_solver: str = "scip"
    variant: str = "auto"
    gain_branch_nodes: int = 0
    gain_branch_gap: float = 0.1

    def __post_init__(self) -> None:
        object.__setattr__(self, "chunk_size", check_positive_int("sweep.chunk_size",
                                                                  self.chunk_size))
        check_choice("sweep.design", self.design, DESIGNS)
        check_choice("sweep.optimizer", self.optimizer, OPTIMIZERS)
        if not isinstance(self.bounds, bool | np.bool_):
            raise InvalidArgumentError(f"sweep.bounds must be true or false, got {self.bounds!r}")
        object.__setattr__(self, "seed", check_nonnegative_int("sweep.seed", self.seed))
        object.__setattr__(self, "monte_carlo_trials",
                           check_nonnegative_int("sweep.monte_carlo_trials",
                                                 self.monte_carlo_trials))
        object.__setattr__(self, "monte_carlo_steps",
                           check_positive_int("sweep.monte_carlo_steps", self.monte_carlo_steps))
        if not isinstance(self.certify, bool | np.bool_):
            raise InvalidArgumentError(f"sweep.certify must be true or false, got "
                                       f"{self.certify!r}")
        for name in ("certify_gap", "certify_time_limit_s"):
            value = getattr(self, name)
            if isinstance(value, bool | np.bool_) or not isinstance(value, int | float):
                raise InvalidArgumentError(f"sweep.{name} must be a number, got {value!r}")
        object.__setattr__(self, "certify_gap", float(check_in_range(
            "sweep.certify_gap", self.certify_gap, 0.0, 1.0, low_open=True, high_open=True)))
        object.__setattr__(self, "certify_time_limit_s", float(check_positive(
            "sweep.certify_time_limit_s", self.certify_time_limit_s, "s")))
        check_choice("sweep.certify_solver", self.certify_solver, CERTIFY_SOLVERS)
        check_choice("sweep.variant", self.variant, REQUESTS)
        object.__setattr__(self, "gain_branch_nodes", check_nonnegative_int(
            "sweep.gain_branch_nodes", self.gain_branch_nodes))
        if isinstance(self.gain_branch_gap, bool | np.bool_) or not isinstance(
                self.gain_branch_gap, int | float):
            raise InvalidArgumentError(f"sweep.gain_branch_gap must be a number, got "
                                       f"{self.gain_branch_gap!r}")
        object.__setattr__(self, "gain_branch_gap", float(check_in_range(
            "sweep.gain_branch_gap", self.gain_branch_gap, 0.0, 1.0, low_open=True,
            high_open=True)))
        if self.gain_branch_nodes and not self.bounds:
            raise InvalidArgumentError(f"sweep.gain_branch_nodes = {self.gain_branch_nodes} "
                                       f"tightens the lower bound, which sweep.bounds = false "
                                       f"switches off; set one of them back")

    def identity(self) -> dict[str, Any]:
        """The options that decide the results (a store's identity): every field, except
        the certification's settings while ``certify`` is off and the gain branch's while
        ``gain_branch_nodes`` is 0 (so grids written before those options existed keep
        their fingerprint). ``variant`` is not among them: the grid's identity holds the
        variant it resolves to (:attr:`Grid.variant_choice`), so that ``auto`` and the
        variant it picks are the same grid."""
        out = {k: getattr(self, k) for k in self.__dataclass_fields__}
        out.pop("variant")
        if not self.certify:
            for k in _CERTIFY_FIELDS:
                out.pop(k)
        if not self.gain_branch_nodes:
            for k in _GAIN_BRANCH_FIELDS:
                out.pop(k)
        return out


@dataclass(frozen=True, eq=False)
class Grid:
    """A base scenario, axes and options. Build with :func:`make_grid` or :func:`load_grid`."""

    base: Scenario
    axes: tuple[Axis, ...]
    options: SweepOptions = field(default_factory=SweepOptions)

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(a.values) for a in self.axes)

    @property
    def n_points(self) -> int:
        return int(np.prod(self.shape, dtype=np.int64)) if self.axes else 1

    @property
    def dims(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.axes)

    def coordinates(self, index: np.ndarray) -> dict[str, np.ndarray]:
        """Axis values of flat point numbers ``index`` (C order)."""
        idx = np.unravel_index(np.asarray(index, dtype=np.int64), self.shape)
        return {a.name: np.asarray(a.values)[i] for a, i in zip(self.axes, idx, strict=True)}

    def overrides(self, index: int) -> dict[str, Any]:
        """The ``with_overrides`` dict of one point."""
        coords = self.coordinates(np.array([index]))
        out = {}
        for a in self.axes:
            v = coords[a.name][0]
            v = int(v) if isinstance(a.values[0], int) else float(v)
            out[a.name] = a.override(self.base, v)
        return out

    def scenario(self, index: int) -> Scenario:
        return self.base.with_overrides(self.overrides(index))

    def point_seeds(self, index: np.ndarray, stream: int = 0) -> np.ndarray:
        """One 32-bit seed per point, from (base seed, stream, point number) only."""
        return np.array([np.random.SeedSequence([self.options.seed, stream, int(i)])
                         .generate_state(1)[0] for i in np.asarray(index)], dtype=np.int64)

    def group_keys(self) -> np.ndarray:
        """Per point, the index of the batch group it belongs to (points in one group share
        plant, weights, horizon and DE settings, so one batched P1 call can hold them)."""
        shared = [k for k, a in enumerate(self.axes)
                  if a.name.startswith(_SHARED_PREFIXES) or a.name in _SHARED_FIELDS]
        if not shared:
            return np.zeros(self.n_points, dtype=np.int64)
        idx = np.unravel_index(np.arange(self.n_points), self.shape)
        sub = tuple(idx[k] for k in shared)
        return np.ravel_multi_index(sub, tuple(self.shape[k] for k in shared))

    def chunks(self) -> list[np.ndarray]:
        """Point numbers of every chunk, deterministic: points of one group in C order, cut
        into the fewest pieces of at most ``chunk_size``, of near-equal sizes. With
        ``certify`` on and a ``control.rho`` axis, a chunk holds whole lines of rho (the
        points that differ only in rho, along which :mod:`~csc_analysis.bounds.grid_certify`
        propagates brackets), as many as fit in ``chunk_size`` points (at least one)."""
        keys = self.group_keys()
        out = []
        size = self.options.chunk_size
        if self.options.certify and "control.rho" in self.dims:
            return self._line_chunks(keys, size)
        for g in np.unique(keys):
            pts = np.flatnonzero(keys == g)
            out.extend(np.array_split(pts, -(-pts.size // size)))
        return out

    def _line_chunks(self, keys: np.ndarray, size: int) -> list[np.ndarray]:
        k = self.dims.index("control.rho")
        idx = np.unravel_index(np.arange(self.n_points), self.shape)
        rest = [i for i in range(len(self.shape)) if i != k]
        line_of = (np.ravel_multi_index(tuple(idx[i] for i in rest),
                                        tuple(self.shape[i] for i in rest))
                   if rest else np.zeros(self.n_points, dtype=np.int64))
        out = []
        for g in np.unique(keys):
            pts = np.flatnonzero(keys == g)
            lines = [pts[line_of[pts] == v] for v in dict.fromkeys(line_of[pts].tolist())]
            cur: list[np.ndarray] = []
            for line in lines:
                if cur and sum(c.size for c in cur) + line.size > size:
                    out.append(np.sort(np.concatenate(cur)))
                    cur = []
                cur.append(line)
            if cur:
                out.append(np.sort(np.concatenate(cur)))
        return out

    @cached_property
    def variant_choice(self) -> VariantChoice:
        """``sweep.variant`` resolved once for the whole grid
        (:func:`~csc_analysis.model.links.scenario_variant` at the even split of every
        distinct link set-up of the grid): under ``auto`` the derived closed form if it is
        within the tolerance at every point, else the exact capacity at every point (one
        variant per grid, so that neighbouring cells of a map rest on the same model)."""
        from ..model.links import scenario_variant

        link_axes = [k for k, a in enumerate(self.axes) if a.name.startswith(_LINK_PREFIXES)
                     or a.name in _LINK_FIELDS]
        if link_axes:  # every combination of the link axes' values, the others at index 0
            sub = np.unravel_index(np.arange(int(np.prod([self.shape[k] for k in link_axes]))),
                                   tuple(self.shape[k] for k in link_axes))
            idx = [np.zeros_like(sub[0]) for _ in self.axes]
            for j, k in enumerate(link_axes):
                idx[k] = sub[j]
            points = np.ravel_multi_index(tuple(idx), self.shape)
            scenarios = [self.scenario(int(i)) for i in points]
        else:
            scenarios = [self.base]
        return scenario_variant(scenarios, self.options.variant)

    def to_dict(self) -> dict[str, Any]:
        """Plain description (axes and options), the identity a store is checked against
        (with the capacity variant the grid resolves to, except where that is the derived
        closed form within its tolerance: what ``auto`` gives there, and what every store
        written before the option used)."""
        out = {"axes": [{"name": a.name, "values": list(a.values), "scale": a.scale}
                        for a in self.axes],
               "options": self.options.identity()}
        c = self.variant_choice
        if not (c.variant == "derived" and c.closed_form_error <= c.tolerance):
            out["options"]["variant"] = c.variant  # rebuilt as asked, whatever auto says
        return out

    def fingerprint(self) -> str:
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()


def _axis_values(name: str, spec: Any) -> tuple[tuple, bool]:
    scale = False
    if isinstance(spec, dict):
        keys = set(spec)
        if keys == {"scale"}:
            spec, scale = spec["scale"], True
        elif keys <= {"start", "stop", "num"} and keys >= {"start", "stop", "num"}:
            num = check_positive_int(f"axis {name!r} num", spec["num"])
            if num > MAX_AXIS_VALUES:
                raise ScenarioError(f"axis {name!r}: num must be an integer in [1, "
                                    f"{MAX_AXIS_VALUES:,}], got {num:,}")
            spec = np.linspace(float(spec["start"]), float(spec["stop"]), num).tolist()
        else:
            raise ScenarioError(f"axis {name!r} must be a list of values, "
                                f"{{start, stop, num}} or {{scale = [...]}}, got {spec!r}")
    if not isinstance(spec, list | tuple | np.ndarray):
        raise ScenarioError(f"axis {name!r} must be a list of values, got {spec!r}")
    vals = list(spec.tolist() if isinstance(spec, np.ndarray) else spec)
    if len(vals) > MAX_AXIS_VALUES:
        raise ScenarioError(f"axis {name!r} must hold at most {MAX_AXIS_VALUES:,} values, got "
                            f"{len(vals):,}")
    if not vals:
        raise ScenarioError(f"axis {name!r} is empty; give at least one value")
    if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in vals):
        raise ScenarioError(f"axis {name!r} must hold numbers only, got {vals!r}")
    arr = np.asarray(vals, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ScenarioError(f"axis {name!r} must hold finite numbers, got {vals!r}")
    d = np.diff(arr)
    if arr.size > 1 and not (np.all(d > 0) or np.all(d < 0)):
        raise ScenarioError(f"axis {name!r} must be strictly increasing or strictly "
                            f"decreasing, got {vals!r}")
    if all(isinstance(v, int) for v in vals):
        return tuple(int(v) for v in vals), scale
    return tuple(float(v) for v in vals), scale


def make_grid(axes: dict[str, Any], base: Scenario | None = None,
              options: SweepOptions | dict | None = None) -> Grid:
    """Build and validate a grid.

    Parameters
    ----------
    axes : ``{field name: values}``, values a list, ``{start, stop, num}`` or
        ``{scale: [...]}`` (vector fields). Order fixes the dimension order.
    base : the base scenario (default: the Table II preset).
    options : :class:`SweepOptions` or a dict of its fields.

    Raises
    ------
    ScenarioError
        Unknown field, empty or non-monotone axis, a vector field without ``scale``, or a
        value the scenario refuses (each axis value is validated against the base).
    """
    base = preset("table2") if base is None else base
    if options is None:
        options = SweepOptions()
    elif isinstance(options, dict):
        unknown = set(options) - set(SweepOptions.__dataclass_fields__)
        if unknown:
            raise ScenarioError(f"unknown [sweep] option(s) {sorted(unknown)}; known: "
                                f"{', '.join(SweepOptions.__dataclass_fields__)}")
        options = SweepOptions(**options)
    if not isinstance(axes, dict):
        raise ScenarioError(f"axes must be a table of field = values, got {axes!r}")
    known = known_fields()
    out = []
    for name, spec in axes.items():
        if name not in known:
            raise ScenarioError(f"unknown scenario field {name!r} in the grid; known fields: "
                                f"{', '.join(known)}")
        values, scale = _axis_values(name, spec)
        sec, _, fld = name.partition(".")
        current = getattr(getattr(base, sec), fld)
        is_vector = isinstance(current, np.ndarray) and current.ndim > 0
        if is_vector and not scale:
            raise ScenarioError(f"{name!r} is a vector field; sweep it by a scale factor of "
                                f"the base vector: {name!r} = {{scale = [0.5, 1, 2]}}")
        if scale and not is_vector:
            raise ScenarioError(f"{name!r} is a scalar field; give its values directly, "
                                f"not {{scale = ...}}")
        if not scale and isinstance(current, str | bool):
            raise ScenarioError(f"{name!r} is not a numeric field and cannot be swept")
        out.append(Axis(name, values, scale))
    names = [a.name for a in out]
    if len(set(names)) != len(names):
        raise ScenarioError(f"an axis is named twice: {names}")
    n_points = int(np.prod([len(a.values) for a in out], dtype=float)) if out else 1
    if n_points > MAX_POINTS:  # before the values are validated one by one
        raise ScenarioError(f"the grid must have at most {MAX_POINTS:,} points, got "
                            f"{n_points:,} ({' x '.join(str(len(a.values)) for a in out)})")
    for axis in out:
        for v in axis.values:  # each value once, against the base: errors name the field
            try:
                base.with_overrides({axis.name: axis.override(base, v)})
            except InvalidArgumentError as exc:
                raise ScenarioError(f"grid axis {axis.name!r}, value {v!r}: {exc}") from exc
    _check_corners(base, out)
    return Grid(base, tuple(out), options)


def _check_corners(base: Scenario, axes: list[Axis]) -> None:
    """Validate the whole scenario at every corner of the grid (each axis at an end), so
    that a combination the scenario refuses fails here, before a store exists."""
    if not axes or len(axes) > _MAX_CORNER_AXES or len(axes) == 1:
        return  # one axis: every value was checked against the base already
    import itertools

    ends = [sorted({0, len(a.values) - 1}) for a in axes]
    for corner in itertools.product(*ends):
        over = {a.name: a.override(base, a.values[i]) for a, i in zip(axes, corner,
                                                                         strict=True)}
        try:
            base.with_overrides(over)
        except InvalidArgumentError as exc:
            shown = ", ".join(f"{k} = {a.values[i]!r}" for (k, a), i in
                              zip(((a.name, a) for a in axes), corner, strict=True))
            raise ScenarioError(f"grid point ({shown}): {exc}") from exc


def grid_from_dict(data: dict[str, Any], base_dir: Path | None = None) -> Grid:
    """A grid from the TOML layout of the module docstring."""
    unknown = set(data) - {"sweep", "scenario", "axes"}
    if unknown:
        raise ScenarioError(f"unknown grid section(s) {sorted(unknown)}; known: sweep, "
                            f"scenario, axes")
    sc_spec = data.get("scenario", {})
    extra = set(sc_spec) - {"file", "preset", "set"}
    if extra:
        raise ScenarioError(f"unknown key(s) {sorted(extra)} in [scenario]; known: file, "
                            f"preset, set")
    if "file" in sc_spec:
        path = Path(sc_spec["file"])
        if base_dir is not None and not path.is_absolute():
            path = base_dir / path
        base = load(path)
    else:
        base = preset(sc_spec.get("preset", "table2"))
    if sc_spec.get("set"):
        base = base.with_overrides(dict(sc_spec["set"]))
    if "axes" not in data or not data["axes"]:
        raise ScenarioError("the grid has no [axes] table; name at least one field to sweep")
    return make_grid(data["axes"], base, data.get("sweep", {}))


def load_grid(path: str | Path) -> Grid:
    """Read a grid TOML file (see the module docstring)."""
    path = Path(path)
    return grid_from_dict(read_toml(path, "grid"), path.parent)


def grid_from_meta(meta: dict[str, Any]) -> Grid:
    """Rebuild the grid a store was written for (from its ``meta.json``)."""
    from ..scenario import from_dict

    base = from_dict(tomllib.loads(meta["scenario_toml"]))
    g = meta["grid"]
    axes = {a["name"]: ({"scale": a["values"]} if a["scale"] else a["values"])
            for a in g["axes"]}
    return make_grid(axes, base, g["options"])
