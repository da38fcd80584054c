"""Fleets: N closed loops sharing one band W_0, each a single-loop scenario of its own.

A fleet TOML file has a ``[fleet]`` table and one ``[[loop]]`` table per loop::

    name = "cell-a"
    [fleet]
    total_bandwidth_hz = 6e6        # W_0 [Hz], shared by every loop
    template = "table2"             # preset every loop starts from, or
    # scenario = "loop.toml"        # a single-loop scenario file (relative to this file)
    [fleet.path_loss]               # optional: SNR from the distance (loops with distance_m)
    exponent = 3.0                  # n: SNR_dB(d) = SNR_dB(d_ref) - 10 n log10(d / d_ref)
    reference_distance_m = 10.0
    uplink_snr_db = 30.0            # at d_ref
    downlink_snr_db = 33.0

    [[loop]]
    name = "agv-1"
    distance_m = 25.0
    [[loop]]
    name = "agv-2"
    uplink.snr_db = 28.0            # any section.key of the single-loop scenario
    control.initial_state = [-50.0, 0.0, 0.0]

A loop's fields override the template exactly as ``--set`` does
(:meth:`csc_analysis.scenario.Scenario.with_overrides`, validated again), so each loop has
its own plant (or the template's, shared), weights, X_0, quantization (box, bits), per-link
SNR (directly or from ``distance_m``), theta, c_d and D_c,max; ``network.total_bandwidth_hz``
of the loops is replaced by the fleet's W_0. :func:`random_fleet` draws a reproducible fleet
with the Table II loop as its template and distances uniform over the area of a cell.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InvalidArgumentError, ScenarioError
from ..model.sensing import uplink_arrival_rate
from ..scenario import MAX_BANDWIDTH_HZ, SNR_DB_RANGE, Scenario, load, preset, read_toml
from ..validation import check_nonnegative_int, check_positive, check_positive_int

_PATH_LOSS_KEYS = ("exponent", "reference_distance_m", "uplink_snr_db", "downlink_snr_db")
#: the most loops a fleet may have (checked before any per-loop array is allocated); a
#: random fleet of this many has W_0 = 7.5e11 Hz, within the scenario's MAX_BANDWIDTH_HZ
MAX_LOOPS = 500_000


def check_total_bandwidth(value) -> float:
    """W_0 [Hz] of a fleet: in (0, MAX_BANDWIDTH_HZ], the single-loop scenario's range."""
    w0 = float(check_positive("fleet.total_bandwidth_hz", value, "Hz"))
    if w0 > MAX_BANDWIDTH_HZ:
        raise ScenarioError(f"fleet.total_bandwidth_hz must lie in (0, {MAX_BANDWIDTH_HZ:g}] "
                            f"Hz, got {w0:g}")
    return w0


def check_n_loops(name: str, n) -> int:
    """A number of loops: an integer in [1, MAX_LOOPS]."""
    n = check_positive_int(name, n)
    if n > MAX_LOOPS:
        raise ScenarioError(f"{name} must be an integer in [1, {MAX_LOOPS:,}], got {n:,}")
    return n


@dataclass(frozen=True)
class PathLoss:
    """Log-distance path loss: ``SNR_dB(d) = SNR_dB(d_ref) - 10 n log10(d / d_ref)``."""

    exponent: float = 3.0
    reference_distance_m: float = 10.0
    uplink_snr_db: float = 30.0
    downlink_snr_db: float = 33.0

    def __post_init__(self) -> None:
        check_positive("fleet.path_loss.exponent", self.exponent)
        check_positive("fleet.path_loss.reference_distance_m", self.reference_distance_m, "m")

    def snr_db(self, distance_m) -> tuple[np.ndarray, np.ndarray]:
        """(uplink, downlink) SNR [dB] at ``distance_m`` [m] (> 0)."""
        d = check_positive("distance_m", distance_m, "m")
        drop = 10.0 * self.exponent * np.log10(d / self.reference_distance_m)
        return self.uplink_snr_db - drop, self.downlink_snr_db - drop

    def distance_range(self) -> tuple[float, float]:
        """The distances [m] whose SNRs (both links) stay in the scenario's SNR range."""
        lo_db, hi_db = SNR_DB_RANGE
        scale = 10.0 * self.exponent
        d_lo = self.reference_distance_m * 10.0 ** (
            (max(self.uplink_snr_db, self.downlink_snr_db) - hi_db) / scale)
        d_hi = self.reference_distance_m * 10.0 ** (
            (min(self.uplink_snr_db, self.downlink_snr_db) - lo_db) / scale)
        return float(d_lo), float(d_hi)


