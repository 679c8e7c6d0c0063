"""Networks of n-joint flexible arms under the paper's controller (flexsync.armloop)."""

import numpy as np
import pytest

import flexsync as fs
from flexsync import armloop, metrics
from flexsync.arms import PlanarArms
from flexsync.presets import arm_scenario


def arm_of(robots, lc=1e-3):
    """The n = 1 arm, hanging down, with the one-joint model of ``robots``:
    ``D = I_c + m lc^2 = I`` and ``g m lc = Mgl``."""
    return PlanarArms.from_values(
        n_agents=robots.n_agents,
        n_joints=1,
        mass=1.0,
        length=1.0,
        com=lc,
        link_inertia=robots.inertia - lc**2,
        motor_inertia=robots.motor_inertia,
        stiffness=robots.stiffness,
        link_damping=robots.link_damping,
        motor_damping=robots.motor_damping,
        gravity=robots.gravity[:, 0] / lc,
        zero_angle=-np.pi / 2,
    )


def random_arms(rng, n_agents, n_joints):
    shape = (n_agents, n_joints)
    return PlanarArms.from_values(
        n_agents=n_agents,
        n_joints=n_joints,
        mass=rng.uniform(0.5, 1.5, shape),
        length=rng.uniform(0.2, 0.4, shape),
        com=rng.uniform(0.05, 0.2, shape),
        link_inertia=rng.uniform(0.002, 0.01, shape),
        motor_inertia=rng.uniform(0.005, 0.01, shape),
        stiffness=rng.uniform(60.0, 120.0, shape),
        link_damping=rng.uniform(0.0, 0.05, shape),
        motor_damping=rng.uniform(0.0, 0.02, shape),
        gravity=9.81,
        zero_angle=rng.uniform(-np.pi, np.pi, n_agents),
    )


def exact_arm_scenario(n_joints, delays, seed=1, n_agents=3, **controller):
    """Heterogeneous arms, per-agent gains, the nominal model equal to the plant."""
    rng = np.random.default_rng(seed)
    shape = (n_agents, n_joints)
    gains = dict(
        lam1=rng.uniform(1.0, 2.0, shape),
        lam2=rng.uniform(2.0, 4.0, shape),
        kd1=rng.uniform(0.2, 0.5, shape),
        kd2=0.5,
        b1=0.5,
        b2=0.1,
    )
    return fs.Scenario(
        plant=random_arms(rng, n_agents, n_joints),
        graph=fs.Graph.cycle(n_agents),
        controller=fs.PaperController(proposition=2, **{**gains, **controller}),
        q1_0=rng.uniform(-0.5, 0.5, shape),
        delays=delays,
    )


def run(scenario, t_end, dt=1e-3, **kw):
    return fs.simulate(scenario, t_end=t_end, dt=dt, solver="rk4-reference", **kw)


# --- n = 1: the arm loop is the one-joint closed loop ---------------------------


@pytest.mark.parametrize(
    "delay, t_end, overrides",
    [(0.5, 1.1, {}), (0.0, 0.4, dict(b1=0.3, b2=0.2))],
)
def test_one_joint_arm_reproduces_the_one_joint_closed_loop(delay, t_end, overrides):
    """Table I's robots (heterogeneous, uncertain nominal model, Lambda_2 per agent) as
    n = 1 arms: the same trajectories to rounding."""
    sc = fs.paper_scenario(delay, proposition=2, **overrides)
    if overrides:  # the paper's two-state realisation too
        sc = sc.replace(controller=fs.PaperController(**{**vars(sc.controller),
                                                         "realisation": "two_state"}))  # fmt: skip
    arms = sc.replace(plant=arm_of(sc.plant), model=arm_of(sc.nominal))
    ref, arm = run(sc, t_end), run(arms, t_end)
    assert arm.q1.shape == ref.q1.shape == (ref.t.size, 3, 1)
    for name in ("q1", "dq1", "q2", "dq2", "u", "q2d", "e1", "eps", "controller_state"):
        a, b = getattr(arm, name), getattr(ref, name)
        scale = max(1.0, np.abs(b).max())
        assert np.abs(a - b).max() < 1e-12 * scale, name
    assert np.abs(arm.identity - ref.identity).max() < 1e-11


