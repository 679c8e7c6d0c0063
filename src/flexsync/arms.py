"""Planar serial arms with ``n`` elastic revolute joints (Spong's reduced model).

Agent ``i`` is a planar chain of ``n`` rigid links, each driven through a joint spring
by its own motor, with gravity in the plane of motion, along ``-y``::

    D(q1) q1'' + C(q1, q1') q1' + G(q1) + B1 q1' + K (q1 - q2) = 0      link side
    J q2''                  + B2 q2' - K (q1 - q2) = u                  motor side

``q1`` are the link angles, *relative* (DH convention: ``q1[k]`` is the angle of link
``k`` against link ``k - 1``), ``q2`` the motor angles (after the gearbox). Link ``k``
has mass ``m_k``, length ``l_k``, centre of mass at distance ``lc_k`` from its joint
and inertia ``I_k`` about its centre of mass. At ``q1 = 0`` the whole arm points in
the direction ``zero_angle`` (counter-clockwise from ``+x``): ``0`` is the textbook
convention (horizontal, ``G = (m lc g) cos q`` for one link); ``-pi/2`` hangs down,
the convention of :mod:`flexsync.robots` (``G = Mgl sin q``).

Closed form, any ``n``
----------------------
With absolute angles ``theta = S q1`` (``S`` the lower-triangular matrix of ones,
``theta_a = zero_angle + q1_1 + ... + q1_a``)::

    mu_b  = m_b lc_b + l_b sum_{k>b} m_k                  first moment of links b..n
    c_aa  = I_a + m_a lc_a^2 + l_a^2 sum_{k>a} m_k
    c_ab  = l_a mu_b  (a < b),  c_ba = c_ab
    M(theta)_ab  = c_ab cos(theta_a - theta_b)
    Ct(theta, w)_ab = c_ab sin(theta_a - theta_b) w_b     (Christoffel form, w = theta')
    Gt(theta)_b  = g mu_b cos(theta_b)
    D = S^T M S,  C = S^T Ct(theta, S q1') S,  G = S^T Gt

``M' - 2 Ct`` has entries ``-c_ab sin(theta_a - theta_b) (w_a + w_b)``: skew. The
linear change of coordinates keeps the Christoffel form, so ``D' - 2C`` is skew.

Exact derivatives by hyper-dual numbers
---------------------------------------
Every time derivative the controller needs is an exact directional derivative of
``D x + C(q, v) z + gamma G`` evaluated in hyper-dual arithmetic (numbers
``x0 + x1 e1 + x2 e2 + x3 e1 e2`` with ``e1^2 = e2^2 = 0``): seeding ``e1`` and ``e2``
both with the time direction gives the second derivative along a curve in the ``e1 e2``
part; seeding ``e2`` with the nominal model's flow and ``e1`` with the true motion gives
the rate of the nominal jerk along the true motion. No finite differences, no symbolic
code generation, any ``n``.

Parameter packing
-----------------
The per-agent functions take ``p``, the packed constants of one arm (see
:meth:`PlanarArms.pack`), a float vector of length ``n^2 + 5 n + 1``::

    p[0 : n^2]              c (row-major, symmetric; c_aa includes I_a)   [kg m^2]
    p[n^2 : n^2+n]          g mu_b                                        [N m]
    p[n^2+n : n^2+2n]       B1, link damping                              [N m s/rad]
    p[n^2+2n : n^2+3n]      K, joint stiffness                            [N m/rad]
    p[n^2+3n : n^2+4n]      J, motor inertia                              [kg m^2]
    p[n^2+4n : n^2+5n]      B2, motor damping                             [N m s/rad]
    p[n^2+5n]               zero_angle                                    [rad]

``n`` is taken from the length of the state vectors. All per-agent functions are
decorated with :func:`numba.extending.register_jitable` and take ``(n,)`` float
arrays; called from Python they also accept ``(n, N)`` arrays and ``(L, N)``
parameters (agents on the last axis), which is how the vectorised ``arms_*``
functions and the :class:`PlanarArms` methods use them.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np
from numba.extending import register_jitable

from flexsync._validation import as_agent_joint_array, check_finite, int_at_least

__all__ = [
    "PlanarArms",
    "two_link_arm",
    "parameter_size",
    "arm_inertia_matrix",
    "arm_coriolis_matrix",
    "arm_gravity_torque",
    "arm_energy",
    "arm_link_acceleration",
    "arm_link_jet",
    "arm_jet_rate",
    "arm_reference_torque_jet",
    "arm_plant_accelerations",
    "arms_link_jet",
    "arms_jet_rate",
    "arms_reference_torque_jet",
    "arms_plant_accelerations",
]

_JOINT_FIELDS = (
    "mass",
    "length",
    "com",
    "link_inertia",
    "motor_inertia",
    "stiffness",
    "link_damping",
    "motor_damping",
)
_AGENT_FIELDS = ("gravity", "zero_angle")
_RULES = {
    "mass": (">= 0", lambda x: x >= 0),
    "length": ("> 0", lambda x: x > 0),
    "com": (">= 0", lambda x: x >= 0),
    "link_inertia": (">= 0", lambda x: x >= 0),
    "motor_inertia": ("> 0", lambda x: x > 0),
    "stiffness": ("> 0", lambda x: x > 0),
    "link_damping": (">= 0", lambda x: x >= 0),
    "motor_damping": (">= 0", lambda x: x >= 0),
    "gravity": (">= 0", lambda x: x >= 0),
}


def parameter_size(n_joints: int) -> int:
    """Length ``n^2 + 5 n + 1`` of the packed parameter vector of one ``n``-joint arm."""
    return n_joints * n_joints + 5 * n_joints + 1


@dataclass(frozen=True, eq=False)
class PlanarArms:
    """Parameters of ``N`` planar ``n``-joint flexible-joint arms.

    Per-joint fields are ``(N, n)`` arrays, per-arm fields ``(N,)`` arrays;
    :meth:`from_values` broadcasts scalars, per-agent and per-joint values.

    Parameters
    ----------
    mass : ndarray
        Link masses ``m_k`` [kg], >= 0.
    length : ndarray
        Link lengths ``l_k`` (joint to next joint) [m], > 0.
    com : ndarray
        Distances ``lc_k`` from joint ``k`` to the centre of mass of link ``k`` [m], >= 0.
    link_inertia : ndarray
        Link inertias ``I_k`` about their centres of mass [kg m^2], >= 0, with
        ``I_k + m_k lc_k^2 > 0`` (each link has inertia about its joint: ``D`` is then
        positive definite in every configuration).
    motor_inertia : ndarray
        Motor inertias ``J_k`` [kg m^2], > 0.
    stiffness : ndarray
        Joint stiffnesses ``K_k`` [N m/rad], > 0.
    link_damping, motor_damping : ndarray
        Viscous damping ``B1_k``, ``B2_k`` [N m s/rad], >= 0.
    gravity : ndarray, shape (N,)
        Gravitational acceleration ``g`` [m/s^2] along ``-y``, >= 0.
    zero_angle : ndarray, shape (N,)
        Direction of the stretched arm at ``q1 = 0`` [rad], counter-clockwise from ``+x``.
    """

    mass: np.ndarray
    length: np.ndarray
    com: np.ndarray
    link_inertia: np.ndarray
    motor_inertia: np.ndarray
    stiffness: np.ndarray
    link_damping: np.ndarray
    motor_damping: np.ndarray
    gravity: np.ndarray
    zero_angle: np.ndarray

    def __post_init__(self) -> None:
        shape = None
        for name in _JOINT_FIELDS:
            value = as_agent_joint_array(getattr(self, name), f"PlanarArms.{name}", shape=shape)
            shape = value.shape
            _check_rule(name, value, lambda idx: f"[agent {idx[0]}, joint {idx[1]}]")
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        for name in _AGENT_FIELDS:
            value = np.array(getattr(self, name), dtype=float)
            if value.shape != (shape[0],):
                raise ValueError(
                    f"PlanarArms.{name} must have shape ({shape[0]},) (one value per agent), "
                    f"got shape {value.shape}"
                )
            check_finite(value, f"PlanarArms.{name}")
            if name in _RULES:
                _check_rule(name, value, lambda idx: f"[agent {idx[0]}]")
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        joint = self.link_inertia + self.mass * self.com**2
        if np.any(joint <= 0):
            agent, k = (int(i) for i in np.argwhere(joint <= 0)[0])
            raise ValueError(
                f"PlanarArms link_inertia + mass * com**2 [agent {agent}, joint {k}] must be "
                f"> 0 (the link needs inertia about its joint), got {float(joint[agent, k])!r}"
            )

    @classmethod
    def from_values(
        cls,
        *,
        n_agents: int,
        n_joints: int,
        mass,
        length,
        com,
        link_inertia,
        motor_inertia,
        stiffness,
        link_damping=0.0,
        motor_damping=0.0,
        gravity=9.81,
        zero_angle=0.0,
    ) -> PlanarArms:
        """Build from scalars, per-agent ``(N,)``, per-joint ``(1, n)`` or ``(N, n)`` values.

        As in :meth:`flexsync.robots.Robots.from_values`, a 1-D array is per agent; give
        the same arm to every agent as a ``(1, n)`` row.
        """
        shape = (int_at_least(n_agents, "n_agents"), int_at_least(n_joints, "n_joints"))
        values = dict(
            mass=mass,
            length=length,
            com=com,
            link_inertia=link_inertia,
            motor_inertia=motor_inertia,
            stiffness=stiffness,
            link_damping=link_damping,
            motor_damping=motor_damping,
        )
        out = {}
        for k, v in values.items():
            out[k] = as_agent_joint_array(v, f"PlanarArms.{k}", shape=shape)
        for k, v in dict(gravity=gravity, zero_angle=zero_angle).items():
            try:
                arr = np.array(v, dtype=float)
            except (TypeError, ValueError) as exc:
                raise TypeError(f"PlanarArms.{k} must be numeric, got {v!r}") from exc
            if arr.ndim > 1 or arr.size not in (1, n_agents):
                raise ValueError(
                    f"PlanarArms.{k} must be a scalar or a per-agent array of length "
                    f"{n_agents}, got shape {arr.shape}"
                )
            out[k] = np.array(np.broadcast_to(arr.reshape(-1), (n_agents,)))
        return cls(**out)

    @property
    def n_agents(self) -> int:
        """Number of arms ``N``."""
        return self.mass.shape[0]

    @property
    def n_joints(self) -> int:
        """Joints per arm ``n``."""
        return self.mass.shape[1]

    def spring_rate(self) -> np.ndarray:
        """Natural frequency ``sqrt(K (1/I + 1/J))`` of each joint's spring mode [rad/s],
        shape (N, n), with ``I`` the link's inertia about its own joint (the outer links
        add to it in most poses, so this is an upper bound)."""
        inertia = self.link_inertia + self.mass * self.com**2
        return np.sqrt(self.stiffness * (1 / inertia + 1 / self.motor_inertia))

    def replace(self, **changes) -> PlanarArms:
        """A copy with some fields replaced (same validation)."""
        return replace(self, **changes)

    def subset(self, agents) -> PlanarArms:
        """The arms with the given agent indices."""
        idx = np.asarray(agents)
        return PlanarArms(**{f.name: getattr(self, f.name)[idx] for f in fields(self)})

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, PlanarArms):
            return NotImplemented
        return all(
            np.array_equal(getattr(self, f.name), getattr(other, f.name)) for f in fields(self)
        )

    def __repr__(self) -> str:
        return f"PlanarArms(n_agents={self.n_agents}, n_joints={self.n_joints})"

    def pack(self) -> np.ndarray:
        """Packed constants, shape ``(N, n^2 + 5 n + 1)`` (layout in the module docstring)."""
        m, ln, lc, inertia = self.mass, self.length, self.com, self.link_inertia
        n = self.n_joints
        outboard = np.cumsum(m[:, ::-1], axis=1)[:, ::-1] - m  # sum_{k>b} m_k
        mu = m * lc + ln * outboard
        c = np.empty((self.n_agents, n, n))
        for a in range(n):
            c[:, a, a] = inertia[:, a] + m[:, a] * lc[:, a] ** 2 + ln[:, a] ** 2 * outboard[:, a]
            for b in range(a + 1, n):
                c[:, a, b] = c[:, b, a] = ln[:, a] * mu[:, b]
        return np.concatenate(
            [
                c.reshape(self.n_agents, n * n),
                self.gravity[:, None] * mu,
                self.link_damping,
                self.stiffness,
                self.motor_inertia,
                self.motor_damping,
                self.zero_angle[:, None],
            ],
            axis=1,
        )

    # Matrices of the model, per agent, from (N, n) states.
    def inertia_matrix(self, q1: np.ndarray) -> np.ndarray:
        """Link inertia matrices ``D(q1)``, shape ``(N, n, n)`` [kg m^2]."""
        q1 = self._state(q1, "q1")
        return np.moveaxis(arm_inertia_matrix(q1.T, self.pack().T), -1, 0)

    def coriolis_matrix(self, q1: np.ndarray, dq1: np.ndarray) -> np.ndarray:
        """Coriolis matrices ``C(q1, q1')`` (Christoffel form), shape ``(N, n, n)``."""
        q1, dq1 = self._state(q1, "q1"), self._state(dq1, "dq1")
        return np.moveaxis(arm_coriolis_matrix(q1.T, dq1.T, self.pack().T), -1, 0)

    def gravity_torque(self, q1: np.ndarray) -> np.ndarray:
        """Gravity torques ``G(q1) = dP/dq1``, shape ``(N, n)`` [N m]."""
        q1 = self._state(q1, "q1")
        return arm_gravity_torque(q1.T, self.pack().T).T

    def stiffness_matrix(self) -> np.ndarray:
        """Joint stiffness matrices ``K``, shape ``(N, n, n)`` [N m/rad]."""
        out = np.zeros((self.n_agents, self.n_joints, self.n_joints))
        idx = np.arange(self.n_joints)
        out[:, idx, idx] = self.stiffness
        return out

    def energy(self, q1, dq1, q2, dq2) -> np.ndarray:
        """Total energy, shape ``(N,)`` [J]: kinetic (links and motors), gravity, springs."""
        args = [self._state(x, name).T for x, name in ((q1, "q1"), (dq1, "dq1"))]
        args += [self._state(x, name).T for x, name in ((q2, "q2"), (dq2, "dq2"))]
        return arm_energy(*args, self.pack().T)

    def _state(self, x, name: str) -> np.ndarray:
        x = np.asarray(x)
        if x.shape != (self.n_agents, self.n_joints):
            raise ValueError(
                f"{name} must have shape (agent, joint) = {(self.n_agents, self.n_joints)}, "
                f"got shape {x.shape}"
            )
        return x


def _check_rule(name: str, value: np.ndarray, where) -> None:
    if name not in _RULES:
        return
    rule, ok = _RULES[name]
    bad = ~ok(value)
    if np.any(bad):
        idx = tuple(int(k) for k in np.argwhere(bad)[0])
        raise ValueError(f"PlanarArms.{name}{where(idx)} must be {rule}, got {float(value[idx])!r}")


def two_link_arm(n_agents: int = 1) -> PlanarArms:
    """A two-link planar elbow arm with elastic joints, replicated ``n_agents`` times.

    The structure is Spong, Hutchinson and Vidyasagar's two-link planar arm (*Robot
    Modeling and Control*, 2006, Sec. 7.4.2) with the flexible joints of their
    Sec. 7.6 / Spong (1987); the numbers are our choice for a lab-size arm, links as
    uniform rods (``lc = l/2``, ``I = m l^2 / 12``):

    ======================  =========  =========
    parameter               joint 1    joint 2
    ======================  =========  =========
    m [kg]                  1.2        0.8
    l [m]                   0.4        0.3
    lc [m]                  0.2        0.15
    I [kg m^2]              0.016      0.006
    J [kg m^2]              0.01       0.005
    K [N m/rad]             100        60
    B1, B2 [N m s/rad]      0          0
    ======================  =========  =========

    ``g = 9.81`` m/s^2, ``zero_angle = 0`` (textbook: ``q1 = 0`` is horizontal). Link
    resonances ``sqrt(K/J)`` are about 100 and 110 rad/s, static spring deflection
    under gravity at most 0.07 rad.
    """
    m = np.array([[1.2, 0.8]])  # (1, n): the same arm for every agent
    length = np.array([[0.4, 0.3]])
    return PlanarArms.from_values(
        n_agents=n_agents,
        n_joints=2,
        mass=m,
        length=length,
        com=length / 2,
        link_inertia=m * length**2 / 12,
        motor_inertia=np.array([[0.01, 0.005]]),
        stiffness=np.array([[100.0, 60.0]]),
        gravity=9.81,
        zero_angle=0.0,
    )


# ---------------------------------------------------------------------------
# Hyper-dual scalars as 4-tuples (x0, x1, x2, x3) = x0 + x1 e1 + x2 e2 + x3 e1 e2.
# Components are floats in compiled code, arrays (agents last) in NumPy.
#
# Each public function allocates one work array of shape (rows, n, ...), copies its
# inputs into the input rows and calls its ``*_in`` form, which keeps temporaries and
# results in rows of that array; internal functions take the work array and row numbers
# (no views: in compiled code every view and array argument costs a reference-count
# round trip). The compiled kernel calls the ``*_in`` forms with a work array of its own.


@register_jitable
def _hd_mul(a, b):
    return (
        a[0] * b[0],
        a[0] * b[1] + a[1] * b[0],
        a[0] * b[2] + a[2] * b[0],
        a[0] * b[3] + a[1] * b[2] + a[2] * b[1] + a[3] * b[0],
    )


@register_jitable
def _hd_cos(d):
    c, s = np.cos(d[0]), np.sin(d[0])
    return (c, -s * d[1], -s * d[2], -s * d[3] - c * d[1] * d[2])


@register_jitable
def _hd_cos_sin(d):
    c, s = np.cos(d[0]), np.sin(d[0])
    d12 = d[1] * d[2]
    cos = (c, -s * d[1], -s * d[2], -s * d[3] - c * d12)
    sin = (s, c * d[1], c * d[2], c * d[3] - s * d12)
    return cos, sin


@register_jitable
def _hd_get(w, row, a):
    return (w[row, a], w[row + 1, a], w[row + 2, a], w[row + 3, a])


@register_jitable
def _hd_set(w, row, a, x0, x1, x2, x3):
    w[row, a] = x0
    w[row + 1, a] = x1
    w[row + 2, a] = x2
    w[row + 3, a] = x3


@register_jitable
def _hd_add(w, row, a, x0, x1, x2, x3):
    w[row, a] += x0
    w[row + 1, a] += x1
    w[row + 2, a] += x2
    w[row + 3, a] += x3


#: Rows of a hyper-dual block: 16 of seed (Q, V, X, Z; 4 components each), 4 of output.
_HD_ROWS = 20


@register_jitable
def _hd_terms(w, h, gam, p):
    """``D(Q) X + C(Q, V) Z + gam G(Q)`` in hyper-dual arithmetic.

    Rows ``h + 4 k + c`` of ``w`` hold component ``c`` of seed ``k`` (``Q, V, X, Z``:
    hyper-dual joint vectors); the result goes to rows ``h + 16 .. h + 19``. The seed
    rows are overwritten (turned into absolute coordinates).
    """
    n = w.shape[1]
    ng = n * n
    o = h + 16
    # Absolute coordinates: theta = S Q (+ zero angle), w = S V, xi = S X, zeta = S Z.
    for r in range(h, o):
        for a in range(1, n):
            w[r, a] = w[r, a] + w[r, a - 1]
    for a in range(n):
        w[h, a] = w[h, a] + p[ng + 5 * n]
    for a in range(n):
        xa = _hd_get(w, h + 8, a)
        ca = p[a * n + a]
        if gam != 0.0:
            ga = gam * p[ng + a]
            y = _hd_cos(_hd_get(w, h, a))
            _hd_set(w, o, a, ca * xa[0] + ga * y[0], ca * xa[1] + ga * y[1],
                    ca * xa[2] + ga * y[2], ca * xa[3] + ga * y[3])  # fmt: skip
        else:
            _hd_set(w, o, a, ca * xa[0], ca * xa[1], ca * xa[2], ca * xa[3])
    for a in range(n):
        tha, xa = _hd_get(w, h, a), _hd_get(w, h + 8, a)
        wza = _hd_mul(_hd_get(w, h + 4, a), _hd_get(w, h + 12, a))
        for b in range(a + 1, n):
            thb = _hd_get(w, h, b)
            d = (tha[0] - thb[0], tha[1] - thb[1], tha[2] - thb[2], tha[3] - thb[3])
            cd, sd = _hd_cos_sin(d)
            cab = p[a * n + b]
            ya = _hd_mul(cd, _hd_get(w, h + 8, b))
            yb = _hd_mul(cd, xa)
            ra = _hd_mul(sd, _hd_mul(_hd_get(w, h + 4, b), _hd_get(w, h + 12, b)))
            rb = _hd_mul(sd, wza)
            _hd_add(w, o, a, cab * (ya[0] + ra[0]), cab * (ya[1] + ra[1]),
                    cab * (ya[2] + ra[2]), cab * (ya[3] + ra[3]))  # fmt: skip
            _hd_add(w, o, b, cab * (yb[0] - rb[0]), cab * (yb[1] - rb[1]),
                    cab * (yb[2] - rb[2]), cab * (yb[3] - rb[3]))  # fmt: skip
    # Back to joint coordinates: S^T y (reverse cumulative sum).
    for a in range(n - 2, -1, -1):
        for c in range(o, o + 4):
            w[c, a] = w[c, a] + w[c, a + 1]


#: Rows of the input block of a work array (from row ``_inputs(n)``): what a caller
#: hands in (states, rates, torque, nominal jet, the consensus error and its first three
#: derivatives, gain diagonals).
_IQ1, _IV1, _IQ2, _IV2, _IA1, _IA2, _IU, _IA1N, _IJ1N, _IE0 = range(10)
_ILAM1, _IKD1, _IB1 = 13, 14, 15
_N_INPUTS = 16


@register_jitable
def _inputs(n):
    """First row of the input block, after the largest scratch (``n + 27`` rows)."""
    return n + 7 + _HD_ROWS


@register_jitable
def work_rows(n):
    """Rows of the work array of the ``*_in`` functions (scratch, then inputs)."""
    return _inputs(n) + _N_INPUTS


@register_jitable
def _work(rows, q1):
    return np.empty((rows,) + q1.shape, q1.dtype)


@register_jitable
def _load(w, row, x):
    """Row ``row`` of ``w`` <- ``x``."""
    for a in range(w.shape[1]):
        w[row, a] = x[a]


@register_jitable
def _absolute(w, src, p, th):
    """Row ``th`` of ``w`` <- ``zero_angle + cumsum(w[src])``: absolute link angles."""
    n = w.shape[1]
    w[th, 0] = w[src, 0] + p[n * n + 5 * n]
    for a in range(1, n):
        w[th, a] = w[th, a - 1] + w[src, a]


@register_jitable
def _inertia(p, w, th):
    """Rows ``0..n-1`` of ``w`` <- ``D`` from the absolute angles in row ``th``."""
    n = w.shape[1]
    for a in range(n):
        w[a, a] = p[a * n + a] + 0.0 * w[th, a]
        for b in range(a + 1, n):
            v = p[a * n + b] * np.cos(w[th, a] - w[th, b])
            w[a, b] = v
            w[b, a] = v
    _joint_from_absolute(w)
    _symmetrise(w)


@register_jitable
def _joint_from_absolute(m):
    """Rows ``0..n-1`` of ``m`` <- ``S^T m S``, for a matrix in absolute coordinates."""
    n = m.shape[1]
    for a in range(n):
        for b in range(n - 2, -1, -1):
            m[a, b] = m[a, b] + m[a, b + 1]
    for a in range(n - 2, -1, -1):
        for b in range(n):
            m[a, b] = m[a, b] + m[a + 1, b]


@register_jitable
def _symmetrise(m):
    """Rows ``0..n-1`` of ``m``: lower triangle <- upper (exact symmetry of ``D``)."""
    n = m.shape[1]
    for a in range(n):
        for b in range(a + 1, n):
            m[b, a] = m[a, b]


@register_jitable
def arm_inertia_matrix(q1, p):
    """Link inertia matrix ``D(q1)``, shape ``(n, n)`` [kg m^2]."""
    n = q1.shape[0]
    work = _work(n + 2, q1)
    _load(work, n + 1, q1)
    _absolute(work, n + 1, p, n)
    _inertia(p, work, n)
    return work[:n]


@register_jitable
def arm_coriolis_matrix(q1, v1, p):
    """Coriolis matrix ``C(q1, q1')`` in Christoffel form, shape ``(n, n)`` [N m s]."""
    n = q1.shape[0]
    work = _work(n + 3, q1)
    th, om = n, n + 1
    _load(work, n + 2, q1)
    _absolute(work, n + 2, p, th)
    work[om, 0] = v1[0]
    for a in range(1, n):
        work[om, a] = work[om, a - 1] + v1[a]
    for a in range(n):
        work[a, a] = 0.0 * work[th, a]
        for b in range(a + 1, n):
            s = p[a * n + b] * np.sin(work[th, a] - work[th, b])
            work[a, b] = s * work[om, b]
            work[b, a] = -s * work[om, a]
    _joint_from_absolute(work)
    return work[:n]


@register_jitable
def arm_gravity_torque(q1, p):
    """Gravity torques ``G(q1) = dP/dq1``, shape ``(n,)`` [N m]."""
    work = _work(3, q1)
    _load(work, 2, q1)
    gravity_in(work, 2, 0, 1, p)
    return work[1]


@register_jitable
def gravity_in(w, src, th, dst, p):
    """Row ``dst`` of ``w`` <- ``G`` [N m] at the joint angles in row ``src`` (row ``th``
    <- the absolute angles)."""
    n = w.shape[1]
    _absolute(w, src, p, th)
    w[dst, n - 1] = p[n * n + n - 1] * np.cos(w[th, n - 1])
    for a in range(n - 2, -1, -1):
        w[dst, a] = w[dst, a + 1] + p[n * n + a] * np.cos(w[th, a])


@register_jitable
def arm_energy(q1, v1, q2, v2, p):
    """Total energy [J]: ``v1.D v1/2 + v2.J v2/2 + P(q1) + (q1-q2).K (q1-q2)/2``.

    The gravity potential is ``P = g sum_k m_k y_k`` (``y_k`` the height of the centre of
    mass of link ``k`` above the base).
    """
    n = q1.shape[0]
    ng = n * n
    work = _work(n + 2, q1)
    _load(work, n + 1, q1)
    _absolute(work, n + 1, p, n)
    _inertia(p, work, n)
    e = 0.0 * work[n, 0]
    for a in range(n):
        kin = 0.0 * work[n, 0]
        for b in range(n):
            kin = kin + work[a, b] * v1[b]
        dq = q1[a] - q2[a]
        e = e + 0.5 * v1[a] * kin + p[ng + a] * np.sin(work[n, a])
        e = e + 0.5 * p[ng + 2 * n + a] * dq * dq + 0.5 * p[ng + 3 * n + a] * v2[a] * v2[a]
    return e


# LDL^T factorisation of D (rows 0..n-1 of a work array) in place: no square roots, so
# for n = 1 the solve is a plain division.


@register_jitable
def _ldl(f):
    n = f.shape[1]
    for j in range(n):
        s = f[j, j]
        for k in range(j):
            s = s - f[j, k] * f[j, k] * f[k, k]
        f[j, j] = s
        for i in range(j + 1, n):
            s = f[i, j]
            for k in range(j):
                s = s - f[i, k] * f[j, k] * f[k, k]
            f[i, j] = s / f[j, j]


@register_jitable
def _ldl_solve(f, x):
    """Row ``x`` of ``f`` <- ``D^-1`` times itself, ``D`` factored in rows ``0..n-1``."""
    n = f.shape[1]
    for i in range(n):
        s = f[x, i]
        for k in range(i):
            s = s - f[i, k] * f[x, k]
        f[x, i] = s
    for i in range(n):
        f[x, i] = f[x, i] / f[i, i]
    for i in range(n - 1, -1, -1):
        s = f[x, i]
        for k in range(i + 1, n):
            s = s - f[k, i] * f[x, k]
        f[x, i] = s


@register_jitable
def _accelerate(w, p):
    """Factor ``D`` in rows ``0..n-1`` of ``w`` and solve the link side, ``a1`` in row ``n+2``.

    ``a1 = D^-1 (-C(q1, q1') q1' - G(q1) - B1 q1' - K (q1 - q2))`` at the input rows
    ``q1, q1', q2``. Row ``n`` keeps the absolute angles, row ``n + 1`` the absolute
    velocities.
    """
    n = w.shape[1]
    ng = n * n
    i0 = _inputs(n)
    q1, v1, q2 = i0 + _IQ1, i0 + _IV1, i0 + _IQ2
    th, om, y = n, n + 1, n + 2
    _absolute(w, q1, p, th)
    w[om, 0] = w[v1, 0]
    for a in range(1, n):
        w[om, a] = w[om, a - 1] + w[v1, a]
    # D and y = -(Ct w) w - Gt in absolute coordinates, one pass over the pairs.
    for a in range(n):
        w[a, a] = p[a * n + a] + 0.0 * w[th, a]
        w[y, a] = -p[ng + a] * np.cos(w[th, a])
    for a in range(n):
        for b in range(a + 1, n):
            d = w[th, a] - w[th, b]
            cab = p[a * n + b]
            c = cab * np.cos(d)
            s = cab * np.sin(d)
            w[a, b] = c
            w[b, a] = c
            w[y, a] = w[y, a] - s * w[om, b] * w[om, b]
            w[y, b] = w[y, b] + s * w[om, a] * w[om, a]
    _joint_from_absolute(w)
    _symmetrise(w)
    for a in range(n - 2, -1, -1):
        w[y, a] = w[y, a] + w[y, a + 1]
    for a in range(n):
        w[y, a] = w[y, a] - p[ng + n + a] * w[v1, a] - p[ng + 2 * n + a] * (w[q1, a] - w[q2, a])
    _ldl(w)
    _ldl_solve(w, y)


@register_jitable
def _loaded(q1, v1, q2, v2):
    """A work array of ``work_rows(n)`` rows with the states in its input rows."""
    n = q1.shape[0]
    w = _work(work_rows(n), q1)
    i0 = _inputs(n)
    _load(w, i0 + _IQ1, q1)
    _load(w, i0 + _IV1, v1)
    _load(w, i0 + _IQ2, q2)
    _load(w, i0 + _IV2, v2)
    return w


@register_jitable
def arm_link_acceleration(q1, v1, q2, p):
    """Link acceleration ``q1''`` [rad/s^2] of the link equation (of the model ``p``)."""
    w = _loaded(q1, v1, q2, q2)
    _accelerate(w, p)
    return w[q1.shape[0] + 2]


@register_jitable
def _nominal_rate(w, p, acc, a1n, h, r):
    """Row ``r`` of ``w`` <- rate of ``a1n`` when ``q1' = v1, q1'' = acc, q2' = v2``.

    ``D (d/dt a1n) = d/dt(rhs) - D' a1n``, with one dual direction (``e1``): ``acc`` and
    ``a1n`` are rows of ``w``, ``D`` is factored in rows ``0..n-1``, ``h`` is the first
    row of a hyper-dual block.
    """
    n = w.shape[1]
    ng = n * n
    i0 = _inputs(n)
    q1, v1, v2 = i0 + _IQ1, i0 + _IV1, i0 + _IV2
    for a in range(n):
        w[h, a] = w[q1, a]
        w[h + 1, a] = w[v1, a]
        w[h + 4, a] = w[v1, a]
        w[h + 5, a] = w[acc, a]
        w[h + 8, a] = -w[a1n, a]
        w[h + 12, a] = -w[v1, a]
        w[h + 13, a] = -w[acc, a]
        for c in (2, 3, 6, 7, 9, 10, 11, 14, 15):
            w[h + c, a] = 0.0 * w[q1, a]
    _hd_terms(w, h, -1.0, p)
    for a in range(n):
        bn, k = p[ng + n + a], p[ng + 2 * n + a]
        w[r, a] = w[h + 17, a] - bn * w[acc, a] - k * (w[v1, a] - w[v2, a])
    _ldl_solve(w, r)


@register_jitable
def arm_link_jet(q1, v1, q2, v2, p):
    """Nominal link acceleration and jerk ``(a1n, j1n)`` of the model ``p``.

    ``a1n = D^-1 (-C q1' - G - B1 q1' - K (q1 - q2))`` and ``j1n = d/dt a1n`` along the
    model's own motion (``q1'' = a1n``, ``q2' = v2``).
    """
    work = _loaded(q1, v1, q2, v2)
    link_jet_in(work, p)
    n = q1.shape[0]
    return work[n + 2], work[n + 3]


@register_jitable
def link_jet_in(work, p):
    """:func:`arm_link_jet` in a work array of ``work_rows(n)`` rows: the states in its
    input rows, ``a1n`` and ``j1n`` to rows ``n + 2`` and ``n + 3``."""
    n = work.shape[1]
    _accelerate(work, p)
    _nominal_rate(work, p, n + 2, n + 2, n + 4, n + 3)


@register_jitable
def arm_jet_rate(q1, v1, q2, v2, a1, a2, p):
    """Rates ``(d/dt a1n, d/dt j1n)`` of the transmitted jet along the true motion.

    ``a1n, j1n`` are :func:`arm_link_jet` of the model ``p``; ``a1, a2`` the true link and
    motor accelerations. The full rate of the jet ``(q1, q1', a1n, j1n)`` is
    ``(v1, a1, da1n, dj1n)``.
    """
    work = _loaded(q1, v1, q2, v2)
    n = q1.shape[0]
    i0 = _inputs(n)
    _load(work, i0 + _IA1, a1)
    _load(work, i0 + _IA2, a2)
    jet_rate_in(work, p)
    return work[n + 3], work[n + 5]


@register_jitable
def jet_rate_in(work, p):
    """:func:`arm_jet_rate` in a work array: states and accelerations in its input rows,
    ``d/dt a1n`` and ``d/dt j1n`` to rows ``n + 3`` and ``n + 5``."""
    n = work.shape[1]
    ng = n * n
    i0 = _inputs(n)
    q1, v1, v2, a1, a2 = i0 + _IQ1, i0 + _IV1, i0 + _IV2, i0 + _IA1, i0 + _IA2
    a1n, da1n, j1n, dj1n, acc, h = n + 2, n + 3, n + 4, n + 5, n + 6, n + 7
    _accelerate(work, p)
    for a in range(n):
        work[acc, a] = work[a1, a]
    _nominal_rate(work, p, acc, a1n, h, da1n)
    # e1: true time, e2: the nominal flow that defines j1n. The e2 part of
    # D(Q) (-A) + C(Q, V)(-V) - G(Q) with Q = q1 + v1 e2, V = v1 + A e2 (all moving in e1
    # with the true motion, A = a1n moving with da1n) is j1n's right-hand side (less the
    # linear terms); its e1 e2 part is that right-hand side's time derivative.
    for a in range(n):
        work[h, a] = work[q1, a]
        work[h + 1, a] = work[v1, a]
        work[h + 2, a] = work[v1, a]
        work[h + 3, a] = work[a1, a]
        work[h + 4, a] = work[v1, a]
        work[h + 5, a] = work[a1, a]
        work[h + 6, a] = work[a1n, a]
        work[h + 7, a] = work[da1n, a]
        work[h + 8, a] = -work[a1n, a]
        work[h + 9, a] = -work[da1n, a]
        work[h + 10, a] = 0.0 * work[q1, a]
        work[h + 11, a] = 0.0 * work[q1, a]
        for c in range(4):
            work[h + 12 + c, a] = -work[h + 4 + c, a]
    _hd_terms(work, h, -1.0, p)
    for a in range(n):
        bn, k = p[ng + n + a], p[ng + 2 * n + a]
        work[j1n, a] = work[h + 18, a] - bn * work[a1n, a] - k * (work[v1, a] - work[v2, a])
        work[dj1n, a] = work[h + 19, a] - bn * work[da1n, a] - k * (work[a1, a] - work[a2, a])
    _ldl_solve(work, j1n)
    # dj1n = D^-1 (d/dt rhs - D' j1n), D' along q1' = v1.
    for a in range(n):
        work[h, a] = work[q1, a]
        work[h + 1, a] = work[v1, a]
        work[h + 8, a] = work[j1n, a]
        for c in (2, 3, 4, 5, 6, 7, 9, 10, 11, 12, 13, 14, 15):
            work[h + c, a] = 0.0 * work[q1, a]
    _hd_terms(work, h, 0.0, p)
    for a in range(n):
        work[dj1n, a] = work[dj1n, a] - work[h + 17, a]
    _ldl_solve(work, dj1n)


@register_jitable
def arm_reference_torque_jet(q1, v1, a1n, j1n, e0, e1, e2, e3, p, lam1, kd1, b1):
    """``u_r`` [N m] and its exact first two time derivatives along the trajectory.

    ``u_r = -D(q1) (lam1 e') - C(q1, q1') (lam1 e) + G(q1) + B1 q1' - kd1 eps1 - b1 e'``
    with ``eps1 = q1' + lam1 e``; ``lam1, kd1, b1`` are the diagonals of the gain
    matrices (``(n,)`` arrays), ``B1`` the model's link damping (the controller's
    ``Bn``). The trajectory has ``q1'' = a1n``, ``q1''' = j1n``; ``e0..e3`` are
    ``e, e', e'', e'''``.
    """
    work = _loaded(q1, v1, q1, v1)
    i0 = _inputs(q1.shape[0])
    _load(work, i0 + _IA1N, a1n)
    _load(work, i0 + _IJ1N, j1n)
    _load(work, i0 + _IE0, e0)
    _load(work, i0 + _IE0 + 1, e1)
    _load(work, i0 + _IE0 + 2, e2)
    _load(work, i0 + _IE0 + 3, e3)
    _load(work, i0 + _ILAM1, lam1)
    _load(work, i0 + _IKD1, kd1)
    _load(work, i0 + _IB1, b1)
    reference_torque_jet_in(work, p)
    return work[0], work[1], work[2]


@register_jitable
def reference_torque_jet_in(work, p):
    """:func:`arm_reference_torque_jet` in a work array: ``q1, q1'``, the nominal jet,
    the errors and the gains in its input rows; ``u_r`` and its two derivatives to rows
    0, 1, 2."""
    n = work.shape[1]
    ng = n * n
    i0 = _inputs(n)
    q1, v1, a1n, j1n, e0 = i0 + _IQ1, i0 + _IV1, i0 + _IA1N, i0 + _IJ1N, i0 + _IE0
    e1, e2, e3 = e0 + 1, e0 + 2, e0 + 3
    for a in range(n):
        la = work[i0 + _ILAM1, a]
        # e1 and e2 both carry d/dt: the e1 e2 part is the second derivative.
        work[3, a] = work[q1, a]
        work[4, a] = work[v1, a]
        work[5, a] = work[v1, a]
        work[6, a] = work[a1n, a]
        work[7, a] = work[v1, a]
        work[8, a] = work[a1n, a]
        work[9, a] = work[a1n, a]
        work[10, a] = work[j1n, a]
        work[11, a] = -la * work[e1, a]
        work[12, a] = -la * work[e2, a]
        work[13, a] = -la * work[e2, a]
        work[14, a] = -la * work[e3, a]
        work[15, a] = -la * work[e0, a]
        work[16, a] = -la * work[e1, a]
        work[17, a] = -la * work[e1, a]
        work[18, a] = -la * work[e2, a]
    _hd_terms(work, 3, 1.0, p)
    for a in range(n):
        bn, la = p[ng + n + a], work[i0 + _ILAM1, a]
        kd, bb = work[i0 + _IKD1, a], work[i0 + _IB1, a]
        v, acc, jerk = work[v1, a], work[a1n, a], work[j1n, a]
        work[0, a] = work[19, a] + bn * v - kd * (v + la * work[e0, a]) - bb * work[e1, a]
        work[1, a] = work[20, a] + bn * acc - kd * (acc + la * work[e1, a]) - bb * work[e2, a]
        work[2, a] = work[22, a] + bn * jerk - kd * (jerk + la * work[e2, a]) - bb * work[e3, a]


@register_jitable
def arm_plant_accelerations(q1, v1, q2, v2, u, p):
    """Link and motor accelerations ``(a1, a2)`` [rad/s^2] of the arm ``p`` under ``u``."""
    work = _loaded(q1, v1, q2, v2)
    n = q1.shape[0]
    _load(work, _inputs(n) + _IU, u)
    plant_accelerations_in(work, p)
    return work[n + 2], work[n + 3]


@register_jitable
def plant_accelerations_in(work, p):
    """:func:`arm_plant_accelerations` in a work array: states and torque in its input
    rows, ``a1`` and ``a2`` to rows ``n + 2`` and ``n + 3``."""
    n = work.shape[1]
    ng = n * n
    i0 = _inputs(n)
    _accelerate(work, p)
    for a in range(n):
        spring = p[ng + 2 * n + a] * (work[i0 + _IQ1, a] - work[i0 + _IQ2, a])
        torque = work[i0 + _IU, a] - p[ng + 4 * n + a] * work[i0 + _IV2, a] + spring
        work[n + 3, a] = torque / p[ng + 3 * n + a]


# ---------------------------------------------------------------------------
# Vectorised NumPy versions: states (N, n), packed parameters P (N, L), gains (N, n).


def _t(*arrays):
    return [np.asarray(x).T for x in arrays]


def arms_link_jet(q1, v1, q2, v2, P):
    """:func:`arm_link_jet` for ``N`` agents: ``(N, n)`` arrays, ``P`` of shape ``(N, L)``."""
    a1n, j1n = arm_link_jet(*_t(q1, v1, q2, v2, P))
    return a1n.T, j1n.T


def arms_jet_rate(q1, v1, q2, v2, a1, a2, P):
    """:func:`arm_jet_rate` for ``N`` agents."""
    da1n, dj1n = arm_jet_rate(*_t(q1, v1, q2, v2, a1, a2, P))
    return da1n.T, dj1n.T


def arms_reference_torque_jet(q1, v1, a1n, j1n, e0, e1, e2, e3, P, lam1, kd1, b1):
    """:func:`arm_reference_torque_jet` for ``N`` agents (gains ``(N, n)``)."""
    out = arm_reference_torque_jet(*_t(q1, v1, a1n, j1n, e0, e1, e2, e3, P, lam1, kd1, b1))
    return tuple(x.T for x in out)


def arms_plant_accelerations(q1, v1, q2, v2, u, P):
    """:func:`arm_plant_accelerations` for ``N`` agents."""
    a1, a2 = arm_plant_accelerations(*_t(q1, v1, q2, v2, u, P))
    return a1.T, a2.T
