"""The paper's Section IV: its three experiments, the simulations, figures and claim verdicts.

* :mod:`.configs` -- the three experiments (D_c,max, rho, r) and their 15 configurations;
* :mod:`.design` -- the P1 design of a configuration (or its infeasibility) and the
  loss-aware LQ baseline;
* :mod:`.run` -- one configuration end to end (design, Monte Carlo under common random
  numbers, exact loss-only curves) and the resumable run of all of them (:mod:`.store`);
* :mod:`.figures` -- the three panels of Figs. ``Dc_sim``, ``Rho_sim``, ``R_sim`` plus the
  loss rate, PNG and SVG;
* :mod:`.claims` -- the explicit rules that turn results into verdicts on C1-C11;
* :mod:`.side_by_side` -- several designs of one scenario simulated together, each against
  its floor (:mod:`csc_analysis.simulate.floor`); figure in :mod:`csc_analysis.report.convergence`.
"""
