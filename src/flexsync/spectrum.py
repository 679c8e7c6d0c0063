"""Characteristic roots of linear retarded delay-differential systems.

The system

    x'(t) = A0 x(t) + sum_k A_k x(t - tau_k),   x in R^m,  tau_k >= 0,

has the characteristic matrix ``Delta(lam) = lam I - A0 - sum_k A_k exp(-lam tau_k)``;
its roots are the ``lam`` with ``det Delta(lam) = 0``. Time is in the units of the
delays (seconds, say) and the roots in the reciprocal unit (1/s).

Method: the infinitesimal generator of the solution semigroup, acting on histories
``phi`` on ``[-tau_max, 0]``, is discretised by Chebyshev collocation (Breda, Maset and
Vermiglio, SIAM J. Sci. Comput. 27 (2005); the scheme of DDE-BIFTOOL and TDS-CONTROL).
Its eigenvalues approximate the roots, and each is then polished by Newton's method on
the bordered system ``[Delta(lam) v = 0, c^H v = 1]``.

Only retarded systems are covered (no delayed derivative terms).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.sparse
import scipy.sparse.linalg

__all__ = [
    "LinearDelaySystem",
    "Spectrum",
    "abscissa_curve",
    "characteristic_roots",
    "delay_margin",
]

#: Offset and ceiling of the default degree (see :func:`characteristic_roots`).
_DEGREE_OFFSET = 20
_MAX_DEFAULT_DEGREE = 2000
#: Largest collocation matrix that the sparse (shift-invert) path leaves to dense ``eig``.
_DENSE_MAX = 1500
#: Newton: iteration cap, step tolerance (relative), and the largest move (relative to
#: ``1 + |lam|``) accepted as a polish of the collocation estimate.
_NEWTON_MAXITER = 30
_NEWTON_TOL = 1e-14
_NEWTON_MAX_MOVE = 1e-3
#: Largest relative mismatch between a collocation eigenvector and ``exp(lam theta) v``.
_EXPONENTIAL_TOL = 1e-3


def _dense(value, name: str) -> np.ndarray:
    """``value`` as a float array; scipy.sparse input is converted."""
    if scipy.sparse.issparse(value):
        value = value.toarray()
    try:
        return np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be a real array, got {type(value).__name__}") from exc


def _check_finite(array: np.ndarray, name: str) -> None:
    bad = np.argwhere(~np.isfinite(array))
    if bad.size:
        index = tuple(int(i) for i in bad[0])
        raise ValueError(
            f"{name} must be finite, got {name}{list(index)} = {array[index]} "
            f"({len(bad)} non-finite entries)"
        )


@dataclass(frozen=True, eq=False)
class LinearDelaySystem:
    """``x'(t) = a0 x(t) + sum_k matrices[k] x(t - delays[k])``.

    Parameters
    ----------
    a0 : array_like or scipy.sparse matrix, shape (m, m)
        Undelayed coefficient matrix, in 1/time.
    delays : array_like, shape (K,)
        Delays ``tau_k >= 0``, in time units. A zero delay is allowed (its matrix then
        acts on ``x(t)``, as if folded into ``a0``); ``K = 0`` gives an ODE.
    matrices : array_like, shape (K, m, m), or sequence of K scipy.sparse matrices
        Delayed coefficient matrices ``A_k``, in 1/time.

    All inputs are stored as read-only dense float arrays (sparse input is converted;
    the collocation matrix is assembled sparse for the sparse eigensolver).

    Raises
    ------
    ValueError
        For non-finite entries, negative delays or mismatched shapes; the message names
        the argument, the offending value and what was expected.
    """

    a0: np.ndarray
    delays: np.ndarray
    matrices: np.ndarray

    def __post_init__(self) -> None:
        a0 = _dense(self.a0, "a0")
        if a0.ndim != 2 or a0.shape[0] != a0.shape[1]:
            raise ValueError(f"a0 must be a square (m, m) matrix, got shape {a0.shape}")
        _check_finite(a0, "a0")
        m = a0.shape[0]
        delays = _dense(self.delays, "delays")
        if delays.ndim != 1:
            raise ValueError(f"delays must be a 1-D array (K,), got shape {delays.shape}")
        _check_finite(delays, "delays")
        if np.any(delays < 0):
            k = int(np.argmax(delays < 0))
            raise ValueError(f"delays must be >= 0, got delays[{k}] = {delays[k]}")
        if isinstance(self.matrices, list | tuple):
            parts = [_dense(a, f"matrices[{k}]") for k, a in enumerate(self.matrices)]
            for k, part in enumerate(parts):
                if part.shape != (m, m):
                    raise ValueError(
                        f"matrices[{k}] must have shape (m, m) = {(m, m)} to match a0, "
                        f"got shape {part.shape}"
                    )
            matrices = np.array(parts).reshape(len(parts), m, m)
        else:
            matrices = _dense(self.matrices, "matrices")
        expected = (delays.size, m, m)
        if matrices.shape != expected:
            raise ValueError(
                f"matrices must have shape (K, m, m) = {expected} to match delays (K = "
                f"{delays.size}) and a0 (m = {m}), got shape {matrices.shape}"
            )
        _check_finite(matrices, "matrices")
        for name, value in (("a0", a0), ("delays", delays), ("matrices", matrices)):
            value.flags.writeable = False
            object.__setattr__(self, name, value)

    @property
    def dim(self) -> int:
        """State dimension ``m``."""
        return self.a0.shape[0]

    @property
    def tau_max(self) -> float:
        """Largest delay (0 for an ODE), in time units."""
        return float(self.delays.max(initial=0.0))

    def characteristic_matrix(self, lam: complex) -> np.ndarray:
        """``Delta(lam) = lam I - A0 - sum_k A_k exp(-lam tau_k)``, shape (m, m)."""
        weights = np.exp(-lam * self.delays)
        return lam * np.eye(self.dim) - self.a0 - np.tensordot(weights, self.matrices, 1)

    def characteristic_derivative(self, lam: complex) -> np.ndarray:
        """``Delta'(lam) = I + sum_k tau_k A_k exp(-lam tau_k)``, shape (m, m)."""
        weights = self.delays * np.exp(-lam * self.delays)
        return np.eye(self.dim) + np.tensordot(weights, self.matrices, 1)

    def root_bound(self, sigma: float = 0.0) -> float:
        """Upper bound on ``|lam|`` over the roots with ``Re lam >= sigma``, in 1/time.

        From ``lam v = A0 v + sum_k A_k exp(-lam tau_k) v``:
        ``|lam| <= ||A0|| + sum_k ||A_k|| exp(-sigma tau_k)``, with the 2-norm bounded
        by ``sqrt(||A||_1 ||A||_inf)``.
        """
        norms = [_norm_bound(a) for a in (self.a0, *self.matrices)]
        return norms[0] + float(np.dot(norms[1:], np.exp(-sigma * self.delays)))


