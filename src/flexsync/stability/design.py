"""Gain design: maximise the worst certified convergence rate over a set of delays.

The objective is the spectral abscissa of the visible roots, ``alpha(p, T) = max Re
lam`` over the roots of ``Delta(lam) = lam I - A0(p) - exp(-lam T) A1(p)`` that move the
links apart (consensus modes and hidden modes set aside), and its worst case over the
delays, ``F(p) = max_T alpha(p, T)``; the rate is ``-F``. ``F`` is not smooth where the
rightmost root or the worst delay switches, and BFGS is the method made for such
functions (Lewis and Overton, Math. Program. 141 (2013): on spectral abscissae BFGS
with an inexact line search converges to non-smooth minimisers; HANSO and TDS-CONTROL
use it). Here: :func:`scipy.optimize.minimize` with ``L-BFGS-B`` (the bounds), on
normalised coordinates (logarithmic for gains bounded away from 0), from several
starts; the gradient of a simple root is exact in the root and the derivative of
``A0, A1`` by forward differences:

    d lam / d p = (u^H (dA0/dp + exp(-lam T) dA1/dp) v) / (u^H Delta'(lam) v),

``u, v`` the left and right null vectors of ``Delta(lam)``.

Roots along the way are tracked: each (plant, delay) case's 12 rightmost visible roots
come from a collocation on the delayed outputs
(:func:`~flexsync.stability.roots.collocation`, eigenvalues only, at a degree that
resolves roots up to a frequency ``omega``; a candidate counts if Newton's polish makes
it a root), then follow the gains by Newton's method on ``Delta`` (every case and root
in one stacked solve); they are found afresh when the gains have moved by 0.15 (in
normalised coordinates), a tracked root is lost or two merge. :func:`tune` certifies
each optimum by the adaptive analysis (:func:`~flexsync.stability.analyse`) at every
delay of the set and, where the certified worst case is below the optimised one, adds
the worst delay to the optimised ones and raises ``omega`` to its dominant root's
frequency (the exchange method); the tuned rates reported are the certified ones.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.sparse

from flexsync.scenario import Scenario
from flexsync.stability.linearisation import _blocks, check_scenario, linearisation
from flexsync.stability.report import _HIDDEN_TOL, analyse_system
from flexsync.stability.roots import (
    collocation,
    dense_eigenvalues,
    mode_disagreement,
    trusted_roots,
)
from flexsync.stability.scans import _with_gains, as_values, gain_names
from flexsync.stability.system import SparseDelaySystem

__all__ = ["Optimum", "TuneResult", "maximise_rate", "model_error_samples", "tune"]

#: Roots tracked per delay, relative residual below which a tracked root is kept, gain
#: move (normalised coordinates) after which the roots are found afresh.
_TRACKED = 12
_TRACK_TOL = 1e-9
_REANCHOR = 0.15
#: Optimiser runs from one start until its optimum is confirmed by a fresh collocation.
_ROUNDS = 3
#: The exchange method of :func:`tune`: first resolved frequency [rad/s], rounds, and
#: the relative agreement of the certified and the optimised worst rate that ends it.
_OMEGA = 20.0
_EXCHANGES = 6
_AGREE = 1e-6
#: Collocation degree of an anchor: at least 20, and enough to resolve the roots up to
#: the frequency ``omega`` asked for (``|lam| T <= 1.4 (N - 18)``, see
#: :func:`~flexsync.stability.default_degree`), at most 200.
_MIN_DEGREE, _MAX_DEGREE = 20, 200

Pencil = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class Optimum:
    """The best point :func:`maximise_rate` found.

    Attributes
    ----------
    params : ndarray
        The parameters (in the units of the bounds).
    rate : float
        Worst rate over the delays, ``-max_T alpha(params, T)`` [1/time].
    rates : ndarray
        Worst rate (over the pencils) at each delay [1/time].
    evaluations : int
        Objective evaluations (each with its gradient).
    starts : int
        Optimiser runs.
    """

    params: np.ndarray
    rate: float
    rates: np.ndarray
    evaluations: int
    starts: int


class _Coordinates:
    """Maps ``x`` in ``[0, 1]^d`` to parameters: logarithmic where the lower bound is
    positive, linear otherwise."""

    def __init__(self, bounds: np.ndarray):
        self.lo, self.hi = bounds[:, 0], bounds[:, 1]
        self.log = self.lo > 0

    def params(self, x: np.ndarray) -> np.ndarray:
        with np.errstate(divide="ignore"):
            log = self.lo * (self.hi / self.lo) ** x
        return np.where(self.log, log, self.lo + x * (self.hi - self.lo))

    def x(self, p: np.ndarray) -> np.ndarray:
        with np.errstate(divide="ignore", invalid="ignore"):
            log = np.log(p / self.lo) / np.log(self.hi / self.lo)
        return np.clip(np.where(self.log, log, (p - self.lo) / (self.hi - self.lo)), 0, 1)

    def slope(self, p: np.ndarray) -> np.ndarray:
        """``d p / d x``."""
        with np.errstate(divide="ignore"):
            log = p * np.log(self.hi / self.lo)
        return np.where(self.log, log, self.hi - self.lo)


def _stacked(a0, a1, z, taus):
    """``Delta(z_i)``, ``Delta'(z_i)`` and ``exp(-z_i T_i)``; ``a0, a1`` are ``(m, m)``
    or one ``(k, m, m)`` pair per root."""
    eye = np.eye(a0.shape[-1])
    with np.errstate(all="ignore"):
        e = np.exp(-z * taus)
        delta = z[:, None, None] * eye - a0 - e[:, None, None] * a1
        slope = eye + (taus * e)[:, None, None] * a1
    return delta, slope, e


def _residuals(a0, a1, z, taus, v):
    delta, _, e = _stacked(a0, a1, z, taus)
    norm = lambda a: np.abs(a).sum(axis=-2).max(axis=-1)  # noqa: E731
    scale = np.abs(z) + norm(a0) + np.abs(e) * norm(a1)
    with np.errstate(all="ignore"):
        value = np.linalg.norm(np.einsum("kij,kj->ki", delta, v), axis=1) / scale
    return np.where(np.isfinite(value), value, np.inf)


def _track(a0, a1, z, taus, v):
    """Newton's method on ``[Delta(z) w = 0, c^H w = 1]`` for every (root, delay) at
    once; returns the roots, unit vectors and relative residuals."""
    c, z, w = v.copy(), z.copy(), v.copy()
    for _ in range(40):
        delta, slope, _ = _stacked(a0, a1, z, taus)
        with np.errstate(all="ignore"):
            try:
                y = np.linalg.solve(delta, np.einsum("kij,kj->ki", slope, w)[..., None])[..., 0]
            except np.linalg.LinAlgError:
                break
            step = 1.0 / np.einsum("ki,ki->k", c.conj(), y)
        step = np.where(np.isfinite(step), step, 0.0)
        z, w = z - step, y * step[:, None]
        if np.all(np.abs(step) <= 1e-13 * (1 + np.abs(z))):
            break
    with np.errstate(all="ignore"):
        w = w / np.linalg.norm(w, axis=1, keepdims=True)
    return z, w, _residuals(a0, a1, z, taus, w)


def anchor_degree(delay: float, omega: float) -> int:
    """Collocation degree that resolves roots up to ``omega`` [rad/time] at ``delay``."""
    need = 18 + math.ceil(omega * delay / 1.4)
    return int(min(max(need, _MIN_DEGREE), _MAX_DEGREE))


def _merged(z: np.ndarray) -> bool:
    """Whether two tracked roots have become one (a root may then be missed)."""
    gap = np.abs(z[:, None] - z[None, :])
    np.fill_diagonal(gap, np.inf)
    return bool(np.any(gap <= 1e-6 * (1 + np.abs(z)[:, None])))


class _Problem:
    """The objective ``F(p) = max alpha(p, T)`` over the cases (pencil, delay), with
    tracked roots and its gradient."""

    def __init__(self, pencil: Pencil, delays, coords: _Coordinates, share, zero_tol, omega):
        self.pencil, self.delays, self.coords = pencil, delays, coords
        self.share, self.zero_tol, self.omega = share, zero_tol, omega
        self.anchor_x = None
        self.roots = self.vectors = None
        self.evaluations = 0

    def pencils(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(A0, A1)`` as ``(S, m, m)`` stacks, one pair per pencil."""
        a0, a1 = self.pencil(p)
        return np.reshape(a0, (-1, *np.shape(a0)[-2:])), np.reshape(a1, (-1, *np.shape(a1)[-2:]))

    def _fresh(self, a0, a1) -> None:
        """Rightmost visible roots of every case from a collocation (eigenvalues only:
        a candidate counts if Newton's polish makes it a root to 1e-10)."""
        roots, vectors = [], []
        m = a0.shape[-1]
        for b0, b1 in zip(a0, a1, strict=True):
            for t in self.delays:
                z, unit = self._rightmost(b0, b1, t)
                pad = _TRACKED - z.size
                roots.append(np.concatenate([z, np.full(pad, np.nan)]))
                vectors.append(np.concatenate([unit, np.full((pad, m), np.nan)]))
        self.roots, self.vectors = np.array(roots), np.array(vectors)

    def _rightmost(self, a0, a1, t):
        if t == 0:
            system = SparseDelaySystem(scipy.sparse.csr_array(a0 + a1), np.zeros(0), ())
            values = scipy.linalg.eigvals(a0 + a1)
        else:
            system = SparseDelaySystem(
                scipy.sparse.csr_array(a0), np.array([t]), (scipy.sparse.csr_array(a1),)
            )
            degree = anchor_degree(t, self.omega)
            values = dense_eigenvalues(collocation(system, degree, dense=True))
        z, unit, _ = trusted_roots(system.to_dense(), values, 4 * _TRACKED + 8, distinct=True)
        shares = np.array([self.share(u) for u in unit])
        keep = np.flatnonzero((np.abs(z) >= self.zero_tol) & (shares > _HIDDEN_TOL))
        return z[keep[:_TRACKED]], unit[keep[:_TRACKED]]

    def alphas(self, x: np.ndarray):
        """``alpha`` of each case, shape (S, D), and the dominant root's ``(pencil,
        delay index, root, v)``.

        The roots follow the parameters from the last point (continuation); they are
        found afresh when ``x`` is far from where they last were, or a root is lost."""
        a0, a1 = self.pencils(self.coords.params(x))
        far = self.anchor_x is None or np.abs(x - self.anchor_x).max() > _REANCHOR
        if not far:
            shape = self.roots.shape
            case = np.repeat(np.arange(shape[0]), _TRACKED)
            sample = case // self.delays.size
            taus = self.delays[case % self.delays.size]
            finite = np.isfinite(self.roots.ravel())
            z = np.full(case.size, np.nan, complex)
            v = np.full((case.size, a0.shape[-1]), np.nan, complex)
            z[finite], v[finite], res = _track(
                a0[sample[finite]], a1[sample[finite]], self.roots.ravel()[finite],
                taus[finite], self.vectors.reshape(case.size, -1)[finite],
            )  # fmt: skip
            far = bool(np.any(res > _TRACK_TOL)) or _merged(z[finite])
        if far:
            self._fresh(a0, a1)
            self.anchor_x = x.copy()
        else:
            self.roots, self.vectors = z.reshape(shape), v.reshape(self.vectors.shape)
        real = np.where(np.isfinite(self.roots), self.roots.real, -np.inf)
        alphas = real.max(axis=1)
        c = int(np.argmax(alphas))
        k = int(np.argmax(real[c]))
        s, t = divmod(c, self.delays.size)
        dominant = (s, t, self.roots[c, k], self.vectors[c, k])
        return a0, a1, alphas.reshape(-1, self.delays.size), dominant

    def __call__(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        self.evaluations += 1
        a0, a1, alphas, (s, t, lam, v) = self.alphas(x)
        p = self.coords.params(x)
        a0, a1 = a0[s], a1[s]
        delta, slope, e = _stacked(a0, a1, np.array([lam]), np.array([self.delays[t]]))
        u = np.linalg.svd(delta[0])[0][:, -1]  # left null vector: u^H Delta = 0
        denominator = u.conj() @ slope[0] @ v
        grad = np.empty(p.size)
        for i in range(p.size):
            h = 1e-7 * max(abs(p[i]), 1e-3)
            q = p.copy()
            q[i] += h
            b0, b1 = self.pencils(q)
            d = ((b0[s] - a0) + e[0] * (b1[s] - a1)) / h
            grad[i] = (u.conj() @ d @ v / denominator).real
        return float(alphas[s, t]), grad * self.coords.slope(p)


def maximise_rate(
    pencil: Pencil,
    delays,
    bounds,
    *,
    start=None,
    n_starts: int = 4,
    seed: int = 0,
    share: Callable[[np.ndarray], float] | None = None,
    zero_tol: float = 1e-8,
    omega: float = 0.0,
    maxiter: int = 60,
) -> Optimum:
    """Parameters in ``bounds`` that maximise the worst rate over ``delays``.

    Parameters
    ----------
    pencil : callable
        ``pencil(p) -> (A0, A1)``, dense ``(m, m)`` arrays [1/time] of the linear system
        ``x' = A0 x + A1 x(t - T)`` at parameters ``p``; or ``(S, m, m)`` stacks of ``S``
        such systems (robust design: the worst case is taken over them too).
    delays : array_like of float
        The common delays ``T >= 0`` the worst case is taken over [time].
    bounds : array_like, shape (d, 2)
        Lower and upper bound of each parameter.
    start : array_like, shape (d,), optional
        First start (default: the middle of the box); the other starts are drawn
        uniformly in the normalised box with ``seed``.
    n_starts : int
        Optimiser runs.
    share : callable, optional
        ``share(v)``: the size of what a root's unit eigenvector ``v`` shows (roots with
        ``share <= 1e-9`` are hidden and do not count); default every root counts.
    zero_tol : float
        Roots with ``|lam| < zero_tol`` (the consensus modes) do not count [1/time].
    omega : float
        Frequency [rad/time] up to which the anchors' collocation resolves roots at every
        delay (its degree: :func:`anchor_degree`; at least degree 20).
    maxiter : int
        Iterations of each run.

    Returns
    -------
    Optimum
        Found on tracked roots; a root faster than ``omega`` can be missed, so certify
        it before trusting it (:func:`tune` does).
    """
    bounds = np.array(bounds, dtype=float).reshape(-1, 2)
    if np.any(~np.isfinite(bounds)) or np.any(bounds[:, 0] >= bounds[:, 1]):
        raise ValueError(f"bounds must be finite (low, high) pairs with low < high, got {bounds}")
    delays = as_values(delays, "delays")
    if np.any(delays < 0):
        raise ValueError(f"delays must be >= 0, got {delays[delays < 0][0]!r}")
    coords = _Coordinates(bounds)
    share = share or (lambda v: 1.0)
    problem = _Problem(pencil, delays, coords, share, zero_tol, omega)
    rng = np.random.default_rng(seed)
    first = np.full(len(bounds), 0.5) if start is None else coords.x(np.asarray(start, float))
    starts = [first] + [rng.uniform(0.05, 0.95, len(bounds)) for _ in range(n_starts - 1)]
    starts = [np.clip(x, 0.0, 1.0) for x in starts]
    best = None
    for x0 in starts:
        x, fresh = x0, None
        for _ in range(_ROUNDS):  # until the tracked optimum stands a fresh collocation
            problem.anchor_x = None
            out = scipy.optimize.minimize(
                problem, x, jac=True, method="L-BFGS-B", bounds=[(0.0, 1.0)] * len(bounds),
                options=dict(maxiter=maxiter, ftol=1e-9, gtol=1e-9),
            )  # fmt: skip
            problem.anchor_x = None
            x, fresh = out.x, problem.alphas(out.x)[2]
            if fresh.max() <= out.fun + 1e-9 * (1 + abs(out.fun)):
                break
        if best is None or fresh.max() < best[1].max():
            best = (x, fresh)
    x, alphas = best
    return Optimum(
        params=coords.params(x),
        rate=float(-alphas.max()),
        rates=-alphas.max(axis=0),
        evaluations=problem.evaluations,
        starts=len(starts),
    )


# ---------------------------------------------------------------------------
# The closed loop's gains.


@dataclass(frozen=True, eq=False)
class TuneResult:
    """Gains that maximise the worst certified rate of a scenario over delays.

    Attributes
    ----------
    scenario : Scenario
        The scenario with the tuned gains (scalars for every agent).
    initial : Scenario
        The scenario as given.
    gains : dict of str to float
        The tuned gains.
    delays : ndarray
        The common delays of the worst case [s].
    rates_before, rates_after : ndarray
        Certified rate at each delay [1/s] (adaptive analysis), before and after.
    evaluations : int
        Objective evaluations.
    seconds : float
        Wall time of the design [s].
    peak_torque : float or None
        Simulated ``max |u|`` of the tuned gains [N m] (with a ``torque_limit`` only).
    torque_limit : float or None
        The limit asked for [N m].
    samples : int
        Plant samples of a robust design; the rates are then the worst over the
        scenario and the samples.
    """

    scenario: Scenario
    initial: Scenario
    gains: dict
    delays: np.ndarray
    rates_before: np.ndarray
    rates_after: np.ndarray
    evaluations: int
    seconds: float
    peak_torque: float | None = None
    torque_limit: float | None = None
    samples: int = 0

    @property
    def worst_before(self) -> float:
        """Worst certified rate of the given gains [1/s]."""
        return float(self.rates_before.min())

    @property
    def worst_after(self) -> float:
        """Worst certified rate of the tuned gains [1/s]."""
        return float(self.rates_after.min())

    def to_dict(self) -> dict:
        """JSON-ready summary."""
        from flexsync.stability.report import jsonable

        return jsonable(
            {
                "scenario": self.initial.name,
                "gains": self.gains,
                "initial_gains": {k: np.asarray(self.initial.gains[k]) for k in self.gains},
                "delays_s": self.delays,
                "rate_before_per_s": self.rates_before,
                "rate_after_per_s": self.rates_after,
                "worst_rate_before_per_s": self.worst_before,
                "worst_rate_after_per_s": self.worst_after,
                "evaluations": self.evaluations,
                "seconds": self.seconds,
                "peak_torque_Nm": self.peak_torque,
                "torque_limit_Nm": self.torque_limit,
                "plant_samples": self.samples,
                "method": "L-BFGS-B on the worst visible spectral abscissa, tracked roots, "
                "certified by the adaptive collocation",
            }
        )


def with_gains(scenario: Scenario, names: Sequence[str], values) -> Scenario:
    """``scenario`` with each gain of ``names`` set to one of ``values`` for every agent."""
    return _with_gains(scenario, {k: float(v) for k, v in zip(names, values, strict=True)})


def _pencil(lin) -> tuple[np.ndarray, np.ndarray]:
    """Dense ``(A0, A1)`` of a linearisation with every channel on one delay."""
    n_agents = lin.shape[0]
    agents = np.arange(n_agents)
    a0 = _blocks(lin.local, agents, agents, n_agents).toarray()
    a1 = _blocks(lin.channel, lin.receivers, lin.senders, n_agents).toarray()
    return a0, a1


def _default_gains(scenario: Scenario) -> tuple[str, ...]:
    if "lam1" not in scenario.gains:  # not the paper's law: all its gains
        return gain_names(scenario)
    b1 = ("b1",) if getattr(scenario.controller, "proposition", 2) == 2 else ()
    return ("lam1", "lam2", "kd1", "kd2", *b1)


def _default_bounds(scenario: Scenario, names) -> dict:
    out = {}
    for name in names:
        value = float(np.mean(scenario.gains[name]))
        out[name] = (value / 10, value * 10) if value > 0 else (0.0, 1.0)
    return out


def tune(
    scenario: Scenario,
    gains: Sequence[str] | None = None,
    *,
    delays,
    bounds: dict | None = None,
    n_starts: int = 3,
    seed: int = 0,
    samples: Sequence[Scenario] = (),
    torque_limit: float | None = None,
    simulation: dict | None = None,
    q_c=None,
    progress=None,
) -> TuneResult:
    """Gains that maximise the worst certified consensus rate over common delays.

    Parameters
    ----------
    scenario : Scenario
        The closed loop (one-joint robots); its own gains are the first start.
    gains : sequence of str, optional
        The controller gains to design (keys of ``scenario.gains`` but ``c_hat``); each
        becomes one value for every agent. Default: for the paper's law ``lam1, lam2,
        kd1, kd2`` and, under Proposition 2, ``b1``; for another law all its gains.
    delays : array_like of float
        Common delays [s] (every channel on the same delay) over which the worst rate
        is maximised, e.g. ``np.arange(0, 2.55, 0.1)``.
    bounds : dict of str to (float, float), optional
        Bounds of each gain; default a tenth to ten times the scenario's mean value
        (``(0, 1)`` for a gain that is 0).
    n_starts : int
        Optimiser runs (the first from the scenario's gains, the others random).
    seed : int
        Seed of the random starts.
    samples : sequence of Scenario
        Robust design: other plants the same gains must serve (the same network and
        controller, e.g. :func:`model_error_samples`); the worst case is then over the
        scenario and every sample at every delay.
    torque_limit : float, optional
        Largest motor torque ``max |u|`` [N m] allowed, checked by simulating the
        scenario as it is (its delays and initial state) with ``simulation``: where the
        tuned gains exceed it, they are moved back towards the scenario's own (on the
        straight line between them in the normalised coordinates, by bisection, 12
        simulations) to the last point within the limit, and certified there.
    simulation : dict, optional
        Keyword arguments of :func:`flexsync.simulate` for the torque check (default
        ``t_end=40.0``).
    q_c : optional
        As in :func:`~flexsync.stability.analyse`.
    progress : callable, optional
        ``progress(done, total, what)`` at each stage.

    Returns
    -------
    TuneResult
        With the certified rates before and after at every delay.
    """
    started = time.perf_counter()
    check_scenario(scenario)
    gains = _default_gains(scenario) if gains is None else tuple(gains)
    allowed = gain_names(scenario)
    for g in gains:
        if g not in allowed:
            raise ValueError(f"gains: {g!r} is not a gain of this controller; one of {allowed}")
    if len(set(gains)) != len(gains) or not gains:
        raise ValueError(f"gains must name distinct gains, got {gains!r}")
    if getattr(scenario.controller, "proposition", 2) == 1 and {"b1", "b2"} & set(gains):
        raise ValueError(
            f"gains: {sorted({'b1', 'b2'} & set(gains))} must stay 0 under Proposition 1 "
            "(law (8) has no b terms); tune the other gains, or use proposition = 2"
        )
    box = _default_bounds(scenario, gains)
    for name, pair in (bounds or {}).items():
        if name not in gains:
            raise ValueError(f"bounds: {name!r} is not one of the tuned gains {gains}")
        lo, hi = (float(v) for v in pair)
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo < hi):
            raise ValueError(f"bounds[{name!r}] must be 0 <= low < high, got {pair!r}")
        box[name] = (lo, hi)
    if "lam1" in box and box["lam1"][0] <= 0 or "lam2" in box and box["lam2"][0] <= 0:
        raise ValueError("bounds of lam1 and lam2 must be > 0 (they must stay positive)")
    delays = as_values(delays, "delays")
    if np.any(delays < 0):
        raise ValueError(f"delays must be >= 0, got {delays[delays < 0][0]!r}")

    def step(done, what):
        if progress is not None:
            progress(done, 3, what)

    family = [scenario, *samples]
    for k, sample in enumerate(samples):
        if not isinstance(sample, Scenario) or sample.graph != scenario.graph:
            raise ValueError(f"samples[{k}] must be a Scenario on the scenario's network")
        check_scenario(sample)
    shape = linearisation(scenario, q_c).shape

    def pencil(p):
        pairs = [_pencil(linearisation(with_gains(sc, gains, p), q_c, checked=False))
                 for sc in family]  # fmt: skip
        return np.array([a for a, _ in pairs]), np.array([b for _, b in pairs])

    share = lambda v: mode_disagreement(v, shape)  # noqa: E731
    step(0, f"certifying the given gains at {delays.size} delays")
    before, _ = _certified(family, delays, q_c)
    # The exchange method: optimise over a working set of delays with roots resolved up
    # to omega; certify at every delay; add the worst delay, and raise omega to its
    # dominant root's frequency, until the certified worst case is the optimised one.
    working = {float(delays[0]), float(delays[-1]), float(delays[np.argmin(before)])}
    omega = _OMEGA
    x = [float(np.clip(np.mean(scenario.gains[g]), *box[g])) for g in gains]
    best, evaluations = None, 0
    for round_ in range(_EXCHANGES):
        step(1, f"optimising over {len(working)} delays, roots up to {omega:.3g} rad/s")
        optimum = maximise_rate(
            pencil, sorted(working), [box[g] for g in gains], start=x,
            n_starts=n_starts if round_ == 0 else 1, seed=seed, share=share, omega=omega,
        )  # fmt: skip
        evaluations += optimum.evaluations
        x = optimum.params
        step(2, "certifying the tuned gains at every delay")
        rates, reports = _certified([with_gains(sc, gains, x) for sc in family], delays, q_c)
        if best is None or rates.min() > best[1].min():
            best = (x, rates)
        if rates.min() >= optimum.rate - _AGREE * (1 + abs(optimum.rate)):
            break
        worst = int(np.argmin(rates))
        working.add(float(delays[worst]))
        omega = max(omega, 1.25 * abs(reports[worst].dominant_root.imag))
    x, after = best
    peak = None
    if torque_limit is not None:
        step(2, f"checking the peak torque against {torque_limit:g} N m by simulation")
        x, peak = _within_torque(scenario, gains, box, x, torque_limit, simulation or {})
        after = _certified([with_gains(sc, gains, x) for sc in family], delays, q_c)[0]
    tuned = {g: float(v) for g, v in zip(gains, x, strict=True)}
    return TuneResult(
        scenario=with_gains(scenario, gains, x),
        initial=scenario,
        gains=tuned,
        delays=delays,
        rates_before=before,
        rates_after=after,
        evaluations=evaluations,
        seconds=time.perf_counter() - started,
        peak_torque=peak,
        torque_limit=torque_limit,
        samples=len(samples),
    )


