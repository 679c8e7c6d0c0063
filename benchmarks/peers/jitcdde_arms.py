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

from time import perf_counter

import numpy as np
import symengine as se
from jitcdde import t, y

from .jitcdde_closedloop import VARIABLES, ReleasedDDE

__all__ = ["ARM_FIELDS", "GAINS", "JitcddeArms"]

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


def _num(x) -> se.Expr:
    return se.RealDouble(float(x))


class _Helpers:
    """Named intermediate quantities (jitcdde helpers, in dependency order) and the time
    derivative of every symbol along the flow (``rates``, themselves helpers), so that
    ``dt`` differentiates through helpers by the chain rule: forward mode over the
    helpers' graph, with no expression expanded into its leaves (about 150 helpers per
    two-link arm, where SymEngine's ``cse`` of the expanded expressions made 350 and
    slower code)."""

    def __init__(self, constants=()):
        self.constants = set(constants)
        self.helpers: list[tuple[se.Symbol, se.Expr]] = []
        self.rates: dict = {}
        self._expr: dict = {}
        self._memo: dict = {}

    def __call__(self, expr) -> se.Symbol:
        """A helper for ``expr`` (the same one for the same expression); its rate is
        ``dt(expr)`` unless set in ``rates``."""
        expr = se.sympify(expr)
        sym = self._memo.get(expr)
        if sym is None:
            sym = se.Symbol(f"h{len(self.helpers)}")
            self.helpers.append((sym, expr))
            self._expr[sym] = expr
            self._memo[expr] = sym
        return sym

    def dt(self, f):
        """Total time derivative of ``f`` along ``rates`` (of a helper: the helper of its
        rate)."""
        f = se.sympify(f)
        total = se.Integer(0)
        for sym in f.free_symbols - self.constants:
            if sym not in self.rates:
                self.rates[sym] = self(self.dt(self._expr[sym]))
            total += f.diff(sym) * self.rates[sym]
        return total


def _link_side(h: _Helpers, arm: dict, i: int, q, v, q2):
    """``D`` (helpers), ``C(q, v)``, ``G`` and ``rhs = -C v - G - B1 v - K (q - q2)``
    of arm ``i`` (``D q1'' = rhs``), from the Lagrangian of the planar chain.

    The cosines and sines of the absolute link angles are helpers (rates ``-s w``,
    ``c w``); ``D`` is the Hessian of the kinetic energy in the joint rates, ``C`` its
    Christoffel matrix, ``G`` the gradient of the potential energy, by the chain rule
    through the cosines and sines."""
    n = len(q)
    p = {f: [_num(x) for x in np.asarray(arm[f])[i]] for f in ARM_FIELDS}
    zero, gravity = _num(arm["zero_angle"][i]), _num(arm["gravity"][i])
    omega = [sum(v[: k + 1]) for k in range(n)]
    c, s = [], []
    for k in range(n):
        theta = zero + sum(q[: k + 1])
        c.append(h(se.cos(theta)))
        s.append(h(se.sin(theta)))
    for k in range(n):
        h.rates[c[k]], h.rates[s[k]] = -s[k] * omega[k], c[k] * omega[k]

    def dq(f, j):
        """``d f / d q_j`` of ``f`` in the cosines and sines (link ``k >= j`` turns)."""
        return sum(-f.diff(c[k]) * s[k] + f.diff(s[k]) * c[k] for k in range(j, n))

    kinetic, potential = 0, 0
    y_joint, dx_joint, dy_joint = 0, 0, 0  # height and velocity of joint k
    for k in range(n):
        lc, ln = p["com"][k], p["length"][k]
        dx_c, dy_c = dx_joint - lc * s[k] * omega[k], dy_joint + lc * c[k] * omega[k]
        kinetic += (p["mass"][k] * (dx_c**2 + dy_c**2) + p["link_inertia"][k] * omega[k] ** 2) / 2
        potential += p["mass"][k] * gravity * (y_joint + lc * s[k])
        y_joint += ln * s[k]
        dx_joint -= ln * s[k] * omega[k]
        dy_joint += ln * c[k] * omega[k]
    inertia = [[se.expand(kinetic.diff(v[a]).diff(v[b])) for b in range(n)] for a in range(n)]
    D = se.DenseMatrix(n, n, [h(inertia[min(a, b)][max(a, b)]) for a in range(n) for b in range(n)])
    C = se.DenseMatrix(n, n, [
        h(sum((dq(inertia[k][j], m) + dq(inertia[k][m], j) - dq(inertia[m][j], k)) * v[m] / 2
              for m in range(n)))
        for k in range(n) for j in range(n)
    ])  # fmt: skip
    G = [h(dq(potential, k)) for k in range(n)]
    Cv = C * se.DenseMatrix(n, 1, list(v))
    rhs = [
        h(-Cv[k] - G[k] - p["link_damping"][k] * v[k] - p["stiffness"][k] * (q[k] - q2[k]))
        for k in range(n)
    ]
    return D, C, G, rhs, p


def _solve(h: _Helpers, D, rhs) -> list:
    """``D^-1 rhs`` by Gaussian elimination, every intermediate a helper."""
    n = len(rhs)
    A = [[D[a, b] for b in range(n)] for a in range(n)]
    b = list(rhs)
    for k in range(n):
        for i in range(k + 1, n):
            m = h(A[i][k] / A[k][k])
            A[i] = [h(A[i][j] - m * A[k][j]) for j in range(n)]
            b[i] = h(b[i] - m * b[k])
    x = [None] * n
    for i in range(n - 1, -1, -1):
        x[i] = h((b[i] - sum(A[i][j] * x[j] for j in range(i + 1, n))) / A[i][i])
    return x


