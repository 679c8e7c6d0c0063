"""Structural properties of the n-joint arm model on random states (hypothesis)."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from flexsync.arms import PlanarArms, arm_coriolis_matrix, arm_inertia_matrix

H = 1e-30  # complex step


@st.composite
def arm_and_state(draw, n):
    """One random arm with ``n`` joints and a random state ``(q1, q1')``."""
    # Physical magnitudes (no subnormals: the complex step would underflow).
    pos = st.floats(0.05, 2.0)
    fraction = st.one_of(st.just(0.0), st.floats(0.01, 1.0))
    vec = st.lists(pos, min_size=n, max_size=n).map(np.array)
    length = draw(vec)
    arm = PlanarArms.from_values(
        n_agents=1,
        n_joints=n,
        mass=draw(vec),
        length=length,
        com=length * draw(st.lists(fraction, min_size=n, max_size=n).map(np.array)),
        link_inertia=draw(vec) * 0.1,
        motor_inertia=0.01,
        stiffness=50.0,
        gravity=draw(st.floats(0.0, 20.0)),
        zero_angle=draw(st.floats(-np.pi, np.pi)),
    )
    angle = st.floats(-10.0, 10.0).filter(lambda x: x == 0 or abs(x) > 1e-6)
    q = np.array(draw(st.lists(angle, min_size=n, max_size=n)))
    v = np.array(draw(st.lists(angle, min_size=n, max_size=n)))
    return arm.pack()[0], q, v


def check_structure(p, q, v):
    D = arm_inertia_matrix(q, p)
    np.testing.assert_array_equal(D, D.T)  # symmetric by construction, exactly
    eig = np.linalg.eigvalsh(D)
    assert eig[0] > 1e-12 * eig[-1] and eig[0] > 0
    # D' = d/dt D(q + t v) by complex step: independent of the Coriolis code.
    dD = np.imag(arm_inertia_matrix(q + 1j * H * v, p.astype(complex))) / H
    C = arm_coriolis_matrix(q, v, p)
    N = dD - 2 * C
    scale = np.max(np.abs(dD)) + 2 * np.max(np.abs(C)) + 1e-300
    assert np.max(np.abs(N + N.T)) <= 1e-14 * scale
    # Christoffel form, not only skew: C + C^T = D'.
    assert np.max(np.abs(C + C.T - dD)) <= 1e-14 * scale


@settings(max_examples=150, deadline=None)
@given(arm_and_state(2))
def test_two_joints_spd_and_skew(case):
    check_structure(*case)


@settings(max_examples=150, deadline=None)
@given(arm_and_state(3))
def test_three_joints_spd_and_skew(case):
    check_structure(*case)


@settings(max_examples=50, deadline=None)
@given(arm_and_state(5))
def test_five_joints_spd_and_skew(case):
    check_structure(*case)


def test_the_check_sees_a_wrong_coriolis_matrix():
    """A Coriolis matrix that gives the right C q' but is not Christoffel is refused."""
    arm = PlanarArms.from_values(
        n_agents=1, n_joints=2, mass=1.0, length=0.5, com=0.25, link_inertia=0.02,
        motor_inertia=0.01, stiffness=50.0,
    )  # fmt: skip
    p, q, v = arm.pack()[0], np.array([0.3, 1.1]), np.array([0.7, -1.3])
    C = arm_coriolis_matrix(q, v, p)
    # Add S with S v = 0: same Coriolis torque, broken skew-symmetry.
    S = np.outer([1.0, 2.0], [v[1], -v[0]])
    assert np.allclose(S @ v, 0)
    dD = np.imag(arm_inertia_matrix(q + 1j * H * v, p.astype(complex))) / H
    N = dD - 2 * (C + S)
    assert np.max(np.abs(N + N.T)) > 0.1
