"""The closed loop of a network of n-joint planar flexible arms (NumPy reference path).

The arm counterpart of :mod:`flexsync.closedloop`: the same state layout, the same
channels, the same controllers (the paper's Proposition 2 law, ``sigma`` or
``two_state`` realisation, and the baselines of
:mod:`flexsync.controllers.baselines`), but the plant and the controller's nominal model
are :class:`~flexsync.arms.PlanarArms` with configuration-dependent ``D(q1)``,
``C(q1, q1')`` and ``G(q1)``. The state of agent ``i`` is an array of shape
``(rows, n)``::

    q1, q1', q2, q2', controller states (0, 1 or 2 rows), s1, s2

Each channel delivers the sender's link jet ``(q1, q1', a1n, j1n)`` from its nominal
model, or under ``MotorPD`` and ``RigidConsensus(measure="motor")`` its motor angle
``(q2, q2', 0, 0)`` (:func:`arm_transmitted`); before ``t = 0`` the packet of the
resting past.

The baselines are Nuño et al.'s P+d law for n-DOF Euler-Lagrange systems, ``u = G(q) -
Kp sum_r a_ir (q_i - q_r(t - T_ir)) - Kd q_i'`` with the nominal arm's gravity vector:
``RigidConsensus`` with ``q`` the motor angles (``G`` at the motor angles) or the link
angles, ``MotorPD`` with the motor angles' errors and damping and ``G`` at the link
angles. They have no controller states, ``s1, s2`` stay at 0, and the signals the
paper's law defines (``eps1``, ``eps2``, ``ur``, the identity, ``q2d``) are NaN.

The controller's functions of :mod:`flexsync.controllers.paper`
(``desired_motor_sigma``, ``desired_motor_two_state``, ``motor_torque``) are
elementwise per joint and hold for arms because ``K`` and ``J`` are diagonal; the
reference torque ``u_r`` and its exact derivatives come from
:func:`flexsync.arms.arms_reference_torque_jet`.

Closed-loop identity (the design note's (20), for arms), with ``s = integral eps``::

    link:  D(q1) (q1'' + lam1 e') + C(q1, q1') eps1 + Kd1 eps1 + K (s1 - s2) + b1 e'
    motor: J (q2~'' + Lam2 q2~') + Kd2 eps2 - K (s1 - s2) + b2 q2~'

Both are constant along every trajectory when the nominal model equals the plant
(``D``, ``C``, ``K``, ``J`` of the nominal model); the constant, ``-(K (q1(0) -
q2(0)) + u_r(0))`` on the link row and its negative on the motor row, is removed by
:func:`flexsync.simulate` exactly as for the one-joint loop.

This module is the NumPy reference path of arms (``solver="rk4-reference"``); the
arms' compiled parts, :mod:`flexsync.solvers.armkernel`, compile the same functions for
every compiled solver: on ``solver="rk4"`` they agree with it to the last bit, over
every channel kind; ``bs32``, ``dp54`` and ``ros34pw2`` run them too.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix

from flexsync.arms import (
    PlanarArms,
    arm_coriolis_matrix,
    arm_gravity_torque,
    arm_inertia_matrix,
    arms_jet_rate,
    arms_link_jet,
    arms_plant_accelerations,
    arms_reference_torque_jet,
)
from flexsync.closedloop import (
    PAPER,
    PLANT_ROWS,
    Q1,
    Q2,
    RIGID,
    RIGID_MOTOR,
    V1,
    V2,
    LoopShape,
    _gain_slots,
    law_code,
    motor_packets,
    shared_arrays,
    with_history,
)
from flexsync.controllers.baselines import pd_torque
from flexsync.controllers.paper import (
    GAIN_NAMES,
    PaperController,
    desired_motor_sigma,
    desired_motor_two_state,
    motor_torque,
)

__all__ = [
    "ArmLoop",
    "arm_derivatives",
    "arm_transmitted",
    "arm_transmitted_rate",
    "is_arm_scenario",
]


def is_arm_scenario(scenario) -> bool:
    """Whether ``scenario``'s plant is a :class:`~flexsync.arms.PlanarArms`."""
    return isinstance(scenario.plant, PlanarArms)


