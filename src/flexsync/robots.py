"""Flexible-joint robots (Spong's reduced model) with decoupled single-link joints.

Each agent has ``n`` joints; joint ``k`` of agent ``i`` is a link of inertia ``I``
pulled by gravity (``Mgl sin q1``) and coupled through a spring of stiffness ``K`` to a
motor of inertia ``J``::

    I q1'' + B q1' + Mgl sin(q1) + K (q1 - q2) = 0      link (under-actuated)
    J q2'' + B2 q2'            - K (q1 - q2) = u        motor (actuated)

The same class describes the *true plant* and the controller's *nominal model*; a
scenario holds one of each, so parametric uncertainty is explicit.

The elementwise functions at the bottom are the one description of the physics: the
NumPy reference path calls them on ``(agent, joint)`` arrays, the compiled kernel on
scalars.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np
from numba.extending import register_jitable

from flexsync._validation import as_agent_joint_array, int_at_least

__all__ = [
    "Robots",
    "paper_robots",
    "link_acceleration",
    "motor_acceleration",
    "link_jerk",
    "link_jet_rate",
]


_POSITIVE = ("inertia", "motor_inertia", "stiffness")


@dataclass(frozen=True, eq=False)
class Robots:
    """Parameters of ``N`` flexible-joint robots with ``n`` joints each.

    Every field is an array of shape ``(N, n)``; :meth:`from_values` broadcasts
    scalars and per-agent ``(N,)`` values.

    Parameters
    ----------
    inertia : ndarray
        Link inertia ``I`` [kg m^2], > 0.
    link_damping : ndarray
        Viscous link damping ``B`` [N m s/rad], >= 0.
    gravity : ndarray
        Gravity torque amplitude ``Mgl`` [N m], >= 0 (``G(q1) = Mgl sin q1``).
    motor_inertia : ndarray
        Motor rotor inertia ``J`` [kg m^2], > 0.
    stiffness : ndarray
        Joint spring stiffness ``K`` [N m/rad], > 0.
    motor_damping : ndarray
        Viscous motor damping ``B2`` [N m s/rad], >= 0.
    """

    inertia: np.ndarray
    link_damping: np.ndarray
    gravity: np.ndarray
    motor_inertia: np.ndarray
    stiffness: np.ndarray
    motor_damping: np.ndarray

    def __post_init__(self) -> None:
        shape = None
        for f in fields(self):
            value = as_agent_joint_array(getattr(self, f.name), f"Robots.{f.name}", shape=shape)
            shape = value.shape
            strict = f.name in _POSITIVE
            bad = value <= 0 if strict else value < 0
            if np.any(bad):
                agent, joint = (int(k) for k in np.argwhere(bad)[0])
                raise ValueError(
                    f"Robots.{f.name}[agent {agent}, joint {joint}] must be "
                    f"{'> 0' if strict else '>= 0'}, got {float(value[agent, joint])!r}"
                )
            value.setflags(write=False)
            object.__setattr__(self, f.name, value)

    @classmethod
    def from_values(
        cls,
        *,
        n_agents: int,
        n_joints: int = 1,
        inertia,
        gravity,
        motor_inertia,
        stiffness,
        link_damping=0.0,
        motor_damping=0.0,
    ) -> Robots:
        """Build from scalars, per-agent ``(N,)`` or full ``(N, n)`` values."""
        shape = (int_at_least(n_agents, "n_agents"), int_at_least(n_joints, "n_joints"))
        values = dict(
            inertia=inertia,
            link_damping=link_damping,
            gravity=gravity,
            motor_inertia=motor_inertia,
            stiffness=stiffness,
            motor_damping=motor_damping,
        )
        return cls(
            **{k: as_agent_joint_array(v, f"Robots.{k}", shape=shape) for k, v in values.items()}
        )

    @property
    def n_agents(self) -> int:
        """Number of robots ``N``."""
        return self.inertia.shape[0]

    @property
    def n_joints(self) -> int:
        """Joints per robot ``n``."""
        return self.inertia.shape[1]

    def spring_rate(self) -> np.ndarray:
        """Natural frequency ``sqrt(K (1/I + 1/J))`` of each joint's link-spring-motor
        mode [rad/s], shape (N, n): the rate that bounds an explicit solver's step."""
        return np.sqrt(self.stiffness * (1 / self.inertia + 1 / self.motor_inertia))

    def replace(self, **changes) -> Robots:
        """A copy with some fields replaced (same validation)."""
        return replace(self, **changes)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Robots):
            return NotImplemented
        return all(
            np.array_equal(getattr(self, f.name), getattr(other, f.name)) for f in fields(self)
        )

    def __repr__(self) -> str:
        return f"Robots(n_agents={self.n_agents}, n_joints={self.n_joints})"

    # Matrices of model (1), per agent: D(q1), C(q1, q1'), G(q1), K.
    def inertia_matrix(self, q1: np.ndarray) -> np.ndarray:
        """Link inertia matrices ``D(q1)``, shape ``(N, n, n)`` [kg m^2]."""
        return _diag(np.broadcast_to(self.inertia, np.shape(q1)))

    def coriolis_matrix(self, q1: np.ndarray, dq1: np.ndarray) -> np.ndarray:
        """Coriolis matrices ``C(q1, q1')``, shape ``(N, n, n)`` (zero: joints decoupled)."""
        return _diag(np.zeros(np.shape(q1)))

    def gravity_torque(self, q1: np.ndarray) -> np.ndarray:
        """Gravity torques ``G(q1) = Mgl sin q1``, shape ``(N, n)`` [N m]."""
        return self.gravity * np.sin(q1)

    def gravity_jet(self, q1: np.ndarray, dq1: np.ndarray, ddq1: np.ndarray):
        """``G(q1)`` and its first two time derivatives along ``(q1, q1', q1'')`` [N m]."""
        sin, cos = np.sin(q1), np.cos(q1)
        g = self.gravity
        return g * sin, g * cos * dq1, g * (cos * ddq1 - sin * dq1 * dq1)

    def stiffness_matrix(self) -> np.ndarray:
        """Joint stiffness matrices ``K``, shape ``(N, n, n)`` [N m/rad]."""
        return _diag(self.stiffness)


