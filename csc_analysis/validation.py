"""Boundary checks shared by every public function.

Each check returns the value converted (to float or to a float array) and raises
:class:`~csc_analysis.errors.InvalidArgumentError` (a ``ValueError``) whose message names the
argument, the allowed range and the value received. Internal kernels do not re-check.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np

from .errors import DimensionError, InvalidArgumentError


def _describe(value: Any) -> str:
    arr = np.asarray(value)
    if arr.ndim == 0:
        return repr(arr.item())
    flat = arr.ravel()
    if flat.size <= 6:
        return np.array2string(arr, precision=6, separator=", ")
    return f"array of shape {arr.shape}"


def _first_bad(arr: np.ndarray, bad: np.ndarray) -> str:
    if arr.ndim == 0:
        return repr(arr.item())
    idx = np.unravel_index(int(np.flatnonzero(bad)[0]), arr.shape)
    return f"{arr[idx].item()!r} at index {tuple(int(i) for i in idx)}"


def as_float_array(name: str, value: Any) -> np.ndarray:
    """Convert ``value`` to a float64 array, rejecting non-numeric and non-finite input."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidArgumentError(
            f"{name} must be a real number or array of real numbers, got {value!r}"
        ) from exc
    bad = ~np.isfinite(arr)
    if bad.any():
        raise InvalidArgumentError(
            f"{name} must be finite, got {_first_bad(arr, bad)}"
        )
    return arr


def check_positive(name: str, value: Any, unit: str = "") -> np.ndarray:
    """``value > 0`` element-wise and finite."""
    arr = as_float_array(name, value)
    bad = arr <= 0
    if bad.any():
        u = f" {unit}" if unit else ""
        raise InvalidArgumentError(
            f"{name} must be > 0{u}, got {_first_bad(arr, bad)}"
        )
    return arr


def check_nonnegative(name: str, value: Any, unit: str = "") -> np.ndarray:
    """``value >= 0`` element-wise and finite."""
    arr = as_float_array(name, value)
    bad = arr < 0
    if bad.any():
        u = f" {unit}" if unit else ""
        raise InvalidArgumentError(
            f"{name} must be >= 0{u}, got {_first_bad(arr, bad)}"
        )
    return arr


def check_in_range(
    name: str,
    value: Any,
    low: float,
    high: float,
    *,
    low_open: bool = False,
    high_open: bool = False,
) -> np.ndarray:
    """``low <= value <= high`` (bounds open if asked) element-wise."""
    arr = as_float_array(name, value)
    below = arr <= low if low_open else arr < low
    above = arr >= high if high_open else arr > high
    bad = below | above
    if bad.any():
        lb = "(" if low_open else "["
        hb = ")" if high_open else "]"
        raise InvalidArgumentError(
            f"{name} must lie in {lb}{low:g}, {high:g}{hb}, got {_first_bad(arr, bad)}"
        )
    return arr


def check_probability(name: str, value: Any) -> np.ndarray:
    """A probability in [0, 1]."""
    return check_in_range(name, value, 0.0, 1.0)


def check_tolerance(name: str, value: Any, high: float = 1.0) -> float:
    """A relative tolerance in the open interval (0, ``high``), default (0, 1).

    A tolerance of 0 can never be met and one of ``high`` or more is met before any work is
    done: both are refused rather than silently accepted.
    """
    return float(check_in_range(name, value, 0.0, high, low_open=True, high_open=True))


def check_positive_int(name: str, value: Any) -> int:
    """A positive integer (bool is refused; 6.0 is accepted as 6, 6.5 is not)."""
    if isinstance(value, bool):
        raise InvalidArgumentError(f"{name} must be a positive integer, got {value!r}")
    try:
        f = float(value)
    except (TypeError, ValueError) as exc:
        raise InvalidArgumentError(f"{name} must be a positive integer, got {value!r}") from exc
    if not np.isfinite(f) or f != int(f) or f < 1:
        raise InvalidArgumentError(f"{name} must be a positive integer, got {value!r}")
    return int(f)


def check_nonnegative_int(name: str, value: Any) -> int:
    """An integer >= 0 given as an ``int`` (seeds, counts, indices): bool and float refused."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
        raise InvalidArgumentError(f"{name} must be a non-negative integer, got {value!r}")
    return int(value)


def check_choice(name: str, value: Any, choices: Iterable[str]) -> str:
    """One of a fixed set of option strings."""
    choices = tuple(choices)
    if value not in choices:
        raise InvalidArgumentError(
            f"{name} must be one of {', '.join(repr(c) for c in choices)}, got {value!r}"
        )
    return value


def check_matrix(name: str, value: Any, shape: tuple[int | None, int | None]) -> np.ndarray:
    """A finite 2-D float array with the given shape (``None`` leaves a dimension free)."""
    arr = as_float_array(name, value)
    if arr.ndim == 1 and shape[1] == 1:
        arr = arr.reshape(-1, 1)
    if arr.ndim != 2 or any(
            s is not None and s != d for s, d in zip(shape, arr.shape, strict=True)):
        want = "(" + ", ".join("any" if s is None else str(s) for s in shape) + ")"
        raise DimensionError(f"{name}: expected shape {want} but found {arr.shape}")
    return arr


def check_square(name: str, value: Any, n: int | None = None) -> np.ndarray:
    """A square matrix, of size ``n`` when given."""
    arr = as_float_array(name, value)
    if arr.ndim != 2 or arr.shape[0] != arr.shape[1] or (n is not None and arr.shape[0] != n):
        want = f"({n}, {n})" if n is not None else "(n, n)"
        raise DimensionError(f"{name}: expected a square matrix of shape {want} but found "
                             f"{arr.shape}")
    return arr


def check_symmetric_psd(name: str, value: Any, n: int | None = None, *, definite: bool = False,
                        tol: float = 1e-10) -> np.ndarray:
    """A symmetric positive semidefinite (or definite) matrix."""
    arr = check_square(name, value, n)
    scale = max(1.0, float(np.max(np.abs(arr))))
    if not np.allclose(arr, arr.T, atol=tol * scale, rtol=0):
        raise InvalidArgumentError(f"{name} must be symmetric, got {_describe(arr)}")
    eig = np.linalg.eigvalsh(0.5 * (arr + arr.T))
    lo = float(eig.min())
    if definite and lo <= tol * scale:
        raise InvalidArgumentError(
            f"{name} must be symmetric positive definite, got smallest eigenvalue {lo:g}"
        )
    if lo < -tol * scale:
        raise InvalidArgumentError(
            f"{name} must be symmetric positive semidefinite, got smallest eigenvalue {lo:g}"
        )
    return arr


def check_vector(name: str, value: Any, n: int | None = None) -> np.ndarray:
    """A finite 1-D float array (length ``n`` when given)."""
    arr = as_float_array(name, value)
    if arr.ndim != 1 or (n is not None and arr.shape[0] != n):
        want = f"({n},)" if n is not None else "(n,)"
        raise DimensionError(f"{name}: expected shape {want} but found {arr.shape}")
    return arr
