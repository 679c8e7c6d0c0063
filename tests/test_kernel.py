"""The compiled kernels against the NumPy reference, decimation, the parallel build."""

from pathlib import Path

import numba as nb
import numpy as np
import pytest

import flexsync as fs
from flexsync.closedloop import ClosedLoop
from flexsync.controllers import PaperController
from flexsync.solvers import compiled, flat, kernel, rk4
from flexsync.solvers.grid import make_grid
from flexsync.sweeps import load_sweep

FIELDS = ("q1", "dq1", "q2", "dq2", "q2d", "u", "e1", "eps", "controller_state", "identity")


def assert_close(a, b, rel=1e-12, fields=FIELDS):
    assert np.array_equal(a.t, b.t)
    for name in fields:
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape, name
        assert np.abs(x - y).max() <= rel * max(1.0, np.abs(y).max()), name


def random_network(seed=1, *, n_joints=2, realisation="sigma", motor_damping="tracking"):
    """Heterogeneous robots on a random digraph, per-edge random delays (one channel
    without delay), nominal model != plant."""
    rng = np.random.default_rng(seed)
    graph = fs.Graph.random_strongly_connected(6, 0.4, seed=seed)
    n = graph.n_agents

    def robots(scale):
        return fs.Robots.from_values(
            n_agents=n,
            n_joints=n_joints,
            inertia=scale * rng.uniform(0.03, 0.06, (n, n_joints)),
            link_damping=rng.uniform(0.0, 0.02, (n, n_joints)),
            gravity=rng.uniform(0.5, 1.5, (n, n_joints)),
            motor_inertia=rng.uniform(0.004, 0.008, (n, n_joints)),
            stiffness=rng.uniform(30.0, 60.0, (n, n_joints)),
            motor_damping=rng.uniform(0.0, 0.01, (n, n_joints)),
        )

    plant, model = robots(1.0), robots(0.9)
    delays = rng.uniform(0.15, 0.4, graph.n_edges)
    delays[2] = 0.0
    controller = PaperController(
        proposition=2,
        lam1=rng.uniform(1.0, 2.0, n),
        lam2=rng.uniform(1.0, 3.0, n),
        kd1=0.25,
        kd2=0.5,
        b1=0.5,
        b2=0.1,
        c_hat=0.01,
        realisation=realisation,
        motor_damping=motor_damping,
    )
    return fs.Scenario(
        plant=plant,
        model=model,
        graph=graph,
        controller=controller,
        q1_0=rng.uniform(0.0, 0.5, (n, n_joints)),
        dq1_0=rng.uniform(-0.1, 0.1, (n, n_joints)),
        delays=delays,
    )


def test_kernel_agrees_with_the_numpy_reference_on_the_paper_experiment():
    sc = fs.paper_scenario(0.5)
    a = fs.simulate(sc, t_end=1.2, dt=2e-3)
    b = fs.simulate(sc, t_end=1.2, dt=2e-3, solver="rk4-reference")
    assert_close(a, b)


@pytest.mark.parametrize(
    "options",
    [dict(), dict(realisation="two_state", motor_damping="velocity", n_joints=1)],
    ids=["sigma-2joints", "two_state-velocity"],
)
def test_kernel_agrees_with_the_reference_on_a_random_heterogeneous_network(options):
    sc = random_network(**options)
    ref = fs.simulate(sc, t_end=0.6, dt=0.01, solver="rk4-reference")
    res = fs.simulate(sc, t_end=0.6, dt=0.01)
    assert_close(res, ref)
    # The parallel build (one block of agents per thread), forced on a small network.
    cl = ClosedLoop.from_scenario(sc)
    grid = make_grid(0.6, 0.01, sc.delays)
    serial = rk4.integrate(cl, grid, blowup=1e6, parallel=False)
    par = rk4.integrate(cl, grid, blowup=1e6, parallel=True)
    if nb.get_num_threads() > 1:  # it ran on the parallel driver
        assert compiled.DRIVERS["rk4-parallel"].signatures
    np.testing.assert_array_equal(par[1], serial[1])
    for name in serial[2]:
        np.testing.assert_array_equal(par[2][name], serial[2][name])


