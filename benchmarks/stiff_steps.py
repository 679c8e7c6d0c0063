"""Step counts of SciPy's explicit and implicit solvers on the paper experiment.

The paper experiment (N = 3, T = 0.5 s, 40 s) is stiff: the motor loop's roots lie
near -62 +- 70i, so explicit methods take steps set by stability. This script asks how
much an L-stable implicit method would save, using the independent SciPy method of
steps of ``peers/scipy_steps.py`` with Radau IIA (order 5) and BDF against RK45 and
DOP853, and prints the error against the tight reference, the accepted steps and the
right-hand-side evaluations (SciPy's finite-difference Jacobians included), Jacobians
and LU decompositions. A second table asks whether the restart at every multiple of
the delay (the method of steps starts a fresh integration there) is what costs: it
integrates once from ``T`` to the end, the delayed state taken from a tight DOP853
method of steps (rtol = atol = 1e-12)::

    python benchmarks/stiff_steps.py
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import cases  # noqa: E402
from benchmarks.peers.problems import check_params, edge_list, paper_problem  # noqa: E402
from benchmarks.peers.scipy_steps import NV, closed_loop_rhs, simulate_scipy  # noqa: E402

METHODS = ("RK45", "DOP853", "Radau", "BDF")
TOLERANCES = (1e-5, 1e-6, 1e-7, 1e-8)


def without_restarts(t_ref, q_ref, methods=("RK45", "Radau"), tolerances=(1e-5, 1e-6)):
    """Rows ``(method, tol, error, steps, nfev)`` of one integration over ``[0, T]`` and one
    over ``[T, 40]``, the delayed state read from a tight dense method of steps."""
    pb = paper_problem(0.5)
    n, T = len(pb["senders"]), pb["delay"]
    p = check_params(pb["params"], n)
    g = {k: float(pb["gains"].get(k, 0.0)) for k in ("lam1", "Kd1", "Kd2", "b1", "b2", "c_hat")}
    edges = edge_list(pb["senders"], T)
    rcv, snd = np.array([e[0] for e in edges]), np.array([e[1] for e in edges])
    x0 = np.zeros(NV * n)
    x0[0::NV] = x0[2::NV] = pb["q0"]

    def rhs(t, x, past):
        if past is None:
            return closed_loop_rhs(x, x0, False, p, g, rcv, snd)
        return closed_loop_rhs(x, past(t - T), True, p, g, rcv, snd)

    dense, x = [], x0
    for k in range(int(round(40.0 / T))):
        past = dense[-1] if dense else None
        sol = solve_ivp(rhs, (k * T, (k + 1) * T), x, "DOP853", rtol=1e-12, atol=1e-12,
                        dense_output=True, args=(past,))  # fmt: skip
        dense.append(sol.sol)
        x = sol.y[:, -1]

    def reference(t):
        return dense[min(int(t / T), len(dense) - 1)](t)

    rows = []
    for method in methods:
        for tol in tolerances:
            x, q, steps, nfev = x0, np.empty_like(q_ref), 0, 0
            for (a, b), past in (((0.0, T), None), ((T, 40.0), reference)):
                sol = solve_ivp(rhs, (a, b), x, method, rtol=tol, atol=tol, dense_output=True,
                                args=(past,))  # fmt: skip
                inside = (t_ref >= a) & (t_ref <= b)
                q[inside] = sol.sol(t_ref[inside])[0::NV].T
                steps, nfev, x = steps + len(sol.t) - 1, nfev + sol.nfev, sol.y[:, -1]
            rows.append((method, tol, float(np.abs(q - q_ref).max()), steps, nfev))
    return rows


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
    print("\nWithout restarts at the multiples of T (delayed state from a tight reference):\n")
    print("| method | tol | error rad | steps | right-hand sides |")
    print("|---|---|---|---|---|")
    for method, tol, err, steps, nfev in without_restarts(t_ref, q_ref):
        print(f"| {method} | {tol:g} | {err:.1e} | {steps} | {nfev} |")


if __name__ == "__main__":
    main()