def _jet(h: _Helpers, model: dict, i: int, q, v, q2, v2):
    """The nominal link acceleration and jerk of arm ``i`` at the state ``(q, v, q2,
    v2)`` (helpers): ``a1n = D^-1 rhs``, ``j1n = d/dt a1n`` with ``q' = v``, ``v' =
    a1n``, ``q2' = v2``."""
    D, C, G, rhs, p = _link_side(h, model, i, q, v, q2)
    a1n = _solve(h, D, rhs)
    for k in range(len(q)):
        h.rates[q[k]], h.rates[v[k]], h.rates[q2[k]] = v[k], a1n[k], v2[k]
    return a1n, [h.dt(x) for x in a1n], (D, C, G, p)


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

        def index(agent, var, joint):
            return (len(VARIABLES) * agent + var) * n + joint

        # Symbols of the states an arm's equations read, replaced at the end by jitcdde's
        # y: now directly, from a channel's past through one helper each (one lookup of
        # the past per value and evaluation).
        where, past = {}, []

        def state(agent, delay=None):
            tag = f"{agent}" if delay is None else f"{agent}_{delay!r}"
            rows = []
            for var in range(4):
                row = [se.Symbol(f"{VARIABLES[var]}_{tag}_{k}") for k in range(n)]
                for k, x in enumerate(row):
                    if delay is None:
                        where[x] = y(index(agent, var, k))
                    elif x not in where:
                        where[x] = se.Symbol(f"past_{x}")
                        past.append((where[x], y(index(agent, var, k), t - delay)))
                rows.append(row)
            return rows

        h = _Helpers(constants=self.switches)
        own, terms = [], []
        for i in range(N):
            a1n, j1n, parts = _jet(h, model, i, *state(i))
            own.append((a1n, j1n))
            terms.append(parts)
        received = {}
        for _, r, d in self.edges:
            if (r, d) not in received:
                qq, vv, qq2, vv2 = state(r, d)
                a1n, j1n, _ = _jet(h, model, r, qq, vv, qq2, vv2)
                sw = switch_of[d]
                received[(r, d)] = (qq, vv, [sw * x for x in a1n], [sw * x for x in j1n])

        f = [None] * (len(VARIABLES) * N * n)
        for i in range(N):
            qq, vv, qq2, vv2 = state(i)
            sg = [y(index(i, 4, k)) for k in range(n)]
            a1n, j1n = own[i]
            mine = (qq, vv, a1n, j1n)
            err = [[se.Integer(0)] * n for _ in range(4)]
            for rcv, r, d in self.edges:
                if rcv == i:
                    w = _num(self.weights[(rcv, r, d)])
                    for o in range(4):
                        for k in range(n):
                            err[o][k] += w * (mine[o][k] - received[(r, d)][o][k])
            err = [[h(x) for x in row] for row in err]
            for o in range(3):
                for k in range(n):
                    h.rates[err[o][k]] = err[o + 1][k]
            D, C, G, p = terms[i]
            g = {name: [_num(x) for x in np.asarray(gains[name])[i]] for name in GAINS}
            lam_e = se.DenseMatrix(n, 1, [g["lam1"][k] * err[0][k] for k in range(n)])
            lam_e1 = se.DenseMatrix(n, 1, [g["lam1"][k] * err[1][k] for k in range(n)])
            Dl, Cl = D * lam_e1, C * lam_e
            ur = [h(
                -Dl[k] - Cl[k] + G[k] + p["link_damping"][k] * vv[k]
                - g["kd1"][k] * (vv[k] + g["lam1"][k] * err[0][k]) - g["b1"][k] * err[1][k]
            ) for k in range(n)]  # fmt: skip
            dur = [h.dt(x) for x in ur]
            ddur = [h.dt(x) for x in dur]
            Dp, _, _, rhs_p, pp = _link_side(h, plant, i, qq, vv, qq2)
            acc1 = _solve(h, Dp, rhs_p)
            for k in range(n):
                K, J, B2 = p["stiffness"][k], p["motor_inertia"][k], p["motor_damping"][k]
                lam1, lam2 = g["lam1"][k], g["lam2"][k]
                q2d = h(ur[k] / K + g["c_hat"][k] - sg[k])
                sdot = h(lam1 * err[0][k] - lam2 * (qq2[k] - q2d))
                dq2d = h(dur[k] / K - sdot)
                ddq2d = ddur[k] / K - (lam1 * err[1][k] - lam2 * (vv2[k] - dq2d))
                qt, dqt = qq2[k] - q2d, vv2[k] - dq2d
                u = ur[k] - g["kd2"][k] * (dqt + lam2 * qt) + J * (ddq2d - lam2 * dqt)
                u = u - g["b2"][k] * dqt + B2 * vv2[k]
                spring = pp["stiffness"][k] * (qq[k] - qq2[k])
                motor = (u - pp["motor_damping"][k] * vv2[k] + spring) / pp["motor_inertia"][k]
                for var, rate in enumerate((vv[k], acc1[k], vv2[k], motor, sdot)):
                    f[index(i, var, k)] = se.sympify(rate).subs(where)

        helpers = past + [(sym, expr.subs(where)) for sym, expr in h.helpers]
        self._compile(f, helpers, False, chunk_size, extra_compile_args)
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