@dataclass(frozen=True, eq=False)
class ArmLoop(LoopShape):
    """Flat arrays of an arm :class:`~flexsync.scenario.Scenario`.

    Attributes
    ----------
    plant_p, model_p : ndarray, shape (N, L)
        Packed true and nominal arms (:meth:`PlanarArms.pack`, ``L = n^2 + 5 n + 1``).
    law : int
        ``closedloop.PAPER``, ``RIGID`` (link-measured), ``RIGID_MOTOR`` or ``MOTOR_PD``.
    gains : dict of ndarray (N, n)
        ``lam1, lam2, kd1, kd2, b1, b2, c_hat`` (the paper's law) or ``kp, kd``
        (the baselines) per agent and joint.
    indptr, senders, receivers, weights, delays : ndarray
        Channels (as in :class:`~flexsync.closedloop.ClosedLoop`), delays [s].
    channels : tuple or None
        Per channel a :class:`~flexsync.channels.Channel` replacing its constant delay.
    two_state, velocity_damping : bool
        Controller realisation and motor-damping reading.
    x0 : ndarray, shape (N, rows, n)
        Initial state.
    past_jet : ndarray, shape (N, 4, n)
        The jet each arm sent before ``t = 0`` (just before it, where it varies).
    past : callable or None
        The jet sent at a time ``t <= 0``, ``(N, 4, n)``, where it varies in time.
    """

    plant_p: np.ndarray
    model_p: np.ndarray
    law: int
    gains: dict
    indptr: np.ndarray
    senders: np.ndarray
    receivers: np.ndarray
    weights: np.ndarray
    delays: np.ndarray
    channels: tuple | None
    two_state: bool
    velocity_damping: bool
    x0: np.ndarray
    past_jet: np.ndarray
    past: Callable | None
    gather: csr_matrix
    in_degree: np.ndarray

    @classmethod
    def from_scenario(cls, scenario) -> ArmLoop:
        """Compile an arm scenario (plant and model :class:`PlanarArms`)."""
        sc = scenario
        if not is_arm_scenario(sc):
            raise TypeError(f"ArmLoop needs a PlanarArms plant, got {type(sc.plant).__name__}")
        ctrl = sc.controller
        law = law_code(ctrl)
        if law < 0:
            raise ValueError(
                "arm scenarios run the paper's controller and the baselines, got "
                f"{type(ctrl).__name__}"
            )
        paper = isinstance(ctrl, PaperController)
        g = sc.graph
        n_edges = g.senders.shape[0]
        gather = csr_matrix(
            (g.weights, (g.receivers, np.arange(n_edges))), shape=(sc.n_agents, n_edges)
        )
        deg = np.bincount(g.receivers, weights=g.weights, minlength=sc.n_agents)
        loop = cls(
            plant_p=sc.plant.pack(),
            model_p=sc.nominal.pack(),
            law=law,
            gains={k: np.array(v, dtype=float) for k, v in sc.gains.items()},
            two_state=paper and ctrl.realisation == "two_state",
            velocity_damping=paper and ctrl.motor_damping == "velocity",
            gather=gather,
            in_degree=deg,
            **shared_arrays(sc, ctrl.n_states),
        )
        return with_history(loop, sc, arm_transmitted)

    def _slice(self, packed: np.ndarray, k: int) -> np.ndarray:
        n = self.n_joints
        start = n * n + k * n
        return packed[:, start : start + n]

    @property
    def model(self) -> np.ndarray:
        """Diagonal nominal parameters, shape (6, N, n), in the order of
        ``closedloop.PARAMS``: ``c_aa`` (inertia of link ``a`` and what it carries,
        about its joint), ``B1``, ``g mu``, ``J``, ``K``, ``B2`` (what
        :func:`flexsync.simulate` reads ``J`` and ``K`` from)."""
        n = self.n_joints
        diag = self.model_p[:, : n * n].reshape(-1, n, n)[:, np.arange(n), np.arange(n)]
        return np.stack([diag] + [self._slice(self.model_p, k) for k in (1, 0, 3, 2, 4)])

    @property
    def gain_rows(self) -> np.ndarray:
        """Gains stacked per agent, shape (N, 7, n): the order of ``GAIN_NAMES``, or
        ``kp, kd`` first for the baselines."""
        return np.ascontiguousarray(
            np.moveaxis(_gain_slots(None, self.gains, self.x0[:, 0].shape), 0, 1)
        )

    @property
    def stiffness(self) -> np.ndarray:
        """Nominal joint stiffnesses ``K``, shape (N, n) [N m/rad]."""
        return self._slice(self.model_p, 2)

    @property
    def motor_inertia(self) -> np.ndarray:
        """Nominal motor inertias ``J``, shape (N, n) [kg m^2]."""
        return self._slice(self.model_p, 3)


def arm_transmitted(loop: ArmLoop, x: np.ndarray) -> np.ndarray:
    """The packets the arms send, shape (N, 4, n): the link jets ``(q1, q1', a1n,
    j1n)``, or the motor angles ``(q2, q2', 0, 0)`` (``closedloop.motor_packets``)."""
    q1, v1, q2, v2 = x[:, Q1], x[:, V1], x[:, Q2], x[:, V2]
    if motor_packets(loop.law):
        return np.stack([q2, v2, 0.0 * q2, 0.0 * q2], 1)
    a1n, j1n = arms_link_jet(q1, v1, q2, v2, loop.model_p)
    return np.stack([q1, v1, a1n, j1n], 1)


def arm_transmitted_rate(loop: ArmLoop, x: np.ndarray, dx: np.ndarray) -> np.ndarray:
    """Time derivative of :func:`arm_transmitted` along ``x' = dx``, shape (N, 4, n)."""
    q1, v1, q2, v2 = x[:, Q1], x[:, V1], x[:, Q2], x[:, V2]
    a1, a2 = dx[:, V1], dx[:, V2]
    if motor_packets(loop.law):
        return np.stack([v2, a2, 0.0 * a2, 0.0 * a2], 1)
    da1n, dj1n = arms_jet_rate(q1, v1, q2, v2, a1, a2, loop.model_p)
    return np.stack([v1, a1, da1n, dj1n], 1)