def _certified(family, delays, q_c) -> tuple[np.ndarray, list]:
    """The worst certified rate over ``family`` at each delay, and the reports that set
    it."""
    reports = [certified(sc, delays, q_c) for sc in family]
    rates = np.array([[r.rate for r in row] for row in reports])
    worst = rates.argmin(axis=0)
    return rates.min(axis=0), [reports[s][d] for d, s in enumerate(worst)]


def model_error_samples(
    scenario: Scenario, model_error: float, n: int, *, seed: int = 0
) -> list[Scenario]:
    """``n`` plants around the scenario's, for a robust design (:func:`tune`).

    Each robot's link inertia, link damping and motor inertia are scaled by factors
    drawn uniformly in ``[1 - model_error, 1 + model_error]``; the controller's model
    stays the scenario's. Gravity and stiffness are kept: with them wrong the
    controller's gravity compensation would not hold the links at rest, and there would
    be no consensus equilibrium to certify.
    """
    if not (isinstance(model_error, int | float) and 0 < model_error < 1):
        raise ValueError(f"model_error must be in (0, 1), got {model_error!r}")
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    rng = np.random.default_rng(seed)
    plant, out = scenario.plant, []
    for k in range(n):
        changes = {
            name: getattr(plant, name) * rng.uniform(1 - model_error, 1 + model_error,
                                                     getattr(plant, name).shape)
            for name in ("inertia", "link_damping", "motor_inertia")
        }  # fmt: skip
        out.append(
            scenario.replace(
                plant=dataclasses.replace(plant, **changes), model=scenario.nominal,
                name=f"{scenario.name}, plant sample {k + 1}",
            )
        )  # fmt: skip
    return out