@pytest.mark.parametrize(
    "controller",
    [
        fs.MotorPD(kp=2.0, kd=1.0),
        fs.RigidConsensus(kp=2.0, kd=1.0),
        fs.RigidConsensus(measure="link"),
    ],
    ids=["pd", "rigid-motor", "rigid-link"],
)
def test_one_joint_arm_under_a_baseline_is_the_one_joint_baseline(controller):
    """The baselines on n = 1 arms (gravity vector of the arm, packets of the law) are
    the one-joint baselines of Table I's robots, to rounding."""
    sc = fs.paper_scenario(0.5, proposition=2).replace(controller=controller)
    arms = sc.replace(plant=arm_of(sc.plant), model=arm_of(sc.nominal))
    ref, arm = run(sc, 1.1), run(arms, 1.1)
    assert np.abs(ref.u).max() > 0.1
    for name in ("q1", "dq1", "q2", "dq2", "u", "e1"):
        a, b = getattr(arm, name), getattr(ref, name)
        assert np.abs(a - b).max() < 1e-12 * max(1.0, np.abs(b).max()), name


def test_motor_pd_brings_identical_arms_to_consensus():
    """MotorPD with gravity compensation on six identical arms with delays of 0.1 to
    1 s: motor angles agree, and with them the links (the same arms hold the same angle
    against gravity). Measured: 0.58 -> 1.3e-3 rad in 30 s."""
    sc = fs.arm_scenario(spread=0.0).replace(controller=fs.MotorPD(kp=2.0, kd=1.0))
    r = fs.simulate(sc, t_end=30.0, dt=5e-4, save_every=100)
    spread = np.ptp(r.q1, axis=1).max(axis=-1)
    assert spread[0] > 0.5 and spread[-1] < 2e-3
    assert np.ptp(r.q2[-1], axis=0).max() < 2e-3


def test_certified_rate_of_arms_under_motor_pd_is_the_simulated_one():
    """MotorPD on six identical arms with delays: the certificate at the consensus the
    simulation reaches (``q_c="simulate"``; it is not the initial mean under this law)
    predicts the simulated slowest mode. Measured: 0.1903653 against 0.1903654 1/s, and
    2.0139808 rad/s both; at the initial mean the rate is 0.1928 (1.3 % off: the arms'
    configuration sets D(q) and G(q))."""
    from flexsync import stability

    sc = fs.arm_scenario(spread=0.0).replace(controller=fs.MotorPD(kp=2.0, kd=1.0))
    report = stability.analyse(sc, q_c="simulate")
    fitted = metrics.decay_modes(fs.simulate(sc, t_end=60.0, dt=5e-4, save_every=100))[0]
    assert report.rate == pytest.approx(-fitted.real, rel=1e-4)
    assert report.frequency == pytest.approx(abs(fitted.imag), rel=1e-4)
    # Motor-measured P+d compensates gravity at the motor angles: links at rest under
    # gravity need q1 != q2, so there is no consensus equilibrium, and the analysis says so.
    with pytest.raises(ValueError, match="no consensus equilibrium"):
        stability.analyse(sc.replace(controller=fs.RigidConsensus()))


# --- closed-loop identity (20) for n = 2, 3 -------------------------------------

# Measured (dt = 1e-3): 1.5e-9 (n = 2) and 2e-10 (n = 3) without delay; with per-edge
# delays 0.2, 0.35, 0.5 s the error made at the releases dominates, 4e-6 and 2e-5,
# shrinking as dt^4 (see the next test).
IDENTITY_CASES = [
    (2, 0.0, 0.6, 1e-8),
    (3, 0.0, 0.5, 1e-8),
    (2, (0.2, 0.35, 0.5), 1.2, 5e-5),
    (3, (0.2, 0.35, 0.5), 1.0, 1e-4),
]


@pytest.mark.parametrize("n_joints, delays, t_end, tol", IDENTITY_CASES)
def test_identity_holds_for_arms_when_the_model_is_exact(n_joints, delays, t_end, tol):
    res = run(exact_arm_scenario(n_joints, delays), t_end)
    assert res.identity.shape == (res.t.size, 3, 2, n_joints)
    residual = metrics.identity_residual(res).max()
    # The loop moves: the residual is small against torques of order 1 N m.
    assert np.abs(res.u).max() > 0.5
    assert residual < tol


def test_arm_identity_residual_is_integration_error():
    """Fourth order in dt across the releases of the delayed channels."""
    sc = exact_arm_scenario(2, 0.3)
    coarse, fine = (metrics.identity_residual(run(sc, 0.4, dt)).max() for dt in (2e-3, 1e-3))
    assert 10 < coarse / fine < 30