def _matvec(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``m`` of shape (n, n, N) (agents last) times ``v`` of shape (N, n)."""
    return np.einsum("abi,ib->ia", m, v)


def arm_derivatives(loop: ArmLoop, x: np.ndarray, received: np.ndarray):
    """Right-hand side of the arm closed loop (NumPy).

    Parameters
    ----------
    loop : ArmLoop
    x : ndarray, shape (N, rows, n)
    received : ndarray, shape (E, 4, n)
        The jet each channel delivers now (its sender's jet at ``t - T_e``).

    Returns
    -------
    dx : ndarray, shape (N, rows, n)
    signals : dict of ndarray (N, n)
        ``u, e1, eps1, eps2, ur, identity_link, identity_motor, q2d`` (the identity
        rows less their constant).
    """
    g = loop.gains
    Pm = loop.model_p
    q1, v1, q2, v2 = x[:, Q1], x[:, V1], x[:, Q2], x[:, V2]
    s1, s2 = x[:, -2], x[:, -1]
    own = arm_transmitted(loop, x)
    deg = loop.in_degree[:, None]
    e0, e1, e2, e3 = (deg * own[:, k] - loop.gather @ received[:, k] for k in range(4))
    if loop.law != PAPER:
        return _baseline_derivatives(loop, x, e0)
    lam1, lam2, kd1, kd2, b1, b2, c_hat = (g[k] for k in GAIN_NAMES)
    a1n, j1n = own[:, 2], own[:, 3]
    ur, dur, ddur = arms_reference_torque_jet(q1, v1, a1n, j1n, e0, e1, e2, e3, Pm, lam1, kd1, b1)
    Kn, Jn, B2n = loop.stiffness, loop.motor_inertia, loop._slice(Pm, 4)
    ctrl = x[:, PLANT_ROWS:-2]
    if loop.two_state:
        q2d, dq2d, ddq2d, dc0, dc1 = desired_motor_two_state(
            q2, v2, ctrl[:, 0], ctrl[:, 1], ur, dur, ddur, e0, e1, Kn, lam1, lam2, c_hat
        )
    else:
        q2d, dq2d, ddq2d, dc0 = desired_motor_sigma(
            q2, v2, ctrl[:, 0], ur, dur, ddur, e0, e1, Kn, lam1, lam2, c_hat
        )
    u, eps2 = motor_torque(
        q2, v2, q2d, dq2d, ddq2d, ur, Jn, B2n, lam2, kd2, b2, loop.velocity_damping
    )
    eps1 = v1 + lam1 * e0
    a1, a2 = arms_plant_accelerations(q1, v1, q2, v2, u, loop.plant_p)
    # Identity rows with the nominal model's D and C.
    qT, vT, PT = q1.T, v1.T, Pm.T
    D = arm_inertia_matrix(qT, PT)
    C = arm_coriolis_matrix(qT, vT, PT)
    spring = Kn * (s1 - s2)
    dqt = v2 - dq2d
    identity_link = _matvec(D, a1 + lam1 * e1) + _matvec(C, eps1) + kd1 * eps1 + spring + b1 * e1
    identity_motor = Jn * (a2 - ddq2d + lam2 * dqt) + kd2 * eps2 - spring + b2 * dqt
    dx = np.empty_like(x)
    dx[:, Q1], dx[:, V1], dx[:, Q2], dx[:, V2] = v1, a1, v2, a2
    dx[:, PLANT_ROWS] = dc0
    if loop.two_state:
        dx[:, PLANT_ROWS + 1] = dc1
    dx[:, -2], dx[:, -1] = eps1, eps2
    signals = dict(
        u=u,
        e1=e0,
        eps1=eps1,
        eps2=eps2,
        ur=ur,
        identity_link=identity_link,
        identity_motor=identity_motor,
        q2d=q2d,
    )
    return dx, signals


def _baseline_derivatives(loop: ArmLoop, x: np.ndarray, e0: np.ndarray):
    """:func:`arm_derivatives` under a baseline law (consensus error ``e0``)."""
    q1, v1, q2, v2 = x[:, Q1], x[:, V1], x[:, Q2], x[:, V2]
    measured = q2 if loop.law == RIGID_MOTOR else q1
    gravity = arm_gravity_torque(measured.T, loop.model_p.T).T
    u = pd_torque(gravity, v1 if loop.law == RIGID else v2, e0, loop.gains["kp"], loop.gains["kd"])
    a1, a2 = arms_plant_accelerations(q1, v1, q2, v2, u, loop.plant_p)
    dx = np.zeros_like(x)
    dx[:, Q1], dx[:, V1], dx[:, Q2], dx[:, V2] = v1, a1, v2, a2
    nan = np.full_like(u, np.nan)
    signals = dict(
        u=u, e1=e0, eps1=nan, eps2=nan, ur=nan, identity_link=nan, identity_motor=nan, q2d=nan
    )
    return dx, signals
