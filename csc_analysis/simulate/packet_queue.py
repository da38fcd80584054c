r"""Packet-level simulation of the uplink/downlink tandem under block Rayleigh fading.

What the paper models with effective capacity and a fixed QoS exponent (Theorems 1-3,
``ECSingleQueue``, ``singleQueueDelay``, ``epsilon_cResult``, ``arrivalRateLimit``), simulated
packet by packet:

* **Arrivals** (Assumption 1, ``arrivUplink``): one sensor packet every T_d [s], of
  ``payload + header`` bits; the payload is r bits per sample (as printed) or n r bits
  (``Sensing.bits_per = "component"``).
* **Links** (``Ri``): block fading with an explicit block length T_b [s]; in block j the
  server runs at ``R_j = W log2(1 + SNR gamma_j^2)`` [bit/s] with gamma_j^2 ~ Exp(mean beta)
  i.i.d. The paper's C in bit/s with one fading draw per unit time is T_b = 1 s.
* **Control center** (Assumption 2, ``lambdaD``): every uplink packet, when its last bit
  has arrived, becomes one downlink packet of ``c_d x payload + downlink header`` bits
  (processing time zero), so the downlink load is ``c_d`` times the uplink payload rate.
* Both queues are FIFO, work-conserving and have unlimited buffers; nothing is dropped,
  a packet is *lost* (for the loop) when its closed-loop delay exceeds D_c,max.

Method (exact for a fluid, bit-level FIFO server; no time stepping). Let ``S(t)`` be the
bits the server can serve in [0, t]: piecewise linear, slope R_j in block j. In the
"service clock" u = S(t) the server has unit rate, so the S-coordinate of packet k's
departure obeys the Lindley recursion ``E_k = max(E_{k-1}, S(a_k)) + b_k``, whose closed
form ``E_k = B_k + max_{j<=k}(S(a_j) - B_{j-1})`` (``B_k`` = cumulative bits) is one
cumulative maximum. The departure time is ``S^{-1}(E_k)``: the block is the block of
arrival for most packets, else found by a vectorised galloping search forward from it;
then linear interpolation. This is never earlier than ``a_k`` plus the packet's own
transmission time, and every row (replication) is independent. Packets are processed in
cache-sized column chunks carrying ``E`` across chunks (the speed comes from that; numba
is not needed). The downlink is the same computation with the uplink
departure times as arrivals.

Estimates carry confidence intervals by batch means (:func:`batch_ratio`): each
replication's post-warm-up packets are cut into consecutive batches, and the batch
totals of all replications are treated as independent.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy import stats

from ..errors import InvalidArgumentError
from ..model.links import LN2, LinkParams, effective_capacity, ergodic_capacity
from ..validation import (
    as_float_array,
    check_in_range,
    check_nonnegative,
    check_nonnegative_int,
    check_positive,
    check_positive_int,
)

Fading = Literal["rayleigh", "none"]
FADINGS: tuple[str, ...] = ("rayleigh", "none")

#: a block rate is never below this [bit/s] (gamma^2 = 0 exactly has probability 2^-53).
_MIN_RATE = 1e-300
#: how many times the fading horizon may be extended to let a backlogged queue drain.
_MAX_DOUBLINGS = 10
#: packets x rows processed at once by the kernel (sized for the CPU cache).
_CHUNK_ELEMENTS = 32_768
_MIN_CHUNK = 1024


# --------------------------------------------------------------------------- channel


@dataclass(frozen=True)
class BlockFadingChannel:
    """One link as the simulator serves it.

    Attributes
    ----------
    bandwidth_hz : W [Hz], > 0.
    snr_linear : mean SNR, linear, > 0.
    beta : mean of the fading power gamma^2, > 0 (Table II: 1).
    block_s : fading block length T_b [s], > 0 (the paper's unit-time draw: 1 s).
    fading : ``"rayleigh"`` (gamma^2 ~ Exp(mean beta) per block) or ``"none"``
        (constant rate ``W log2(1 + SNR beta)``, the D/D/1 reference).
    """

    bandwidth_hz: float
    snr_linear: float
    beta: float = 1.0
    block_s: float = 1.0
    fading: Fading = "rayleigh"

    def __post_init__(self) -> None:
        for name, unit in (("bandwidth_hz", "Hz"), ("snr_linear", ""), ("beta", ""),
                           ("block_s", "s")):
            object.__setattr__(self, name, float(check_positive(name, getattr(self, name),
                                                                unit)))
        if self.fading not in FADINGS:
            raise InvalidArgumentError(f"fading must be one of {', '.join(map(repr, FADINGS))},"
                                       f" got {self.fading!r}")

    def mean_rate_bps(self) -> float:
        """``E[R]`` [bit/s]: the ergodic capacity ``W e^x E_1(x) / ln 2`` (x = 1/(SNR beta)),
        the stability limit of the queue; ``W log2(1 + SNR beta)`` without fading."""
        if self.fading == "none":
            return self.bandwidth_hz * float(np.log1p(self.snr_linear * self.beta)) / LN2
        return float(ergodic_capacity(self.bandwidth_hz, LinkParams(1.0, self.snr_linear,
                                                                    self.beta)))

    def effective_capacity(self, theta, variant: str = "exact") -> np.ndarray:
        """Effective capacity of the simulated block channel [bit/s] (``EC``).

        With blocks of length T_b the service in a block is ``R T_b`` bits, so
        ``C(theta) = -ln E[exp(-theta R T_b)] / (theta T_b) = C_1(theta; W T_b) / T_b``,
        where ``C_1`` is Theorem 1's function (unit blocks) evaluated at bandwidth W T_b;
        at T_b = 1 s it is Theorem 1 unchanged. ``variant`` is passed to
        :func:`csc_analysis.model.links.effective_capacity` (the closed forms raise
        ``DomainError`` when ``theta W T_b / ln 2 <= 1``). Without fading C = R for all theta.
        """
        theta = check_positive("theta", theta, "1/bit")
        if self.fading == "none":
            return np.full_like(theta, self.mean_rate_bps())
        link = LinkParams(theta=theta, snr_linear=self.snr_linear, beta=self.beta)
        return effective_capacity(self.bandwidth_hz * self.block_s, link, variant) \
            / self.block_s

    def draw_rates(self, rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
        """Block rates ``R_j = W log2(1 + SNR gamma_j^2)`` [bit/s], i.i.d. over ``shape``."""
        if self.fading == "none":
            return np.full(shape, self.mean_rate_bps())
        g2 = rng.exponential(self.beta, size=shape)
        return np.maximum(self.bandwidth_hz * np.log1p(self.snr_linear * g2) / LN2, _MIN_RATE)


# --------------------------------------------------------------------------- FIFO kernel


def _service_clock(t, rates, cum, block_s):
    """``S(t)``: bits servable in [0, t] for each row, and the block of t (t >= 0)."""
    n_rows, m = rates.shape
    finite = np.isfinite(t)
    all_finite = bool(finite.all())
    tt = t if all_finite else np.where(finite, t, 0.0)
    j = np.minimum((tt * (1.0 / block_s)).astype(np.intp), m - 1)
    if not all_finite:
        j[~finite] = m - 1
    base = np.arange(n_rows)[:, None]
    start = np.take(cum, j + base * (m + 1))
    rate = np.take(rates, j + base * m)
    s = start + rate * (tt - j * block_s)
    if not all_finite:
        s[~finite] = np.inf
    return s, j


def _locate_blocks(cum, rows, lo, es, m):
    """Smallest block ``j > lo`` with ``es <= cum[row, j + 1]``, by galloping then bisection.

    The caller guarantees ``cum[row, lo + 1] < es <= cum[row, m]``. Steps 1, 2, 4, ...
    forward until the block is passed, then bisects the last step: about
    ``2 log2(distance)`` vectorised gathers over the late packets only.
    """
    lo = lo.copy()
    step = np.ones_like(lo)
    hi = np.minimum(lo + 1, m - 1)
    pending = es > cum[rows, hi + 1]
    while pending.any():
        p = np.nonzero(pending)[0]
        lo[p] = hi[p]
        step[p] *= 2
        hi[p] = np.minimum(lo[p] + step[p], m - 1)
        pending[p] = es[p] > cum[rows[p], hi[p] + 1]
    gap = hi - lo > 1  # now cum[lo + 1] < es <= cum[hi + 1]
    while gap.any():
        g = np.nonzero(gap)[0]
        mid = (lo[g] + hi[g]) // 2
        left = es[g] <= cum[rows[g], mid + 1]
        hi[g[left]] = mid[left]
        lo[g[~left]] = mid[~left]
        gap[g] = hi[g] - lo[g] > 1
    return hi


def _inverse_clock(e, j_guess, rates, cum, block_s):
    """``S^{-1}(e)`` per row: time at which the cumulative service reaches ``e`` bits.

    ``j_guess`` is a block known not to lie after the answer (the block of arrival). The
    answer is there for most packets; late ones are located by :func:`_locate_blocks`.
    Returns ``inf`` where ``e`` exceeds the drawn service.
    """
    n_rows, m = rates.shape
    base_c = np.arange(n_rows)[:, None] * (m + 1)
    j = j_guess
    covered = e <= cum[:, -1:]
    slow = (e > np.take(cum, np.minimum(j + 1, m) + base_c)) & covered
    any_slow = bool(slow.any())
    if any_slow:
        j = j.copy()
        rows, cols = np.nonzero(slow)
        j[rows, cols] = _locate_blocks(cum, rows, j[rows, cols], e[rows, cols], m)
    start = np.take(cum, j + base_c)
    rate = np.take(rates, j + np.arange(n_rows)[:, None] * m)
    with np.errstate(invalid="ignore"):
        t = (e - start) / rate
    t += j * block_s
    if any_slow or not covered.all():
        t[~covered] = np.inf
    return t


def _fifo_kernel(arrival_s, bits, rates, block_s):
    """Departure times, backlog seen at arrival (bits ahead, own packet excluded), and the
    largest unserved work at the end of the drawn blocks [bit] (0 if all were served).

    Packets are processed in column chunks that fit in cache, carrying the service-clock
    departure ``E`` of each row's last packet: within a chunk with local cumulative bits
    ``B'``, ``E_k = B'_k + max(E_prev, max_{j<=k}(S(a_j) - B'_{j-1}))``.
    """
    n_rows, k = arrival_s.shape
    cum = np.empty((n_rows, rates.shape[1] + 1))
    cum[:, 0] = 0.0
    np.cumsum(rates * block_s, axis=1, out=cum[:, 1:])
    dep = np.empty((n_rows, k))
    backlog = np.empty((n_rows, k))
    carry = np.full((n_rows, 1), -np.inf)
    width = max(_MIN_CHUNK, _CHUNK_ELEMENTS // n_rows)
    with np.errstate(invalid="ignore"):
        for c0 in range(0, k, width):
            cols = slice(c0, min(c0 + width, k))
            b = bits[:, cols]
            s_arr, j_arr = _service_clock(arrival_s[:, cols], rates, cum, block_s)
            b_cum = np.cumsum(b, axis=1)
            e = s_arr - b_cum
            e += b
            np.maximum.accumulate(e, axis=1, out=e)  # Lindley recursion in closed form
            np.maximum(e, carry, out=e)
            e += b_cum
            back = backlog[:, cols]  # work ahead when packet k arrives: E_{k-1} - S(a_k)
            back[:, :1] = carry - s_arr[:, :1]
            np.subtract(e[:, :-1], s_arr[:, 1:], out=back[:, 1:])
            np.maximum(back, 0.0, out=back)
            carry = e[:, -1:]
            dep[:, cols] = _inverse_clock(e, j_arr, rates, cum, block_s)
        deficit = carry[:, 0] - cum[:, -1]
    backlog[~np.isfinite(dep)] = np.inf
    finite = np.isfinite(deficit)
    short = float(np.max(deficit[finite])) if finite.any() else 0.0
    return dep, backlog, max(short, 0.0)


def fifo_departures(arrival_s, packet_bits, block_rates_bps, block_s: float
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Departure times of a FIFO bit-level server with piecewise-constant rate.

    Parameters
    ----------
    arrival_s : arrival times [s], shape (rows, K), non-decreasing along each row, >= 0.
    packet_bits : packet sizes [bit], > 0, broadcastable to (rows, K).
    block_rates_bps : server rate in each block [bit/s], shape (rows, M), >= 0.
    block_s : block length T_b [s].

    Returns
    -------
    (departure_s, backlog_bits) : the time the last bit of each packet leaves [s]
        (``inf`` if the drawn blocks cannot serve it), and the bits queued ahead of the
        packet when it arrives (the Lindley waiting work, in bits).
    """
    a = as_float_array("arrival_s", arrival_s)
    if a.ndim != 2:
        raise InvalidArgumentError(f"arrival_s must have shape (rows, K), got {a.shape}")
    a = check_nonnegative("arrival_s", a, "s")
    back = np.diff(a, axis=1) < 0
    if back.any():
        i, k = (int(j) for j in np.argwhere(back)[0])
        raise InvalidArgumentError(f"arrival_s must be non-decreasing along each row, got "
                                   f"arrival_s[{i}, {k + 1}] = {a[i, k + 1]:g} < "
                                   f"arrival_s[{i}, {k}] = {a[i, k]:g}")
    b = np.broadcast_to(check_positive("packet_bits", packet_bits, "bit"), a.shape)
    r = check_nonnegative("block_rates_bps", block_rates_bps, "bit/s")
    if r.ndim != 2 or r.shape[0] != a.shape[0]:
        raise InvalidArgumentError(f"block_rates_bps must have shape ({a.shape[0]}, M), "
                                   f"got {r.shape}")
    t_b = float(check_positive("block_s", block_s, "s"))
    dep, backlog, _ = _fifo_kernel(a, np.ascontiguousarray(b, dtype=float),
                                   np.maximum(r, _MIN_RATE), t_b)
    return dep, backlog


def serve(arrival_s: np.ndarray, bits: np.ndarray, channel: BlockFadingChannel,
          rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, int]:
    """Serve packets over a freshly drawn fading path, drawing more blocks while needed.

    Blocks cover the last arrival plus a margin at first; while some packet is still in the queue at
    the end of the drawn horizon, blocks for 1.5 x the unserved work at the mean rate are
    appended (at most doubling the horizon each time, at most ``_MAX_DOUBLINGS`` times;
    packets still unserved then get departure ``inf``). Returns
    ``(departure_s, backlog_bits, n_blocks)``. Inputs are trusted (see
    :func:`fifo_departures` for the checked entry point).
    """
    last = arrival_s[:, -1]
    horizon = float(last[np.isfinite(last)].max()) if np.isfinite(last).any() else 0.0
    mean_rate = channel.mean_rate_bps()
    # margin for the last packets: 10 transmissions at the mean rate, or 2% of the horizon
    margin = max(10.0 * float(np.max(bits[:, -1])) / mean_rate, 0.02 * horizon)
    m = int(np.ceil((horizon + margin) / channel.block_s)) + 2
    rates = channel.draw_rates(rng, (arrival_s.shape[0], m))
    mean_block_bits = mean_rate * channel.block_s
    for attempt in range(_MAX_DOUBLINGS + 1):
        dep, backlog, short = _fifo_kernel(arrival_s, bits, rates, channel.block_s)
        if short <= 0.0 or attempt == _MAX_DOUBLINGS:
            break  # all served, or give up: the rest keep departure inf
        # extend by the unserved work at the mean rate (x 1.5), at most doubling
        extra = min(rates.shape[1], int(1.5 * short / mean_block_bits) + 2)
        rates = np.concatenate([rates, channel.draw_rates(rng, (rates.shape[0], extra))],
                               axis=1)
    return dep, backlog, rates.shape[1]


# --------------------------------------------------------------------------- the tandem


@dataclass(frozen=True)
class TandemConfig:
    """The physical tandem: channels, traffic and the control center's rule.

    Attributes
    ----------
    uplink, downlink : :class:`BlockFadingChannel`.
    period_s : sensor period T_d [s] (one packet per period, ``arrivUplink``).
    payload_bits : sensing payload per packet [bit] (r, or n r per component).
    header_bits : uplink header per packet [bit], >= 0 (the paper: 0).
    c_d : downlink bits per uplink payload bit (``lambdaD``), > 0.
    downlink_header_bits : downlink header per packet [bit], >= 0.
    """

    uplink: BlockFadingChannel
    downlink: BlockFadingChannel
    period_s: float
    payload_bits: float
    header_bits: float = 0.0
    c_d: float = 0.1
    downlink_header_bits: float = 0.0

    def __post_init__(self) -> None:
        for name, unit in (("period_s", "s"), ("payload_bits", "bit"), ("c_d", "")):
            object.__setattr__(self, name, float(check_positive(name, getattr(self, name),
                                                                unit)))
        for name in ("header_bits", "downlink_header_bits"):
            object.__setattr__(self, name, float(check_nonnegative(name, getattr(self, name),
                                                                   "bit")))

    @property
    def uplink_packet_bits(self) -> float:
        return self.payload_bits + self.header_bits

    @property
    def downlink_packet_bits(self) -> float:
        return self.c_d * self.payload_bits + self.downlink_header_bits

    @property
    def uplink_load_bps(self) -> float:
        """Offered uplink load [bit/s] (``arrivUplink`` plus headers)."""
        return self.uplink_packet_bits / self.period_s

    @property
    def downlink_load_bps(self) -> float:
        """Downlink load [bit/s]: ``c_d`` times the uplink payload rate plus headers."""
        return self.downlink_packet_bits / self.period_s


@dataclass(frozen=True)
class QueueSimulationOptions:
    """How long and how often to simulate.

    Attributes
    ----------
    packets : sensor packets per replication K (before warm-up is discarded).
    replications : independent replications (rows of one array program).
    warmup_fraction : leading share of each replication's packets discarded, in [0, 0.9].
    batches : batches per replication for the batch-means intervals.
    confidence : confidence level of the intervals.
    seed : seed of the ``numpy.random.SeedSequence`` (uplink and downlink get children).
    """

    packets: int = 20_000
    replications: int = 8
    warmup_fraction: float = 0.1
    batches: int = 10
    confidence: float = 0.95
    seed: int = 20230101

    def __post_init__(self) -> None:
        object.__setattr__(self, "packets", check_positive_int("packets", self.packets))
        object.__setattr__(self, "replications",
                           check_positive_int("replications", self.replications))
        object.__setattr__(self, "batches", check_positive_int("batches", self.batches))
        object.__setattr__(self, "warmup_fraction", float(check_in_range(
            "warmup_fraction", self.warmup_fraction, 0.0, 0.9)))
        object.__setattr__(self, "confidence", float(check_in_range(
            "confidence", self.confidence, 0.0, 1.0, low_open=True, high_open=True)))
        if self.packets * (1 - self.warmup_fraction) < 2 * self.batches:
            raise InvalidArgumentError(f"packets must leave at least 2 packets per batch after "
                                       f"warm-up, got packets = {self.packets}, batches = "
                                       f"{self.batches}, warmup_fraction = "
                                       f"{self.warmup_fraction}")
        object.__setattr__(self, "seed", check_nonnegative_int("seed", self.seed))


@dataclass(frozen=True, eq=False)
class TandemTrace:
    """Per-packet times of one simulation, arrays of shape (rows, K) [s] / [bit].

    ``rows`` = loads x replications (row ``l * replications + i``). Warm-up is *not*
    removed here; :meth:`after_warmup` keeps the packets that count.
    """

    arrival_s: np.ndarray
    uplink_departure_s: np.ndarray
    downlink_departure_s: np.ndarray
    uplink_backlog_bits: np.ndarray
    downlink_backlog_bits: np.ndarray
    uplink_bits: np.ndarray
    downlink_bits: np.ndarray
    warmup: int
    replications: int
    blocks: tuple[int, int] = field(default=(0, 0))

    @property
    def uplink_delay_s(self) -> np.ndarray:
        return self.uplink_departure_s - self.arrival_s

    @property
    def downlink_delay_s(self) -> np.ndarray:
        return self.downlink_departure_s - self.uplink_departure_s

    @property
    def closed_loop_delay_s(self) -> np.ndarray:
        """``D_c = D_u + D_d`` of each packet [s] (``inf`` if not served in the horizon)."""
        return self.downlink_departure_s - self.arrival_s

    def after_warmup(self, values: np.ndarray) -> np.ndarray:
        return values[:, self.warmup:]


def simulate_tandem(config: TandemConfig,
                    options: QueueSimulationOptions = QueueSimulationOptions(),
                    payload_scale=None) -> TandemTrace:
    """Simulate the uplink/downlink tandem, all replications (and loads) at once.

    Parameters
    ----------
    config : the tandem (:class:`TandemConfig`).
    options : packets, replications, warm-up, seed (:class:`QueueSimulationOptions`).
    payload_scale : optional 1-D array of factors multiplying the payload, one load per
        entry (rows ``l * replications + i``); headers are not scaled. Used to find the
        largest sustainable rate. Every load uses the same fading paths (common random
        numbers), so loss is monotone in the load within a replication.

    Returns
    -------
    :class:`TandemTrace` (seeded: the same options give the same arrays).
    """
    scale = np.ones(1) if payload_scale is None else check_positive("payload_scale",
                                                                    payload_scale)
    scale = np.atleast_1d(scale).ravel()
    n_rep, k = options.replications, options.packets
    rows = scale.size * n_rep
    payload = np.repeat(scale, n_rep)[:, None] * config.payload_bits
    up_bits = np.broadcast_to(payload + config.header_bits, (rows, k))
    down_bits = np.broadcast_to(config.c_d * payload + config.downlink_header_bits, (rows, k))
    arrival = np.broadcast_to(np.arange(k) * config.period_s, (rows, k))
    seq_u, seq_d = np.random.SeedSequence(options.seed).spawn(2)
    # common random numbers: every load sees the replication's fading path
    dep_u, back_u, m_u = serve(arrival, up_bits, config.uplink,
                               _TiledGenerator(np.random.default_rng(seq_u), scale.size))
    dep_d, back_d, m_d = serve(dep_u, down_bits, config.downlink,
                               _TiledGenerator(np.random.default_rng(seq_d), scale.size))
    return TandemTrace(arrival_s=arrival, uplink_departure_s=dep_u, downlink_departure_s=dep_d,
                       uplink_backlog_bits=back_u, downlink_backlog_bits=back_d,
                       uplink_bits=up_bits, downlink_bits=down_bits,
                       warmup=round(options.warmup_fraction * k),
                       replications=n_rep, blocks=(m_u, m_d))


class _TiledGenerator:
    """Draws ``(replications, m)`` exponentials and tiles them over the loads."""

    def __init__(self, rng: np.random.Generator, loads: int) -> None:
        self._rng, self._loads = rng, loads

    def exponential(self, scale: float, size: tuple[int, int]) -> np.ndarray:
        rows, m = size
        draw = self._rng.exponential(scale, size=(rows // self._loads, m))
        return np.tile(draw, (self._loads, 1))


# --------------------------------------------------------------------------- statistics


@dataclass(frozen=True)
class Estimate:
    """A simulated quantity with its batch-means confidence interval.

    ``kind`` is always ``"estimate"``; ``note`` says how a degenerate interval was formed.
    """

    value: float
    ci_low: float
    ci_high: float
    stderr: float
    n_batches: int
    confidence: float
    kind: str = "estimate"
    note: str = ""

    def to_dict(self) -> dict:
        return {"estimate": self.value, "ci": [self.ci_low, self.ci_high],
                "stderr": self.stderr, "n_batches": self.n_batches,
                "confidence": self.confidence, "kind": self.kind, "note": self.note}


def batch_ratio(numerator: np.ndarray, denominator: np.ndarray | None, batches: int,
                confidence: float = 0.95, *, proportion: bool = False) -> Estimate:
    """Batch-means estimate of ``sum(numerator) / sum(denominator)`` with a t-interval.

    Each row is cut into ``batches`` consecutive batches of equal length (a remainder at
    the start is dropped); the batch sums of all rows are taken as independent, and the
    ratio's standard error comes from the delta method over batches. With
    ``denominator=None`` it is a plain mean. For a proportion with no event at all the
    interval is ``[0, 3/N]`` (rule of three, N counted packets, which assumes independence:
    said in ``note``).
    """
    batches = check_positive_int("batches", batches)
    num = np.asarray(numerator, dtype=float)
    den = np.ones_like(num) if denominator is None else np.asarray(denominator, dtype=float)
    length = num.shape[-1] // batches
    if length < 1:
        raise InvalidArgumentError(f"batches must be <= the packets per row "
                                   f"({num.shape[-1]}), got {batches}")
    cut = num.shape[-1] - length * batches
    nb = num[..., cut:].reshape(-1, batches, length).sum(axis=-1).ravel()
    db = den[..., cut:].reshape(-1, batches, length).sum(axis=-1).ravel()
    n = nb.size
    total_d = db.sum()
    if total_d <= 0:
        return Estimate(float("nan"), float("nan"), float("nan"), float("nan"), n, confidence,
                        note="no observation")
    value = float(nb.sum() / total_d)
    resid = nb - value * db
    se = float(np.sqrt(np.sum(resid**2) / (n * (n - 1))) * n / total_d) if n > 1 else np.inf
    if proportion and value == 0.0:
        return Estimate(0.0, 0.0, min(1.0, 3.0 / total_d), 0.0, n, confidence,
                        note="no event: rule-of-three upper bound 3/N (independence assumed)")
    q = float(stats.t.ppf(0.5 + confidence / 2, max(n - 1, 1)))
    lo, hi = value - q * se, value + q * se
    if proportion:
        lo, hi = max(lo, 0.0), min(hi, 1.0)
    return Estimate(value, lo, hi, se, n, confidence)


def exceedance(values: np.ndarray, threshold: float, batches: int,
               confidence: float = 0.95) -> Estimate:
    """``P(value > threshold)`` over the given packets, with its batch-means interval."""
    return batch_ratio((values > threshold).astype(float), None, batches, confidence,
                       proportion=True)


def busy_fraction(arrival_s: np.ndarray, departure_s: np.ndarray, period_s: float) -> np.ndarray:
    """Time share in which the server is busy, per row (the ``gamma`` of Wu and Negi).

    Packet k keeps the FIFO server busy for ``d_k - max(a_k, d_{k-1})`` (its own service),
    so the busy time is the sum of these; divided by the span of the arrivals K T_d.
    """
    prev = np.concatenate([np.zeros((departure_s.shape[0], 1)), departure_s[:, :-1]], axis=1)
    own = departure_s - np.maximum(arrival_s, prev)
    own = np.where(np.isfinite(own), own, 0.0)
    return own.sum(axis=1) / (arrival_s.shape[1] * period_s)
