"""The compiled RK4 of arms (the arms' parts, flexsync.solvers.armkernel, in the RK4
driver) against the NumPy reference.

The first call compiles the driver (about 30 s on the CI machine, once per machine:
numba caches it on disk); the tests then take a few seconds.
"""

import numpy as np
import pytest
from test_armloop import IDENTITY_CASES, exact_arm_scenario, random_arms

import flexsync as fs
from flexsync import armloop, metrics
from flexsync.armloop import ArmLoop
from flexsync.channels import Sampled, SineDelay, SwitchingDelay
from flexsync.closedloop import SIGNALS
from flexsync.simulate import _grid, _integrate_reference, _to_result
from flexsync.solvers import rk4


def network(n_joints, delays=True, seed=3, n_agents=4, **controller):
    """Heterogeneous arms on a random strongly connected digraph: per-edge delays (one
    channel without delay) or none, a nominal model with 10 % errors, per-agent and
    per-joint gains, motors off the links, moving links, ``c_hat != 0``."""
    rng = np.random.default_rng(seed)
    shape = (n_agents, n_joints)
    graph = fs.Graph.random_strongly_connected(n_agents, 0.4, seed=seed)
    plant = random_arms(rng, n_agents, n_joints)
    model = plant.replace(
        mass=plant.mass * rng.uniform(0.9, 1.1, shape),
        link_inertia=plant.link_inertia * rng.uniform(0.9, 1.1, shape),
        motor_inertia=plant.motor_inertia * rng.uniform(0.9, 1.1, shape),
    )
    lags = 0.0
    if delays:
        lags = rng.uniform(0.15, 0.4, graph.n_edges)
        lags[1] = 0.0
    gains = dict(
        lam1=rng.uniform(1.0, 2.0, shape),
        lam2=rng.uniform(2.0, 4.0, shape),
        kd1=rng.uniform(0.2, 0.5, n_agents),
        kd2=0.5,
        b1=0.5 if delays else 0.0,
        b2=0.1 if delays else 0.0,
        c_hat=0.01,
    )
    q1_0 = rng.uniform(-0.5, 0.5, shape)
    return fs.Scenario(
        plant=plant,
        model=model,
        graph=graph,
        controller=fs.PaperController(
            proposition=2 if delays else 1, **{**gains, **controller}
        ),  # fmt: skip
        q1_0=q1_0,
        q2_0=q1_0 + rng.uniform(-0.02, 0.02, shape),
        dq1_0=rng.uniform(-0.2, 0.2, shape),
        delays=lags,
    )


def both(sc, t_end, dt, blowup=1e6, **kw):
    loop = ArmLoop.from_scenario(sc)
    grid = _grid(sc, t_end, dt, 3, 1, "rk4")
    compiled = rk4.integrate(loop, grid, blowup=blowup, **kw)
    reference = _integrate_reference(
        loop, grid, blowup, armloop.arm_derivatives, armloop.arm_transmitted,
        armloop.arm_transmitted_rate,
    )  # fmt: skip
    return compiled, reference


def assert_agree(compiled, reference, rel=1e-12):
    times, states, signals, *rest = compiled
    np.testing.assert_array_equal(times, reference[0])
    assert states.shape == reference[1].shape
    assert np.abs(states - reference[1]).max() <= rel * np.abs(reference[1]).max()
    assert signals.keys() == reference[2].keys()
    for name, ref in reference[2].items():
        assert np.abs(signals[name] - ref).max() <= rel * max(1.0, np.abs(ref).max()), name
    assert tuple(rest) == tuple(reference[3:])


# Measured: compiled and reference agree to the last bit (maximum difference 0 in every
# state and signal, all cases); 1e-12 is the requirement.
@pytest.mark.parametrize(
    "n_joints, delays, options",
    [
        (1, True, {}),
        (2, True, dict(realisation="two_state", motor_damping="velocity")),
        (3, True, {}),
        (2, False, {}),
        (3, False, dict(realisation="two_state")),
    ],
    ids=["n1-delays", "n2-delays-two_state", "n3-delays", "n2-no-delay", "n3-no-delay-two_state"],
)
def test_compiled_arms_agree_with_the_reference(n_joints, delays, options):
    sc = network(n_joints, delays, **options)
    compiled, reference = both(sc, 0.5, 5e-3)
    assert compiled[3] == "success"
    # The loop moves and the channels matter: the run crosses the releases.
    assert np.abs(compiled[2]["u"]).max() > 0.1
    assert np.abs(compiled[2]["e1"]).max() > 0.05
    assert_agree(compiled, reference)


