"""The variant option shared by every closed form.

``"printed"``  the formula exactly as typeset in the paper (to reproduce its numbers);
``"derived"``  what re-derivation from the paper's own premises gives (``derivations/``);
``"exact"``    no approximation at all (only where the paper approximates, e.g. Theorem 1).

Where the workbench goes beyond the paper's scenario (other SNRs, sweeps, fleets), a user may
also ask for ``"auto"``: Theorem 1's derived closed form where it is within
:data:`~csc_analysis.model.links.CLOSED_FORM_TOLERANCE` of the exact capacity, the exact
capacity elsewhere (:func:`csc_analysis.model.links.choose_variant` resolves it; the model's
functions only ever see one of the three variants).
"""

from __future__ import annotations

from typing import Literal

from .validation import check_choice

Variant = Literal["printed", "derived", "exact"]
ClosedFormVariant = Literal["printed", "derived"]

VARIANTS: tuple[str, ...] = ("printed", "derived", "exact")
CLOSED_FORM_VARIANTS: tuple[str, ...] = ("printed", "derived")
#: what the command line and the sweep accept: a variant, or "auto" (resolved per scenario)
REQUESTS: tuple[str, ...] = ("auto", *VARIANTS)


def check_variant(value: str, allowed: tuple[str, ...] = VARIANTS) -> str:
    """Return ``value`` if it names an allowed variant, else raise a clear error."""
    return check_choice("variant", value, allowed)


def closed_form(variant: str) -> str:
    """The closed-form variant to use for results that have no ``exact`` form.

    ``exact`` maps to ``derived``: where the paper does not approximate, the derived closed
    form is already exact.
    """
    check_variant(variant)
    return "derived" if variant == "exact" else variant