def _norm_bound(a: np.ndarray) -> float:
    """Cheap upper bound ``sqrt(||a||_1 ||a||_inf) >= ||a||_2``."""
    return math.sqrt(
        np.abs(a).sum(axis=0).max(initial=0.0) * np.abs(a).sum(axis=1).max(initial=0.0)
    )


@dataclass(frozen=True, eq=False)
class Spectrum:
    """Characteristic roots found by :func:`characteristic_roots`.

    Attributes
    ----------
    roots : ndarray of complex, shape (n,)
        Roots in 1/time, sorted by real part, descending.
    residuals : ndarray of float, shape (n,)
        Relative residual ``sigma_min(Delta(lam)) / (|lam| + ||A0|| + sum_k ||A_k||
        exp(-Re(lam) tau_k))`` of each root (about 1e-16 for a refined simple root).
    degree : int
        Degree ``N`` of the collocation polynomial (``N + 1`` Chebyshev points; 0 for an
        ODE).
    """

    roots: np.ndarray
    residuals: np.ndarray
    degree: int

    def zero_count(self, zero_tol: float = 1e-8) -> int:
        """Number of roots with ``|lam| < zero_tol`` (1/time), e.g. consensus modes."""
        return int(np.count_nonzero(np.abs(self.roots) < zero_tol))

    def abscissa(self, exclude_zero: bool = False, zero_tol: float = 1e-8) -> float:
        """Spectral abscissa ``max Re(lam)`` in 1/time (``-inf`` if no root is left).

        Parameters
        ----------
        exclude_zero : bool
            Set aside the roots with ``|lam| < zero_tol``, such as the zero root of a
            translation-invariant network (the consensus mode). How many were set aside
            is ``self.zero_count(zero_tol)``; a connected network has exactly one.
        zero_tol : float
            Radius (1/time) of the disc around 0 that is set aside.
        """
        roots = self.roots[np.abs(self.roots) >= zero_tol] if exclude_zero else self.roots
        return float(roots.real.max(initial=-np.inf))

    def rightmost(self, k: int = 1) -> np.ndarray:
        """The ``k`` roots with the largest real parts (fewer if fewer were found)."""
        return self.roots[:k]