BASELINES = {
    "pd": fs.MotorPD(kp=2.0, kd=1.0),
    "rigid-motor": fs.RigidConsensus(kp=2.0, kd=1.0),
    "rigid-link": fs.RigidConsensus(measure="link"),
}


@pytest.mark.parametrize("n_joints", [2, 3])
@pytest.mark.parametrize("law", list(BASELINES))
def test_compiled_baselines_agree_with_the_reference(law, n_joints):
    """The baselines on arms: the compiled kernel is the reference to the last bit,
    states and signals (NaN where the law does not define them)."""
    sc = network(n_joints, True).replace(controller=BASELINES[law])
    compiled, reference = both(sc, 0.5, 5e-3)
    assert compiled[3] == reference[3] == "success"
    assert np.abs(compiled[2]["u"]).max() > 0.1 and np.abs(compiled[2]["e1"]).max() > 0.05
    assert np.isnan(compiled[2]["eps1"]).all() and np.isnan(compiled[2]["identity_link"]).all()
    np.testing.assert_array_equal(compiled[1], reference[1])
    for name, ref in reference[2].items():
        np.testing.assert_array_equal(compiled[2][name], ref, err_msg=name)
    assert tuple(compiled[3:]) == tuple(reference[3:])


def every_channel_kind(sc):
    """``sc`` with its channels cycling through every kind the compiled kernels run
    (sine, switching, jitter, random walk, sampled with loss) and a plain delay."""
    kinds = [
        SineDelay(mean=0.25, amplitude=0.05, frequency=0.7),
        SwitchingDelay((0.0, 0.4, 0.7), (0.3, 0.1, 0.35)),
        SwitchingDelay.jitter(minimum=0.05, spread=0.2, period=0.1, t_end=1.0, seed=1),
        SwitchingDelay.random_walk(
            start=0.3, step=0.05, lower=0.1, upper=0.5, period=0.2, t_end=1.0, seed=2
        ),  # fmt: skip
        Sampled(rate=20.0, delay=0.12, loss=0.2, seed=3),
        None,
    ]
    return sc.replace(channels=[kinds[e % len(kinds)] for e in range(sc.graph.n_edges)])


def swinging(t):
    """A past that varies in time: arms swinging at 1 rad/s before the start."""
    return 0.2 * np.sin(t + np.arange(8.0)[:4, None]), 0.2 * np.cos(t + np.arange(8.0)[:4, None])


def both_ways(sc, t_end, dt, parallel=False):
    loop = ArmLoop.from_scenario(sc)
    grid = _grid(sc, t_end, dt, 3, 1, "rk4")
    compiled = rk4.integrate(loop, grid, parallel=parallel)
    reference = _integrate_reference(
        loop, grid, 1e6, armloop.arm_derivatives, armloop.arm_transmitted,
        armloop.arm_transmitted_rate,
    )  # fmt: skip
    assert compiled[3] == reference[3] == "success"
    return compiled, reference


@pytest.mark.parametrize("law", ["paper", "pd"])
@pytest.mark.parametrize("parallel", [False, True])
def test_compiled_arms_over_every_channel_kind_agree_with_the_reference(law, parallel):
    """Arms over time-varying, sampled and lossy channels: the compiled kernel (serial
    and in blocks) is the reference to the last bit."""
    sc = every_channel_kind(network(2, True))
    if law != "paper":
        sc = sc.replace(controller=BASELINES[law])
    compiled, reference = both_ways(sc, 1.0, 5e-3, parallel)
    assert np.abs(compiled[2]["e1"]).max() > 0.05
    np.testing.assert_array_equal(compiled[1], reference[1])
    for name, ref in reference[2].items():
        np.testing.assert_array_equal(compiled[2][name], ref, err_msg=name)


def test_compiled_arms_with_a_past_that_varies_agree_with_the_reference():
    """A past that varies in time (PastFunction): the compiled kernel samples it into its
    history ring, the reference evaluates it. Measured 1.0e-12 rad apart (links moving
    0.2 rad), as for one-joint robots (tests/test_history.py)."""
    sc = every_channel_kind(network(2, True)).replace(history=fs.PastFunction(swinging))
    compiled, reference = both_ways(sc, 1.0, 5e-3)
    assert np.abs(compiled[1] - reference[1]).max() < 5e-12


