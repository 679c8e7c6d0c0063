"""n-joint planar flexible arms: closed forms, exact derivatives, energy, n = 1 reduction."""

import numpy as np
import pytest
import sympy as sp
from numba import njit

from flexsync.arms import (
    PlanarArms,
    arm_coriolis_matrix,
    arm_energy,
    arm_gravity_torque,
    arm_inertia_matrix,
    arm_jet_rate,
    arm_link_jet,
    arm_plant_accelerations,
    arm_reference_torque_jet,
    arms_jet_rate,
    arms_link_jet,
    arms_plant_accelerations,
    arms_reference_torque_jet,
    parameter_size,
    two_link_arm,
)
from flexsync.controllers.paper import reference_torque_jet
from flexsync.robots import link_acceleration, link_jerk, link_jet_rate, motor_acceleration

H = 1e-30  # complex step


def random_arms(rng, n_agents, n_joints, *, damping=True, zero_angle=None):
    """Heterogeneous arms with parameters of a lab-size robot, scattered by +-50 %."""

    def scatter(x):
        return x * rng.uniform(0.5, 1.5, size=(n_agents, n_joints))

    length = scatter(0.3)
    return PlanarArms.from_values(
        n_agents=n_agents,
        n_joints=n_joints,
        mass=scatter(1.0),
        length=length,
        com=length * rng.uniform(0.2, 0.8, size=(n_agents, n_joints)),
        link_inertia=scatter(0.01),
        motor_inertia=scatter(0.01),
        stiffness=scatter(80.0),
        link_damping=scatter(0.05) if damping else 0.0,
        motor_damping=scatter(0.02) if damping else 0.0,
        gravity=9.81,
        zero_angle=rng.uniform(-np.pi, np.pi, n_agents) if zero_angle is None else zero_angle,
    )


# ---------------------------------------------------------------------------
# An independent model: sympy Lagrangian from the centre-of-mass positions.


def sympy_arm(n):
    """``(D, C, G, E)`` of the rigid arm from positions, as NumPy functions.

    Arguments ``(q, v, m, l, lc, I, g, zero_angle)``; ``C`` from the Christoffel
    symbols of the sympy ``D``; ``E`` the kinetic plus gravity energy of the links.
    """
    q, v = sp.symbols(f"q0:{n}"), sp.symbols(f"v0:{n}")
    m, ln, lc, inertia = (sp.symbols(f"{s}0:{n}") for s in ("m", "l", "lc", "I"))
    g, zero = sp.symbols("g zero")
    kinetic = potential = 0
    x = y = 0
    theta = zero
    for k in range(n):
        theta = theta + q[k]
        xc, yc = x + lc[k] * sp.cos(theta), y + lc[k] * sp.sin(theta)
        dx = sum(sp.diff(xc, q[j]) * v[j] for j in range(n))
        dy = sum(sp.diff(yc, q[j]) * v[j] for j in range(n))
        omega = sum(v[: k + 1])
        kinetic += (m[k] * (dx**2 + dy**2) + inertia[k] * omega**2) / 2
        potential += m[k] * g * yc
        x, y = x + ln[k] * sp.cos(theta), y + ln[k] * sp.sin(theta)
    D = sp.Matrix(n, n, lambda i, j: sp.diff(kinetic, v[i], v[j]))

    def christoffel(i, j):
        return sum(
            (sp.diff(D[i, j], q[k]) + sp.diff(D[i, k], q[j]) - sp.diff(D[j, k], q[i])) * v[k] / 2
            for k in range(n)
        )

    C = sp.Matrix(n, n, christoffel)
    G = sp.Matrix([sp.diff(potential, q[i]) for i in range(n)])
    return sp.lambdify(
        (q, v, m, ln, lc, inertia, g, zero), [D, C, G, kinetic + potential], cse=True
    )


@pytest.fixture(scope="module")
def sympy_models():
    return {n: sympy_arm(n) for n in (2, 3)}


