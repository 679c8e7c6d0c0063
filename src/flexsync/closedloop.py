"""A scenario compiled into flat arrays, and the one description of its dynamics.

The closed-loop state of agent ``i`` is an array of shape ``(rows, n)``::

    q1, q1', q2, q2', controller states (1 or 2 rows), s1, s2

where ``s = integral of eps`` is carried for the closed-loop identity check. Each
channel ``e`` (``senders[e] -> receivers[e]``, delay ``delays[e]``) delivers the
sender's *link jet* ``(q1, q1', q1'', q1''')``: the first two measured, the last two
from the sender's nominal model at its (delayed) state. Before ``t = 0`` it is the
history's (:mod:`flexsync.history`; by default the constant ``(q1(0), 0, 0, 0)``).

:func:`agent_dynamics` is elementwise (scalars or arrays): the NumPy reference path
(:func:`derivatives`) and the compiled kernel both call it.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from numba.extending import register_jitable
from scipy.sparse import csr_matrix

from flexsync.controllers.baselines import motor_pd_torque, rigid_torque
from flexsync.controllers.custom import CompiledLaw, CustomController, compiled_law
from flexsync.controllers.paper import (
    GAIN_NAMES,
    desired_motor_sigma,
    desired_motor_two_state,
    motor_torque,
    reference_torque_jet,
)
from flexsync.history import PastFunction, past_states
from flexsync.robots import (
    PARAMETERS,
    link_acceleration,
    link_jerk,
    link_jet_rate,
    motor_acceleration,
)
from flexsync.scenario import Scenario

__all__ = [
    "ClosedLoop",
    "agent_dynamics",
    "link_jet",
    "derivatives",
    "transmitted",
    "transmitted_rate",
    "PLANT_ROWS",
]

Q1, V1, Q2, V2 = 0, 1, 2, 3
#: Control laws the compiled kernel knows, by code.
PAPER, RIGID, MOTOR_PD, RIGID_MOTOR = 0, 1, 2, 3
#: A user-written controller (:class:`flexsync.controllers.custom.CustomController`)
#: sending its link jet or its motor angle.
CUSTOM, CUSTOM_MOTOR = -1, -2
#: Gain slots per agent-joint (the paper's law uses all; baselines the first two).
N_GAINS = 7
#: Rows of the state that make up the plant (what channels carry and history keeps).
PLANT_ROWS = 4
#: Signals recorded at output times, each of shape (agent, joint).
SIGNALS = ("u", "e1", "eps1", "eps2", "ur", "identity_link", "identity_motor", "q2d")
PARAMS = PARAMETERS


def shared_arrays(sc: Scenario, n_ctrl: int) -> dict:
    """What every compiled closed loop holds alike: the initial state ``x0`` (rows
    ``q1, q1', q2, q2'``, ``n_ctrl`` controller states, ``s1, s2``), a place for the
    past jet (:func:`with_history` fills it) and the channels by receiver with their
    delays."""
    x0 = np.zeros((sc.n_agents, PLANT_ROWS + n_ctrl + 2, sc.n_joints))
    x0[:, Q1], x0[:, V1], x0[:, Q2], x0[:, V2] = sc.q1_0, sc.dq1_0, sc.q2_0, sc.dq2_0
    past = np.zeros((sc.n_agents, 4, sc.n_joints))
    g = sc.graph
    return dict(
        indptr=g.indptr,
        senders=g.senders,
        receivers=g.receivers,
        weights=g.weights,
        delays=np.asarray(sc.delays, dtype=float),
        channels=sc.channels,
        x0=x0,
        past_jet=past,
        past=None,
    )


def with_history(loop, sc: Scenario, transmit):
    """``loop`` with the jet each robot sent before ``t = 0`` under ``sc.history``
    (:mod:`flexsync.history`): ``transmit(loop, x)`` of the past state, only its angle
    for the resting reading; for a :class:`~flexsync.history.PastFunction` also
    ``past``, the jet sent at a time ``t <= 0``."""
    state, angle_only = past_states(sc)

    def jet_of(state):
        x = np.zeros(loop.x0.shape)
        x[:, :PLANT_ROWS] = state
        return np.array(transmit(loop, x), dtype=float)

    jet = jet_of(state)
    if angle_only:
        jet[:, 1:] = 0.0
    past = None
    if isinstance(sc.history, PastFunction):
        shape = (sc.n_agents, sc.n_joints)

        def past(t: float) -> np.ndarray:
            return jet_of(sc.history.rows(t, shape))

    return replace(loop, past_jet=jet, past=past)


class LoopShape:
    """Sizes read off ``x0`` of shape (agent, row, joint)."""

    @property
    def n_agents(self) -> int:
        return self.x0.shape[0]

    @property
    def n_rows(self) -> int:
        return self.x0.shape[1]

    @property
    def n_joints(self) -> int:
        return self.x0.shape[2]


@dataclass(frozen=True, eq=False)
class ClosedLoop(LoopShape):
    """Flat arrays of a :class:`~flexsync.scenario.Scenario`, what solvers consume.

    Attributes
    ----------
    plant, model : ndarray, shape (6, N, n)
        True and nominal parameters in the order of ``PARAMS``.
    gains : ndarray, shape (7, N, n)
        ``lam1, lam2, kd1, kd2, b1, b2, c_hat`` (paper), ``kp, kd, 0, ...`` (baselines).
    indptr, senders, weights, delays : ndarray
        Channels by receiver (CSR), with their delays [s].
    channels : tuple or None
        Per channel, a :class:`~flexsync.channels.Channel` replacing its constant
        delay (``None`` entries keep it).
    law : int
        ``PAPER``, ``RIGID`` (link-measured), ``MOTOR_PD``, ``RIGID_MOTOR``, or
        ``CUSTOM`` / ``CUSTOM_MOTOR`` (a user's law sending link jets / motor angles).
    custom : tuple or None
        ``(controller, gains, nominal model)`` of a custom controller.
    compiled : CompiledLaw or None
        A user's compiled law (:attr:`CustomController.law`); ``None`` for the built-in
        laws and for a custom controller that writes ``torque`` (NumPy only).
    two_state, velocity_damping : bool
        Two controller-state rows (the paper's two-state realisation, or a user's law
        with two states); the motor-damping reading of the paper's law.
    x0 : ndarray, shape (N, rows, n)
        Initial state.
    past_jet : ndarray, shape (N, 4, n)
        The jet each robot sent before ``t = 0`` (just before it, where it varies).
    past : callable or None
        The jet sent at a time ``t <= 0``, ``(N, 4, n)``, where it varies in time.
    """

    plant: np.ndarray
    model: np.ndarray
    gains: np.ndarray
    indptr: np.ndarray
    senders: np.ndarray
    receivers: np.ndarray
    weights: np.ndarray
    delays: np.ndarray
    channels: tuple | None
    law: int
    custom: object
    compiled: CompiledLaw | None
    two_state: bool
    velocity_damping: bool
    x0: np.ndarray
    past_jet: np.ndarray
    past: Callable | None

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> ClosedLoop:
        """Compile ``scenario`` into flat arrays."""
        sc = scenario
        ctrl = sc.controller
        law = law_code(ctrl)
        custom = isinstance(ctrl, CustomController)
        compiled = compiled_law(ctrl) if custom and ctrl.law is not None else None
        loop = cls(
            plant=np.stack([getattr(sc.plant, p) for p in PARAMS]),
            model=np.stack([getattr(sc.nominal, p) for p in PARAMS]),
            gains=_gain_slots(ctrl, sc.gains, sc.q1_0.shape),
            law=law,
            custom=(ctrl, sc.gains, sc.nominal) if custom else None,
            compiled=compiled,
            two_state=getattr(ctrl, "realisation", "sigma") == "two_state"
            or (compiled is not None and ctrl.n_states == 2),
            velocity_damping=getattr(ctrl, "motor_damping", "tracking") == "velocity",
            **shared_arrays(sc, max(ctrl.n_states, 1)),
        )
        return with_history(loop, sc, transmitted)

    @property
    def in_degree(self) -> np.ndarray:
        """Weighted in-degree per agent, shape (N,)."""
        return np.bincount(self.receivers, weights=self.weights, minlength=self.n_agents)

    @functools.cached_property
    def reception(self) -> csr_matrix:
        """Sparse ``(N, E)`` matrix summing weighted channel values into receivers."""
        n_edges = self.senders.shape[0]
        return csr_matrix(
            (self.weights, (self.receivers, np.arange(n_edges))),
            shape=(self.n_agents, n_edges),
        )


LAWS = {"PaperController": PAPER, "RigidConsensus": RIGID, "MotorPD": MOTOR_PD}


@register_jitable
def motor_packets(law):
    """Whether robots under ``law`` send their motor angle ``(q2, q2', 0, 0)`` rather
    than their link jet."""
    return law == MOTOR_PD or law == RIGID_MOTOR or law == CUSTOM_MOTOR


def law_code(controller) -> int:
    """The kernel's code of a controller."""
    if isinstance(controller, CustomController):
        return CUSTOM_MOTOR if controller.packet == "motor" else CUSTOM
    if type(controller).__name__ == "RigidConsensus" and controller.measure == "motor":
        return RIGID_MOTOR
    return LAWS[type(controller).__name__]


def _gain_slots(ctrl, gains: dict, shape) -> np.ndarray:
    out = np.zeros((N_GAINS,) + shape)
    if isinstance(ctrl, CustomController):  # a compiled law reads its gains in order
        names = ctrl.gain_names if ctrl.law is not None else ()
    else:
        names = GAIN_NAMES if "lam1" in gains else ("kp", "kd")
    for k, name in enumerate(names):
        out[k] = gains[name]
    return out


def link_jet(q1, v1, q2, v2, D, Bn, Mgl, K):
    """Link jet ``(q1, q1', q1'', q1''')`` from a state and a nominal model."""
    a1 = link_acceleration(q1, v1, q2, D, Bn, Mgl, K)
    return q1, v1, a1, link_jerk(q1, v1, a1, v2, D, Bn, Mgl, K)


@register_jitable(inline="always")
def agent_dynamics(
    q1, v1, q2, v2, c0, c1, s1, s2, e0, e1, e2, e3, a1n, j1n, plant, model, gains,
    two_state, velocity_damping,
):  # fmt: skip
    """Closed-loop dynamics of one agent-joint given its consensus-error jet.

    ``plant`` is ``(I, B, Mgl, J, K, B2)`` of the true robot, ``model`` the same of the
    nominal model, ``gains`` ``(lam1, lam2, kd1, kd2, b1, b2, c_hat)`` (tuples, or
    arrays with these along the first axis). Grouped so that a call has fewer than 30
    arguments: numba inlines such calls into the kernels, which keeps reference
    counting out of the stage loop.

    Returns
    -------
    a1, a2 : link and motor accelerations of the true plant [rad/s^2]
    dc0, dc1 : controller-state derivatives (``dc1 = 0`` for the one-state form)
    eps1, eps2 : control errors [rad/s]
    u, ur : motor torque and reference torque [N m]
    identity_link, identity_motor : the left-hand sides of the design note's identity
        (20) less its constant [N m]; ``s1, s2`` are the integrals of ``eps1, eps2``
    q2d : desired motor angle [rad]
    """
    Ip, Bp, Mglp, Jp, Kp, B2p = plant
    Dn, Bn, Mgln, Jn, Kn, B2n = model
    lam1, lam2, kd1, kd2, b1, b2, c_hat = gains
    ur, dur, ddur = reference_torque_jet(
        q1, v1, a1n, j1n, e0, e1, e2, e3, Dn, Bn, Mgln, lam1, kd1, b1
    )
    if two_state:
        q2d, dq2d, ddq2d, dc0, dc1 = desired_motor_two_state(
            q2, v2, c0, c1, ur, dur, ddur, e0, e1, Kn, lam1, lam2, c_hat
        )
    else:
        q2d, dq2d, ddq2d, dc0 = desired_motor_sigma(
            q2, v2, c0, ur, dur, ddur, e0, e1, Kn, lam1, lam2, c_hat
        )
        dc1 = 0.0 * dc0
    u, eps2 = motor_torque(q2, v2, q2d, dq2d, ddq2d, ur, Jn, B2n, lam2, kd2, b2, velocity_damping)
    eps1 = v1 + lam1 * e0
    a1 = link_acceleration(q1, v1, q2, Ip, Bp, Mglp, Kp)
    a2 = motor_acceleration(q1, q2, v2, u, Jp, B2p, Kp)
    spring = Kn * (s1 - s2)
    identity_link = Dn * (a1 + lam1 * e1) + kd1 * eps1 + spring + b1 * e1
    identity_motor = Jn * (a2 - ddq2d + lam2 * (v2 - dq2d)) + kd2 * eps2 - spring + b2 * (v2 - dq2d)
    return a1, a2, dc0, dc1, eps1, eps2, u, ur, identity_link, identity_motor, q2d


@register_jitable(inline="always")
def closed_loop_dynamics(
    law, q1, v1, q2, v2, c0, c1, s1, s2, e0, e1, e2, e3, a1n, j1n, plant, model, gains,
    two_state, velocity_damping,
):  # fmt: skip
    """Dynamics of one agent-joint under control law ``law`` (parameters grouped as in
    :func:`agent_dynamics`; a baseline law reads ``kp, kd`` from the first two gains).

    Returns ``a1, a2, dc0, dc1, ds1, ds2`` (state rates) and the signals
    ``eps1, eps2, u, ur, identity_link, identity_motor, q2d`` (NaN where the law does
    not define them). ``e0..e3`` is the weighted consensus error of the packets.
    """
    if law == PAPER:
        out = agent_dynamics(
            q1, v1, q2, v2, c0, c1, s1, s2, e0, e1, e2, e3, a1n, j1n, plant, model, gains,
            two_state, velocity_damping,
        )  # fmt: skip
        a1, a2, dc0, dc1, eps1, eps2, u, ur, id_link, id_motor, q2d = out
        return a1, a2, dc0, dc1, eps1, eps2, eps1, eps2, u, ur, id_link, id_motor, q2d
    Ip, Bp, Mglp, Jp, Kp, B2p = plant
    Mgln = model[2]
    g0 = gains[0]
    g1 = gains[1]
    if law == RIGID:
        u = rigid_torque(q1, v1, e0, Mgln, g0, g1)
    elif law == RIGID_MOTOR:
        u = rigid_torque(q2, v2, e0, Mgln, g0, g1)
    else:
        u = motor_pd_torque(q1, v2, e0, Mgln, g0, g1)
    a1 = link_acceleration(q1, v1, q2, Ip, Bp, Mglp, Kp)
    a2 = motor_acceleration(q1, q2, v2, u, Jp, B2p, Kp)
    zero = 0.0 * q1
    nan = zero + np.nan
    return a1, a2, zero, zero, zero, zero, nan, nan, u, nan, nan, nan, nan


def transmitted(cl: ClosedLoop, x: np.ndarray) -> np.ndarray:
    """The packets the agents send, shape (N, 4, n): the link jet, or for
    ``MOTOR_PD``, ``RIGID_MOTOR`` the motor angle and velocity (``q2, q2', 0, 0``)."""
    if motor_packets(cl.law):
        zero = np.zeros_like(x[:, Q2])
        return np.stack([x[:, Q2], x[:, V2], zero, zero], 1)
    return np.stack(link_jet(x[:, Q1], x[:, V1], x[:, Q2], x[:, V2], *cl.model[[0, 1, 2, 4]]), 1)


def transmitted_rate(cl: ClosedLoop, x: np.ndarray, dx: np.ndarray) -> np.ndarray:
    """Time derivative of :func:`transmitted` along ``x' = dx``, shape (N, 4, n)."""
    if motor_packets(cl.law):
        zero = np.zeros_like(x[:, Q2])
        return np.stack([x[:, V2], dx[:, V2], zero, zero], 1)
    D, Bn, Mgl, _, K, _ = cl.model
    a1n = link_acceleration(x[:, Q1], x[:, V1], x[:, Q2], D, Bn, Mgl, K)
    rate = link_jet_rate(x[:, Q1], x[:, V1], dx[:, V1], dx[:, V2], a1n, x[:, V2], D, Bn, Mgl, K)
    return np.stack(rate, 1)


def _numbers(value) -> np.ndarray:
    """A float array, or a complex one as given (the complex-step linearisation)."""
    value = np.asarray(value)
    return value if np.iscomplexobj(value) else value.astype(float)


def _torque_output(ctrl, out, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray | None]:
    """``(u, rates)`` of a custom ``torque``, checked against the shapes it must have."""
    name = f"{type(ctrl).__name__}.torque"
    if not isinstance(out, tuple | list) or len(out) != 2:
        raise TypeError(f"{name} must return (u, rates), got {type(out).__name__}")
    u = _numbers(out[0])
    if u.shape != shape:
        raise ValueError(f"{name}: u must have shape (agent, joint) = {shape}, got {u.shape}")
    rates = out[1]
    if ctrl.n_states:
        want = (shape[0], ctrl.n_states, shape[1])
        rates = _numbers(rates)
        if rates.shape != want:
            raise ValueError(
                f"{name}: rates must have shape (agent, state, joint) = {want}, got {rates.shape}"
            )
    return u, rates


def _custom_derivatives(cl: ClosedLoop, x: np.ndarray, e: list):
    """Right-hand side under a :class:`CustomController`."""
    ctrl, gains, nominal = cl.custom
    q1, v1, q2, v2 = x[:, Q1], x[:, V1], x[:, Q2], x[:, V2]
    rows = x[:, PLANT_ROWS : PLANT_ROWS + ctrl.n_states]
    state = dict(q1=q1, dq1=v1, q2=q2, dq2=v2, controller=rows)
    out = ctrl.torque(state, tuple(e), nominal, gains)
    u, rates = _torque_output(ctrl, out, q1.shape)
    Ip, Bp, Mglp, Jp, Kp, B2p = cl.plant
    dx = np.zeros_like(x)
    dx[:, Q1], dx[:, V1] = v1, link_acceleration(q1, v1, q2, Ip, Bp, Mglp, Kp)
    dx[:, Q2], dx[:, V2] = v2, motor_acceleration(q1, q2, v2, u, Jp, B2p, Kp)
    if ctrl.n_states:
        dx[:, PLANT_ROWS : PLANT_ROWS + ctrl.n_states] = rates
    nan = np.full_like(u, np.nan)
    signals = dict(
        u=u, e1=e[0], eps1=nan, eps2=nan, ur=nan, identity_link=nan, identity_motor=nan, q2d=nan
    )
    return dx, signals


def derivatives(cl: ClosedLoop, x: np.ndarray, received: np.ndarray):
    """NumPy reference right-hand side of the closed loop.

    Parameters
    ----------
    cl : ClosedLoop
    x : ndarray, shape (N, rows, n)
        Current state.
    received : ndarray, shape (E, 4, n)
        The jet each channel delivers now (its sender's jet at ``t - T_e``).

    Returns
    -------
    dx : ndarray, shape (N, rows, n)
    signals : dict of ndarray (N, n), the entries of ``SIGNALS``
    """
    D, Bn, Mgln, _, Kn, _ = cl.model
    q1, v1, q2, v2 = x[:, Q1], x[:, V1], x[:, Q2], x[:, V2]
    own = transmitted(cl, x)
    jet = link_jet(q1, v1, q2, v2, D, Bn, Mgln, Kn)
    deg = cl.in_degree[:, None]
    gather = cl.reception
    e = [deg * own[:, k] - gather @ received[:, k] for k in range(4)]
    ctrl = x[:, PLANT_ROWS:-2]
    if cl.custom is not None and cl.compiled is None:
        return _custom_derivatives(cl, x, e)
    dynamics = closed_loop_dynamics if cl.compiled is None else cl.compiled.dynamics
    c1 = ctrl[:, 1] if cl.two_state else 0.0 * ctrl[:, 0]
    out = dynamics(
        cl.law, q1, v1, q2, v2, ctrl[:, 0], c1, x[:, -2], x[:, -1], *e, jet[2], jet[3],
        cl.plant, cl.model, cl.gains, cl.two_state, cl.velocity_damping,
    )  # fmt: skip
    a1, a2, dc0, dc1, ds1, ds2, eps1, eps2, u, ur, id_link, id_motor, q2d = out
    dx = np.empty_like(x)
    dx[:, Q1], dx[:, V1], dx[:, Q2], dx[:, V2] = v1, a1, v2, a2
    dx[:, PLANT_ROWS] = dc0
    if cl.two_state:
        dx[:, PLANT_ROWS + 1] = dc1
    dx[:, -2], dx[:, -1] = ds1, ds2
    signals = dict(
        u=u,
        e1=e[0],
        eps1=eps1,
        eps2=eps2,
        ur=ur,
        identity_link=id_link,
        identity_motor=id_motor,
        q2d=q2d,
    )
    return dx, signals
