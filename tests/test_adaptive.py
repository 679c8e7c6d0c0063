"""Adaptive embedded pairs: convergence, order, landing on discontinuities, outputs."""

from pathlib import Path

import numpy as np
import pytest
from test_kernel import FIELDS, assert_close, random_network

import flexsync as fs
from flexsync.closedloop import ClosedLoop
from flexsync.solvers import adaptive
from flexsync.sweeps import load_sweep

REFERENCE = Path(__file__).parents[1] / "benchmarks" / "peers" / "paper_reference_q1.csv"
EXAMPLES = Path(fs.__file__).parent / "examples"


@pytest.fixture(scope="module")
def paper_reference():
    """q1 of the paper experiment (T = 0.5 s) every 0.5 s, jitcdde at 1e-11 (error
    about 4e-12 rad against an independent DOP853 method of steps)."""
    table = np.loadtxt(REFERENCE, delimiter=",")
    return table[:, 0], table[:, 7:10]


def paper_error(solver, tol, reference, **kw):
    t_ref, q_ref = reference
    res = fs.simulate(
        fs.paper_scenario(0.5), t_end=40.0, dt=0.5, solver=solver, rtol=tol, atol=tol, **kw
    )
    np.testing.assert_allclose(res.t, t_ref, atol=1e-12)
    return np.abs(res.q1[:, :, 0] - q_ref).max(), res


@pytest.mark.parametrize("solver", ["bs32", "dp54", "ros34pw2"])
def test_paper_experiment_converges_as_the_tolerance_tightens(solver, paper_reference):
    tols = (1e-5, 1e-7, 1e-9)
    errors = [paper_error(solver, tol, paper_reference)[0] for tol in tols]
    assert errors[0] > 10 * errors[1] > 100 * errors[2]
    assert all(err < 100 * tol for err, tol in zip(errors, tols, strict=True))
    assert errors[-1] < 1e-8


def test_tight_tolerance_reaches_the_reference(paper_reference):
    err, res = paper_error("dp54", 1e-11, paper_reference)
    assert err < 2e-11  # the reference itself is accurate to about 5e-12
    assert res.stats["solver"] == "dp54" and res.stats["n_steps"] > 0
    assert res.stats["rtol"] == 1e-11
    # Every evaluation accounted for: the first node, Hairer's trial Euler step, 6 new
    # stages per attempted step (FSAL), one per output after t = 0, and the right-hand
    # derivative where a step lands on the delay 0.5 s (measured: 4,009 steps, 9 rejected).
    st = res.stats
    assert st["n_rhs"] == 2 + 6 * (st["n_steps"] + st["n_rejected"]) + (res.t.size - 1) + 1
    assert 0 < st["n_rejected"] < 0.01 * st["n_steps"]


@pytest.mark.parametrize("method", adaptive.METHODS.values(), ids=lambda m: m.name)
def test_fixed_steps_show_the_order(method):
    """With the error control switched off (huge tolerances) and the step capped, the
    method runs at a fixed step: the fitted order is the method's (DP54: 4, the order of
    the cubic Hermite history of the transmitted jets; ROS34PW2: 3 with its matrix W
    frozen at t = 0)."""
    sc = fs.paper_scenario(0.5)
    cl = ClosedLoop.from_scenario(sc)
    t_end = 2.4
    times = adaptive.output_times(t_end, 0.1)
    ref = fs.simulate(sc, t_end=t_end, dt=1.25e-4, save_every=800)
    hs = np.array([0.01, 0.005, 0.0025])
    errors = []
    for h in hs:
        traj, _ = adaptive.integrate(
            cl, method, t_end=t_end, times=times, rtol=1e3, atol=1e3, max_step=h, first_step=h
        )
        errors.append(np.abs(traj[1][:, :, 0] - ref.q1).max())
    slope = np.polyfit(np.log(hs), np.log(errors), 1)[0]
    assert min(method.order, 4) - 0.3 <= slope <= method.order + 0.7, slope