@pytest.mark.parametrize("law", ["paper", "pd"])
def test_parallel_blocks_give_the_serial_result(law):
    sc = network(2, True, n_agents=5)
    if law != "paper":
        sc = sc.replace(controller=BASELINES[law])
    loop = ArmLoop.from_scenario(sc)
    grid = _grid(sc, 0.3, 5e-3, 3, 1, "rk4")  # past the first releases (0.17, 0.29 s)
    serial = rk4.integrate(loop, grid, parallel=False)
    par = rk4.integrate(loop, grid, parallel=True)
    np.testing.assert_array_equal(par[1], serial[1])
    for name in serial[2]:
        np.testing.assert_array_equal(par[2][name], serial[2][name])


@pytest.mark.parametrize("n_joints, delays, t_end, tol", IDENTITY_CASES)
def test_compiled_identity_residual_when_the_model_is_exact(n_joints, delays, t_end, tol):
    """The design note's identity (20) on the compiled path, at the reference's level:
    the tolerances of tests/test_armloop.py; measured here 1.1e-9, 2.0e-9, 6.2e-6 and
    2.5e-5 (the reference's values: the two paths agree to the last bit)."""
    sc = exact_arm_scenario(n_joints, delays)
    loop = ArmLoop.from_scenario(sc)
    grid = _grid(sc, t_end, 1e-3, 3, 1, "rk4")
    res = _to_result(sc, loop, grid, rk4.integrate(loop, grid), "rk4", 0.0)
    assert np.abs(res.u).max() > 0.5
    assert metrics.identity_residual(res).max() < tol


def test_compiled_identity_fails_with_an_uncertain_model():
    sc = exact_arm_scenario(2, 0.0)
    sc = sc.replace(model=sc.plant.replace(mass=sc.plant.mass * 1.05))
    loop = ArmLoop.from_scenario(sc)
    grid = _grid(sc, 0.25, 1e-3, 3, 1, "rk4")
    res = _to_result(sc, loop, grid, rk4.integrate(loop, grid), "rk4", 0.0)
    assert metrics.identity_residual(res).max() > 1e-3


@pytest.mark.parametrize(
    "n_joints, delays, t_end, dt, blowup",
    [(2, True, 3.0, 0.03, 1e6), (3, False, 1.0, 5e-3, 0.55)],
    ids=["unstable-step", "bound"],
)
def test_divergence_stops_like_the_reference(n_joints, delays, t_end, dt, blowup):
    """A step beyond RK4's stability limit for the joint resonances (up to 150 rad/s
    here, dt = 30 ms), and a run leaving a small bound: the same node, entry and
    evaluations as the reference, and the same message."""
    sc = network(n_joints, delays, seed=5)
    compiled, reference = both(sc, t_end, dt, blowup)
    assert compiled[3] == "diverged" and compiled[4] < t_end
    assert_agree(compiled, reference)
    loop = ArmLoop.from_scenario(sc)
    grid = _grid(sc, t_end, dt, 3, 1, "rk4")
    message = _to_result(sc, loop, grid, compiled, "rk4", 0.0).message
    assert message == _to_result(sc, loop, grid, reference, "rk4", 0.0).message
    assert message.startswith(f"simulation diverged at t = {compiled[4]:.6g} s: robot ")


def test_shapes_and_signals():
    sc = network(3, True, realisation="two_state")
    loop = ArmLoop.from_scenario(sc)
    grid = _grid(sc, 0.2, 5e-3, 3, 4, "rk4")
    times, states, signals, status, failed_time, failed_index, n_rhs = rk4.integrate(loop, grid)
    T = grid.record.size
    assert times.shape == (T,) and times[-1] == 0.2
    assert states.shape == (T, 4, 4 + 2 + 2, 3)
    np.testing.assert_array_equal(states[0], loop.x0)
    _, sig0 = armloop.arm_derivatives(loop, loop.x0, loop.past_jet[loop.senders])
    assert tuple(signals) == tuple(sig0) == SIGNALS
    assert all(v.shape == (T, 4, 3) for v in signals.values())
    assert (status, failed_time, failed_index) == ("success", None, None)
    # Four evaluations per step, one more at each node equal to a delay.
    assert n_rhs == 1 + 4 * grid.n_steps + np.count_nonzero(grid.jump)
