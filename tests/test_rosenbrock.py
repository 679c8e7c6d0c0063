"""The Rosenbrock-W method: its order for any matrix W, and stiff joints."""

from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import flexsync as fs
from flexsync import files
from flexsync.solvers.rosenbrock import ROS34PW2, WMethod


def w_steps(method: WMethod, L, W, forcing, x0, t_end, n):
    """``n`` fixed steps of ``method`` on ``x' = L x + forcing(t)`` with matrix ``W``,
    written from the method's transformed form: the solution and the embedded one."""
    h = t_end / n
    x = x0.copy()
    embedded = x0.copy()
    G = np.eye(x0.size) / (h * method.gamma) - W
    for k in range(n):
        t = k * h
        U = []
        for i in range(method.stages):
            y = x + sum((method.a[i, j] * U[j] for j in range(i)), np.zeros_like(x))
            rhs = L @ y + forcing(t + method.alpha[i] * h)
            rhs += sum((method.c[i, j] / h * U[j] for j in range(i)), np.zeros_like(x))
            U.append(np.linalg.solve(G, rhs))
        step = sum(m * u for m, u in zip(method.m, U, strict=True))
        embedded = x + step - sum(e * u for e, u in zip(method.e, U, strict=True))
        x = x + step
    return x, embedded


@pytest.mark.parametrize("which", ["exact", "perturbed", "zero"])
def test_the_method_has_its_order_whatever_the_matrix(which):
    """A W-method keeps its order with any W: the exact Jacobian, a perturbed one, or
    none at all (then it is an explicit method); on a non-autonomous problem, whose
    t-derivative the method does not use. Fitted orders: 3 for the solution, 2 for the
    embedded one (one step, from the error after n steps of the global order)."""
    rng = np.random.default_rng(1)
    L = np.array([[0.0, 1.0], [-4.0, -0.5]])
    W = {"exact": L, "perturbed": L + rng.normal(0, 1.0, (2, 2)), "zero": 0 * L}[which]
    v = np.array([0.3, -1.0])

    def forcing(t):
        return np.sin(3 * t) * v

    x0 = np.array([1.0, 0.0])
    exact = solve_ivp(lambda t, x: L @ x + forcing(t), (0, 1.0), x0, rtol=1e-13, atol=1e-13,
                      method="DOP853").y[:, -1]  # fmt: skip
    ns = np.array([20, 40, 80, 160])
    errs = [np.abs(w_steps(ROS34PW2, L, W, forcing, x0, 1.0, n)[0] - exact).max() for n in ns]
    slope = -np.polyfit(np.log(ns), np.log(errs), 1)[0]
    assert 2.8 < slope < 3.3, (which, slope, errs)
    # local error of the embedded solution from one step of size 1 / n
    local = [np.abs(np.subtract(*w_steps(ROS34PW2, L, W, forcing, x0, 1.0 / n, 1))).max()
             for n in ns]  # fmt: skip
    local_slope = -np.polyfit(np.log(ns), np.log(local), 1)[0]
    assert 2.8 < local_slope < 3.3, (which, local_slope)  # error estimate ~ h^(2 + 1)


def test_tableau_from_the_published_form():
    m = ROS34PW2
    assert (m.order, m.error_order, m.stages, m.rhs_per_step) == (3, 2, 4, 4)
    np.testing.assert_allclose(m.alpha, [0.0, 0.87173304301691801, 0.73158, 1.0], atol=1e-5)
    for name in ("a", "c"):  # strictly lower triangular
        assert np.all(np.triu(getattr(m, name)) == 0)
    with pytest.raises(ValueError):
        m.m[0] = 1.0  # read-only


def test_stiff_joints_cost_the_w_method_few_steps():
    """Joints 100 times stiffer (``examples/stiff_joints.toml``): the explicit pair's
    step is held at the stability bound (measured: bs32 21,397 steps, ros34pw2 1,244, at
    1e-6), and the W-method still meets the tolerance (7.7e-8 rad against dp54 at 1e-11;
    bs32 3.1e-9)."""
    run = files.load(Path(fs.__file__).parent / "examples" / "stiff_joints.toml")
    sc = run.scenario
    assert run.simulation["solver"] == "ros34pw2"
    np.testing.assert_allclose(sc.plant.stiffness[:, 0], [4650.0, 3100.0, 6200.0])
    kw = dict(t_end=40.0, dt=0.5, rtol=1e-6, atol=1e-6)
    ref = fs.simulate(sc, t_end=40.0, dt=0.5, solver="dp54", rtol=1e-11, atol=1e-11)
    w = fs.simulate(sc, **kw, solver="ros34pw2")
    bs = fs.simulate(sc, **kw, solver="bs32")
    assert w.stats["n_steps"] * 10 < bs.stats["n_steps"]
    assert np.abs(w.q1 - ref.q1).max() < 3e-7
    assert np.abs(bs.q1 - ref.q1).max() < 3e-7


def test_a_frozen_w_holds_on_large_swings():
    """W is the Jacobian at t = 0 and is never refreshed. With links starting at 1.5, 0.1
    and -1.4 rad, the gravity term Mgl cos(q1) of robot 0 grows from 0.07 Mgl to Mgl on
    the way to consensus, and W stays a fair matrix: measured 4.2e-8 rad against dp54 at
    1e-11, in 2,313 steps with 26 rejections."""
    sc = fs.paper_scenario(0.5).replace(q1_0=np.array([[1.5], [0.1], [-1.4]]))
    ref = fs.simulate(sc, t_end=40.0, dt=0.5, solver="dp54", rtol=1e-11, atol=1e-11)
    w = fs.simulate(sc, t_end=40.0, dt=0.5, solver="ros34pw2", rtol=1e-6, atol=1e-6)
    assert np.abs(w.q1 - ref.q1).max() < 4e-7
    assert w.stats["n_rejected"] < 0.05 * w.stats["n_steps"]
