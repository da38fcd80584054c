"""Theorem 1 (``ECSingleQueue``): effective capacity of a Rayleigh block-fading link.

The instantaneous rate is ``R = W log2(1 + SNR gamma^2)`` (``Ri``) and the effective
capacity is ``C(theta) = -ln E[exp(-theta R)] / theta`` (``EC``) [bit/s]. With
``a = theta W / ln 2`` and ``x = 1 / (SNR beta)``, and ``gamma^2`` exponential with **mean**
``beta`` (the reading under which the printed argument ``1/(SNR beta)`` is right; the paper
calls beta the *rate*, which agrees only at beta = 1, the value of Table II):

.. math::

    E[e^{-\\theta R}] = E[(1 + \\mathrm{SNR}\\,\\gamma^2)^{-a}] = x e^{x} E_a(x),

so ``C = -(ln x + x + ln E_a(x)) / theta`` exactly (``expectationEC`` up to its misprint).
The paper then replaces ``E_a(x)`` by ``E_a(0) = 1/(a - 1)`` (valid only for ``a > 1``),
giving the closed forms below. See ``derivations/theorem1_effective_capacity.py`` and the
errata rows ``ECSingleQueue``, ``expectationEC``, ``gammaFunc``.

References
----------
Meng et al., "Communication, Sensing and Control integrated Closed-loop System", Theorem 1
and Appendix A. Wu, Negi, IEEE TWC 2(4), 2003 (effective capacity).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import DomainError
from ..validation import as_float_array, check_positive
from ..variants import check_variant

LN2 = float(np.log(2.0))


@dataclass(frozen=True)
class LinkParams:
    """Physical parameters of one link (fields may be arrays that broadcast).

    Attributes
    ----------
    theta : QoS exponent [1/bit] (``theta_i``).
    snr_linear : mean SNR, linear (convert dB once, at the scenario boundary).
    beta : mean of the fading power gamma^2 (Table II: 1).
    """

    theta: float | np.ndarray
    snr_linear: float | np.ndarray
    beta: float | np.ndarray = 1.0

    def checked(self, prefix: str = "") -> LinkParams:
        """Return a copy with every field validated as a positive finite array."""
        return LinkParams(
            theta=check_positive(f"{prefix}theta", self.theta, "1/bit"),
            snr_linear=check_positive(f"{prefix}snr_linear", self.snr_linear),
            beta=check_positive(f"{prefix}beta", self.beta),
        )


def snr_db_to_linear(snr_db: float | np.ndarray) -> np.ndarray:
    """Convert an SNR in dB to a linear power ratio: ``10 ** (snr_db / 10)``."""
    return 10.0 ** (as_float_array("snr_db", snr_db) / 10.0)


def bandwidth_exponent(bandwidth_hz, theta) -> np.ndarray:
    """``a = theta W / ln 2`` [dimensionless]: the exponent in ``E[(1+SNR g^2)^-a]``.

    A kernel-level helper: no checks (the callers have validated W [Hz] and theta [1/bit]).
    """
    return np.asarray(theta) * np.asarray(bandwidth_hz) / LN2


def _capacity_closed_form(bandwidth_hz, link: LinkParams, variant: str) -> np.ndarray:
    """Kernel of :func:`effective_capacity` for the closed forms (no checks; a > 1 assumed)."""
    theta = np.asarray(link.theta, dtype=float)
    sb = np.asarray(link.snr_linear, dtype=float) * np.asarray(link.beta, dtype=float)
    a = bandwidth_exponent(bandwidth_hz, theta)
    with np.errstate(invalid="ignore", divide="ignore"):
        log_term = np.log(sb) + np.log(a - 1.0)  # ln[(SNR beta)(a - 1)]
        if variant == "printed":
            # As typeset: (1/theta) ln(SNR beta)(W theta/ln2 - 1) - 1/(SNR beta), read (as the
            # last line of Appendix A implies) with the logarithm taken of the product.
            return log_term / theta - 1.0 / sb
        # derived: -x/theta, not -x (the 1/theta of expectationEC was dropped in print).
        return (log_term - 1.0 / sb) / theta


def _capacity_exact(bandwidth_hz, link: LinkParams) -> np.ndarray:
    """Kernel of the exact effective capacity (no approximation, any a > 0)."""
    from .special import log_rayleigh_attenuation

    theta = np.asarray(link.theta, dtype=float)
    x = 1.0 / (np.asarray(link.snr_linear, dtype=float) * np.asarray(link.beta, dtype=float))
    a = bandwidth_exponent(bandwidth_hz, theta)
    return -log_rayleigh_attenuation(a, x) / theta


def check_closed_form_domain(bandwidth_hz, link: LinkParams, name: str = "bandwidth_hz") -> None:
    """Raise :class:`DomainError` unless ``theta W / ln 2 > 1`` everywhere.

    The closed forms of Theorem 1 use ``E_a(0) = 1/(a-1)``, finite only for ``a > 1``.
    """
    a = bandwidth_exponent(bandwidth_hz, link.theta)
    bad = ~(a > 1.0)
    if np.any(bad):
        a_b = np.broadcast_to(a, bad.shape)[bad].ravel()[0]
        w_b = np.broadcast_to(np.asarray(bandwidth_hz, dtype=float), bad.shape)[bad].ravel()[0]
        raise DomainError(
            f"{name}: the closed form of Theorem 1 needs theta*W/ln2 > 1, i.e. "
            f"W > ln2/theta; got W = {w_b:g} Hz, theta*W/ln2 = {a_b:g}. "
            "Use variant='exact' below that bandwidth."
        )


def effective_capacity(bandwidth_hz, link: LinkParams, variant: str = "derived") -> np.ndarray:
    """Effective capacity ``C_i(theta_i, W_i, SNR_i, beta_i)`` of Theorem 1 [bit/s].

    .. math::

        \\text{printed:}\\; C = \\tfrac{1}{\\theta}\\ln\\!\\big[\\mathrm{SNR}\\beta(a-1)\\big]
            - \\tfrac{1}{\\mathrm{SNR}\\beta},\\qquad
        \\text{derived:}\\; C = \\tfrac{1}{\\theta}\\Big(\\ln\\!\\big[\\mathrm{SNR}\\beta(a-1)\\big]
            - \\tfrac{1}{\\mathrm{SNR}\\beta}\\Big),

    with ``a = theta W / ln 2`` (``ECSingleQueue``; derived from ``expectationEC`` and
    ``gammaFunc``); ``exact`` is ``-(1/theta) ln(x e^x E_a(x))``, ``x = 1/(SNR beta)``.

    Parameters
    ----------
    bandwidth_hz : bandwidth W_i [Hz], > 0 (array-like; broadcasts with ``link``).
    link : :class:`LinkParams` (theta [1/bit], linear SNR, mean fading power beta).
    variant : ``"printed"``, ``"derived"`` (default) or ``"exact"``.

    Raises
    ------
    DomainError
        For the closed forms when ``theta W / ln 2 <= 1`` (no NaN is returned).

    Examples
    --------
    Table II's uplink (30 dB, theta = 0.02 1/bit) at 1 MHz, exact, against the formula above
    evaluated by mpmath; the QoS exponent leaves a small part of the ergodic capacity, which
    bounds the effective capacity for every theta:

    >>> import math, mpmath
    >>> from csc_analysis.model.links import LinkParams, effective_capacity, ergodic_capacity
    >>> up = LinkParams(theta=0.02, snr_linear=1e3)
    >>> c = effective_capacity(1e6, up, variant="exact")
    >>> a, x = 0.02 * 1e6 / math.log(2), 1e-3
    >>> ref = -mpmath.log(x * mpmath.exp(x) * mpmath.expint(a, x)) / 0.02
    >>> math.isclose(float(c), float(ref), rel_tol=1e-12)
    True
    >>> bool(c < ergodic_capacity(1e6, up))
    True
    """
    check_variant(variant)
    w = check_positive("bandwidth_hz", bandwidth_hz, "Hz")
    link = link.checked()
    if variant == "exact":
        return _capacity_exact(w, link)
    check_closed_form_domain(w, link)
    return _capacity_closed_form(w, link, variant)


def service_rate(bandwidth_hz, link: LinkParams, variant: str = "derived") -> np.ndarray:
    """Service rate of the delay distribution ``mu_i = theta_i C_i`` [1/s] (Theorem 2).

    ``singleQueueDelay`` gives ``P(D_i > d) = exp(-d theta_i C_i)``, so ``D_i ~ Exp(mu_i)``.
    """
    c = effective_capacity(bandwidth_hz, link, variant)
    return np.asarray(link.theta, dtype=float) * c


def ergodic_capacity(bandwidth_hz, link: LinkParams) -> np.ndarray:
    """Ergodic (Shannon) capacity ``W E[log2(1 + SNR gamma^2)] = W e^x E_1(x) / ln 2`` [bit/s].

    The limit of the effective capacity as theta -> 0, and an upper bound for every theta
    (Jensen). ``x = 1/(SNR beta)``; ``e^x E_1(x) = exp(L(1, x)) / x`` with ``L`` of
    :mod:`.special`, finite at any SNR (``exp(x) * exp1(x)`` is inf * 0 below about -28 dB).
    """
    from .special import log_rayleigh_attenuation

    w = check_positive("bandwidth_hz", bandwidth_hz, "Hz")
    link = link.checked()
    x = 1.0 / (np.asarray(link.snr_linear) * np.asarray(link.beta))
    return w * np.exp(log_rayleigh_attenuation(1.0, x)) / (x * LN2)


# -- where the closed form is accurate: the variant "auto" (issue 21, item 1) ----------------

#: relative error of Theorem 1's derived closed form against the exact capacity above which
#: ``variant="auto"`` uses the exact capacity and a closed form asked for is warned about
CLOSED_FORM_TOLERANCE = 1e-3


def closed_form_error(bandwidth_hz, link: LinkParams, variant: str = "derived") -> np.ndarray:
    """Relative error ``|C_variant / C_exact - 1|`` of a closed form of Theorem 1 [1].

    The closed forms replace ``E_a(x)`` by ``E_a(0)`` (``x = 1/(SNR beta)``), so their error
    grows as the SNR falls (``-1/(theta SNR beta)`` is the first-order term; errata row
    ``ECSingleQueue``): at Table II's 30 dB about 6e-5, at -9 dB about 1 (the derived form
    gives 68 bit/s where the exact capacity is 465 at 3 MHz). ``inf`` where the closed form
    is not defined (``theta W / ln 2 <= 1``). ``variant`` ``"exact"`` gives 0.

    Examples
    --------
    The uplink of the issue's far loop, -9 dB at 3 MHz, against mpmath:

    >>> import math, mpmath
    >>> from csc_analysis.model.links import LinkParams, closed_form_error
    >>> snr = 10 ** (-0.9)
    >>> err = float(closed_form_error(3e6, LinkParams(theta=0.02, snr_linear=snr)))
    >>> a, x = 0.02 * 3e6 / math.log(2), 1 / snr
    >>> exact = -mpmath.log(x * mpmath.exp(x) * mpmath.expint(a, x)) / 0.02
    >>> derived = (math.log(snr * (a - 1)) - x) / 0.02
    >>> math.isclose(err, abs(derived / float(exact) - 1), rel_tol=1e-9)
    True
    >>> round(float(exact)), round(derived)
    (465, 68)
    """
    check_variant(variant)
    w = check_positive("bandwidth_hz", bandwidth_hz, "Hz")
    link = link.checked()
    exact = _capacity_exact(w, link)
    if variant == "exact":
        return np.zeros_like(exact)
    a = bandwidth_exponent(w, link.theta)
    with np.errstate(invalid="ignore", divide="ignore"):
        closed = _capacity_closed_form(np.where(a > 1.0, w, 1e9), link, variant)
        err = np.abs(closed / exact - 1.0)
    return np.where(np.broadcast_to(a, err.shape) > 1.0, err, np.inf)


@dataclass(frozen=True)
class VariantChoice:
    """The variant a request resolves to, and why (:func:`choose_variant`).

    Attributes
    ----------
    requested : what was asked for: ``"auto"``, ``"printed"``, ``"derived"`` or ``"exact"``.
    variant : what the model uses (never ``"auto"``).
    closed_form_error : the largest relative error of the closed form (the requested one, or
        the derived one for ``auto`` and ``exact``) against the exact capacity at the checked
        bandwidths [1].
    tolerance : :data:`CLOSED_FORM_TOLERANCE` unless given.
    where : which bandwidths were checked (for the messages).
    """

    requested: str
    variant: str
    closed_form_error: float
    tolerance: float
    where: str

    @property
    def warning(self) -> str | None:
        """One line for the user where the closed form is off by more than the tolerance
        (``None`` where it is not, or where the exact capacity is used as asked)."""
        if not self.closed_form_error > self.tolerance or self.requested == "exact":
            return None
        if self.requested != "auto" and np.isinf(self.closed_form_error):
            return None  # outside the closed form's domain: the model refuses it (DomainError)
        form = "derived" if self.requested == "auto" else self.requested
        if np.isinf(self.closed_form_error):
            head = (f"Theorem 1's {form} closed form is not defined at {self.where} "
                    f"(theta W / ln 2 <= 1)")
        else:
            head = (f"Theorem 1's {form} closed form is off by {self.closed_form_error:.2g} "
                    f"(relative) against the exact capacity at {self.where} (tolerance "
                    f"{self.tolerance:g})")
        if self.requested == "auto":
            return head + ": the exact capacity is used (--variant chooses)"
        return head + (f": the results rest on the {form} closed form as asked; --variant "
                       f"exact or auto uses the exact capacity")


def choose_variant(requested: str, checks, tolerance: float = CLOSED_FORM_TOLERANCE,
                   where: str = "the checked bandwidths") -> VariantChoice:
    """Resolve ``requested`` (a variant or ``"auto"``) against the closed form's accuracy.

    ``auto`` gives ``"derived"`` where Theorem 1's derived closed form is within
    ``tolerance`` of the exact capacity at every ``(bandwidth_hz, link)`` of ``checks``, and
    ``"exact"`` elsewhere; a named variant is kept (its error is reported, and warned about
    by :attr:`VariantChoice.warning` above the tolerance). Within the tolerance the derived
    form is kept so that the paper's scenario reproduces the paper's closed-form numbers.
    """
    from ..validation import check_choice
    from ..variants import REQUESTS

    check_choice("variant", requested, REQUESTS)
    tolerance = float(check_positive("tolerance", tolerance))
    form = "derived" if requested in ("auto", "exact") else requested
    err = 0.0
    for w, link in checks:
        e = np.asarray(closed_form_error(w, link, form), float)
        err = max(err, float(np.max(e)) if e.size else 0.0)
    if requested == "auto":
        variant = "exact" if err > tolerance else "derived"
    else:
        variant = requested
    return VariantChoice(requested, variant, err, tolerance, where)


def scenario_variant(scenarios, requested: str = "auto", w_u=None, w_d=None,
                     tolerance: float = CLOSED_FORM_TOLERANCE) -> VariantChoice:
    """:func:`choose_variant` for scenarios (objects with ``uplink.params``,
    ``downlink.params`` and ``network.total_bandwidth_hz``, e.g.
    :class:`csc_analysis.scenario.Scenario`; one or a sequence).

    The closed form is checked at the given bandwidths ``w_u``, ``w_d`` [Hz] (scalars or one
    per scenario) or, without them, at the even split ``W_0 / 2`` of each scenario (the
    error falls slowly with W: a factor of about 2 over three decades of bandwidth, so the
    split a design ends at changes it little; commands report the error at the design's own
    bandwidths as well).
    """
    scs = [scenarios] if hasattr(scenarios, "uplink") else list(scenarios)
    if not scs:
        raise ValueError("scenario_variant needs at least one scenario")
    stack = lambda f: np.array([f(s) for s in scs], float)  # noqa: E731
    half = stack(lambda s: s.network.total_bandwidth_hz) / 2.0
    where = "the even split W_0/2" if w_u is None and w_d is None else "the given bandwidths"
    w_u = half if w_u is None else np.broadcast_to(np.asarray(w_u, float), half.shape)
    w_d = half if w_d is None else np.broadcast_to(np.asarray(w_d, float), half.shape)
    checks = [(w_u, _stacked_link(scs, "uplink")), (w_d, _stacked_link(scs, "downlink"))]
    return choose_variant(requested, checks, tolerance, where)


def _stacked_link(scenarios, side: str) -> LinkParams:
    """One :class:`LinkParams` with a field array over the scenarios' ``side`` link."""
    links = [getattr(s, side).params for s in scenarios]
    return LinkParams(theta=np.array([lk.theta for lk in links], float),
                      snr_linear=np.array([lk.snr_linear for lk in links], float),
                      beta=np.array([lk.beta for lk in links], float))


def design_capacity_error(scenarios, w_u, w_d, variant: str = "derived") -> np.ndarray:
    """Per scenario, the larger of the two links' :func:`closed_form_error` at a design's
    bandwidths ``w_u``, ``w_d`` [Hz] (one per scenario) [1]: what the closed form
    ``variant`` would be off by at the design (reported beside every design of a sweep)."""
    scs = [scenarios] if hasattr(scenarios, "uplink") else list(scenarios)
    out = np.zeros(len(scs))
    for side, w in (("uplink", w_u), ("downlink", w_d)):
        out = np.fmax(out, closed_form_error(np.asarray(w, float), _stacked_link(scs, side),
                                             "derived" if variant == "exact" else variant))
    return out
