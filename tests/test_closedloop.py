"""The paper's controllers in closed loop: identities, realisations, consensus, order."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import flexsync as fs
from flexsync import closedloop, metrics
from flexsync.closedloop import ClosedLoop
from flexsync.controllers import paper
from flexsync.controllers.stacked import StackedProposition1
from flexsync.solvers import rk4
from flexsync.solvers.grid import make_grid

#: The independent peer's link angles every 0.5 s on [0, 40] s: time, then robots 1-3
#: for each delay of fs.PAPER_DELAYS (benchmarks/peers/README.md).
PEER = np.loadtxt(
    Path(__file__).parents[1] / "benchmarks" / "peers" / "paper_reference_q1.csv", delimiter=","
)


def peer_final(delay: float) -> np.ndarray:
    """The peer's link angles at 40 s for one of the paper's delays."""
    k = fs.PAPER_DELAYS.index(delay)
    return PEER[-1, 1 + 3 * k : 4 + 3 * k]


def exact_model(delay, **overrides):
    """The paper's experiment with the controller's model equal to the plant."""
    return fs.paper_scenario(delay, model=None, **overrides)


# --- closed-loop identity (20) -------------------------------------------------


@pytest.mark.parametrize(
    "delay, dt, tol",
    [(0.0, 1e-3, 2e-12), (0.05, 1e-3, 3e-7), (0.5, 1e-3, 3e-7), (0.5, 5e-4, 2e-8)],
)
def test_identity_holds_when_the_model_is_exact(delay, dt, tol):
    res = fs.simulate(exact_model(delay), t_end=6.0, dt=dt)
    assert metrics.identity_residual(res).max() < tol


def test_identity_residual_shrinks_with_the_fourth_power_of_dt():
    coarse, fine = (
        metrics.identity_residual(fs.simulate(exact_model(0.5), t_end=3.0, dt=dt)).max()
        for dt in (2e-3, 1e-3)
    )
    assert 10 < coarse / fine < 24


def test_identity_fails_with_the_papers_uncertain_model():
    """Table I's nominal inertia D differs from I and the controller ignores B."""
    res = fs.simulate(fs.paper_scenario(0.5), t_end=3.0)
    assert metrics.identity_residual(res).max() > 1e-3


def test_identity_fails_with_the_papers_literal_motor_damping():
    """(19) writes b2 q2'; (20) needs b2 (q2 - q2d)'."""
    ok = exact_model(0.5, b2=0.3)
    literal = ok.replace(controller=dataclasses.replace(ok.controller, motor_damping="velocity"))
    good = metrics.identity_residual(fs.simulate(ok, t_end=3.0)).max()
    bad = metrics.identity_residual(fs.simulate(literal, t_end=3.0)).max()
    assert good < 3e-7 and bad > 1e-3


def test_identity_fails_with_the_papers_literal_lam2_q2dot_term(monkeypatch):
    """Negative test: u with J (q2d'' - Lam2 q2') as (19) is printed breaks (20)."""

    def literal_torque(q2, v2, q2d, dq2d, ddq2d, ur, J, B2n, lam2, kd2, b2, velocity_damping):
        u, eps2 = paper.motor_torque(
            q2, v2, q2d, dq2d, ddq2d, ur, J, B2n, lam2, kd2, b2, velocity_damping
        )
        return u + J * lam2 * (v2 - dq2d) - J * lam2 * v2, eps2

    sc = exact_model(0.0)
    good = metrics.identity_residual(fs.simulate(sc, t_end=2.0, solver="rk4-reference"))
    monkeypatch.setattr(closedloop, "motor_torque", literal_torque)
    bad = metrics.identity_residual(fs.simulate(sc, t_end=2.0, solver="rk4-reference"))
    assert good.max() < 1e-11 and bad.max() > 1e-3