def peak_torque(scenario: Scenario, simulation: dict) -> float:
    """``max |u|`` over a simulation of ``scenario`` [N m]."""
    from flexsync import metrics
    from flexsync.simulate import simulate

    return float(metrics.peak_effort(simulate(scenario, **{"t_end": 40.0, **simulation})).max())


def _within_torque(scenario, gains, box, x, limit, simulation):
    """The point nearest ``x`` on the line from the scenario's gains whose simulated peak
    torque is within ``limit``; returns it and its peak torque."""
    coords = _Coordinates(np.array([box[g] for g in gains]))
    start = np.array([float(np.clip(np.mean(scenario.gains[g]), *box[g])) for g in gains])
    at = lambda s: coords.params((1 - s) * coords.x(start) + s * coords.x(np.asarray(x)))  # noqa: E731
    peak = peak_torque(with_gains(scenario, gains, x), simulation)
    if peak <= limit:
        return np.asarray(x), peak
    low_peak = peak_torque(with_gains(scenario, gains, start), simulation)
    if low_peak > limit:
        raise ValueError(
            f"torque_limit: the scenario's own gains already reach {low_peak:.4g} N m, above "
            f"the limit {limit:g} N m; raise the limit or start from gains within it"
        )
    low, high = 0.0, 1.0
    for _ in range(12):
        mid = 0.5 * (low + high)
        value = peak_torque(with_gains(scenario, gains, at(mid)), simulation)
        low, high, low_peak = (mid, high, value) if value <= limit else (low, mid, low_peak)
    return at(low), low_peak


def certified(scenario: Scenario, delays: np.ndarray, q_c=None) -> list:
    """The adaptive analysis (:class:`StabilityReport`) with every channel on each delay."""
    lin = linearisation(scenario, q_c)
    return [
        analyse_system(
            lin, lin.system(float(t)), degree=None, n_roots=None, zero_tol=1e-8, settle=0.02
        )
        for t in delays
    ]
