"""Round trips of the fleet's price searches on Dask (latency-bound, not compute-bound).

Measures, in one run on a local 2-worker cluster of threads (the tests' set-up; a remote
scheduler adds network latency to every round trip, so the ratios matter more there):

* the latency of one reduction over three chunks: a ``client.submit`` per chunk (the old
  :meth:`~csc_analysis.fleet.distributed.Executor.map_on`) against one ``client.map``
  (the current one);
* ``solve_fleet`` of ``random_fleet(5, 11)`` in chunks of 2, in-process and on the cluster,
  with the dual's maximiser probing 1 price per reduction (bisection) and
  :data:`~csc_analysis.fleet.allocate.DUAL_PROBES` (the default): the number of reductions
  of each kind and the wall time.

Run: ``OMP_NUM_THREADS=1 PYTHONPATH=. python benchmarks/bench_dask_rounds.py``
"""

from __future__ import annotations

import collections
import time

import csc_analysis.fleet.allocate as allocate
from csc_analysis.fleet import SolveOptions, random_fleet, solve_fleet
from csc_analysis.fleet.distributed import Executor


def _echo(h, x):
    return (h, x)


def main() -> None:
    fleet = random_fleet(5, 11)
    opt = SolveOptions(chunk=2, points=16, loss_points=128, refine=((8, 1.25),))
    solve_fleet(fleet, baselines=False, options=opt)  # compile, caches
    with Executor(workers=2, processes=False) as ex:
        c, hs = ex.client, ex.put([1, 2, 3])
        ways = {"submit per chunk": lambda: c.gather(
                    [c.submit(_echo, h, 0.1, pure=False) for h in hs]),
                "one client.map (current)": lambda: ex.map_on(_echo, hs, 0.1)}
        for name, fn in ways.items():
            for _ in range(5):
                fn()
            t0 = time.perf_counter()
            for _ in range(200):
                fn()
            print(f"reduction over 3 chunks, {name}: {(time.perf_counter() - t0) * 5:.1f} ms")
        default = allocate.maximise_dual.__defaults__
        for probes in (1, allocate.DUAL_PROBES):
            allocate.maximise_dual.__defaults__ = (default[0], probes)
            t0 = time.perf_counter()
            local = solve_fleet(fleet, baselines=False, options=opt)
            t_local = time.perf_counter() - t0
            ex.gathered.clear()
            t0 = time.perf_counter()
            res = solve_fleet(fleet, baselines=False, options=opt, _executor=ex)
            t_dask = time.perf_counter() - t0
            kinds = collections.Counter(ex.gathered)
            print(f"probes {probes}: in-process {t_local:.2f} s, Dask {t_dask:.2f} s, "
                  f"{sum(kinds.values())} reductions ({kinds['chunk_duals']} of the dual), "
                  f"gap {res.allocation.gap:.3g} (in-process {local.allocation.gap:.3g})")
        allocate.maximise_dual.__defaults__ = default


if __name__ == "__main__":
    main()