@pytest.mark.parametrize("n", [2, 3])
def test_matrices_match_an_independent_lagrangian(sympy_models, rng, n):
    arms = random_arms(rng, 5, n)
    q, v = rng.uniform(-np.pi, np.pi, (5, n)), rng.normal(0, 2, (5, n))
    D, C, G = arms.inertia_matrix(q), arms.coriolis_matrix(q, v), arms.gravity_torque(q)
    zeros = np.zeros((5, n))
    E = arms.energy(q, v, q, zeros)  # springs relaxed, motors at rest
    for i in range(5):
        fields = [getattr(arms, f)[i] for f in ("mass", "length", "com", "link_inertia")]
        Ds, Cs, Gs, Es = sympy_models[n](q[i], v[i], *fields, 9.81, arms.zero_angle[i])
        np.testing.assert_allclose(D[i], Ds, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(C[i], Cs, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(G[i], np.ravel(Gs), rtol=1e-12, atol=1e-13)
        assert E[i] == pytest.approx(Es, rel=1e-13, abs=1e-13)


def test_two_link_arm_against_the_textbook(rng):
    """Spong, Hutchinson, Vidyasagar (2006), Sec. 7.4.2: the planar elbow manipulator."""
    arms = random_arms(rng, 6, 2, zero_angle=0.0)
    q, dq = rng.uniform(-np.pi, np.pi, (6, 2)), rng.normal(0, 3, (6, 2))
    m1, m2 = arms.mass.T
    l1, _ = arms.length.T
    lc1, lc2 = arms.com.T
    I1, I2 = arms.link_inertia.T
    g = arms.gravity
    c2 = np.cos(q[:, 1])
    d11 = m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * c2) + I1 + I2
    d12 = m2 * (lc2**2 + l1 * lc2 * c2) + I2
    d22 = m2 * lc2**2 + I2
    h = -m2 * l1 * lc2 * np.sin(q[:, 1])
    c11, c12, c21, c22 = h * dq[:, 1], h * (dq[:, 0] + dq[:, 1]), -h * dq[:, 0], 0 * h
    g2 = m2 * lc2 * g * np.cos(q[:, 0] + q[:, 1])
    g1 = (m1 * lc1 + m2 * l1) * g * np.cos(q[:, 0]) + g2
    D = np.stack([np.stack([d11, d12], -1), np.stack([d12, d22], -1)], 1)
    C = np.stack([np.stack([c11, c12], -1), np.stack([c21, c22], -1)], 1)
    np.testing.assert_allclose(arms.inertia_matrix(q), D, rtol=1e-14, atol=1e-16)
    np.testing.assert_allclose(arms.coriolis_matrix(q, dq), C, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(arms.gravity_torque(q), np.stack([g1, g2], -1), rtol=1e-13)


def test_preset_and_packing():
    for k in (1, 2, 3):  # N = n = 2 too: per-joint values are not read per agent
        assert np.array_equal(two_link_arm(k).mass, np.tile([1.2, 0.8], (k, 1)))
    arm = two_link_arm(3)
    assert (arm.n_agents, arm.n_joints) == (3, 2)
    np.testing.assert_array_equal(arm.mass[1], [1.2, 0.8])
    np.testing.assert_array_equal(arm.stiffness[2], [100.0, 60.0])
    np.testing.assert_allclose(arm.link_inertia[0], [1.2 * 0.16 / 12, 0.8 * 0.09 / 12])
    p = arm.pack()
    assert p.shape == (3, parameter_size(2)) == (3, 15)
    # c11 = I1 + m1 lc1^2 + l1^2 m2, c12 = l1 m2 lc2, g mu = g (m1 lc1 + l1 m2, m2 lc2).
    c11 = 1.2 * 0.16 / 12 + 1.2 * 0.04 + 0.16 * 0.8
    np.testing.assert_allclose(p[0, :4], [c11, 0.4 * 0.8 * 0.15, 0.4 * 0.8 * 0.15, 0.006 + 0.018])
    np.testing.assert_allclose(p[0, 4:6], 9.81 * np.array([1.2 * 0.2 + 0.4 * 0.8, 0.8 * 0.15]))
    np.testing.assert_array_equal(p[0, 8:10], [100.0, 60.0])
    np.testing.assert_array_equal(p[0, 10:12], [0.01, 0.005])
    assert p[0, 14] == 0.0
    assert arm == two_link_arm(3) and arm != arm.replace(gravity=np.zeros(3))
    assert arm.subset([0]).n_agents == 1


def test_validation_names_field_value_and_rule():
    arm = two_link_arm(2)
    with pytest.raises(ValueError, match=r"PlanarArms.stiffness\[agent 1, joint 0\] must be > 0"):
        arm.replace(stiffness=np.array([[1.0, 1.0], [-1.0, 1.0]]))
    with pytest.raises(ValueError, match=r"PlanarArms.mass\[agent 0, joint 1\] must be >= 0"):
        arm.replace(mass=np.array([[1.0, -0.1], [1.0, 1.0]]))
    with pytest.raises(ValueError, match=r"link_inertia \+ mass \* com\*\*2 \[agent 0, joint 1\]"):
        arm.replace(com=np.array([[0.1, 0.0], [0.1, 0.1]]), link_inertia=np.zeros((2, 2)))
    with pytest.raises(ValueError, match=r"PlanarArms.gravity must have shape \(2,\)"):
        arm.replace(gravity=np.ones(3))
    with pytest.raises(ValueError, match=r"PlanarArms.gravity\[agent 1\] must be >= 0"):
        arm.replace(gravity=np.array([9.81, -9.81]))
    with pytest.raises(ValueError, match=r"PlanarArms.zero_angle must be finite"):
        arm.replace(zero_angle=np.array([0.0, np.nan]))
    with pytest.raises(ValueError, match=r"PlanarArms.length must be a scalar"):
        PlanarArms.from_values(
            n_agents=2, n_joints=2, mass=1, length=np.ones(3), com=0.1, link_inertia=0.1,
            motor_inertia=0.1, stiffness=1,
        )  # fmt: skip
    with pytest.raises(TypeError, match="PlanarArms.gravity must be numeric"):
        PlanarArms.from_values(
            n_agents=1, n_joints=1, mass=1, length=1, com=0.5, link_inertia=0.1,
            motor_inertia=0.1, stiffness=1, gravity="down",
        )  # fmt: skip
    with pytest.raises(ValueError, match="read-only"):
        arm.mass[0, 0] = 2.0
    with pytest.raises(ValueError, match=r"q1 must have shape \(agent, joint\) = \(2, 2\)"):
        arm.inertia_matrix(np.zeros((2, 3)))


# ---------------------------------------------------------------------------
# Exact derivatives: complex step (and high-order finite differences) along smooth
# synthetic trajectories.


def trajectory(rng, n, k=4):
    """A smooth trajectory ``t -> [x, x', x'', x''']`` of an n-vector (complex t allowed)."""
    amp = rng.uniform(0.3, 1.0, (k, n))
    om = rng.uniform(0.5, 3.0, (k, n))
    ph = rng.uniform(0, 2 * np.pi, (k, n))
    off = rng.uniform(-1, 1, n)

    def jet(t):
        arg = om * t + ph
        s, c = np.sin(arg), np.cos(arg)
        return [
            off + (amp * s).sum(0),
            (amp * om * c).sum(0),
            -(amp * om**2 * s).sum(0),
            -(amp * om**3 * c).sum(0),
        ]

    return jet


def complex_step(f, t):
    """``d/dt f(t)`` for every output of ``f`` (a tuple of arrays)."""
    return [np.imag(y) / H for y in f(t + 1j * H)]


def fd8(f, t, h=1e-3):
    """Eighth-order central difference of every output of ``f``."""
    w = np.array([1 / 280, -4 / 105, 1 / 5, -4 / 5, 0, 4 / 5, -1 / 5, 4 / 105, -1 / 280])
    ys = [f(t + k * h) for k in range(-4, 5)]
    return [sum(wk * y[i] for wk, y in zip(w, ys, strict=True)) / h for i in range(len(ys[0]))]


def rel_err(a, b):
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))) / np.max(np.abs(b)))