@pytest.mark.parametrize("wrong", ["dur", "acceleration"])
def test_identity_fails_with_a_wrong_derivative(monkeypatch, wrong):
    """Negative test: u_r' off by 1 %, or u_r' and u_r'' taken along a link
    acceleration off by 1 %, break the identity.

    (A wrong u_r'' alone is invisible: the motor row uses the controller's q2d'',
    which cancels against the J q2d'' of the torque.)"""
    sc = exact_arm_scenario(2, 0.0)
    good = metrics.identity_residual(run(sc, 0.25)).max()
    true = armloop.arms_reference_torque_jet

    def off(q1, v1, a1n, *rest):
        if wrong == "acceleration":
            return true(q1, v1, 1.01 * a1n, *rest)
        ur, dur, ddur = true(q1, v1, a1n, *rest)
        return ur, 1.01 * dur, ddur

    monkeypatch.setattr(armloop, "arms_reference_torque_jet", off)
    bad = metrics.identity_residual(run(sc, 0.25)).max()
    assert good < 1e-8 and bad > 1e-4


def test_identity_fails_with_an_uncertain_model():
    sc = exact_arm_scenario(2, 0.0)
    model = sc.plant.replace(mass=sc.plant.mass * 1.05)
    assert metrics.identity_residual(run(sc.replace(model=model), 0.25)).max() > 1e-3


# --- the API --------------------------------------------------------------------


def test_compiled_arm_kernel_is_the_default_and_equals_the_reference():
    sc = exact_arm_scenario(2, 0.3)
    fast, ref = fs.simulate(sc, t_end=0.4), run(sc, 0.4)
    assert fast.stats["solver"] == "rk4"
    for name in ("q1", "dq1", "q2", "dq2", "u", "q2d", "identity"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(ref, name))


def test_arm_scenarios_are_checked():
    sc = exact_arm_scenario(2, 0.0)
    robots, _ = fs.robots.paper_robots()
    with pytest.raises(TypeError, match="model must be a PlanarArms"):
        sc.replace(model=robots)
    with pytest.raises(ValueError, match="model has"):
        sc.replace(model=random_arms(np.random.default_rng(0), 3, 3))

    class Zero(fs.controllers.CustomController):
        def torque(self, state, e, model, gains):
            return np.zeros_like(state["q1"]), None

    with pytest.raises(TypeError, match="paper's controller and the baselines"):
        sc.replace(controller=Zero())


def test_two_state_realisation_agrees_for_arms():
    sc = exact_arm_scenario(2, 0.3)
    two = sc.replace(controller=fs.PaperController(**{**vars(sc.controller),
                                                      "realisation": "two_state"}))  # fmt: skip
    a, b = run(sc, 0.35), run(two, 0.35)
    assert np.abs(a.q1 - b.q1).max() < 1e-10 and np.abs(a.u - b.u).max() < 1e-8


# --- the demonstration network ---------------------------------------------------


def demo():
    return arm_scenario(model_error=0.2, lam1=1.5)


def test_demo_network_is_heterogeneous():
    sc = demo()
    assert sc.n_agents == 6 and sc.n_joints == 2 and sc.graph.is_strongly_connected()
    assert 0.1 <= sc.delays.min() and sc.delays.max() <= 1.0
    assert np.unique(sc.delays).size == sc.graph.n_edges
    assert np.unique(sc.plant.mass[:, 0]).size == 6
    assert sc.nominal != sc.plant
    assert np.unique(sc.gains["lam2"]).size == 12
    again = demo()
    assert np.array_equal(again.delays, sc.delays) and again.plant == sc.plant


def test_demo_network_converges_short():
    res = run(demo(), 1.5, save_every=50)
    d = metrics.disagreement(res)
    # Measured: 0.585 rad at 0, 0.311 rad at 1.5 s, falling since about 1.1 s.
    assert d[-1] < 0.6 * d[0] and np.all(np.diff(d[-8:]) < 0)
    assert np.all(np.abs(res.dq1[-1]) < 0.5)


@pytest.mark.slow
def test_demo_network_reaches_consensus():
    # Measured: 0.585 rad at t = 0, 1.8e-4 rad at 12 s (3.1e-4 of the initial one).
    res = run(demo(), 12.0, save_every=100)
    d = metrics.disagreement(res)
    assert d[-1] < 1e-3 * d[0]
    assert np.abs(res.dq1[-1]).max() < 1e-2