@pytest.mark.parametrize("name", ["rigid", "pd"])
def test_kernel_agrees_with_the_reference_for_the_baseline_laws(name):
    """The baselines transmit other packets (motor PD: q2, q2', 0, 0) and have no
    controller state; the kernels dispatch on the law like the reference."""
    from flexsync.controllers import MotorPD, RigidConsensus

    controller = {"rigid": RigidConsensus(), "pd": MotorPD()}[name]
    sc = random_network(7, n_joints=2).replace(controller=controller)
    ref = fs.simulate(sc, t_end=0.6, dt=0.01, solver="rk4-reference")
    res = fs.simulate(sc, t_end=0.6, dt=0.01)
    assert_close(res, ref, fields=("q1", "dq1", "q2", "dq2", "u", "e1"))
    tight = fs.simulate(sc, t_end=0.6, dt=0.01, solver="dp54", rtol=1e-10, atol=1e-10)
    # RK4 converges to it at fourth order (rigid law, q1: 1.8e-6, 1.2e-7, 7.6e-9 for
    # dt = 1, 0.5, 0.25 ms).
    fine = fs.simulate(sc, t_end=0.6, dt=2.5e-4, save_every=40)
    assert_close(tight, fine, rel=2e-7, fields=("q1", "q2"))


def test_decimated_output_gives_the_same_samples():
    sc = random_network(3, n_joints=1)
    full = fs.simulate(sc, t_end=1.0, dt=0.01)
    every = fs.simulate(sc, t_end=1.0, dt=0.01, save_every=7)
    idx = np.searchsorted(full.t, every.t)
    np.testing.assert_array_equal(full.t[idx], every.t)
    assert every.t[-1] == 1.0
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(full, name)[idx], getattr(every, name), name)


def test_history_ring_is_sized_by_the_delay_not_the_horizon():
    for t_end in (5.0, 50.0):
        grid = make_grid(t_end, 1e-3, 0.5)
        assert flat.ring_size(grid.times, 0.5) == 512  # 500 steps + 2, a power of two
    grid = make_grid(5.0, 1e-3, 0.0)
    assert flat.ring_size(grid.times, 0.0) == 2


def test_ring_holds_what_the_midpoint_stages_read():
    """A delay of 62 steps of 1/1024 s: the midpoint stages into node k read back to
    node k - 63 while node k is written, 64 nodes; a ring of 64 gave 2e-5 rad errors."""
    dt = 1.0 / 1024
    sc = fs.paper_scenario(62 * dt)
    assert flat.ring_size(make_grid(0.2, dt, 62 * dt).times, 62 * dt) == 128
    a = fs.simulate(sc, t_end=0.2, dt=dt)
    b = fs.simulate(sc, t_end=0.2, dt=dt, solver="rk4-reference")
    np.testing.assert_array_equal(a.q1, b.q1)


def test_divergence_is_located_in_agent_row_and_joint():
    sc = random_network(2, n_joints=2)
    res = fs.simulate(sc, t_end=2.0, dt=0.01, blowup=0.6, throw=False)
    ref = fs.simulate(sc, t_end=2.0, dt=0.01, blowup=0.6, throw=False, solver="rk4-reference")
    assert res.status == ref.status == "diverged"
    assert res.message == ref.message
    assert res.t[-1] == ref.t[-1]


def test_parallel_blocks_default_to_large_networks_only():
    """Serial below PARALLEL_MIN_AGENTS agent-joints; from there (or forced) one block
    per numba thread."""
    threads = nb.get_num_threads()
    assert kernel.n_blocks(3, None) == 1
    assert kernel.n_blocks(kernel.PARALLEL_MIN_AGENTS - 1, None) == 1
    assert kernel.n_blocks(10, False) == 1
    assert kernel.n_blocks(kernel.PARALLEL_MIN_AGENTS, None) == threads
    assert kernel.n_blocks(10, True) == threads


def test_many_distinct_delays_land_rk4_on_the_sums_of_two():
    """73 distinct delays (a draw of the bundled Monte Carlo) have 70,226 sums of up to
    three over 40 s, more than the 40,000 steps of dt = 1 ms: RK4 lands on the 2,774
    sums of up to two, in 2.6x fewer steps, within 2e-10 rad of landing on all sums of
    three, and keeps its fourth order (4.1e-9, then 2.4e-10 rad at dt = 0.5 ms, against
    DP54 at 1e-12)."""
    sc = load_sweep(Path(fs.__file__).parent / "examples" / "monte-carlo.toml").derive(180).scenario
    ref = fs.simulate(sc, t_end=40.0, dt=0.5, solver="dp54", rtol=1e-12, atol=1e-12)
    errors = []
    for dt in (1e-3, 5e-4):
        res = fs.simulate(sc, t_end=40.0, dt=dt, save_every=round(0.5 / dt))
        assert res.stats["discontinuity_order"] == 2
        errors.append(np.abs(res.q1 - ref.q1).max())
    assert errors[0] < 1e-8 and errors[0] / errors[1] > 12
    full = fs.simulate(sc, t_end=40.0, dt=1e-3, save_every=500, discontinuity_order=3)
    assert full.stats["n_steps"] > 2.5 * 42_774
    assert np.abs(full.q1 - fs.simulate(sc, t_end=40.0, dt=1e-3, save_every=500).q1).max() < 1e-9
