"""Fixed step or tolerance under time-varying delays: steps and time at equal accuracy.

The paper's network (N = 3, Table I, 20 s) with a slowly varying sine delay
``T(t) = 0.5 + 0.2 sin(pi t)`` on every channel, and with seeded jitter (a new delay
drawn from [0.3, 0.7] s every 0.1 s, in order, one sequence per channel). For each
solver, the cheapest setting (RK4: the longest step; the adaptive solvers: the loosest
tolerance, ``rtol = atol``) whose error reaches each target, against RK4 at
dt = 0.125 ms (fourth order under both channels: ``tests/test_time_varying_order.py``),
max |q1 - reference| every 0.1 s::

    python benchmarks/time_varying.py     # about a minute with compiled kernels
"""

from __future__ import annotations

import time

import numpy as np

import flexsync as fs

T_END = 20.0
OUTPUTS = np.linspace(0.0, T_END, 201)
TARGETS = (1e-6, 1e-8)
STEPS = (0.02, 0.01, 5e-3, 2e-3, 1e-3, 5e-4, 2.5e-4)
TOLERANCES = (1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10, 1e-11)
SOLVERS = ("rk4", "bs32", "dp54", "ros34pw2")


def scenarios() -> dict:
    sine = fs.SineDelay(0.5, 0.2, 0.5)
    jitter = [
        fs.SwitchingDelay.jitter(minimum=0.3, spread=0.4, period=0.1, t_end=T_END, seed=k)
        for k in range(3)
    ]
    return {
        "sine delay": fs.paper_scenario(0.5, channels=[sine] * 3),
        "jitter": fs.paper_scenario(0.5, channels=jitter),
    }


def run(sc, solver: str, setting: float, repeats: int = 3):
    """The result and the best wall time [s] of ``repeats`` runs."""
    kw = dict(dt=setting) if solver == "rk4" else dict(rtol=setting, atol=setting)
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        res = fs.simulate(sc, t_end=T_END, times=OUTPUTS, solver=solver, record=("q1",), **kw)
        best = min(best, time.perf_counter() - start)
    return res, best


def main() -> None:
    print(f"{'case':<11} {'target':>7} {'solver':<9} {'setting':>9} {'error':>9} "
          f"{'steps':>7} {'rhs':>8} {'ms':>8}")  # fmt: skip
    for name, sc in scenarios().items():
        for solver in SOLVERS:  # compile (or load) every driver before timing
            run(sc, solver, 1e-3 if solver == "rk4" else 1e-6, repeats=1)
        ref = fs.simulate(sc, t_end=T_END, dt=1.25e-4, times=OUTPUTS).q1
        for target in TARGETS:
            for solver in SOLVERS:
                for setting in STEPS if solver == "rk4" else TOLERANCES:
                    res, wall = run(sc, solver, setting)
                    error = float(np.abs(res.q1 - ref).max())
                    if error <= target:
                        break
                else:
                    print(f"{name:<11} {target:>7.0e} {solver:<9} {'none reaches it':>9}")
                    continue
                print(f"{name:<11} {target:>7.0e} {solver:<9} {setting:>9.2g} {error:>9.1e} "
                      f"{res.stats['n_steps']:>7} {res.stats['n_rhs']:>8} "
                      f"{1e3 * wall:>8.1f}")  # fmt: skip


if __name__ == "__main__":
    main()
