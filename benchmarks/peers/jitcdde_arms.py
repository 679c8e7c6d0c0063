"""Peer implementation of the delayed closed loop of n-joint arms in jitcdde.

Independent of flexsync: the arm dynamics are derived here from the Lagrangian of a
planar chain (SymEngine), the control law is written from the design note's equations
(Proposition 2, the ``sigma`` realisation), and jitcdde integrates the result.

Arm ``i`` is a planar chain of ``n`` rigid links with elastic joints (Spong's reduced
model), gravity ``g`` along ``-y``, relative link angles ``q1`` (the arm points along
``zero_angle`` at ``q1 = 0``), motor angles ``q2``::

    D(q1) q1'' + C(q1, q1') q1' + G(q1) + B1 q1' + K (q1 - q2) = 0
    J q2'' + B2 q2' - K (q1 - q2) = u

``D`` is the Hessian of the kinetic energy in the joint rates, ``C`` its Christoffel
matrix, ``G`` the gradient of the potential energy; the true arm (``plant``) and the
controller's model (``model``) are two parameter sets.

Each arm transmits its link jet ``(q1, q1', a1n, j1n)`` from the model:
``a1n = D^-1 (-C q1' - G - B1 q1' - K (q1 - q2))`` and ``j1n`` its time derivative
along the model's own motion (``q1'' = a1n``, ``q2' = v2``). Receiver ``i`` forms
``e^(k) = sum_r w_ir (own^(k) - received^(k))`` and the controller::

    u_r   = -D (lam1 e') - C(q1, q1') (lam1 e) + G + B1 q1' - Kd1 eps1 - b1 e'
    eps1  = q1' + lam1 e
    u_r', u_r''  total time derivatives with q1'' = a1n, q1''' = j1n
    q2d   = u_r / K + c_hat - sigma,   sigma' = lam1 e - Lam2 (q2 - q2d)
    q2d'  = u_r' / K - sigma',         q2d'' = u_r'' / K - (lam1 e' - Lam2 (q2' - q2d'))
    u     = u_r - Kd2 eps2 + J (q2d'' - Lam2 q2~') - b2 q2~' + B2 q2'
    q2~ = q2 - q2d,  eps2 = q2~' + Lam2 q2~

(gains per agent and joint; ``K``, ``J``, ``B1``, ``B2`` of the model). State per arm:
``(q1, v1, q2, v2, sigma)``, ``n`` each. The past before ``t = 0`` is the resting
initial state, whose transmitted jet is ``(q1(0), 0, 0, 0)``: the received ``a1n`` and
``j1n`` are released by switches exactly as in :mod:`.jitcdde_closedloop`, whose step
loop (:class:`~.jitcdde_closedloop.ReleasedDDE`) integrates this model too.

No flexsync code is used.
"""

from __future__ import annotations

from contextlib import chdir
from tempfile import TemporaryDirectory
from time import perf_counter

import numpy as np
import symengine as se
from jitcdde import jitcdde, t, y

from .jitcdde_closedloop import ReleasedDDE

__all__ = ["ARM_FIELDS", "JitcddeArms", "arm_terms"]

#: Per-joint parameters of an arm (arrays ``(N, n)``); ``gravity`` and ``zero_angle``
#: are per arm (``(N,)``).
ARM_FIELDS = (
    "mass",
    "length",
    "com",
    "link_inertia",
    "motor_inertia",
    "stiffness",
    "link_damping",
    "motor_damping",
)
GAINS = ("lam1", "lam2", "kd1", "kd2", "b1", "b2", "c_hat")
VARIABLES = ("q1", "v1", "q2", "v2", "sigma")