#: The parameter fields of :class:`Robots`, in order.
PARAMETERS = tuple(f.name for f in fields(Robots))


def _diag(values: np.ndarray) -> np.ndarray:
    n = values.shape[-1]
    out = np.zeros(values.shape + (n,))
    idx = np.arange(n)
    out[..., idx, idx] = values
    return out


def paper_robots() -> tuple[Robots, Robots]:
    """The three one-joint robots of the paper's Table I.

    Returns
    -------
    plant, model : Robots
        The true plant (link inertia ``I``, link damping ``B``) and the controller's
        nominal model (inertia ``D`` of Table I, no damping: the controller does not
        know ``B``). Motor damping is zero in both.
    """
    common = dict(
        n_agents=3,
        gravity=[1.2, 0.8, 1.6],
        motor_inertia=[0.006, 0.004, 0.008],
        stiffness=[46.5, 31.0, 62.0],
    )
    plant = Robots.from_values(
        inertia=[0.05, 0.031, 0.062], link_damping=[0.0105, 0.007, 0.014], **common
    )
    model = Robots.from_values(inertia=[0.046, 0.031, 0.062], **common)
    return plant, model


# ---------------------------------------------------------------------------
# Elementwise physics: valid on scalars and on broadcastable arrays.


@register_jitable
def link_acceleration(q1, v1, q2, inertia, damping, gravity, stiffness):
    """Link acceleration ``q1''`` [rad/s^2] of the link equation."""
    return (-damping * v1 - gravity * np.sin(q1) - stiffness * (q1 - q2)) / inertia


@register_jitable
def motor_acceleration(q1, q2, v2, u, motor_inertia, motor_damping, stiffness):
    """Motor acceleration ``q2''`` [rad/s^2] under motor torque ``u`` [N m]."""
    return (u - motor_damping * v2 + stiffness * (q1 - q2)) / motor_inertia


@register_jitable
def link_jerk(q1, v1, a1, v2, inertia, damping, gravity, stiffness):
    """Link jerk ``q1'''`` [rad/s^3]: time derivative of :func:`link_acceleration`.

    ``a1`` is the link acceleration the same model gives at this state.
    """
    return (-damping * a1 - gravity * np.cos(q1) * v1 - stiffness * (v1 - v2)) / inertia


@register_jitable
def link_jet_rate(q1, v1, a1, a2, a1n, v2, inertia, damping, gravity, stiffness):
    """Time derivative of the nominal link jet ``(q1, q1', a1n, j1n)`` along the motion.

    ``a1``, ``a2`` are the *true* link and motor accelerations, ``a1n`` the nominal
    link acceleration at this state. Returns the rates of the four jet entries.
    """
    da1n = link_jerk(q1, v1, a1, v2, inertia, damping, gravity, stiffness)
    dj1n = (
        -damping * da1n - gravity * (np.cos(q1) * a1 - np.sin(q1) * v1 * v1) - stiffness * (a1 - a2)
    ) / inertia
    return v1, a1, da1n, dj1n