@dataclass(frozen=True, eq=False)
class Fleet:
    """N loops and one shared W_0 [Hz]; per-loop fields are arrays with a leading axis N.

    ``templates`` holds one :class:`~csc_analysis.scenario.Scenario` per distinct (plant,
    weights, horizon, DE settings); ``group[i]`` says which one loop i uses. The per-loop
    link, network and sensing fields override the template's (:meth:`loop_scenario`).
    """

    names: tuple[str, ...]
    total_bandwidth_hz: float
    templates: tuple[Scenario, ...]
    group: np.ndarray             # (N,) int
    initial_state: np.ndarray     # (N, n)
    snr_u_db: np.ndarray
    snr_d_db: np.ndarray
    beta_u: np.ndarray
    beta_d: np.ndarray
    theta_u: np.ndarray           # [1/bit]
    theta_d: np.ndarray
    c_d: np.ndarray
    d_max_s: np.ndarray           # [s]
    lambda_u: np.ndarray          # [bit/s] (arrivUplink)
    bits: np.ndarray
    box_lower: np.ndarray         # (N, n)
    box_upper: np.ndarray
    rho: np.ndarray
    distance_m: np.ndarray        # (N,), NaN where the SNR was given directly
    name: str = "fleet"
    path_loss: PathLoss | None = None

    @property
    def n_loops(self) -> int:
        return len(self.names)

    def take(self, idx) -> Fleet:
        """The loops ``idx`` as a fleet with the same W_0 (for chunks and subsets)."""
        idx = np.asarray(idx, dtype=np.int64).reshape(-1)
        kw = {f.name: getattr(self, f.name)[idx] for f in dataclasses.fields(self)
              if isinstance(getattr(self, f.name), np.ndarray)}
        return dataclasses.replace(self, names=tuple(self.names[i] for i in idx), **kw)

    def loop_scenario(self, i: int) -> Scenario:
        """Loop ``i`` as a single-loop scenario (its template with its own fields)."""
        t = self.templates[int(self.group[i])]
        return t.with_overrides({
            "control.initial_state": self.initial_state[i].tolist(),
            "uplink.snr_db": float(self.snr_u_db[i]), "downlink.snr_db": float(self.snr_d_db[i]),
            "uplink.beta": float(self.beta_u[i]), "downlink.beta": float(self.beta_d[i]),
            "uplink.theta": float(self.theta_u[i]), "downlink.theta": float(self.theta_d[i]),
            "network.c_d": float(self.c_d[i]), "network.d_max_s": float(self.d_max_s[i]),
            "network.total_bandwidth_hz": self.total_bandwidth_hz,
            "sensing.bits": int(self.bits[i]), "sensing.box_lower": self.box_lower[i].tolist(),
            "sensing.box_upper": self.box_upper[i].tolist(), "control.rho": float(self.rho[i]),
            "sensing.bits_per": t.sensing.bits_per,
        })


def _group_key(sc: Scenario) -> bytes:
    parts = [sc.plant.a, sc.plant.b, np.array([sc.plant.sample_time_s]), sc.weights.q,
             sc.weights.r, sc.weights.p, np.array([sc.control.horizon]),
             np.array(dataclasses.astuple(sc.de), dtype=float),
             np.array([sc.sensing.bits_per == "component"], float)]
    return b"|".join(np.ascontiguousarray(p, float).tobytes() + str(p.shape).encode()
                     for p in parts)