def _chebyshev_points(degree: int) -> np.ndarray:
    """Chebyshev extreme points ``x_j = cos(j pi / N)``, ``j = 0..N`` (``x_0 = 1``)."""
    return np.cos(np.pi * np.arange(degree + 1) / degree)


def _chebyshev(degree: int) -> tuple[np.ndarray, np.ndarray]:
    """Chebyshev points and the differentiation matrix on them (Trefethen's ``cheb``)."""
    x = _chebyshev_points(degree)
    c = np.ones(degree + 1)
    c[[0, -1]] = 2.0
    c *= (-1.0) ** np.arange(degree + 1)
    d = np.outer(c, 1.0 / c) / (x[:, None] - x[None, :] + np.eye(degree + 1))
    d -= np.diag(d.sum(axis=1))
    return x, d


def _interpolation_row(x: np.ndarray, point: float) -> np.ndarray:
    """Barycentric weights: ``p(point) = row @ p(x)`` for polynomials ``p`` on ``x``."""
    gap = point - x
    if np.any(gap == 0.0):
        return (gap == 0.0).astype(float)
    w = (-1.0) ** np.arange(x.size) / gap
    w[[0, -1]] /= 2.0
    return w / w.sum()


def _collocation_matrix(system: LinearDelaySystem, degree: int) -> scipy.sparse.csr_array:
    """Generator discretised on ``theta_j = tau_max (x_j - 1) / 2``, size ``m (N + 1)``.

    The state is ``[phi(theta_0); ...; phi(theta_N)]`` with ``theta_0 = 0``. Block row 0
    is the splicing condition ``phi'(0) = A0 phi(0) + sum_k A_k phi(-tau_k)``, with
    ``phi(-tau_k)`` interpolated; block rows ``1..N`` are ``phi' = D phi``.
    """
    m, tau = system.dim, system.tau_max
    x, d = _chebyshev(degree)
    rows = np.array([_interpolation_row(x, 1.0 - 2.0 * t / tau) for t in system.delays])
    blocks = np.tensordot(rows.reshape(-1, degree + 1), system.matrices, axes=(0, 0))
    blocks[0] += system.a0
    top = blocks.transpose(1, 0, 2).reshape(m, m * (degree + 1))
    bottom = scipy.sparse.kron(d[1:] * (2.0 / tau), scipy.sparse.eye_array(m))
    return scipy.sparse.vstack([scipy.sparse.csr_array(top), bottom], format="csr")


