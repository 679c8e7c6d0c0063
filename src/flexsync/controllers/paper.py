"""The paper's passivity-based consensus controllers, Propositions 1 and 2.

Control law (19) (and (8), its special case with no delays and ``b1 = b2 = 0``)
turned into states as in ``shared/design/controller.md``. Per agent and joint the
controller measures ``(q1, q1', q2, q2')``, knows its *nominal* model (inertia ``D``,
damping ``Bn``, gravity ``Mgl``, stiffness ``K``, motor inertia ``J``, motor damping
``B2n``) and receives its neighbours' link jets. It never reads the delays.

Signals (``e^(k)`` is the ``k``-th time derivative of the consensus error (12))::

    eps1  = q1' + lam1 e
    u_r   = -(D lam1 + b1) e' + G(q1) + Bn q1' - Kd1 eps1
    q2d   = u_r / K + c_hat - sigma                 sigma' = lam1 e - Lam2 (q2 - q2d)
    eps2  = (q2 - q2d)' + Lam2 (q2 - q2d)
    u     = u_r - Kd2 eps2 + J (q2d'' - Lam2 (q2 - q2d)') - b2 (q2 - q2d)' + B2n q2'

``Bn`` and ``B2n`` compensate damping the model knows of; both are zero in the paper,
whose model (1) has no friction. ``sigma`` is the bounded one-state realisation of the
filter ``p (p + Lam2)^-1``; the paper's two states ``(zeta, z)`` are the alternative
``realisation="two_state"``.

The functions here are elementwise (scalars or broadcastable arrays), so the NumPy
reference and the compiled kernel share them.
"""

from __future__ import annotations

from dataclasses import dataclass
from numbers import Integral

import numpy as np
from numba.extending import register_jitable

from flexsync._validation import as_agent_joint_array

__all__ = [
    "PaperController",
    "proposition1",
    "proposition2",
    "reference_torque_jet",
    "desired_motor_sigma",
    "desired_motor_two_state",
    "motor_torque",
]

REALISATIONS = ("sigma", "two_state")
MOTOR_DAMPING = ("tracking", "velocity")
GAIN_NAMES = ("lam1", "lam2", "kd1", "kd2", "b1", "b2", "c_hat")


@dataclass(frozen=True, eq=False)
class PaperController:
    """Gains and options of the paper's controller (Proposition 1 or 2).

    Gains may be scalars, per-agent ``(N,)`` or ``(N, n)`` arrays; they are broadcast
    by :meth:`resolve` once the network size is known.

    Parameters
    ----------
    lam1 : float or array
        Consensus gain ``lambda_1`` [1/s], > 0.
    lam2 : float or array
        Motor tracking gain ``Lambda_2`` [1/s], > 0.
    kd1, kd2 : float or array
        Damping injections ``K_d1`` [N m s/rad] and ``K_d2`` [N m s/rad], >= 0.
    b1, b2 : float or array
        Delay-robustifying damping ``b_1``, ``b_2`` [N m s/rad], >= 0 (zero in
        Proposition 1).
    c_hat : float or array
        The controller's estimate of ``q1(0) - q2(0)`` [rad] (the paper uses 0).
    realisation : {"sigma", "two_state"}
        One bounded state ``sigma`` per joint (default) or the paper's ``(zeta, z)``.
    motor_damping : {"tracking", "velocity"}
        ``b2`` acts on the tracking error rate ``(q2 - q2d)'`` (default: makes the
        closed-loop identity (20) hold) or, as the paper's text writes, on ``q2'``.
    proposition : {1, 2}
        Which result the gains belong to: 1 needs a graph with a spanning tree and no
        delays, 2 a strongly connected graph.
    """

    lam1: object = 1.5
    lam2: object = 3.0
    kd1: object = 0.25
    kd2: object = 0.5
    b1: object = 0.0
    b2: object = 0.0
    c_hat: object = 0.0
    realisation: str = "sigma"
    motor_damping: str = "tracking"
    proposition: int = 2

    def __post_init__(self) -> None:
        if self.realisation not in REALISATIONS:
            raise ValueError(f"realisation must be one of {REALISATIONS}, got {self.realisation!r}")
        if self.motor_damping not in MOTOR_DAMPING:
            raise ValueError(
                f"motor_damping must be one of {MOTOR_DAMPING}, got {self.motor_damping!r}"
            )
        p = self.proposition
        if isinstance(p, bool) or not isinstance(p, Integral) or p not in (1, 2):
            raise ValueError(f"proposition must be 1 or 2, got {self.proposition!r}")
        if self.proposition == 1:
            for name in ("b1", "b2"):
                if np.any(np.asarray(getattr(self, name), dtype=float) != 0):
                    raise ValueError(
                        f"{name} must be 0 for Proposition 1 (law (8) has no b terms), "
                        f"got {getattr(self, name)!r}"
                    )

    @property
    def n_states(self) -> int:
        """Controller states per joint: 1 (``sigma``) or 2 (``zeta``, ``z``)."""
        return 1 if self.realisation == "sigma" else 2

    @property
    def connectivity(self) -> str:
        """Graph connectivity the proposition needs (see :meth:`Graph.require`)."""
        return "spanning_tree" if self.proposition == 1 else "strong"

    def resolve(self, n_agents: int, n_joints: int) -> dict[str, np.ndarray]:
        """Gains as ``(N, n)`` arrays, validated."""
        out = {}
        for name in GAIN_NAMES:
            value = as_agent_joint_array(
                getattr(self, name), f"controller.{name}", shape=(n_agents, n_joints)
            )
            if name in ("lam1", "lam2") and np.any(value <= 0):
                raise ValueError(f"controller.{name} must be > 0, got {getattr(self, name)!r}")
            if name in ("kd1", "kd2", "b1", "b2") and np.any(value < 0):
                raise ValueError(f"controller.{name} must be >= 0, got {getattr(self, name)!r}")
            out[name] = value
        return out

    def __repr__(self) -> str:
        return (
            f"PaperController(proposition={self.proposition}, lam1={self.lam1!r}, "
            f"lam2={self.lam2!r}, kd1={self.kd1!r}, kd2={self.kd2!r}, b1={self.b1!r}, "
            f"b2={self.b2!r}, c_hat={self.c_hat!r}, realisation={self.realisation!r}, "
            f"motor_damping={self.motor_damping!r})"
        )