def fleet_from_scenarios(scenarios: list[Scenario], total_bandwidth_hz: float, *,
                         names: list[str] | None = None, distance_m=None, name: str = "fleet",
                         path_loss: PathLoss | None = None) -> Fleet:
    """A fleet from one validated scenario per loop (their W_0 is replaced by the fleet's)."""
    w0 = check_total_bandwidth(total_bandwidth_hz)
    if not scenarios:
        raise ScenarioError("a fleet needs at least one loop (N >= 1), got N = 0")
    n = scenarios[0].n_states
    keys: dict[bytes, int] = {}
    templates: list[Scenario] = []
    group = np.empty(len(scenarios), dtype=np.int64)
    for i, s in enumerate(scenarios):
        if s.n_states != n:
            raise ScenarioError(f"loop {i}: every loop of a fleet needs the same state "
                                f"dimension, got {s.n_states} and {n}")
        k = _group_key(s)
        if k not in keys:
            keys[k] = len(templates)
            templates.append(s)
        group[i] = keys[k]
    arr = lambda f: np.array([f(s) for s in scenarios], dtype=float)  # noqa: E731
    dist = (np.full(len(scenarios), np.nan) if distance_m is None
            else np.asarray(distance_m, float))
    return Fleet(
        names=tuple(names or [s.name for s in scenarios]), total_bandwidth_hz=w0,
        templates=tuple(templates), group=group,
        initial_state=np.array([s.control.initial_state for s in scenarios]),
        snr_u_db=arr(lambda s: s.uplink.snr_db), snr_d_db=arr(lambda s: s.downlink.snr_db),
        beta_u=arr(lambda s: s.uplink.beta), beta_d=arr(lambda s: s.downlink.beta),
        theta_u=arr(lambda s: s.uplink.theta), theta_d=arr(lambda s: s.downlink.theta),
        c_d=arr(lambda s: s.network.c_d), d_max_s=arr(lambda s: s.network.d_max_s),
        lambda_u=arr(lambda s: uplink_arrival_rate(s.sensing.bits, s.plant.sample_time_s,
                                                   s.n_states, s.sensing.bits_per)),
        bits=arr(lambda s: s.sensing.bits),
        box_lower=np.array([s.sensing.box_lower for s in scenarios]),
        box_upper=np.array([s.sensing.box_upper for s in scenarios]),
        rho=arr(lambda s: s.control.rho), distance_m=dist, name=name, path_loss=path_loss)


