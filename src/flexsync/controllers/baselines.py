"""Baseline consensus controllers to compare the paper's design against.

* :class:`RigidConsensus`: the proportional-plus-damping (P+d) consensus controller of
  Nuño, Ortega, Basañez and Hill (IEEE TAC 2011, the paper's reference [18]) designed
  as if each joint were rigid (link and motor one body, one angle ``q``):
  ``u_i = G(q_i) - Kp sum_r a_ir (q_i - q_r(t - T_ir)) - Kd q_i'``. For rigid robots
  it reaches consensus for constant delays when the damping dominates them. Applied to
  the flexible robot, ``q`` is the motor angle (``measure="motor"``, collocated, the
  default) or the link angle (``measure="link"``): with link velocity feedback and an
  undamped joint the loop ``I J s^3 + K (I + J) s + K Kd`` lacks its ``s^2`` term, so
  it is unstable for every ``Kd > 0`` however stiff the joint.
* :class:`MotorPD`: what a practitioner tries first: PD consensus of the *motor* angles
  with gravity compensation, ``u_i = -Kp sum_r a_ir (q2_i - q2_r(t - T_ir))
  - Kv q2_i' + G(q1_i)``. Each robot then transmits its motor angle.

Both extend to n-joint arms as Nuño et al. state P+d for n-DOF Euler-Lagrange systems:
``q`` a vector, ``G(q)`` the arm's gravity vector (of the nominal model, at the
motor angles or the link angles as above), the gains per joint
(:mod:`flexsync.armloop`).

Both are written against the same controller interface as the paper's law (see
:mod:`flexsync.controllers`): gains resolved per agent and joint, a packet each robot
sends, and an elementwise torque function of the robot's state and the weighted
consensus error of the packets.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba.extending import register_jitable

from flexsync._validation import as_agent_joint_array

__all__ = ["RigidConsensus", "MotorPD", "pd_torque", "rigid_torque", "motor_pd_torque"]


@dataclass(frozen=True, eq=False)
class _Baseline:
    kp: object = 1.0
    kd: object = 0.5

    #: Number of controller states per joint (none: static laws).
    n_states = 0
    #: Any graph with a spanning tree can be tried; no guarantee is claimed here.
    connectivity = "spanning_tree"
    proposition = None

    def resolve(self, n_agents: int, n_joints: int) -> dict[str, np.ndarray]:
        """Gains as ``(N, n)`` arrays, validated (``kp > 0``, ``kd >= 0``)."""
        out = {}
        for name, strict in (("kp", True), ("kd", False)):
            value = as_agent_joint_array(
                getattr(self, name), f"controller.{name}", shape=(n_agents, n_joints)
            )
            if np.any(value <= 0 if strict else value < 0):
                rule = "> 0" if strict else ">= 0"
                raise ValueError(f"controller.{name} must be {rule}, got {getattr(self, name)!r}")
            out[name] = value
        return out


@dataclass(frozen=True, eq=False)
class RigidConsensus(_Baseline):
    """Nuño et al.'s P+d consensus on the link angles, designed for rigid joints.

    Parameters
    ----------
    kp : float or array
        Coupling gain ``K_i`` [N m/rad], > 0.
    kd : float or array
        Damping ``B_i`` [N m s/rad], >= 0.
    measure : {"motor", "link"}
        Which angle plays the rigid body's: the motor's (transmitted, damped, and used
        for gravity compensation) or the link's.
    """

    measure: str = "motor"

    name = "rigid"

    def __post_init__(self):
        if self.measure not in ("motor", "link"):
            raise ValueError(f"measure must be 'motor' or 'link', got {self.measure!r}")


@dataclass(frozen=True, eq=False)
class MotorPD(_Baseline):
    """PD consensus of the motor angles with gravity compensation.

    Parameters
    ----------
    kp : float or array
        Coupling gain on the motor-angle differences [N m/rad], > 0.
    kd : float or array
        Damping on the motor velocity [N m s/rad], >= 0.
    """

    name = "pd"


@register_jitable
def pd_torque(gravity, v, e0, kp, kd):
    """``u = gravity - kp e - kd v`` [N m]: both baselines, given the gravity torque
    they compensate, the damped velocity ``v`` and the consensus error ``e``."""
    return gravity - kp * e0 - kd * v


@register_jitable
def rigid_torque(q, v, e0, Mgln, kp, kd):
    """``u = G(q) - kp e - kd q'`` [N m] for the rigid body's angle ``q`` (``e``: its
    consensus error)."""
    return pd_torque(Mgln * np.sin(q), v, e0, kp, kd)


@register_jitable
def motor_pd_torque(q1, v2, e0, Mgln, kp, kd):
    """``u = G(q1) - kp e - kd q2'`` [N m] (``e``: motor consensus error)."""
    return pd_torque(Mgln * np.sin(q1), v2, e0, kp, kd)
