"""Step counts of SciPy's explicit and implicit solvers on the paper experiment.

The paper experiment (N = 3, T = 0.5 s, 40 s) is stiff: the motor loop's roots lie
near -62 +- 70i, so explicit methods take steps set by stability. This script asks how
much an L-stable implicit method would save, using the independent SciPy method of
steps of ``peers/scipy_steps.py`` with Radau IIA (order 5) and BDF against RK45 and
DOP853, and prints the error against the tight reference, the accepted steps and the
right-hand-side evaluations (SciPy's finite-difference Jacobians included), Jacobians
and LU decompositions::

    python benchmarks/stiff_steps.py
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import cases  # noqa: E402
from benchmarks.peers.problems import paper_problem  # noqa: E402
from benchmarks.peers.scipy_steps import simulate_scipy  # noqa: E402

METHODS = ("RK45", "DOP853", "Radau", "BDF")
TOLERANCES = (1e-5, 1e-6, 1e-7, 1e-8)


def main() -> None:
    t_ref, q_ref = cases.paper_reference(0.5)
    pb = paper_problem(0.5)
    del pb["t_end"]
    print("| method | tol | error rad | steps | right-hand sides | Jacobians | LU |")
    print("|---|---|---|---|---|---|---|")
    for method in METHODS:
        for tol in TOLERANCES:
            out = simulate_scipy(**pb, t_end=40.0, times=t_ref, rtol=tol, atol=tol, method=method)
            err = float(np.abs(out["q1"] - q_ref).max())
            print(
                f"| {method} | {tol:g} | {err:.1e} | {out['n_steps']} | {out['nfev']} "
                f"| {out['njev']} | {out['nlu']} |"
            )


if __name__ == "__main__":
    main()