def _flatten(table: dict, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in table.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def fleet_from_dict(data: dict[str, Any], base_dir: str | Path = ".") -> Fleet:
    """Build a fleet from the TOML layout of the module docstring."""
    if not isinstance(data, dict):
        raise ScenarioError(f"a fleet must be a table, got {type(data).__name__}")
    unknown = set(data) - {"name", "fleet", "loop"}
    if unknown:
        raise ScenarioError(f"unknown fleet key(s) {sorted(unknown)}; known: name, fleet, loop")
    fl = data.get("fleet")
    if not isinstance(fl, dict):
        raise ScenarioError("fleet file: the [fleet] table is missing")
    extra = set(fl) - {"total_bandwidth_hz", "template", "scenario", "path_loss"}
    if extra:
        raise ScenarioError(f"unknown field(s) {sorted(extra)} in [fleet]; known: "
                            "total_bandwidth_hz, template, scenario, path_loss")
    if "total_bandwidth_hz" not in fl:
        raise ScenarioError("fleet file: [fleet] needs total_bandwidth_hz (W_0 [Hz])")
    if "template" in fl and "scenario" in fl:
        raise ScenarioError("[fleet]: give template or scenario, not both")
    if "scenario" in fl:
        base = load(Path(base_dir) / str(fl["scenario"]))
    else:
        base = preset(str(fl.get("template", "table2")))
    pl = None
    if "path_loss" in fl:
        t = fl["path_loss"]
        if not isinstance(t, dict) or set(t) - set(_PATH_LOSS_KEYS):
            raise ScenarioError(f"[fleet.path_loss] must be a table with keys among "
                                f"{', '.join(_PATH_LOSS_KEYS)}, got {t!r}")
        try:
            pl = PathLoss(**{k: float(v) for k, v in t.items()})
        except (TypeError, ValueError) as exc:
            raise ScenarioError(f"[fleet.path_loss]: {exc}") from exc
    loops = data.get("loop")
    if not isinstance(loops, list) or not loops:
        raise ScenarioError("a fleet needs at least one [[loop]] table (N >= 1), got none")
    w0 = check_total_bandwidth(fl["total_bandwidth_hz"])
    if len(loops) > MAX_LOOPS:
        raise ScenarioError(f"a fleet file may hold at most {MAX_LOOPS:,} [[loop]] tables, "
                            f"got {len(loops):,}")
    scs, names, dist = [], [], []
    for i, lp in enumerate(loops):
        if not isinstance(lp, dict):
            raise ScenarioError(f"[[loop]] number {i} must be a table, got {lp!r}")
        lp = dict(lp)
        nm = str(lp.pop("name", f"loop-{i}"))
        d = lp.pop("distance_m", None)
        over = _flatten(lp)
        over["network.total_bandwidth_hz"] = w0
        if d is not None:
            if pl is None:
                raise ScenarioError(f"loop {nm!r}: distance_m needs a [fleet.path_loss] table")
            if "uplink.snr_db" in over or "downlink.snr_db" in over:
                raise ScenarioError(f"loop {nm!r}: give distance_m or the SNRs, not both")
            try:
                d = float(d)
            except (TypeError, ValueError) as exc:
                raise ScenarioError(f"loop {nm!r}: distance_m must be a number > 0 m, "
                                    f"got {d!r}") from exc
            if not d > 0:
                raise ScenarioError(f"loop {nm!r}: distance_m must be > 0 m, got {d!r}")
            d_lo, d_hi = pl.distance_range()
            if not d_lo <= d <= d_hi:
                raise ScenarioError(f"loop {nm!r}: distance_m must lie in [{d_lo:.4g}, "
                                    f"{d_hi:.4g}] m (SNRs within {SNR_DB_RANGE[0]:g} to "
                                    f"{SNR_DB_RANGE[1]:g} dB under [fleet.path_loss]), got "
                                    f"{d!r}")
            su, sd = pl.snr_db(d)
            over["uplink.snr_db"], over["downlink.snr_db"] = float(su), float(sd)
        try:
            sc = base.with_overrides(over)
        except InvalidArgumentError as exc:  # every field check, not only ScenarioError's
            raise ScenarioError(f"loop {nm!r} (number {i}): {exc}") from exc
        scs.append(sc)
        names.append(nm)
        dist.append(np.nan if d is None else float(d))
    if len(set(names)) != len(names):
        raise ScenarioError("loop names must be unique within a fleet")
    return fleet_from_scenarios(scs, w0, names=names, distance_m=dist,
                                name=str(data.get("name", "fleet")), path_loss=pl)


def load_fleet(path: str | Path) -> Fleet:
    """Read a fleet TOML file (module docstring); malformed input raises ScenarioError
    naming the file (and the loop, where one is at fault)."""
    data = read_toml(path, "fleet")
    try:
        return fleet_from_dict(data, Path(path).parent)
    except InvalidArgumentError as exc:
        raise ScenarioError(f"fleet file {str(path)!r}: {exc}") from exc


def fleet_to_dict(fleet: Fleet) -> dict[str, Any]:
    """The TOML layout: each loop written as its differences from the Table II preset
    (round-trips through :func:`load_fleet`)."""
    ref = preset("table2").to_dict()
    loops = []
    for i in range(fleet.n_loops):
        d = fleet.loop_scenario(i).to_dict()
        entry: dict[str, Any] = {"name": fleet.names[i]}
        for sec, tab in d.items():
            if not isinstance(tab, dict):
                continue
            diff = {k: v for k, v in tab.items() if ref[sec].get(k) != v}
            diff.pop("total_bandwidth_hz", None)
            if diff:
                entry[sec] = diff
        loops.append(entry)
    return {"name": fleet.name, "fleet": {"total_bandwidth_hz": fleet.total_bandwidth_hz,
                                          "template": "table2"}, "loop": loops}


def save_fleet(fleet: Fleet, path: str | Path) -> None:
    """Write a fleet as TOML (:func:`fleet_to_dict`)."""
    import tomli_w

    Path(path).write_text(tomli_w.dumps(fleet_to_dict(fleet)))


def random_fleet(n: int, seed: int, *, template: Scenario | None = None,
                 cell_radius_m: float = 200.0, min_distance_m: float = 5.0,
                 bandwidth_per_loop_hz: float = 1.5e6,
                 path_loss: PathLoss | None = None) -> Fleet:
    """A reproducible fleet of ``n`` copies of ``template`` (default Table II) in a cell.

    Distances are uniform over the area of the annulus ``[min_distance_m, cell_radius_m]``
    (``d = sqrt(U(d_min^2, R^2))``, U from ``numpy.random.default_rng(seed)``); each loop's
    SNRs follow ``path_loss`` (default: exponent 3, Table II's 30/33 dB at 10 m); W_0 =
    ``n * bandwidth_per_loop_hz``. Built as arrays, without one Scenario per loop.
    """
    n = check_n_loops("n", n)
    seed = check_nonnegative_int("seed", seed)
    r_max = float(check_positive("cell_radius_m", cell_radius_m, "m"))
    r_min = float(check_positive("min_distance_m", min_distance_m, "m"))
    if r_min >= r_max:
        raise ScenarioError(f"min_distance_m must be < cell_radius_m, got {r_min:g} >= "
                            f"{r_max:g}")
    bw = float(check_positive("bandwidth_per_loop_hz", bandwidth_per_loop_hz, "Hz"))
    t = template if template is not None else preset("table2")
    pl = path_loss if path_loss is not None else PathLoss(
        uplink_snr_db=t.uplink.snr_db, downlink_snr_db=t.downlink.snr_db)
    rng = np.random.default_rng(seed)
    dist = np.sqrt(rng.uniform(r_min ** 2, r_max ** 2, n))
    su, sd = pl.snr_db(dist)
    one = lambda v: np.full(n, float(v))  # noqa: E731
    w0 = n * bw
    t = t.with_overrides({"network.total_bandwidth_hz": w0})
    lam = float(uplink_arrival_rate(t.sensing.bits, t.plant.sample_time_s, t.n_states,
                                    t.sensing.bits_per))
    return Fleet(
        names=tuple(f"loop-{i}" for i in range(n)), total_bandwidth_hz=w0, templates=(t,),
        group=np.zeros(n, dtype=np.int64),
        initial_state=np.tile(t.control.initial_state, (n, 1)), snr_u_db=su, snr_d_db=sd,
        beta_u=one(t.uplink.beta), beta_d=one(t.downlink.beta), theta_u=one(t.uplink.theta),
        theta_d=one(t.downlink.theta), c_d=one(t.network.c_d), d_max_s=one(t.network.d_max_s),
        lambda_u=one(lam), bits=one(t.sensing.bits),
        box_lower=np.tile(t.sensing.box_lower, (n, 1)),
        box_upper=np.tile(t.sensing.box_upper, (n, 1)), rho=one(t.control.rho),
        distance_m=dist, name=f"random-{n}-seed-{seed}", path_loss=pl)


__all__ = ["Fleet", "PathLoss", "fleet_from_dict", "fleet_from_scenarios", "fleet_to_dict",
           "load_fleet", "random_fleet", "save_fleet"]