def test_identity_constant_is_the_design_notes():
    """Motors away from the links: the constant -(K (q1(0) - q2(0)) + u_r(0)) still
    makes the residual vanish, whatever c_hat is (it cancels)."""
    q2d = []
    for c_hat in (0.0, 0.1):
        sc = exact_model(0.5, q2_0=(0.5, 0.2, 0.1), c_hat=c_hat)
        res = fs.simulate(sc, t_end=3.0)
        # Measured 5.7e-7 (the released springs excite the fast motor mode); the
        # constant itself is of order |u_r(0)| ~ 1 N m.
        assert metrics.identity_residual(res).max() < 2e-6
        q2d.append(res.q2d[0])
    # c_hat enters q2d = K^-1 u_r + c_hat - sigma, and sigma(0) = 0: a shift by c_hat.
    np.testing.assert_allclose(q2d[1] - q2d[0], 0.1, rtol=0, atol=1e-15)


# --- the law's derivatives are exact ---------------------------------------------


def test_desired_motor_rate_matches_the_trajectory():
    """With an exact model, q2d' of the law equals the time derivative of the recorded
    q2d (finite differences of a fine trajectory, away from the jumps at t = T).
    (With the paper's uncertain model it does not: u_r' uses nominal accelerations.)"""
    dt = 1e-3
    res = fs.simulate(exact_model(0.5), t_end=2.0, dt=dt)
    lam2 = res.scenario.gains["lam2"]
    rate = res.dq2 + lam2 * (res.q2 - res.q2d) - res.eps[:, :, 1]
    fd = (-res.q2d[4:] + 8 * res.q2d[3:-1] - 8 * res.q2d[1:-3] + res.q2d[:-4]) / (12 * dt)
    t = res.t[2:-2]
    smooth = (np.abs(t - 0.5) > 0.01) & (np.abs(t - 1.0) > 0.01) & (np.abs(t - 1.5) > 0.01)
    # Measured 1.0e-6 (the finite differences' own error on the fast motor mode); the
    # uncertain model's mismatch, by comparison, is 1e-2.
    assert np.abs(fd - rate[2:-2])[smooth].max() < 3e-6


def test_reference_torque_derivatives_are_exact():
    """u_r' and u_r'' against finite differences along a smooth synthetic motion."""
    t = np.linspace(0.1, 2.0, 50)
    h = 1e-4

    def signals(t):
        q1, v1, a1, j1 = np.sin(t), np.cos(t), -np.sin(t), -np.cos(t)
        e = [np.exp(-t) * c for c in (1.0, -1.0, 1.0, -1.0)]
        return paper.reference_torque_jet(q1, v1, a1, j1, *e, 0.05, 0.01, 1.2, 1.5, 0.25, 0.5)

    ur, dur, ddur = signals(t)
    fd1 = (signals(t + h)[0] - signals(t - h)[0]) / (2 * h)
    fd2 = (signals(t + h)[1] - signals(t - h)[1]) / (2 * h)
    assert np.abs(fd1 - dur).max() < 1e-7
    assert np.abs(fd2 - ddur).max() < 1e-7


def test_transmitted_jet_rate_is_its_time_derivative():
    cl = ClosedLoop.from_scenario(fs.paper_scenario(0.5))
    res = fs.simulate(fs.paper_scenario(0.5), t_end=0.4, dt=1e-4)
    x = np.zeros((res.t.size,) + cl.x0.shape)
    x[:, :, 0], x[:, :, 1], x[:, :, 2], x[:, :, 3] = res.q1, res.dq1, res.q2, res.dq2
    jets = np.stack([closedloop.transmitted(cl, xk) for xk in x])
    dx = np.zeros_like(x)
    # True accelerations from finite differences of the velocities (test only).
    dx[1:-1, :, 1] = (res.dq1[2:] - res.dq1[:-2]) / 2e-4
    dx[1:-1, :, 3] = (res.dq2[2:] - res.dq2[:-2]) / 2e-4
    rates = np.stack(
        [closedloop.transmitted_rate(cl, x[k], dx[k]) for k in range(1, x.shape[0] - 1)]
    )
    fd = (jets[2:] - jets[:-2]) / 2e-4
    # Each entry on its own (the rates of q1, q1', q1'' and the jerk against central
    # differences): measured 3.7e-6, 0, 4.7e-5 and 4.5e-11 relative; the gravity-velocity
    # term of the last entry is 1.2e-5 of it, so a sign slip there fails the 1e-9 bound.
    for k, tol in enumerate((4e-5, 1e-12, 5e-4, 1e-9)):
        scale = np.abs(rates[:, :, k]).max()
        assert np.abs(fd[:, :, k] - rates[:, :, k]).max() <= tol * scale, k


