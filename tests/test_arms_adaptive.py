"""Arms on the adaptive solvers (bs32, dp54, ros34pw2): the arms' parts
(flexsync.solvers.armkernel) in the drivers of the explicit pairs and the W-method,
against the compiled RK4 (itself the NumPy reference to the last bit,
tests/test_armkernel.py).

Each driver compiles once per machine (about 30 s each on the CI machine).
"""

import re

import numpy as np
import pytest
from test_armkernel import BASELINES, every_channel_kind, network

import flexsync as fs
from flexsync.armloop import ArmLoop
from flexsync.solvers import adaptive

SOLVERS = ["bs32", "dp54", "ros34pw2"]


@pytest.fixture(scope="module")
def demo():
    """The six-arm demonstration network over 4 s and its RK4 run at dt = 0.25 ms."""
    sc = fs.arm_scenario(model_error=0.2, lam1=1.5)
    return sc, fs.simulate(sc, t_end=4.0, dt=2.5e-4, save_every=40)


@pytest.mark.parametrize("solver", SOLVERS)
def test_the_six_arm_demo_meets_the_tolerance(demo, solver):
    """At rtol = atol = 1e-6 every adaptive solver stays within 1e-6 rad of RK4 at
    dt = 0.25 ms. Measured over these 4 s: bs32 1.3e-7, dp54 1.2e-7, ros34pw2 2.6e-7 rad
    (torques within 4.9e-5 of their largest); over the demo's 12 s
    (benchmarks/arms_cases.py) 1.3e-7, 4.5e-7 and 1.0e-6."""
    sc, rk4 = demo
    res = fs.simulate(sc, t_end=4.0, dt=1e-2, solver=solver, rtol=1e-6, atol=1e-6)
    assert res.ok and res.stats["solver"] == solver
    np.testing.assert_array_equal(res.t, rk4.t)
    assert np.abs(res.q1 - rk4.q1).max() < 1e-6
    assert np.abs(res.q1 - rk4.q1).max() > 1e-9  # not RK4's own numbers
    assert np.abs(res.u - rk4.u).max() < 2e-4 * np.abs(rk4.u).max()


@pytest.mark.parametrize("solver", ["dp54", "ros34pw2"])
@pytest.mark.parametrize("law", ["paper", "pd"])
def test_arms_over_every_channel_kind(solver, law):
    """Arms (two joints, the paper's law and MotorPD, which sends motor angles) over
    time-varying, sampled and lossy channels and one without delay: the adaptive
    solvers land on every jump of what the channels deliver and converge to RK4 at
    dt = 0.25 ms (itself 2.6e-9 rad from the limit: the solvers at 1e-10 agree to that
    with RK4, and RK4 at 1 ms is 8.8e-7 off). Measured at 1e-6 and 1e-8, the paper's
    law: dp54 1.4e-7, 5.1e-9, ros34pw2 1.3e-7, 3.9e-9 rad; MotorPD: dp54 6.8e-8,
    4.0e-9, ros34pw2 2.0e-7, 3.8e-9."""
    sc = every_channel_kind(network(2, True))
    if law != "paper":
        sc = sc.replace(controller=BASELINES[law])
    rk4 = fs.simulate(sc, t_end=1.0, dt=2.5e-4, save_every=40)
    assert np.abs(rk4.e1).max() > 0.05
    errors = [
        np.abs(fs.simulate(sc, t_end=1.0, dt=1e-2, solver=solver, rtol=tol, atol=tol).q1
               - rk4.q1).max()
        for tol in (1e-6, 1e-8)
    ]  # fmt: skip
    assert errors[0] < 5e-7 and errors[1] < 2e-8, errors


@pytest.mark.parametrize("method", [adaptive.DP54, adaptive.ROS34PW2], ids=lambda m: m.name)
def test_parallel_build_agrees_with_the_serial_one(method):
    """Blocks of arms on numba's threads take the serial build's steps."""
    loop = ArmLoop.from_scenario(network(2, True, n_agents=5))
    kw = dict(t_end=0.4, times=adaptive.output_times(0.4, 0.05), rtol=1e-6, atol=1e-6)
    serial, info_s = adaptive.integrate(loop, method, parallel=False, **kw)
    par, info_p = adaptive.integrate(loop, method, parallel=True, **kw)
    assert info_s["n_steps"] == info_p["n_steps"]
    np.testing.assert_allclose(par[1], serial[1], rtol=0, atol=1e-12)


@pytest.mark.parametrize("solver", ["dp54", "ros34pw2"])
def test_divergence_names_the_arm_and_joint(solver):
    """A run leaving a bound stops where RK4's does: the same arm, joint and state, in
    the same step of RK4's (measured: RK4 at 6 ms, dp54 at 5.63 ms, ros34pw2 at 5.75
    ms)."""
    sc = network(3, False, seed=5)
    rk4 = fs.simulate(sc, t_end=1.0, dt=1e-3, blowup=8.0, throw=False)
    res = fs.simulate(sc, t_end=1.0, dt=1e-2, solver=solver, blowup=8.0, throw=False)
    assert not rk4.ok and not res.ok
    pattern = r"diverged at t = (\S+) s: (.+) left the bound"
    (t_rk4, where_rk4), (t_res, where) = (re.search(pattern, r.message).groups()
                                          for r in (rk4, res))  # fmt: skip
    assert where == where_rk4 and where.startswith("robot ")
    assert float(t_rk4) - 1e-3 < float(t_res) <= float(t_rk4)