def _exponential_mismatch(
    values: np.ndarray, vectors: np.ndarray, theta: np.ndarray, scale: np.ndarray | None = None
) -> np.ndarray:
    """``max_j ||phi_j - exp(lam theta_j) phi_0|| / scale`` for each eigenpair (``scale``:
    default ``||phi||``).

    Every eigenfunction of the generator is ``exp(lam theta) v``; collocation
    eigenvectors that are not (to a small tolerance) belong to spurious eigenvalues.
    """
    m = vectors.shape[0] // theta.size
    phi = vectors.reshape(theta.size, m, -1)
    with np.errstate(over="ignore", invalid="ignore"):
        expected = np.exp(np.multiply.outer(theta, values))[:, None, :] * phi[0]
        mismatch = np.linalg.norm(phi - expected, axis=1).max(axis=0)
    if scale is None:
        scale = np.linalg.norm(vectors, axis=0)
    return np.nan_to_num(mismatch / scale, nan=np.inf)


def _default_degree(system: LinearDelaySystem, sigma_min: float | None) -> int:
    """``N = 20 + ceil(tau_max * rho)``, ``rho`` bounding ``|lam|`` for ``Re lam >= sigma``."""
    rho = system.root_bound(0.0 if sigma_min is None else sigma_min)
    degree = _DEGREE_OFFSET + math.ceil(system.tau_max * rho)
    if not degree <= _MAX_DEFAULT_DEGREE:
        raise ValueError(
            f"the default degree for sigma_min = {sigma_min} would be {degree} (tau_max = "
            f"{system.tau_max}, root bound {rho:.3g}), above {_MAX_DEFAULT_DEGREE}; "
            "pass degree explicitly or raise sigma_min"
        )
    return degree


def _residual(system: LinearDelaySystem, lam: complex) -> float:
    """``sigma_min(Delta(lam))`` relative to the size of the terms of ``Delta(lam)``
    (``inf`` where ``Delta(lam)`` overflows, e.g. a root far to the left)."""
    if not np.isfinite(lam):
        return float("inf")
    norms = [_norm_bound(a) for a in system.matrices]
    scale = abs(lam) + _norm_bound(system.a0) + np.dot(norms, np.exp(-lam.real * system.delays))
    delta = system.characteristic_matrix(lam)
    if not np.all(np.isfinite(delta)):
        return float("inf")
    smallest = scipy.linalg.svdvals(delta)[-1]
    return float(smallest / scale) if scale > 0 else float(smallest)


def _newton(system: LinearDelaySystem, lam: complex, v: np.ndarray) -> complex:
    """Newton on ``[Delta(lam) v = 0, c^H v = 1]`` with ``c`` the initial vector.

    Eliminating the update of ``v`` leaves ``w = Delta(lam)^-1 Delta'(lam) v``,
    ``lam <- lam - 1 / (c^H w)``, ``v <- w / (c^H w)``: quadratic for simple and
    semisimple roots, linear for defective ones.
    """
    c = v / np.vdot(v, v)
    for _ in range(_NEWTON_MAXITER):
        try:
            w = np.linalg.solve(
                system.characteristic_matrix(lam), system.characteristic_derivative(lam) @ v
            )
        except np.linalg.LinAlgError:  # Delta(lam) exactly singular: lam is a root
            break
        step = 1.0 / np.vdot(c, w)
        if not np.isfinite(step):
            break
        lam, v = lam - step, w * step
        if abs(step) <= _NEWTON_TOL * (1.0 + abs(lam)):
            break
    return complex(lam)