# --- realisations and forms agree --------------------------------------------------


@pytest.mark.parametrize("delay", [0.0, 0.5])
def test_sigma_and_two_state_realisations_agree(delay):
    sc = fs.paper_scenario(delay)
    two = sc.replace(controller=dataclasses.replace(sc.controller, realisation="two_state"))
    a = fs.simulate(sc, t_end=40.0, dt=1e-3, save_every=100)
    b = fs.simulate(two, t_end=40.0, dt=1e-3, save_every=100)
    assert np.abs(a.q1 - b.q1).max() < 1e-9
    assert np.abs(a.u - b.u).max() < 1e-7
    zeta, z = b.controller_state[:, :, 0], b.controller_state[:, :, 1]
    sigma = a.controller_state[:, :, 0]
    assert np.abs(zeta + sc.gains["lam2"] * z - sigma).max() < 1e-8
    # The design note: zeta and z drift while sigma stays bounded (gravity).
    assert np.abs(zeta[-1]).max() > 10 * np.abs(sigma[-1]).max()


def test_stacked_kronecker_form_agrees_with_the_per_agent_law():
    sc = fs.paper_scenario(0.0)
    f = StackedProposition1(sc)
    t_eval = np.linspace(0.0, 10.0, 21)
    sol = solve_ivp(f, (0, 10), f.initial_state(), method="DOP853", rtol=1e-12, atol=1e-12,
                    t_eval=t_eval)  # fmt: skip
    res = fs.simulate(sc, t_end=10.0, dt=1e-3, save_every=500)
    assert np.abs(sol.y[:3].T - res.q1[:, :, 0]).max() < 1e-11
    assert np.abs(sol.y[6:9].T - res.q2[:, :, 0]).max() < 1e-11


def test_compiled_kernel_agrees_with_the_numpy_reference():
    sc = fs.paper_scenario(0.5)
    a = fs.simulate(sc, t_end=1.5)
    b = fs.simulate(sc, t_end=1.5, solver="rk4-reference")
    for name in ("q1", "dq1", "q2", "dq2", "u", "e1", "eps", "identity"):
        x, y = getattr(a, name), getattr(b, name)
        assert np.abs(x - y).max() <= 1e-12 * max(1.0, np.abs(y).max()), name


# --- consensus in the paper's cases (Section V) -------------------------------------


@pytest.fixture(scope="module")
def paper_runs():
    return {
        d: fs.simulate(fs.paper_scenario(d), t_end=40.0, save_every=10) for d in fs.PAPER_DELAYS
    }


@pytest.mark.parametrize("delay", [0.0, 0.05, 0.5])
def test_consensus_in_the_paper_cases(paper_runs, delay):
    res = paper_runs[delay]
    d = metrics.disagreement(res)
    assert d[0] == pytest.approx(0.4363 - 0.0873)
    assert d[-1] < 1e-12
    assert np.abs(res.dq1[-1]).max() < 1e-12
    assert np.abs(res.eps[-1]).max() < 1e-12
    # The consensus value of the independent peer (benchmarks/peers: jitcdde at 1e-11;
    # without delay SciPy's DOP853, with b1 = 0.5): measured within 1.2e-10 rad.
    if delay > 0:
        assert abs(metrics.consensus_value(res)[0] - peer_final(delay).mean()) < 1e-9


