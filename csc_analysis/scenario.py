"""Scenarios: every parameter a loop needs, frozen and validated once.

A :class:`Scenario` mirrors a TOML file section by section (``[plant]``, ``[weights]``,
``[control]``, ``[sensing]``, ``[uplink]``, ``[downlink]``, ``[network]``, ``[de]``,
``[simulation]``); an override ``section.key=value`` (``--set`` on the command line) names a
field exactly as the TOML does. :func:`table2` is the preset that reproduces the paper
(Table II, ``simulation_parameters``) with the assumptions of ``MODEL.md`` section 3.

Units: SI inside (Hz, s, bit/s, 1/bit); the SNR is given in dB here, at the boundary, and
converted once (:attr:`LinkSpec.snr_linear`).
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, Literal

import numpy as np

from .errors import ScenarioError
from .model.links import LinkParams, snr_db_to_linear
from .model.sensing import check_box
from .model.stability import STABILITY_CONDITIONS
from .validation import (
    check_in_range,
    check_matrix,
    check_nonnegative_int,
    check_positive,
    check_positive_int,
    check_probability,
    check_square,
    check_symmetric_psd,
    check_vector,
)

#: largest quantization resolution r [bits]: the quantization error power E_0 =
#: span^2 / (12 4^r) (varianceE0) needs 4^r, finite in float64 up to r = 511 (2.0**r of the
#: quantizer overflows beyond 1023)
MAX_BITS = 511
#: SNR range [dB] of a link: beyond it the linear SNR and Theorem 1's forms leave float64's
#: accurate range (10^(SNR/10) overflows at about 3,080 dB)
SNR_DB_RANGE = (-100.0, 200.0)
#: largest total bandwidth W_0 [Hz] (1 THz, beyond every radio band): above it the
#: capacities' products (theta W SNR beta) and the solver's coefficients lose their accuracy
MAX_BANDWIDTH_HZ = 1e12
#: largest growth Tr(A~'A~)^tau_max of the estimation-error bound F_e (Longeq_1) over the
#: delivered indices tau <= floor(D_c,max / T_d); and at most this many indices
MAX_ERROR_GROWTH = 1e200
MAX_DELAY_STEPS = 10**6


def max_d_max_s(trace_a: float, sample_time_s: float) -> float:
    """The largest D_c,max [s] the model evaluates in float64 for a plant with
    ``Tr(A~'A~) = trace_a`` and sample time T_d [s]: tau_max = floor(D_c,max / T_d) <=
    min(MAX_DELAY_STEPS, log(MAX_ERROR_GROWTH) / log(trace_a)) (the bound F_e of Longeq_1
    grows as trace_a**tau_max); any D_c,max below the next multiple of T_d is accepted."""
    steps = float(MAX_DELAY_STEPS)
    if trace_a > 1.0:
        steps = min(steps, float(np.floor(np.log(MAX_ERROR_GROWTH) / np.log(trace_a))))
    return float(sample_time_s * (steps + 1.0) * (1.0 - 1e-9))


def _frozen_array(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def _scalar(name: str, value: Any, check=check_positive, **kw) -> float:
    return float(check(name, value, **kw))


@dataclass(frozen=True, eq=False)
class Plant:
    """Continuous-time plant ``dX/dt = A X + B U`` (``basicControlModel``) and sample time.

    ``a`` is (n, n), ``b`` is (n, m); ``sample_time_s`` is T_d [s] of the Euler step
    (``EulerMethod``): ``A~ = I + T_d A``, ``B~ = T_d B`` (``reorgDisCtrlFunc``).
    """

    a: np.ndarray
    b: np.ndarray
    sample_time_s: float

    def __post_init__(self) -> None:
        a = check_square("plant.a", self.a)
        b = check_matrix("plant.b", self.b, (a.shape[0], None))
        object.__setattr__(self, "a", _frozen_array(a))
        object.__setattr__(self, "b", _frozen_array(b))
        object.__setattr__(self, "sample_time_s",
                           _scalar("plant.sample_time_s", self.sample_time_s, unit="s"))

    @property
    def n_states(self) -> int:
        return self.a.shape[0]

    @property
    def n_inputs(self) -> int:
        return self.b.shape[1]

    @cached_property
    def a_tilde(self) -> np.ndarray:
        """``A~ = I + T_d A`` (``reorgDisCtrlFunc``)."""
        return _frozen_array(np.eye(self.n_states) + self.sample_time_s * self.a)

    @cached_property
    def b_tilde(self) -> np.ndarray:
        """``B~ = T_d B`` (``reorgDisCtrlFunc``)."""
        return _frozen_array(self.sample_time_s * self.b)


@dataclass(frozen=True, eq=False)
class Weights:
    """Cost and Lyapunov weights: Q, R of ``ControlCost`` and P of ``LyaDef`` (Theorem 4)."""

    q: np.ndarray
    r: np.ndarray
    p: np.ndarray

    def _validate(self, n: int, m: int) -> None:
        object.__setattr__(self, "q", _frozen_array(check_symmetric_psd("weights.q", self.q, n)))
        object.__setattr__(self, "r", _frozen_array(
            check_symmetric_psd("weights.r", np.atleast_2d(self.r), m, definite=True)))
        object.__setattr__(self, "p", _frozen_array(check_symmetric_psd("weights.p", self.p, n)))


@dataclass(frozen=True, eq=False)
class ControlSpec:
    """The MPC design: horizon N, initial state X_0, target convergence rate rho (``P1c``).

    ``stability`` chooses the convergence condition of the design problem
    (:data:`csc_analysis.model.stability.STABILITY_CONDITIONS`): ``"theorem4"`` (P1 as
    printed: Theorem 4's one-step test ``P1c`` at the estimate, the default, which reproduces
    the paper), ``"mean_square"`` (``P1c`` replaced by the exact condition
    ``r(T_K(eps_c)) <= rho`` on the second-moment operator, MODEL.md section 5) or
    ``"both"`` (``P1c`` and the exact condition).
    """

    horizon: int
    initial_state: np.ndarray
    rho: float
    stability: Literal["theorem4", "mean_square", "both"] = "theorem4"

    def _validate(self, n: int) -> None:
        object.__setattr__(self, "horizon", check_positive_int("control.horizon", self.horizon))
        object.__setattr__(self, "initial_state",
                           _frozen_array(check_vector("control.initial_state",
                                                      self.initial_state, n)))
        object.__setattr__(self, "rho", _scalar("control.rho", self.rho, check_in_range,
                                                low=0.0, high=1.0, low_open=True))
        if self.stability not in STABILITY_CONDITIONS:
            raise ScenarioError(f"control.stability must be one of "
                                f"{', '.join(map(repr, STABILITY_CONDITIONS))}, got "
                                f"{self.stability!r}")


@dataclass(frozen=True, eq=False)
class Sensing:
    """Uniform r-bit quantizer on the box [X_L, X_U] (``quantize``, ``arrivUplink``).

    ``bits_per`` is ``"sample"`` (as printed: lambda_u = r / T_d) or ``"component"``
    (lambda_u = n r / T_d, the reading in which every component is sent with r bits).
    """

    box_lower: np.ndarray
    box_upper: np.ndarray
    bits: int
    bits_per: Literal["sample", "component"] = "sample"

    def _validate(self, n: int) -> None:
        lo, hi = check_box(self.box_lower, self.box_upper, n, prefix="sensing.")
        object.__setattr__(self, "box_lower", _frozen_array(lo))
        object.__setattr__(self, "box_upper", _frozen_array(hi))
        big = isinstance(self.bits, int | np.integer) and not isinstance(self.bits, bool) \
            and self.bits > MAX_BITS  # (a huge int is shown as given, not as a float)
        if big or check_positive_int("sensing.bits", self.bits) > MAX_BITS:
            raise ScenarioError(f"sensing.bits must be an integer in [1, {MAX_BITS}] (E_0 "
                                f"needs 4^r, beyond float64 above), got {self.bits!r}")
        object.__setattr__(self, "bits", check_positive_int("sensing.bits", self.bits))
        if self.bits_per not in ("sample", "component"):
            raise ScenarioError(
                f"sensing.bits_per must be 'sample' or 'component', got {self.bits_per!r}")


@dataclass(frozen=True)
class LinkSpec:
    """One wireless link: mean SNR [dB], mean fading power beta, QoS exponent theta [1/bit]."""

    snr_db: float
    beta: float
    theta: float

    def _validate(self, name: str) -> None:
        object.__setattr__(self, "snr_db", _scalar(f"{name}.snr_db", self.snr_db,
                                                   check_in_range, low=SNR_DB_RANGE[0],
                                                   high=SNR_DB_RANGE[1]))
        object.__setattr__(self, "beta", _scalar(f"{name}.beta", self.beta))
        object.__setattr__(self, "theta", _scalar(f"{name}.theta", self.theta, unit="1/bit"))

    @property
    def snr_linear(self) -> float:
        return float(snr_db_to_linear(self.snr_db))

    @property
    def params(self) -> LinkParams:
        """The link as the model functions take it (linear SNR)."""
        return LinkParams(theta=self.theta, snr_linear=self.snr_linear, beta=self.beta)


@dataclass(frozen=True)
class Network:
    """Tandem-queue parameters: c_d (``lambdaD``), budget W_0 (``P1d``), D_c,max [s]."""

    c_d: float
    total_bandwidth_hz: float
    d_max_s: float

    def _validate(self) -> None:
        object.__setattr__(self, "c_d", _scalar("network.c_d", self.c_d))
        object.__setattr__(self, "total_bandwidth_hz",
                           _scalar("network.total_bandwidth_hz", self.total_bandwidth_hz,
                                   unit="Hz"))
        if self.total_bandwidth_hz > MAX_BANDWIDTH_HZ:
            raise ScenarioError(f"network.total_bandwidth_hz must lie in (0, "
                                f"{MAX_BANDWIDTH_HZ:g}] Hz, got {self.total_bandwidth_hz:g}")
        object.__setattr__(self, "d_max_s", _scalar("network.d_max_s", self.d_max_s, unit="s"))


@dataclass(frozen=True)
class DESettings:
    """Algorithm 1 settings (Table II) and the DE search box of MODEL.md section 3.

    population N_p, weight F_d, crossover p_cr, max_generations N_m, patience n, tol;
    each gain entry is searched in [-gain_bound, gain_bound]; W_u, W_d in (0, W_0].
    """

    population: int = 15
    weight: float = 0.5
    crossover: float = 0.7
    max_generations: int = 1000
    patience: int = 5
    tol: float = 0.01
    gain_bound: float = 10.0

    def _validate(self) -> None:
        object.__setattr__(self, "population", check_positive_int("de.population",
                                                                  self.population))
        if self.population < 4:
            raise ScenarioError(f"de.population must be >= 4 (three distinct donors), "
                                f"got {self.population}")
        object.__setattr__(self, "weight", _scalar("de.weight", self.weight, check_in_range,
                                                   low=0.0, high=2.0, low_open=True))
        object.__setattr__(self, "crossover", _scalar("de.crossover", self.crossover,
                                                      check_probability))
        object.__setattr__(self, "max_generations",
                           check_positive_int("de.max_generations", self.max_generations))
        object.__setattr__(self, "patience", check_positive_int("de.patience", self.patience))
        object.__setattr__(self, "tol", _scalar("de.tol", self.tol))
        object.__setattr__(self, "gain_bound", _scalar("de.gain_bound", self.gain_bound))


@dataclass(frozen=True)
class SimulationSettings:
    """Monte-Carlo protocol (MODEL.md section 3): trials, steps of T_d, seed."""

    trials: int = 500
    steps: int = 1000
    seed: int = 20230101

    def _validate(self) -> None:
        object.__setattr__(self, "trials", check_positive_int("simulation.trials", self.trials))
        object.__setattr__(self, "steps", check_positive_int("simulation.steps", self.steps))
        object.__setattr__(self, "seed", check_nonnegative_int("simulation.seed", self.seed))


@dataclass(frozen=True, eq=False)
class Scenario:
    """Everything one closed loop needs; validated on construction, immutable after.

    Build one with :func:`table2`, :func:`load`, or :func:`from_dict`; change it with
    :meth:`with_overrides` (``{"control.rho": 0.99}``), which validates again.
    """

    plant: Plant
    weights: Weights
    control: ControlSpec
    sensing: Sensing
    uplink: LinkSpec
    downlink: LinkSpec
    network: Network
    de: DESettings = field(default_factory=DESettings)
    simulation: SimulationSettings = field(default_factory=SimulationSettings)
    name: str = "custom"
    assumptions: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        n, m = self.plant.n_states, self.plant.n_inputs
        self.weights._validate(n, m)
        self.control._validate(n)
        self.sensing._validate(n)
        self.uplink._validate("uplink")
        self.downlink._validate("downlink")
        self.network._validate()
        self.de._validate()
        self.simulation._validate()
        d_hi = max_d_max_s(float(np.sum(self.plant.a_tilde**2)), self.plant.sample_time_s)
        if self.network.d_max_s > d_hi:
            raise ScenarioError(
                f"network.d_max_s must lie in (0, {d_hi:.6g}] s for this plant, got "
                f"{self.network.d_max_s:g} (T_d = {self.plant.sample_time_s:g} s; the "
                f"estimation-error bound of Longeq_1 grows as Tr(A~'A~)^(D_c,max/T_d) = "
                f"{float(np.sum(self.plant.a_tilde**2)):.4g}^(D_c,max/T_d))")

    # -- conversions -------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Nested plain-Python dict, the TOML layout (arrays as nested lists)."""
        out: dict[str, Any] = {"name": self.name}
        if self.assumptions:
            out["assumptions"] = list(self.assumptions)
        for sec in _SECTIONS:
            obj = getattr(self, sec)
            d = {}
            for f in dataclasses.fields(obj):
                v = getattr(obj, f.name)
                d[f.name] = v.tolist() if isinstance(v, np.ndarray) else v
            out[sec] = d
        return out

    def with_overrides(self, overrides: dict[str, Any]) -> Scenario:
        """A new scenario with ``section.key`` fields replaced (validated again: the
        changed sections are rebuilt and the whole scenario re-runs its checks; the
        unchanged sections are shared, being immutable)."""
        changed: dict[str, dict[str, Any]] = {}
        for key, value in overrides.items():
            sec, _, fld = key.partition(".")
            if sec not in _SECTIONS or not fld or fld not in _FIELD_NAMES[sec]:
                raise ScenarioError(f"unknown scenario field {key!r}; known fields: "
                                    f"{', '.join(known_fields())}")
            changed.setdefault(sec, {})[fld] = value
        sections = {}
        for sec, fields in changed.items():
            try:
                sections[sec] = dataclasses.replace(getattr(self, sec), **fields)
            except TypeError as exc:
                raise ScenarioError(f"[{sec}]: {exc}") from exc
        return dataclasses.replace(self, **sections)

    @property
    def n_states(self) -> int:
        return self.plant.n_states


_SECTIONS = ("plant", "weights", "control", "sensing", "uplink", "downlink", "network",
             "de", "simulation")
_SECTION_TYPES = {"plant": Plant, "weights": Weights, "control": ControlSpec,
                  "sensing": Sensing, "uplink": LinkSpec, "downlink": LinkSpec,
                  "network": Network, "de": DESettings, "simulation": SimulationSettings}


_FIELD_NAMES = {sec: frozenset(f.name for f in dataclasses.fields(cls))
                for sec, cls in _SECTION_TYPES.items()}


def known_fields() -> list[str]:
    """Every ``section.key`` name a TOML file or ``--set`` may use."""
    return [f"{sec}.{f.name}" for sec in _SECTIONS
            for f in dataclasses.fields(_SECTION_TYPES[sec])]


def from_dict(data: dict[str, Any]) -> Scenario:
    """Build a scenario from the nested dict layout of a TOML file (all sections required
    except ``de`` and ``simulation``, which default to Table II's algorithm settings)."""
    if not isinstance(data, dict):
        raise ScenarioError(f"a scenario must be a table of sections, got {type(data).__name__}")
    unknown = set(data) - set(_SECTIONS) - {"name", "assumptions"}
    if unknown:
        raise ScenarioError(f"unknown scenario section(s) {sorted(unknown)}; known: "
                            f"{', '.join(_SECTIONS)}")
    kwargs: dict[str, Any] = {}
    for sec in _SECTIONS:
        cls = _SECTION_TYPES[sec]
        if sec not in data:
            if sec in ("de", "simulation"):
                kwargs[sec] = cls()
                continue
            raise ScenarioError(f"scenario section [{sec}] is missing")
        table = data[sec]
        if not isinstance(table, dict):
            raise ScenarioError(f"scenario section [{sec}] must be a table, got {table!r}")
        names = {f.name for f in dataclasses.fields(cls)}
        extra = set(table) - names
        if extra:
            raise ScenarioError(f"unknown field(s) {sorted(extra)} in [{sec}]; known: "
                                f"{', '.join(sorted(names))}")
        try:
            kwargs[sec] = cls(**table)
        except TypeError as exc:
            raise ScenarioError(f"[{sec}]: {exc}") from exc
    assumptions = data.get("assumptions", ())
    if isinstance(assumptions, str) or not isinstance(assumptions, list | tuple) or not all(
            isinstance(a, str) for a in assumptions):
        raise ScenarioError(f"assumptions must be a list of strings, got {assumptions!r}")
    return Scenario(name=str(data.get("name", "custom")), assumptions=tuple(assumptions),
                    **kwargs)


def read_toml(path: str | Path, what: str = "scenario") -> dict[str, Any]:
    """Parse a TOML file; an unreadable file or malformed TOML raises :class:`ScenarioError`
    naming ``what`` (``"scenario"``, ``"grid"``) and the path."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(f"cannot read {what} file {str(path)!r}: {exc.strerror}") from exc
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{what} file {str(path)!r} is not a UTF-8 text (TOML) file: "
                            f"byte {exc.start} is {exc.object[exc.start:exc.start + 1]!r}"
                            ) from exc
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{what} file {str(path)!r} is not valid TOML: {exc}") from exc


def load(path: str | Path) -> Scenario:
    """Read a scenario from a TOML file (malformed TOML raises :class:`ScenarioError`)."""
    return from_dict(read_toml(path, "scenario"))


def save(scenario: Scenario, path: str | Path) -> None:
    """Write a scenario as TOML (round-trips through :func:`load`)."""
    import tomli_w

    Path(path).write_text(tomli_w.dumps(scenario.to_dict()))


def parse_override(text: str) -> tuple[str, Any]:
    """Parse ``section.key=value`` where value is a TOML value (``0.99``, ``[1, 2]``, ``"x"``);
    a bare word that is not valid TOML is taken as a string."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ScenarioError(f"an override must look like section.key=value, got {text!r}")
    if key not in known_fields():
        raise ScenarioError(f"unknown scenario field {key!r} in --set; known fields: "
                            f"{', '.join(known_fields())}")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key, value


TABLE2_ASSUMPTIONS = (
    "Quantization box X_U = (100, 60, 220), X_L = -X_U (not given in the paper): the smallest "
    "round box holding the trajectories from X0 of the LQ gain and of the loss-aware LQ gain "
    "at the paper's loss (|v| <= 54, |a| <= 209). A box such as (100, 10, 10) saturates "
    "velocity and acceleration and the error model estiErrorAtT no longer holds.",
    "gamma^2 is exponential with mean beta (Table II: beta = 1, where mean and rate agree).",
    "Theorem 1's printed final form is read as (1/theta) ln[(SNR beta)(W theta/ln2 - 1)] "
    "- 1/(SNR beta), as the last line of Appendix A implies.",
    "r bits per sample, as printed in arrivUplink (lambda_u = r/T_d); per component is an "
    "option (sensing.bits_per = 'component').",
    "DE search box: each gain entry in [-10, 10]; W_u, W_d in (0, W_0].",
    "P1 is solved once, at the initial estimate (the quantized X_0), 'in advance' (Sec. II-B).",
    "A delivered command is entry floor(D_c/T_d) of the sent sequence; D_u, D_d are drawn "
    "from their exponential laws every step; the command is lost when D_c > D_c,max.",
    "Quantizer input outside the box saturates to the nearest cell; every simulation counts "
    "and reports the saturated fraction.",
    "Simulated horizon 1000 steps of T_d; 500 seeded Monte-Carlo trials.",
    "The Lyapunov weight P of Theorem 4 is Table II's P = diag(10, 10, 1); the terminal "
    "weight P_f of ControlCost is the DARE solution (Racciti).",
)


def table2(**overrides: Any) -> Scenario:
    """The paper's scenario: the AGV plant with Table II (``simulation_parameters``).

    Plant (Sec. II-B): X = [position, velocity, acceleration],
    ``A = [[0,1,0],[0,0,1],[0,0,-1/s]]``, ``B = [0,0,-1/s]^T`` with s (varsigma) = 0.125,
    T_d = 0.1 s. Weights Q = P = diag(10, 10, 1), R = 1, N = 10, X_0 = (-100, 1, 1),
    c_d = 0.1, SNR_u = 30 dB, SNR_d = 33 dB, beta_u = beta_d = 1, theta_u = 0.02,
    theta_d = 0.04 [1/bit], W_0 = 1.5 MHz. Algorithm: N_p = 15, p_cr = 0.7, F_d = 0.5,
    N_m = 1000, n = 5, tol = 0.01. Section IV's base point: rho = 0.999, D_c,max = 0.1 s, r = 6.

    Assumptions where the paper is silent (MODEL.md section 3), each changeable:

    1. Quantization box X_U = (100, 60, 220), X_L = -X_U.
    2. gamma^2 exponential with mean beta.
    3. Theorem 1 read with the logarithm of the product.
    4. r bits per sample (``sensing.bits_per = "sample"``).
    5. DE box: gain entries in [-10, 10], W_u, W_d in (0, W_0].
    6. P1 solved once at the initial estimate.
    7. Delivered command index floor(D_c / T_d); loss when D_c > D_c,max.
    8. Saturating quantizer outside the box, with the saturated fraction reported.
    9. 1000 simulated steps, 500 seeded trials.

    Keyword overrides use ``section__key`` names, e.g. ``table2(control__rho=0.99)``.
    """
    s = 0.125
    sc = Scenario(
        plant=Plant(a=[[0, 1, 0], [0, 0, 1], [0, 0, -1 / s]], b=[[0], [0], [-1 / s]],
                    sample_time_s=0.1),
        weights=Weights(q=np.diag([10.0, 10.0, 1.0]), r=[[1.0]], p=np.diag([10.0, 10.0, 1.0])),
        control=ControlSpec(horizon=10, initial_state=[-100.0, 1.0, 1.0], rho=0.999),
        sensing=Sensing(box_lower=[-100.0, -60.0, -220.0], box_upper=[100.0, 60.0, 220.0],
                        bits=6, bits_per="sample"),
        uplink=LinkSpec(snr_db=30.0, beta=1.0, theta=0.02),
        downlink=LinkSpec(snr_db=33.0, beta=1.0, theta=0.04),
        network=Network(c_d=0.1, total_bandwidth_hz=1.5e6, d_max_s=0.1),
        de=DESettings(),
        simulation=SimulationSettings(),
        name="table2",
        assumptions=TABLE2_ASSUMPTIONS,
    )
    if overrides:
        sc = sc.with_overrides({k.replace("__", "."): v for k, v in overrides.items()})
    return sc


PRESETS = {"table2": table2}


def preset(name: str) -> Scenario:
    """A named preset (``"table2"``)."""
    if name not in PRESETS:
        raise ScenarioError(f"unknown preset {name!r}; known: {', '.join(PRESETS)}")
    return PRESETS[name]()