def test_landing_on_the_discontinuities_matters(paper_reference):
    """Negative test: without landing on t = k T (discontinuity_order=0) the same
    tolerance gives a much larger error."""
    landed, _ = paper_error("dp54", 1e-6, paper_reference)
    straddled, _ = paper_error("dp54", 1e-6, paper_reference, discontinuity_order=0)
    assert straddled > 10 * landed


def test_adaptive_agrees_with_rk4_on_a_random_heterogeneous_network():
    """Twelve distinct delays (one channel without), two joints, the two-state
    controller: both pairs at 1e-11 (and ROS34PW2 at 1e-10) agree to 1e-10; RK4
    converges to them at fourth order (5.8e-5, 3.2e-6, 1.8e-7, 1.1e-8 in q1' for
    dt = 5, 2.5, 1.25, 0.625 ms)."""
    sc = random_network(4, n_joints=2, realisation="two_state")
    kw = dict(t_end=1.5, dt=6.25e-4, save_every=80)
    rk4 = fs.simulate(sc, **kw)
    bs, dp = (fs.simulate(sc, **kw, solver=s, rtol=1e-11, atol=1e-11) for s in ("bs32", "dp54"))
    assert_close(bs, dp, rel=1e-9)
    w = fs.simulate(sc, **kw, solver="ros34pw2", rtol=1e-10, atol=1e-10)
    assert_close(w, dp, rel=1e-9)
    assert_close(dp, rk4, rel=2e-7, fields=("q1", "dq1", "q2", "dq2", "u", "e1"))


def test_many_distinct_delays_lower_the_landing_order():
    """20 distinct delays over 4 s have 230 sums of up to two, 53,129 of up to five
    (DP54's order): by default DP54 lands on the first, in 60x fewer steps, within
    the tolerance of a tight reference (5.9e-10 against 8.9e-11 rad at 1e-8)."""
    rng = np.random.default_rng(3)
    sc = fs.ring_scenario(20, seed=0)
    sc = sc.replace(delays=rng.uniform(0.1, 0.3, sc.graph.n_edges))
    kw = dict(t_end=4.0, dt=0.1, solver="dp54")
    ref = fs.simulate(sc, **kw, rtol=1e-12, atol=1e-12, discontinuity_order=3)
    auto = fs.simulate(sc, **kw, rtol=1e-8, atol=1e-8)
    full = fs.simulate(sc, **kw, rtol=1e-8, atol=1e-8, discontinuity_order=5)
    assert (auto.stats["discontinuity_order"], full.stats["discontinuity_order"]) == (2, 5)
    assert auto.stats["n_steps"] < full.stats["n_steps"] / 20
    for res in (auto, full):
        assert np.abs(res.q1 - ref.q1).max() < 3e-9


@pytest.mark.parametrize("draw", [0, 75, 180])
def test_monte_carlo_networks_run_on_every_adaptive_solver(draw):
    """Draws of the bundled Monte Carlo (45, 57 and 73 distinct delays over 40 s):
    each adaptive solver at 1e-6 agrees with RK4 (dt = 1 ms) to 1e-6 rad. With the
    full order, draw 0 had 2.1 million breakpoints for DP54, two of them 2.7e-11 s
    apart, and DP54 gave up at t = 3.27 s. (Every 5th of the 500 draws: at most
    1.9e-7, 7.1e-7 and 4.6e-7 rad for bs32, dp54 and ros34pw2.)"""
    sc = load_sweep(EXAMPLES / "monte-carlo.toml").derive(draw).scenario
    rk4 = fs.simulate(sc, t_end=40.0, dt=1e-3, save_every=500)
    for solver in ("bs32", "dp54", "ros34pw2"):
        res = fs.simulate(sc, t_end=40.0, dt=0.5, solver=solver)
        assert res.stats["discontinuity_order"] <= 2
        assert np.abs(res.q1 - rk4.q1).max() < 1e-6, solver