def arm_terms(mass, length, com, inertia, gravity, zero_angle, q, v):
    """``D(q)``, ``C(q, v)`` (Christoffel form) and ``G(q)`` of a planar chain, from its
    Lagrangian; ``q``, ``v`` are lists of SymEngine expressions, the parameters numbers
    or expressions (link ``k``: ``mass[k]``, ...)."""
    n = len(q)
    theta = [zero_angle + sum(q[: k + 1]) for k in range(n)]
    omega = [sum(v[: k + 1]) for k in range(n)]
    kinetic, potential = 0, 0
    y_joint, dx_joint, dy_joint = 0, 0, 0  # height and velocity of joint k
    for k in range(n):
        c, s = se.cos(theta[k]), se.sin(theta[k])
        dx_c, dy_c = dx_joint - com[k] * s * omega[k], dy_joint + com[k] * c * omega[k]
        kinetic += (mass[k] * (dx_c**2 + dy_c**2) + inertia[k] * omega[k] ** 2) / 2
        potential += mass[k] * gravity * (y_joint + com[k] * s)
        y_joint += length[k] * s
        dx_joint -= length[k] * s * omega[k]
        dy_joint += length[k] * c * omega[k]
    D = se.DenseMatrix(
        n, n, [se.expand(kinetic.diff(v[a]).diff(v[b])) for a in range(n) for b in range(n)]
    )
    C = se.DenseMatrix(
        n,
        n,
        [
            sum(
                (D[k, j].diff(q[i]) + D[k, i].diff(q[j]) - D[i, j].diff(q[k])) * v[i] / 2
                for i in range(n)
            )
            for k in range(n)
            for j in range(n)
        ],
    )
    G = [potential.diff(q[k]) for k in range(n)]
    return D, C, G


def _column(values) -> se.DenseMatrix:
    return se.DenseMatrix(len(values), 1, list(values))


def _num(x) -> se.Expr:
    return se.RealDouble(float(x))