def test_without_delay_proposition_2_matches_the_peer():
    res = fs.simulate(fs.paper_scenario(0.0, proposition=2), t_end=40.0, save_every=500)
    # measured 3.4e-14 rad over [0, 40] s against SciPy's DOP853 at 1e-13
    assert np.abs(res.q1[:, :, 0] - PEER[:, 1:4]).max() < 1e-12


def test_long_delay_still_converges_slowly(paper_runs):
    res = paper_runs[2.5]
    d = metrics.disagreement(res)
    # The independent peer's 0.0163953 rad at 40 s (measured 2.4e-11 rad apart).
    assert abs(d[-1] - np.ptp(peer_final(2.5))) < 1e-9
    # Envelope decays: the peak over the last 10 s is below that of 10-20 s.
    late, earlier = d[res.t >= 30].max(), d[(res.t >= 10) & (res.t < 20)].max()
    assert late < 0.6 * earlier


def test_long_delay_disagreement_decays_to_about_2e_6_at_200_s():
    res = fs.simulate(fs.paper_scenario(2.5), t_end=200.0, save_every=1000)
    d = metrics.disagreement(res)
    # The design note's independent solver pair: about 1.9e-6 rad at 200 s, the envelope
    # of an oscillating disagreement (measured here: 1.91e-6 rad, the largest sample
    # every 1 s over [180, 200] s; 5.16e-7 rad at 200 s itself, a regression value).
    assert d[res.t >= 180].max() == pytest.approx(1.9e-6, rel=0.02)
    assert d[-1] == pytest.approx(5.158e-7, rel=1e-3)


# --- RK4 keeps its order on the delayed closed loop --------------------------------


def _order_on_closed_loop(delay, jump_rates=True):
    sc = fs.paper_scenario(delay)
    t_end = 2.4
    cl = ClosedLoop.from_scenario(sc)

    def run(dt):
        grid = make_grid(t_end, dt, sc.delays)
        if not jump_rates:
            grid = dataclasses.replace(grid, jump=np.zeros_like(grid.jump))
        times, states, *_ = rk4.integrate(cl, grid, blowup=1e6)
        return times, states[:, :, 0]

    t_ref, ref = run(1.25e-4)
    dts = [4e-3, 2e-3, 1e-3]
    errors = []
    for dt in dts:
        t, q1 = run(dt)
        idx = np.searchsorted(t_ref, t - 1e-9)
        assert np.allclose(t_ref[idx], t)
        # Before t = T every robot still sees its neighbours' constant past: measure
        # where the delay acts.
        late = t > delay
        errors.append(np.abs(q1 - ref[idx])[late].max())
    return np.polyfit(np.log(dts), np.log(errors), 1)[0], errors


@pytest.mark.parametrize("delay", [0.5, 0.4837])
def test_rk4_is_fourth_order_on_the_delayed_closed_loop(delay):
    slope, errors = _order_on_closed_loop(delay)
    assert abs(slope - 4) < 0.3
    assert errors[-1] < 2e-9


def test_one_sided_rates_at_the_jump_keep_the_order():
    """Negative test: interpolating across t = T with the right-hand rate as the left
    interval's end slope (design note) drops RK4 to second order."""
    slope, errors = _order_on_closed_loop(0.5, jump_rates=False)
    assert slope < 2.6
    assert errors[-1] > 1e-8


def test_two_state_realisation_agrees_with_sigma_when_c_hat_is_not_zero():
    # the two-state form must take c_hat as the sigma form does (the paper sets it to 0,
    # so the other agreement tests cannot see it)
    sc = fs.paper_scenario(0.5, c_hat=0.1)
    two = sc.replace(controller=dataclasses.replace(sc.controller, realisation="two_state"))
    a = fs.simulate(sc, t_end=3.0, dt=1e-3, save_every=10)
    b = fs.simulate(two, t_end=3.0, dt=1e-3, save_every=10)
    assert np.abs(a.q2d - b.q2d).max() < 1e-9
    assert np.abs(a.q1 - b.q1).max() < 1e-9