@pytest.mark.parametrize("solver", ["bs32", "dp54", "ros34pw2"])
def test_breakpoints_closer_than_the_smallest_step_are_one(solver):
    """0.25 + 0.25 s lies 2e-11 s before the delay 0.5 + 2e-11 s, closer than the
    smallest step (4e-11 s over 40 s): the sum is dropped and the release kept (the
    run used to stop at t = 0.5 s, its step below the minimum)."""
    sc = fs.paper_scenario(0.5).replace(delays=[0.25, 0.5 + 2e-11, 0.7])
    res = fs.simulate(sc, t_end=40.0, dt=0.5, solver=solver, rtol=1e-8, atol=1e-8)
    rk4 = fs.simulate(sc, t_end=40.0, dt=1e-3, save_every=500)
    assert np.abs(res.q1 - rk4.q1).max() < 1e-8


def test_delays_closer_than_the_smallest_step_are_refused():
    sc = fs.paper_scenario(0.5).replace(delays=[0.5, 0.5 + 2e-11, 0.7])
    with pytest.raises(ValueError, match=r"delays 0\.5 s and 0\.50000000002 s differ by 2e-11 s"):
        fs.simulate(sc, t_end=40.0, dt=0.5, solver="dp54")
    # RK4 takes the 2e-11 s step (one node more than with both delays 0.5 s), and the
    # run stays within 1e-11 rad of that one (measured 2.7e-12 rad).
    res = fs.simulate(sc, t_end=1.0, dt=1e-3)
    merged = fs.simulate(sc.replace(delays=[0.5, 0.5, 0.7]), t_end=1.0, dt=1e-3)
    assert res.stats["n_steps"] == merged.stats["n_steps"] + 1
    assert np.abs(res.q1 - merged.q1).max() < 1e-11


@pytest.mark.parametrize("method", [adaptive.DP54, adaptive.ROS34PW2], ids=lambda m: m.name)
def test_parallel_build_agrees_with_the_serial_one(method):
    sc = random_network(5, n_joints=2)
    cl = ClosedLoop.from_scenario(sc)
    times = adaptive.output_times(0.4, 0.05)
    kw = dict(t_end=0.4, times=times, rtol=1e-6, atol=1e-6)
    serial, info_s = adaptive.integrate(cl, method, parallel=False, **kw)
    par, info_p = adaptive.integrate(cl, method, parallel=True, **kw)
    assert info_s["n_steps"] == info_p["n_steps"]
    np.testing.assert_allclose(par[1], serial[1], rtol=0, atol=1e-12)


def test_output_times_do_not_change_the_steps():
    sc = random_network(6, n_joints=1)
    fine = fs.simulate(sc, t_end=2.0, dt=0.01, solver="dp54")
    coarse = fs.simulate(sc, t_end=2.0, dt=0.01, save_every=25, solver="dp54")
    idx = np.searchsorted(fine.t, coarse.t)
    np.testing.assert_array_equal(fine.t[idx], coarse.t)
    assert fine.stats["n_steps"] == coarse.stats["n_steps"]
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(fine, name)[idx], getattr(coarse, name), name)


@pytest.mark.parametrize("solver", ["dp54", "ros34pw2"])
def test_without_delays_and_with_a_long_delay(solver):
    """Without delays every channel couples robots at the same time (for ros34pw2: its
    W folds that coupling into each robot's block); measured 7.9e-11 and 3.7e-10 rad
    for ros34pw2."""
    for delay, t_end in ((0.0, 5.0), (2.5, 6.0)):
        sc = fs.paper_scenario(delay)
        rk4 = fs.simulate(sc, t_end=t_end, dt=1e-3, save_every=100)
        res = fs.simulate(sc, t_end=t_end, dt=1e-3, save_every=100, solver=solver, rtol=1e-10,
                          atol=1e-10)  # fmt: skip
        assert np.abs(res.q1 - rk4.q1).max() < 1e-9