@pytest.mark.parametrize("n", [2, 3])
def test_reference_torque_derivatives_are_exact(rng, n):
    p = random_arms(rng, 1, n).pack()[0]
    q, e = trajectory(rng, n), trajectory(rng, n)
    lam1, kd1, b1 = rng.uniform(0.5, 2, n), rng.uniform(0.1, 1, n), rng.uniform(0, 1, n)

    def ur_jet(t, bad_jerk=0.0):
        q0, q1, q2, q3 = q(t)
        return arm_reference_torque_jet(q0, q1, q2, q3 + bad_jerk, *e(t), p, lam1, kd1, b1)

    worst = 0.0
    for t in rng.uniform(0, 10, 5):
        ur, dur, ddur = ur_jet(t)
        d_ur, d_dur, _ = complex_step(ur_jet, t)
        worst = max(worst, rel_err(dur, d_ur), rel_err(ddur, d_dur))
        f_ur, f_dur, _ = fd8(ur_jet, t)
        assert rel_err(dur, f_ur) < 1e-9 and rel_err(ddur, f_dur) < 1e-9
    assert worst < 1e-13
    # The check sees a wrong input: a jerk off by 1e-6 rad/s^3.
    _, dur, ddur = ur_jet(1.0, bad_jerk=1e-6)
    assert rel_err(ddur, complex_step(ur_jet, 1.0)[1]) > 1e-8


