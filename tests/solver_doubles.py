"""A SCIP that misreports, for the tests of what ``certify_p1`` does with a solver's claims
(it must trust only what it re-verifies)."""

from __future__ import annotations


def misreporting_scip(monkeypatch, *, status=None, dual_factor=1.0, sols=True, solve=True):
    """Every SCIP model that :mod:`csc_analysis.bounds.global_opt` builds reports
    ``status`` (None: its own), its dual bound times ``dual_factor``, no solutions where
    ``sols`` is False, and skips the search where ``solve`` is False."""
    from csc_analysis.bounds import global_opt as go

    real_build = go.build_model

    class Misreporting:
        def __init__(self, model):
            self._model = model

        def __getattr__(self, name):
            return getattr(self._model, name)

        def optimize(self):
            return self._model.optimize() if solve else None

        def getStatus(self):
            return status or self._model.getStatus()

        def getDualbound(self):
            return dual_factor * self._model.getDualbound()

        def getSols(self):
            return self._model.getSols() if sols else []

    def build(*a, **k):
        sm = real_build(*a, **k)
        sm.model = Misreporting(sm.model)
        return sm

    monkeypatch.setattr(go, "build_model", build)