def proposition1(**gains) -> PaperController:
    """The controller of Proposition 1, law (8): no delays, ``b1 = b2 = 0``."""
    return PaperController(proposition=1, **gains)


def proposition2(**gains) -> PaperController:
    """The controller of Proposition 2, law (19): unknown constant delays."""
    return PaperController(proposition=2, **gains)


# ---------------------------------------------------------------------------
# Elementwise law. ``e0..e3`` are e, e', e'', e'''; ``a1``, ``j1`` the agent's own
# link acceleration and jerk from its nominal model.


@register_jitable
def reference_torque_jet(q1, v1, a1, j1, e0, e1, e2, e3, D, Bn, Mgl, lam1, kd1, b1):
    """``u_r`` [N m] and its exact first two time derivatives along the trajectory."""
    c = D * lam1 + b1
    sin, cos = np.sin(q1), np.cos(q1)
    ur = -c * e1 + Mgl * sin + Bn * v1 - kd1 * (v1 + lam1 * e0)
    dur = -c * e2 + Mgl * cos * v1 + Bn * a1 - kd1 * (a1 + lam1 * e1)
    ddur = -c * e3 - Mgl * sin * v1 * v1 + Mgl * cos * a1 + Bn * j1 - kd1 * (j1 + lam1 * e2)
    return ur, dur, ddur


@register_jitable
def desired_motor_sigma(q2, v2, sigma, ur, dur, ddur, e0, e1, K, lam1, lam2, c_hat):
    """Desired motor angle jet ``(q2d, q2d', q2d'')`` and ``sigma'`` (one-state form)."""
    q2d = ur / K + c_hat - sigma
    dsigma = lam1 * e0 - lam2 * (q2 - q2d)
    dq2d = dur / K - dsigma
    ddq2d = ddur / K - (lam1 * e1 - lam2 * (v2 - dq2d))
    return q2d, dq2d, ddq2d, dsigma


@register_jitable
def desired_motor_two_state(q2, v2, zeta, z, ur, dur, ddur, e0, e1, K, lam1, lam2, c_hat):
    """Desired motor angle jet and ``(zeta', z')`` in the paper's two-state form."""
    dzeta = lam1 * e0 - lam2 * q2
    q2d = ur / K - zeta + c_hat - lam2 * z
    dq2d = dur / K - dzeta - lam2 * q2d
    ddq2d = ddur / K - (lam1 * e1 - lam2 * v2) - lam2 * dq2d
    return q2d, dq2d, ddq2d, dzeta, q2d


@register_jitable
def motor_torque(q2, v2, q2d, dq2d, ddq2d, ur, J, B2n, lam2, kd2, b2, velocity_damping):
    """Motor torque ``u`` [N m] and the motor control error ``eps2`` [rad/s]."""
    qt = q2 - q2d
    dqt = v2 - dq2d
    eps2 = dqt + lam2 * qt
    damped = v2 if velocity_damping else dqt
    u = ur - kd2 * eps2 + J * (ddq2d - lam2 * dqt) - b2 * damped + B2n * v2
    return u, eps2