@pytest.mark.parametrize("n", [2, 3])
def test_jet_rate_is_exact_along_any_motion(rng, n):
    p = random_arms(rng, 1, n).pack()[0]
    q, m = trajectory(rng, n), trajectory(rng, n)  # link and motor angles, not a solution

    def jet(t):
        q0, q1 = q(t)[:2]
        m0, m1 = m(t)[:2]
        return arm_link_jet(q0, q1, m0, m1, p)

    worst = 0.0
    for t in rng.uniform(0, 10, 5):
        q0, q1, q2, _ = q(t)
        m0, m1, m2, _ = m(t)
        da1n, dj1n = arm_jet_rate(q0, q1, m0, m1, q2, m2, p)
        d_a1n, d_j1n = complex_step(jet, t)
        worst = max(worst, rel_err(da1n, d_a1n), rel_err(dj1n, d_j1n))
        f_a1n, f_j1n = fd8(jet, t)
        assert rel_err(da1n, f_a1n) < 1e-8 and rel_err(dj1n, f_j1n) < 1e-8
        # Along the nominal motion the rate of a1n is j1n.
        a1n, j1n = arm_link_jet(q0, q1, m0, m1, p)
        np.testing.assert_allclose(arm_jet_rate(q0, q1, m0, m1, a1n, m2, p)[0], j1n, rtol=1e-13)
    assert worst < 1e-12
    # A wrong motor acceleration changes dj1n (and only dj1n) measurably.
    q0, q1, q2, _ = q(1.0)
    m0, m1, m2, _ = m(1.0)
    good, bad = arm_jet_rate(q0, q1, m0, m1, q2, m2, p), arm_jet_rate(q0, q1, m0, m1, q2, m2 + 1, p)
    np.testing.assert_array_equal(good[0], bad[0])
    assert rel_err(bad[1], good[1]) > 1e-3


@pytest.mark.parametrize("n", [2, 3])
def test_link_jet_is_the_models_own_acceleration_and_jerk(rng, n):
    """Motors set by inverse dynamics make q(t) a motion of the model: a1n = q'', j1n = q'''."""
    arms = random_arms(rng, 1, n)
    p = arms.pack()[0]
    q = trajectory(rng, n)
    K, B1 = arms.stiffness[0], arms.link_damping[0]

    def motor(t):
        q0, q1, q2, _ = q(t)
        D, C, G = (
            arm_inertia_matrix(q0, p),
            arm_coriolis_matrix(q0, q1, p),
            arm_gravity_torque(q0, p),
        )
        return (q0 + (D @ q2 + C @ q1 + G + B1 * q1) / K,)

    for t in rng.uniform(0, 10, 4):
        q0, q1, q2, q3 = q(t)
        (m0,), (m1,) = motor(t), complex_step(motor, t)
        a1n, j1n = arm_link_jet(q0, q1, m0, m1, p)
        assert rel_err(a1n, q2) < 1e-12 and rel_err(j1n, q3) < 1e-11


# ---------------------------------------------------------------------------
# Energy.


def test_energy_rate_is_the_power_balance(rng):
    for n in (2, 3):
        for damping in (False, True):
            arms = random_arms(rng, 4, n, damping=damping)
            P = arms.pack()
            x = [rng.normal(0, 1, (4, n)) for _ in range(4)]
            u = rng.normal(0, 1, (4, n)) if damping else np.zeros((4, n))
            a1, a2 = arms_plant_accelerations(*x, u, P)
            rate = [x[1], a1, x[3], a2]
            moved = [xi + 1j * H * ri for xi, ri in zip(x, rate, strict=True)]
            dE = np.imag(arm_energy(*(m.T for m in moved), P.T)) / H
            power = np.sum(
                u * x[3] - arms.link_damping * x[1] ** 2 - arms.motor_damping * x[3] ** 2, 1
            )
            scale = np.max(np.abs(arms.energy(*x))) + np.max(np.abs(power))
            assert np.max(np.abs(dE - power)) / scale < 1e-13


