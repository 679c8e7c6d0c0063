"""The RK4 delay solver against exact solutions of delay equations."""

from fractions import Fraction
from math import factorial, floor

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from flexsync.solvers import reference
from flexsync.solvers.grid import breakpoints, capped_breakpoints, make_grid


def exact_negative_feedback(t: float, tau: float) -> float:
    """y' = -y(t - tau), y = 1 for t <= 0: sum_k (-(t - (k - 1) tau))^k / k!.

    Evaluated in exact rational arithmetic (the alternating sum cancels badly in floats).
    """
    t, tau = Fraction(t), Fraction(tau)
    m = floor(t / tau)
    return float(sum((-(t - (k - 1) * tau)) ** k / factorial(k) for k in range(m + 2)))


def solve_negative_feedback(tau, t_end, dt, order=3):
    grid = make_grid(t_end, dt, [tau], order=order)
    lags = reference.Lags(delays=np.array([tau]), components=np.array([[0]]))

    def f(t, x, z):
        return -z[:, 0], None

    traj = reference.integrate(f, np.ones(1), grid, lags, lambda s, c: np.ones(c.shape))
    return traj.times, traj.states[:, 0]


def fitted_order(dts, errors):
    return np.polyfit(np.log(dts), np.log(errors), 1)[0]


def test_exact_solution_formula_matches_known_values():
    assert exact_negative_feedback(3.0, 1.0) == pytest.approx(-1 / 6, abs=1e-15)
    assert exact_negative_feedback(10.0, 1.0) == pytest.approx(10493 / 518400, abs=1e-14)
    assert exact_negative_feedback(1.5, 1.0) == pytest.approx(1.5**2 / 2 - 3 + 1.5, abs=1e-15)


def test_negative_feedback_to_t10_is_fourth_order():
    dts = [0.1, 0.05, 0.025, 0.0125]
    errors = []
    for dt in dts:
        t, y = solve_negative_feedback(1.0, 10.0, dt)
        errors.append(abs(y[-1] - 10493 / 518400))
    assert errors[-1] < 1e-9
    assert abs(fitted_order(dts, errors) - 4) < 0.3


@pytest.mark.parametrize("tau", [0.7654321, 1.0 / 3.0])
def test_order_with_a_delay_that_is_not_a_multiple_of_dt(tau):
    dts = [0.08, 0.04, 0.02, 0.01]
    errors = []
    for dt in dts:
        t, y = solve_negative_feedback(tau, 5.0, dt)
        exact = np.array([exact_negative_feedback(ti, tau) for ti in t])
        errors.append(np.abs(y - exact).max())
    assert abs(fitted_order(dts, errors) - 4) < 0.3


def test_without_landing_on_breakpoints_the_order_drops():
    """Negative test: the step grid's breakpoints are what keep the fourth order."""
    tau, dts = 0.7654321, [0.04, 0.02, 0.01, 0.005]
    errors = {}
    for order in (0, 3):
        errors[order] = []
        for dt in dts:
            t, y = solve_negative_feedback(tau, 5.0, dt, order=order)
            exact = np.array([exact_negative_feedback(ti, tau) for ti in t])
            errors[order].append(np.abs(y - exact).max())
    assert fitted_order(dts, errors[0]) < 2.5
    assert abs(fitted_order(dts, errors[3]) - 4) < 0.3
    assert errors[0][-1] > 100 * errors[3][-1]


def dde23_reference(t_eval):
    """dde23's example by the method of steps (0.2 s pieces) with DOP853 at 1e-13."""
    pieces = []

    def y2_past(t):
        if t <= 0:
            return 1.0
        for a, sol in pieces:
            if t <= a + 0.2 + 1e-12:
                return sol.sol(t)[1]
        raise AssertionError(t)

    def y1_exact(t):  # y1' = y1(t - 1), y1 = 1 before 0
        if t <= 0:
            return 1.0
        m = floor(t)
        return sum((t - (k - 1)) ** k / factorial(k) for k in range(m + 2))

    y = np.ones(3)
    for a in np.arange(0.0, 5.0 - 1e-12, 0.2):

        def f(t, x):
            lag1 = y1_exact(t - 1.0)
            return [lag1, lag1 + y2_past(t - 0.2), x[1]]

        sol = solve_ivp(f, (a, a + 0.2), y, method="DOP853", rtol=1e-13, atol=1e-13,
                        dense_output=True)  # fmt: skip
        pieces.append((a, sol))
        y = sol.y[:, -1]
    out = []
    for t in t_eval:
        a, sol = next((a, s) for a, s in pieces if t <= a + 0.2 + 1e-12)
        out.append(sol.sol(t))
    return np.array(out)


def test_dde23_example_against_a_tight_reference():
    lags = reference.Lags(delays=np.array([1.0, 0.2]), components=np.array([[0], [1]]))

    def f(t, x, z):
        return np.array([z[0, 0], z[0, 0] + z[1, 0], x[1]]), None

    errors = []
    for dt in (0.02, 0.01):
        grid = make_grid(5.0, dt, lags.delays)
        traj = reference.integrate(f, np.ones(3), grid, lags, lambda s, c: np.ones(c.shape))
        ref = dde23_reference(traj.times[::10])
        errors.append(np.abs(traj.states[::10] - ref).max())
    assert errors[1] < 1e-8
    assert errors[0] / errors[1] > 12  # fourth order: 16 in the limit