def characteristic_roots(
    system: LinearDelaySystem,
    *,
    degree: int | None = None,
    n_roots: int | None = None,
    sigma_min: float | None = None,
    refine: bool = True,
) -> Spectrum:
    """Characteristic roots of a linear retarded delay system.

    Parameters
    ----------
    system : LinearDelaySystem
        The system; roots come out in the reciprocal of its time unit.
    degree : int, optional
        Degree ``N`` of the collocation (``N + 1`` Chebyshev points on
        ``[-tau_max, 0]``, a matrix of size ``m (N + 1)``). Default
        ``N = 20 + ceil(tau_max * rho)``, where ``rho = ||A0|| + sum_k ||A_k||
        exp(-sigma tau_k)`` bounds ``|lam|`` over the window ``Re lam >= sigma``
        (``sigma = sigma_min``, or 0). Why: the collocation error of a root depends on
        ``|lam| tau_max`` and ``N``. Measured on ``y' = -a y(t - T)`` (Lambert W), the
        unrefined roots are accurate to 1e-10 for ``|lam| T`` up to 7.9, 20, 33, 64, 96
        and 165 at ``N`` = 20, 30, 40, 60, 80 and 120, i.e. at least up to
        ``|lam| T = 1.4 (N - 18)``.
        The default therefore resolves the whole window (and a margin of at least
        ``8 / tau_max`` beyond it) to about 1e-10 before Newton polishes it. A
        ``sigma_min`` far left makes ``rho`` grow like ``exp(-sigma_min tau_max)``;
        a default above 2000 raises ``ValueError`` (pass ``degree`` then).
    n_roots : int, optional
        Return at most this many roots, the rightmost. When the collocation matrix is
        larger than 1500, they are instead the ``n_roots`` eigenvalues nearest the shift
        ``0.01 / tau_max`` (just right of 0, so that an exact zero root, such as the
        consensus mode of a network, leaves the shifted matrix invertible), computed
        with ``scipy.sparse.linalg.eigs`` in shift-invert mode.
    sigma_min : float, optional
        Keep only roots with ``Re lam >= sigma_min`` (1/time).
    refine : bool
        Polish each root by Newton's method on ``[Delta(lam) v = 0, c^H v = 1]``,
        started from the collocation eigenpair (``v = phi(0)``). A refined root is kept
        only if it lowers the residual and moves by less than ``1e-3 (1 + |lam|)``;
        otherwise the collocation value stays.

    Returns
    -------
    Spectrum
        Roots sorted by real part (descending) with their residuals. Spurious
        eigenvalues of the collocation are discarded: every eigenfunction of the
        generator is ``exp(lam theta) v``, and only eigenvectors matching the sampled
        exponential to 1e-3 (relative) are kept. Measured on ``y' = -a y(t - T)``
        (``aT`` from 0 to 30, ``N`` from 3 to 100) this removes every spurious
        eigenvalue (they lie far left, e.g. near ``-33 / T`` for ``a = 0``), keeps
        every root that the collocation resolves to 1e-6 within ``|lam| T <= N``, and
        what is kept is within ``3e-4 (1 + |lam|)`` of a true root before refinement.
        For a system with all delays 0 (or none) the roots are the eigenvalues of
        ``A0 + sum_k A_k`` and ``degree`` is ignored (reported as 0).
    """
    if not isinstance(system, LinearDelaySystem):
        raise TypeError(f"system must be a LinearDelaySystem, got {type(system).__name__}")
    for name, value in (("degree", degree), ("n_roots", n_roots)):
        if value is not None and (not isinstance(value, int | np.integer) or value < 1):
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    m, tau = system.dim, system.tau_max
    if tau == 0.0:
        degree = 0
        values, vectors = scipy.linalg.eig(system.a0 + system.matrices.sum(axis=0))
    else:
        if degree is None:
            degree = _default_degree(system, sigma_min)
        matrix = _collocation_matrix(system, int(degree))
        size = matrix.shape[0]
        if n_roots is not None and size > _DENSE_MAX and n_roots < size - 1:
            start = np.random.default_rng(0).standard_normal(size)
            values, vectors = scipy.sparse.linalg.eigs(
                matrix.tocsc(), k=n_roots, sigma=0.01 / tau, v0=start
            )
        else:
            values, vectors = scipy.linalg.eig(matrix.toarray())
        theta = tau * (_chebyshev_points(degree) - 1.0) / 2.0
        trusted = _exponential_mismatch(values, vectors, theta) <= _EXPONENTIAL_TOL
        values, vectors = values[trusted], vectors[:, trusted]
    roots = values.astype(complex)
    residuals = np.array([_residual(system, lam) for lam in roots])
    if refine:
        for i, lam in enumerate(roots):
            polished = _newton(system, lam, vectors[:m, i])
            residual = _residual(system, polished)
            if residual < residuals[i] and abs(polished - lam) < _NEWTON_MAX_MOVE * (1 + abs(lam)):
                roots[i], residuals[i] = polished, residual
    keep = np.ones(roots.size, bool) if sigma_min is None else roots.real >= sigma_min
    order = np.lexsort((-roots.imag[keep], -roots.real[keep]))[:n_roots]
    return Spectrum(roots=roots[keep][order], residuals=residuals[keep][order], degree=int(degree))