class JitcddeArms(ReleasedDDE):
    """Compiled jitcdde model of a network of ``n``-joint arms under Proposition 2.

    Parameters
    ----------
    plant, model : dict
        The true arms and the controller's model: ``ARM_FIELDS`` as ``(N, n)`` arrays
        [SI units], ``gravity`` [m/s^2] and ``zero_angle`` [rad] as ``(N,)`` arrays.
    edges : list of (receiver, sender, delay, weight)
        The channels, delays [s] > 0.
    gains : dict
        ``GAINS`` as ``(N, n)`` arrays.
    landmark_terms : int or None
        Delay sums the steps land on (``None``: all, as for one-joint robots; with many
        distinct delays, 2 keeps the releases and their first echoes).
    chunk_size, extra_compile_args
        Passed to ``jitcdde.compile_C``.
    """

    def __init__(
        self,
        plant: dict,
        model: dict,
        edges,
        gains: dict,
        *,
        landmark_terms: int | None = 2,
        chunk_size: int = 100,
        extra_compile_args=None,
    ):
        start = perf_counter()
        self.n_agents, self.n_joints = N, n = np.shape(plant["mass"])
        self.landmark_terms = landmark_terms
        self.weights = {(int(i), int(r), float(d)): float(w) for i, r, d, w in edges}
        self.edges = [(int(i), int(r), float(d)) for i, r, d, _ in edges]
        self.delays = sorted({d for _, _, d in self.edges})
        if not self.delays or self.delays[0] <= 0:
            raise ValueError("every channel needs a positive delay")
        self.max_delay = self.delays[-1]
        self.switches = [se.Symbol(f"release_{k}") for k in range(len(self.delays))]
        switch_of = dict(zip(self.delays, self.switches, strict=True))

        # Per-arm expressions in local symbols, then substituted per use.
        q, v, q2, v2, e, acc, jerk = (
            [se.Symbol(f"{name}{k}") for k in range(n)]
            for name in ("q", "v", "q2_", "v2_", "e", "acc", "jerk")
        )
        e1, e2, e3 = ([se.Symbol(f"e{d}_{k}") for k in range(n)] for d in (1, 2, 3))

        def link_side(arm: dict, agent: int):
            """``(D, C, rhs)`` of arm ``agent`` with ``D q1'' = rhs``."""
            p = {f: [_num(x) for x in np.asarray(arm[f])[agent]] for f in ARM_FIELDS}
            D, C, G = arm_terms(
                p["mass"], p["length"], p["com"], p["link_inertia"],
                _num(arm["gravity"][agent]), _num(arm["zero_angle"][agent]), q, v,
            )  # fmt: skip
            Cv = C * _column(v)
            rhs = [
                -Cv[k] - G[k] - p["link_damping"][k] * v[k] - p["stiffness"][k] * (q[k] - q2[k])
                for k in range(n)
            ]
            return D, C, G, _column(rhs), p

        def time_derivative(f, rates):
            return sum(f.diff(s) * r for s, r in rates)

        jets, refs, plants = [], [], []
        for i in range(N):
            D, C, G, rhs, p = link_side(model, i)
            a1n = D.LUsolve(rhs)
            rates = [
                (s, r) for k in range(n) for s, r in ((q[k], v[k]), (v[k], a1n[k]), (q2[k], v2[k]))
            ]
            j1n = [time_derivative(a1n[k], rates) for k in range(n)]
            jets.append([a1n[k] for k in range(n)] + j1n)
            g = {name: [_num(x) for x in np.asarray(gains[name])[i]] for name in GAINS}
            lam_e = _column([g["lam1"][k] * e[k] for k in range(n)])
            lam_e1 = _column([g["lam1"][k] * e1[k] for k in range(n)])
            Dl, Cl = D * lam_e1, C * lam_e
            ur = [
                -Dl[k] - Cl[k] + G[k] + p["link_damping"][k] * v[k]
                - g["kd1"][k] * (v[k] + g["lam1"][k] * e[k]) - g["b1"][k] * e1[k]
                for k in range(n)
            ]  # fmt: skip
            flow = [
                (s, r)
                for k in range(n)
                for s, r in ((q[k], v[k]), (v[k], acc[k]), (acc[k], jerk[k]), (e[k], e1[k]),
                             (e1[k], e2[k]), (e2[k], e3[k]))
            ]  # fmt: skip
            dur = [time_derivative(x, flow) for x in ur]
            ddur = [time_derivative(x, flow) for x in dur]
            refs.append((ur, dur, ddur, p))
            Dp, _, _, rhs_p, pp = link_side(plant, i)
            plants.append((Dp.LUsolve(rhs_p), pp))

        helpers = []
        counter = [0]

        def helper(expr):
            counter[0] += 1
            sym = se.Symbol(f"h{counter[0]}")
            helpers.append((sym, expr))
            return sym

        def shared(exprs, subs):
            """Helpers for ``exprs`` with ``subs`` applied (and for their common
            subexpressions)."""
            exprs = [se.sympify(x).subs(subs) for x in exprs]
            replacements, reduced = se.cse(exprs)
            rename = {}
            for sym, expr in replacements:
                rename[sym] = helper(expr.subs(rename))
            return [helper(x.subs(rename)) for x in reduced]

        def index(agent, var, joint):
            return (len(VARIABLES) * agent + var) * n + joint

        def state(agent, delay=None):
            at = t if delay is None else t - delay
            return [[y(index(agent, k, a), at) for a in range(n)] for k in range(4)]

        def state_subs(agent, delay=None):
            qq, vv, qq2, vv2 = state(agent, delay)
            return {s: x for syms, xs in ((q, qq), (v, vv), (q2, qq2), (v2, vv2))
                    for s, x in zip(syms, xs, strict=True)}  # fmt: skip

        own = [shared(jets[i], state_subs(i)) for i in range(N)]
        received = {}
        for _, r, d in self.edges:
            if (r, d) not in received:
                s = switch_of[d]
                jet = shared([s * x for x in jets[r]], state_subs(r, d))
                qq, vv, _, _ = state(r, d)
                received[(r, d)] = (qq, vv, jet[:n], jet[n:])

        f = [None] * (len(VARIABLES) * N * n)
        for i in range(N):
            qq, vv, qq2, vv2 = state(i)
            sg = [y(index(i, 4, a)) for a in range(n)]
            mine = (qq, vv, own[i][:n], own[i][n:])
            err = [[se.Integer(0)] * n for _ in range(4)]
            for rcv, r, d in self.edges:
                if rcv == i:
                    w = _num(self.weights[(rcv, r, d)])
                    for k in range(4):
                        for a in range(n):
                            err[k][a] += w * (mine[k][a] - received[(r, d)][k][a])
            err = [shared(row, {}) for row in err]
            ur, dur, ddur, p = refs[i]
            subs = state_subs(i)
            for syms, xs in ((e, err[0]), (e1, err[1]), (e2, err[2]), (e3, err[3]),
                             (acc, own[i][:n]), (jerk, own[i][n:])):  # fmt: skip
                subs.update(zip(syms, xs, strict=True))
            ur, dur, ddur = (shared(x, subs) for x in (ur, dur, ddur))
            g = {name: [_num(x) for x in np.asarray(gains[name])[i]] for name in GAINS}
            acc1, pp = plants[i]
            acc1 = shared([acc1[k] for k in range(n)], state_subs(i))
            for k in range(n):
                K, J, B2 = p["stiffness"][k], p["motor_inertia"][k], p["motor_damping"][k]
                lam1, lam2 = g["lam1"][k], g["lam2"][k]
                q2d = ur[k] / K + g["c_hat"][k] - sg[k]
                sdot = lam1 * err[0][k] - lam2 * (qq2[k] - q2d)
                dq2d = dur[k] / K - sdot
                ddq2d = ddur[k] / K - (lam1 * err[1][k] - lam2 * (vv2[k] - dq2d))
                qt, dqt = qq2[k] - q2d, vv2[k] - dq2d
                u = ur[k] - g["kd2"][k] * (dqt + lam2 * qt) + J * (ddq2d - lam2 * dqt)
                u = u - g["b2"][k] * dqt + B2 * vv2[k]
                spring = pp["stiffness"][k] * (qq[k] - qq2[k])
                motor = (u - pp["motor_damping"][k] * vv2[k] + spring) / pp["motor_inertia"][k]
                for var, rate in enumerate((vv[k], acc1[k], vv2[k], motor, sdot)):
                    f[index(i, var, k)] = rate

        self.dde = jitcdde(
            f,
            n=len(f),
            delays=self.delays,
            max_delay=self.max_delay,
            control_pars=self.switches,
            # the common-subexpression pass already made a helper of each past lookup
            automatic_anchor_helpers=False,
            verbose=False,
        )
        # helpers come in dependency order (jitcdde's own sort recurses too deep)
        self.dde.helpers = helpers
        self.n_helpers = len(helpers)
        with TemporaryDirectory() as build_dir, chdir(build_dir):
            self.dde.compile_C(
                simplify=False,
                do_cse=False,
                chunk_size=chunk_size,
                extra_compile_args=extra_compile_args,
            )
        self.compile_s = perf_counter() - start

    def _initial_state(self, q0, q20) -> np.ndarray:
        shape = (self.n_agents, self.n_joints)
        q0 = np.broadcast_to(np.asarray(q0, dtype=float), shape)
        q20 = q0 if q20 is None else np.broadcast_to(np.asarray(q20, dtype=float), shape)
        x = np.zeros((self.n_agents, len(VARIABLES), self.n_joints))
        x[:, 0], x[:, 2] = q0, q20
        return x.ravel()

    def _unpack(self, out: np.ndarray) -> dict:
        x = out.reshape(len(out), self.n_agents, len(VARIABLES), self.n_joints)
        return {name: x[:, :, k].copy() for k, name in enumerate(VARIABLES)}