def test_capped_breakpoints_lower_the_order():
    """Sums of 1, 2, 3 of (0.3, 0.5) up to 1.2 s: 2, 5, 7 points; a cap of 6 stops at 2."""
    assert capped_breakpoints([0.5, 0.3], 1.2, 3, 7)[1] == 3
    points, order = capped_breakpoints([0.5, 0.3], 1.2, 3, 6)
    assert order == 2 and np.allclose(points, [0.3, 0.5, 0.6, 0.8, 1.0])
    assert capped_breakpoints([0.5, 0.3], 1.2, 3, 1)[1] == 1  # the delays are kept
    assert capped_breakpoints([0.5, 0.3], 1.2, 0, 1)[1] == 0
    assert capped_breakpoints([0.5], 0.3, 4)[1] == 4  # none reached: nothing to lower


def test_breakpoints_are_sums_of_delays():
    points = breakpoints([0.5, 0.3], 1.2, order=3)
    expected = [0.3, 0.5, 0.6, 0.8, 0.9, 1.0, 1.1]
    assert np.allclose(points, expected)
    grid = make_grid(1.2, 0.1, [0.5, 0.3], order=3)
    for p in expected:
        assert np.min(np.abs(grid.times - p)) < 1e-12
    assert np.allclose(grid.times[grid.jump], [0.3, 0.5])


def test_grid_validation():
    with pytest.raises(ValueError, match=r"dt must be <= the smallest nonzero delay \(0.05 s\)"):
        make_grid(1.0, 0.1, [0.05])
    with pytest.raises(ValueError, match="t_end must be a finite number > 0, got -1"):
        make_grid(-1, 0.1, [0.5])
    with pytest.raises(ValueError, match="dt must be a finite number > 0, got 0"):
        make_grid(1.0, 0, [0.5])
    with pytest.raises(ValueError, match="save_every must be an integer >= 1"):
        make_grid(1.0, 0.1, [0.5], save_every=0)


def test_zero_delay_is_the_current_value():
    """y' = -y(t - 0) is the ODE y' = -y."""
    grid = make_grid(2.0, 0.01, [0.0])
    lags = reference.Lags(delays=np.array([0.0]), components=np.array([[0]]))
    traj = reference.integrate(
        lambda t, x, z: (-z[:, 0], None), np.ones(1), grid, lags, lambda s, c: np.ones(c.shape)
    )
    assert np.allclose(traj.states[:, 0], np.exp(-traj.times), atol=1e-9)


def exact_release(t: np.ndarray, tau: float, c: float) -> np.ndarray:
    """x' = -z0 + c z1 with the transmitted (x, -x) delayed by tau, and the past sending
    (1, 0): x = 1 - t on [0, tau], then x' = -(1 + c) x(t - tau); the rate jumps at tau
    (the received second entry jumps from 0 to -1), exactly like a robot's release.

    By the method of steps with exact polynomial integration, each piece a polynomial
    in the local time ``u = t - k tau`` (well conditioned up to degree 10 and beyond).
    """
    P = np.polynomial.Polynomial
    pieces = [P([1.0, -tau])]  # on [0, tau], u in [0, 1]: x = 1 - tau u
    while len(pieces) * tau < t.max():
        # x(k tau + tau u) = x(k tau) - (1 + c) tau * int_0^u x((k - 1) tau + tau v) dv
        pieces.append(pieces[-1](1.0) - (1 + c) * tau * pieces[-1].integ(lbnd=0.0))
    k = np.minimum((t / tau).astype(int), len(pieces) - 1)
    return np.array([pieces[ki](ti / tau - ki) for ki, ti in zip(k, t, strict=True)])


def test_a_rate_that_jumps_after_t0_keeps_the_fourth_order():
    # The delayed rate jumps at t = tau (not at 0): the interval that ends there must
    # use the left-hand rate, or delayed values on [2 tau - h, 2 tau] lose an order.
    tau, c = 1.0, 0.5
    lags = reference.Lags(delays=np.array([tau, tau]), components=np.array([[0], [1]]))

    def f(t, x, z):
        return np.array([-z[0, 0] + c * z[1, 0]]), None

    def past(s, comps):
        return np.where(comps == 0, 1.0, 0.0)

    dts, errors = [0.1, 0.05, 0.025, 0.0125], []
    for dt in dts:
        grid = make_grid(10.0, dt, [tau])
        traj = reference.integrate(
            f, np.ones(1), grid, lags, past,
            transmit=lambda x: np.array([x[0], -x[0]]),
            transmit_rate=lambda x, dx: np.array([dx[0], -dx[0]]),
        )  # fmt: skip
        errors.append(np.abs(traj.states[:, 0] - exact_release(traj.times, tau, c)).max())
    assert exact_release(np.array([2.0]), tau, c)[0] == pytest.approx(1 - 1 - 1.5 * 0.5)
    assert errors[-1] < 1e-8
    assert abs(fitted_order(dts, errors) - 4) < 0.3