@pytest.mark.parametrize("solver", ["bs32", "ros34pw2"])
def test_divergence_names_time_and_agent(solver):
    """A bound just above the initial angles (0.4363 rad): the motors' first swing leaves
    it."""
    sc = fs.paper_scenario(0.5)
    with pytest.raises(fs.SimulationError, match=r"diverged at t = [\d.e-]+ s: robot \d"):
        fs.simulate(sc, t_end=5.0, dt=0.1, solver=solver, blowup=0.5)
    res = fs.simulate(sc, t_end=5.0, dt=0.1, solver=solver, blowup=0.5, throw=False)
    assert res.status == "diverged" and res.t[-1] < 5.0
    assert "dt too large" not in res.message  # the solver chose its steps


def test_a_solver_that_gives_up_says_so_and_blames_no_agent():
    from flexsync.simulate import _to_result
    from flexsync.solvers.grid import TimeGrid

    sc = fs.paper_scenario(0.5)
    cl = ClosedLoop.from_scenario(sc)
    times = adaptive.output_times(5.0, 0.1)
    traj, info = adaptive.integrate(
        cl, adaptive.BS32, t_end=5.0, times=times, rtol=1e-6, atol=1e-6, max_steps=40
    )
    assert info["message"] == "more than max_steps = 40 step attempts"
    assert traj[3] == "diverged" and 0.0 < traj[4] < 5.0 and traj[5] is None
    n_out = traj[0].size
    grid = TimeGrid(times=traj[0], jump=np.zeros(n_out, bool), record=np.arange(n_out), dt=0.1)
    res = _to_result(sc, cl, grid, traj, "bs32", 0.0)
    assert res.message == f"simulation stopped at t = {traj[4]:.6g} s, before t_end"
    assert "agent" not in res.message


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(rtol=-1.0), "rtol must be finite and >= 0"),
        (dict(atol=0.0), "atol must be finite and > 0"),
        (dict(rtol="x"), "rtol must be a number"),
        (dict(save_every=0), "save_every"),
        (dict(dt=-1.0), "dt"),
    ],
)
def test_bad_arguments_are_named(kw, match):
    with pytest.raises((ValueError, TypeError), match=match):
        fs.simulate(fs.paper_scenario(0.5), t_end=1.0, solver="dp54", **kw)


def test_the_adaptive_solvers_are_the_methods():
    from flexsync.simulate import ADAPTIVE, SOLVERS

    assert ADAPTIVE == tuple(adaptive.METHODS) and set(ADAPTIVE) < set(SOLVERS)


def test_pairs_know_their_order_and_tableau_identities():
    for m in adaptive.PAIRS.values():
        assert m.order > m.error_order
        np.testing.assert_allclose(m.A.sum(axis=1), m.c, atol=1e-14)  # row sums are nodes
        np.testing.assert_allclose(m.b.sum(), 1.0, atol=1e-14)
        np.testing.assert_allclose(m.e.sum(), 0.0, atol=1e-14)
        np.testing.assert_allclose(m.dense.sum(axis=1), m.b, atol=1e-14)  # theta = 1
        np.testing.assert_allclose(m.A[-1], m.b)  # FSAL


@pytest.mark.parametrize("solver", ["bs32", "dp54", "ros34pw2"])
def test_a_solver_that_gives_up_names_where_the_error_is_largest(solver):
    # only robot 1's motor loop is made stiff: the step control must point at it
    sc = fs.paper_scenario(0.5, kd2=[0.5, 1e9, 0.5])
    res = fs.simulate(sc, t_end=1.0, solver=solver, throw=False)
    assert res.status == "diverged"
    assert res.message.startswith("simulation stopped at t = ")
    assert "step size fell below its minimum" in res.message
    # robot 2 (index 1) is the stiff one; people count robots from 1
    assert res.message.endswith("the error estimate is largest at robot 2, joint 1, dq2)")