def rk4_free_arm(arms, x0, t_end, dt):
    """RK4 (plain NumPy, no delays) of the free arm; final state and worst energy drift."""
    P = arms.pack()
    zero = np.zeros_like(x0[0])

    def f(x):
        a1, a2 = arms_plant_accelerations(x[0], x[1], x[2], x[3], zero, P)
        return np.stack([x[1], a1, x[3], a2])

    x = np.stack(x0)
    e0 = arms.energy(*x)
    drift = 0.0
    for _ in range(round(t_end / dt)):
        k1 = f(x)
        k2 = f(x + dt / 2 * k1)
        k3 = f(x + dt / 2 * k2)
        k4 = f(x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        drift = max(drift, np.max(np.abs(arms.energy(*x) - e0) / np.abs(e0)))
    return x, drift


def test_rk4_conserves_energy_to_fourth_order(rng):
    """Energy drift of RK4 on the free, undamped arm: O(dt^4), in fact O(dt^5).

    The state error of RK4 is fourth order (checked here against dt/2); the energy
    error of a conservative system is one order better: the fitted slope is 5, as for
    the plain pendulum below (a property of RK4, not of the arm).
    """
    arms = random_arms(rng, 3, 2, damping=False)
    q1 = rng.uniform(-1, 1, (3, 2))
    x0 = [q1, rng.normal(0, 2, (3, 2)), q1 + rng.normal(0, 0.05, (3, 2)), np.zeros((3, 2))]
    dts = np.array([4e-3, 2e-3, 1e-3, 5e-4])
    runs = [rk4_free_arm(arms, x0, 0.4, dt) for dt in dts]
    drift = np.array([r[1] for r in runs])
    ends = [r[0] for r in runs]
    state_err = np.array([np.max(np.abs(a - b)) for a, b in zip(ends[:-1], ends[1:], strict=True)])
    energy_slope = np.polyfit(np.log(dts), np.log(drift), 1)[0]
    state_slope = np.polyfit(np.log(dts[:-1]), np.log(state_err), 1)[0]
    assert abs(state_slope - 4) < 0.3, (state_err, state_slope)
    assert abs(energy_slope - 5) < 0.3, (drift, energy_slope)
    assert drift[-1] < 1e-7

    def pendulum(dt, t_end=10.0):
        x = np.array([2.5, 0.0])

        def f(x):
            return np.array([x[1], -np.sin(x[0])])

        for _ in range(round(t_end / dt)):
            k1 = f(x)
            k2 = f(x + dt / 2 * k1)
            k3 = f(x + dt / 2 * k2)
            k4 = f(x + dt * k3)
            x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return abs(x[1] ** 2 / 2 - np.cos(x[0]) + np.cos(2.5))

    dts = np.array([0.04, 0.02, 0.01])
    slope = np.polyfit(np.log(dts), np.log([pendulum(dt) for dt in dts]), 1)[0]
    assert abs(slope - 5) < 0.3


# ---------------------------------------------------------------------------
# One joint: the functions of robots.py and controllers/paper.py.


def test_one_joint_reduces_to_the_decoupled_robot(rng):
    N = 50
    arms = PlanarArms.from_values(
        n_agents=N, n_joints=1, mass=rng.uniform(0.5, 2, N), length=0.3,
        com=rng.uniform(0.05, 0.3, N), link_inertia=rng.uniform(0.001, 0.01, N),
        motor_inertia=rng.uniform(0.004, 0.008, N), stiffness=rng.uniform(30, 60, N),
        link_damping=rng.uniform(0, 0.02, N), motor_damping=rng.uniform(0, 0.01, N),
        gravity=9.81, zero_angle=-np.pi / 2,
    )  # fmt: skip
    P = arms.pack()
    inertia = (arms.link_inertia + arms.mass * arms.com**2)[:, 0]
    mgl = 9.81 * (arms.mass * arms.com)[:, 0]
    B, K = arms.link_damping[:, 0], arms.stiffness[:, 0]
    J, B2 = arms.motor_inertia[:, 0], arms.motor_damping[:, 0]
    q1, v1, q2, v2, a1, a2, u, *e = (rng.normal(0, 1, (N, 1)) for _ in range(11))
    lam1, kd1, b1 = (rng.uniform(0.1, 2, (N, 1)) for _ in range(3))
    s = [x[:, 0] for x in (q1, v1, q2, v2, a1, a2, u)]
    a1n = link_acceleration(s[0], s[1], s[2], inertia, B, mgl, K)
    j1n = link_jerk(s[0], s[1], a1n, s[3], inertia, B, mgl, K)
    got = arms_link_jet(q1, v1, q2, v2, P)
    np.testing.assert_allclose(got[0][:, 0], a1n, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(got[1][:, 0], j1n, rtol=1e-13, atol=1e-12)
    rate = link_jet_rate(s[0], s[1], s[4], s[5], a1n, s[3], inertia, B, mgl, K)
    got = arms_jet_rate(q1, v1, q2, v2, a1, a2, P)
    np.testing.assert_allclose(got[0][:, 0], rate[2], rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(got[1][:, 0], rate[3], rtol=1e-13, atol=1e-11)
    ref = reference_torque_jet(
        s[0], s[1], s[4], s[5], *(x[:, 0] for x in e), inertia, B, mgl,
        lam1[:, 0], kd1[:, 0], b1[:, 0],
    )  # fmt: skip
    got = arms_reference_torque_jet(q1, v1, a1, a2, *e, P, lam1, kd1, b1)
    for want, have in zip(ref, got, strict=True):
        np.testing.assert_allclose(have[:, 0], want, rtol=1e-13, atol=1e-13)
    got = arms_plant_accelerations(q1, v1, q2, v2, u, P)
    np.testing.assert_allclose(got[0][:, 0], a1n, rtol=1e-13, atol=1e-13)
    want = motor_acceleration(s[0], s[2], s[3], s[6], J, B2, K)
    np.testing.assert_allclose(got[1][:, 0], want, rtol=1e-14)
    np.testing.assert_allclose(arms.inertia_matrix(q1)[:, 0, 0], inertia, rtol=1e-15)
    np.testing.assert_allclose(arms.gravity_torque(q1)[:, 0], mgl * np.sin(s[0]), rtol=1e-12)


# ---------------------------------------------------------------------------
# Compiled per-agent functions agree with the NumPy path.


@njit
def _compiled_all(q1, v1, q2, v2, a1, a2, u, e0, e1, e2, e3, p, lam1, kd1, b1):
    jet = arm_link_jet(q1, v1, q2, v2, p)
    rate = arm_jet_rate(q1, v1, q2, v2, a1, a2, p)
    ref = arm_reference_torque_jet(q1, v1, jet[0], jet[1], e0, e1, e2, e3, p, lam1, kd1, b1)
    acc = arm_plant_accelerations(q1, v1, q2, v2, u, p)
    mats = (arm_inertia_matrix(q1, p), arm_coriolis_matrix(q1, v1, p))
    return jet, rate, ref, acc, mats, arm_gravity_torque(q1, p), arm_energy(q1, v1, q2, v2, p)


def test_compiled_functions_match_the_numpy_path(rng):
    for n in (1, 2, 3):
        arms = random_arms(rng, 4, n)
        P = arms.pack()
        for i in range(4):
            x = [rng.normal(0, 1, n) for _ in range(11)]
            gains = [rng.uniform(0.1, 2, n) for _ in range(3)]
            got = _compiled_all(*x, P[i], *gains)
            jet = arms_link_jet(*(xi[None] for xi in x[:4]), P[i : i + 1])
            rate = arms_jet_rate(*(xi[None] for xi in x[:6]), P[i : i + 1])
            ref = arms_reference_torque_jet(
                x[0][None], x[1][None], jet[0], jet[1], *(xi[None] for xi in x[7:11]),
                P[i : i + 1], *(g[None] for g in gains),
            )  # fmt: skip
            acc = arms_plant_accelerations(*(xi[None] for xi in (*x[:4], x[6])), P[i : i + 1])
            wants = (*jet, *rate, *ref, *acc)
            for have, want in zip((*got[0], *got[1], *got[2], *got[3]), wants, strict=True):
                np.testing.assert_allclose(have, want[0], rtol=1e-14, atol=1e-13)
            sub = arms.subset([i])
            np.testing.assert_allclose(got[4][0], sub.inertia_matrix(x[0][None])[0], rtol=1e-15)
            np.testing.assert_allclose(
                got[4][1], sub.coriolis_matrix(x[0][None], x[1][None])[0], rtol=1e-14, atol=1e-15
            )
            np.testing.assert_allclose(got[5], sub.gravity_torque(x[0][None])[0], rtol=1e-14)
            assert got[6] == pytest.approx(sub.energy(*(xi[None] for xi in x[:4]))[0], rel=1e-14)