def _abscissa(
    build: Callable[[float], LinearDelaySystem],
    delay: float,
    exclude_zero: bool,
    zero_tol: float,
    options: dict,
) -> float:
    system = build(float(delay))
    if not isinstance(system, LinearDelaySystem):
        raise TypeError(
            f"build must return a LinearDelaySystem, got {type(system).__name__} for delay {delay}"
        )
    return characteristic_roots(system, **options).abscissa(exclude_zero, zero_tol)


def abscissa_curve(
    build: Callable[[float], LinearDelaySystem],
    delays,
    *,
    exclude_zero: bool = False,
    zero_tol: float = 1e-8,
    **options,
) -> np.ndarray:
    """Spectral abscissa of ``build(T)`` for each ``T`` in ``delays`` (a stability chart).

    Parameters
    ----------
    build : callable
        ``build(T) -> LinearDelaySystem`` for a common delay ``T`` (time units).
    delays : array_like of float
        Delays at which to evaluate.
    exclude_zero, zero_tol
        As in :meth:`Spectrum.abscissa`.
    **options
        Passed to :func:`characteristic_roots`.

    Returns
    -------
    ndarray of float
        Abscissa in 1/time, same shape as ``delays``.
    """
    delays = np.asarray(delays, dtype=float)
    values = [_abscissa(build, t, exclude_zero, zero_tol, options) for t in delays.ravel()]
    return np.array(values).reshape(delays.shape)


def delay_margin(
    build: Callable[[float], LinearDelaySystem],
    *,
    t_max: float,
    n_scan: int = 50,
    zero_tol: float = 1e-8,
    rtol: float = 1e-10,
    **options,
) -> float | None:
    """Smallest common delay at which the abscissa (zero root set aside) reaches 0.

    The abscissa ``alpha(T)`` of ``build(T)``, excluding roots with ``|lam| < zero_tol``
    (the consensus mode), is scanned at ``T = 0, t_max / n_scan, ..., t_max``; the first
    interval where it changes from negative to ``>= 0`` is narrowed by
    :func:`scipy.optimize.brentq`. Crossings back and forth within one scan interval are
    not seen.

    Parameters
    ----------
    build : callable
        ``build(T) -> LinearDelaySystem`` for a common delay ``T >= 0`` (time units);
        ``build(0.0)`` is the delay-free system.
    t_max : float
        Largest delay considered (time units).
    n_scan : int
        Number of scan intervals.
    zero_tol : float
        Radius (1/time) around 0 set aside; 0 keeps every root.
    rtol : float
        Relative tolerance on the returned delay.
    **options
        Passed to :func:`characteristic_roots`.

    Returns
    -------
    float or None
        The delay margin in time units; 0.0 if the delay-free system is not stable
        (``alpha(0) >= 0``); None if ``alpha < 0`` on the whole of ``[0, t_max]``.
    """
    if not (np.isfinite(t_max) and t_max > 0):
        raise ValueError(f"t_max must be a finite positive delay, got {t_max!r}")
    if not isinstance(n_scan, int | np.integer) or n_scan < 1:
        raise ValueError(f"n_scan must be a positive integer, got {n_scan!r}")
    grid = np.linspace(0.0, t_max, n_scan + 1)
    values = abscissa_curve(build, grid, exclude_zero=True, zero_tol=zero_tol, **options)
    crossed = np.flatnonzero(values >= 0)
    if crossed.size == 0:
        return None
    i = crossed[0]
    if i == 0:
        return 0.0
    return float(
        scipy.optimize.brentq(
            lambda t: _abscissa(build, t, True, zero_tol, options),
            grid[i - 1],
            grid[i],
            xtol=1e-3 * rtol * t_max,
            rtol=rtol,
        )
    )
