"""Tests of flexsync.spectrum against closed forms and independent checks."""

import numpy as np
import pytest
import scipy.sparse
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.special import lambertw

from flexsync.spectrum import (
    LinearDelaySystem,
    Spectrum,
    abscissa_curve,
    characteristic_roots,
    delay_margin,
)


def scalar(a: float, delay: float) -> LinearDelaySystem:
    """y'(t) = -a y(t - delay)."""
    return LinearDelaySystem(np.zeros((1, 1)), [delay], [[[-a]]])


def lambert_roots(a: float, delay: float, branches: int = 80) -> np.ndarray:
    """All roots of lam = -a exp(-lam delay) with |branch| <= branches."""
    k = np.arange(-branches, branches + 1)
    return np.array([lambertw(-a * delay, int(j)) for j in k]) / delay


def laplacian(n: int, edges) -> np.ndarray:
    adjacency = np.zeros((n, n))
    for i, j in edges:
        adjacency[i, j] = adjacency[j, i] = 1.0
    return np.diag(adjacency.sum(axis=1)) - adjacency


GRAPHS = {
    "path6": laplacian(6, [(i, i + 1) for i in range(5)]),
    "cycle7": laplacian(7, [(i, (i + 1) % 7) for i in range(7)]),
    "complete5": laplacian(5, [(i, j) for i in range(5) for j in range(i + 1, 5)]),
    "star8": laplacian(8, [(0, j) for j in range(1, 8)]),
}


def consensus(lap: np.ndarray):
    """build(T) for x' = -L x(t - T)."""
    return lambda delay: LinearDelaySystem(np.zeros_like(lap), [delay], [-lap])


def characteristic_matrix(a0, delays, matrices, lam):
    """Independent Delta(lam), written out term by term."""
    out = lam * np.eye(len(a0)) - np.asarray(a0, dtype=complex)
    for tau, a in zip(delays, matrices, strict=True):
        out -= np.asarray(a) * np.exp(-lam * tau)
    return out


def match_error(found: np.ndarray, exact: np.ndarray) -> float:
    """Largest distance from a root in ``exact`` to the nearest in ``found``."""
    return max(np.min(np.abs(found - z)) for z in exact)


TWO_DELAYS = dict(
    a0=[[-1.0, 0.5], [0.0, -2.0]],
    delays=[0.5, 1.3],
    matrices=[[[0.2, -1.0], [0.3, 0.1]], [[-0.5, 0.0], [0.4, -0.6]]],
)


def in_window(z: np.ndarray) -> np.ndarray:
    return z[(np.abs(z.imag) < 40) & (z.real > -5)]


# 1. Scalar equation against Lambert W -----------------------------------------------


@pytest.mark.parametrize(("a", "delay"), [(1.0, 1.0), (2.0, 0.5), (0.5, 1.5), (0.2, 1.0)])
def test_scalar_roots_match_lambert_w(a, delay):
    exact = in_window(lambert_roots(a, delay))
    spectrum = characteristic_roots(scalar(a, delay), degree=20 + int(45 * delay), sigma_min=-5)
    found = in_window(spectrum.roots)
    assert found.size == exact.size
    assert match_error(found, exact) < 1e-10
    assert match_error(exact, found) < 1e-10
    assert np.all(spectrum.residuals < 1e-13)


def test_scalar_default_degree_rightmost_pair():
    spectrum = characteristic_roots(scalar(1.0, 1.0))
    exact = lambertw(-1.0, 0)
    np.testing.assert_allclose(spectrum.rightmost(2), [exact, np.conj(exact)], atol=1e-13)
    assert spectrum.abscissa() == pytest.approx(exact.real, abs=1e-13)


# 2. Consensus over a delayed undirected network ---------------------------------------


@pytest.mark.parametrize("name", list(GRAPHS))
def test_consensus_delay_margin(name):
    lap = GRAPHS[name]
    critical = np.pi / (2 * np.linalg.eigvalsh(lap)[-1])
    build = consensus(lap)
    below = characteristic_roots(build(0.95 * critical))
    above = characteristic_roots(build(1.05 * critical))
    assert below.abscissa(exclude_zero=True) < 0 < above.abscissa(exclude_zero=True)
    for spectrum in (below, above):
        assert np.count_nonzero(np.abs(spectrum.roots) < 1e-10) == 1
        assert spectrum.zero_count() == 1
        assert spectrum.abscissa() == pytest.approx(max(0.0, spectrum.abscissa(True)), abs=1e-12)
    margin = delay_margin(build, t_max=2 * critical, n_scan=10)
    assert margin == pytest.approx(critical, rel=1e-8)


def test_consensus_roots_match_lambert_w_per_laplacian_eigenvalue():
    # Delta(lam) = U diag(lam + mu_i exp(-lam T)) U^T: repeated mu give semisimple roots.
    lap, delay = GRAPHS["complete5"], 0.25
    mu = np.linalg.eigvalsh(lap)
    system = consensus(lap)(delay)
    spectrum = characteristic_roots(system, sigma_min=-3)
    exact = np.concatenate([lambert_roots(m, delay) if m > 1e-9 else [0.0] for m in mu])
    exact = exact[exact.real >= -3 + 1e-6]
    assert spectrum.roots.size == exact.size
    assert match_error(spectrum.roots, exact) < 1e-10
    assert spectrum.degree == 20 + int(np.ceil(delay * system.root_bound(-3)))


def test_delay_margin_none_and_zero():
    # y' = -y + 0.5 y(t - T) is stable for every delay; y' = y - 0.5 y(t - T) for none.
    def build(delay, sign):
        return LinearDelaySystem([[-sign]], [delay], [[[0.5 * sign]]])

    assert delay_margin(lambda t: build(t, 1.0), t_max=5.0, n_scan=5) is None
    assert delay_margin(lambda t: build(t, -1.0), t_max=5.0, n_scan=5) == 0.0


def test_abscissa_curve_follows_lambert_w():
    delays = np.array([[0.5, 1.0], [1.5, 2.0]])
    curve = abscissa_curve(lambda t: scalar(1.0, t), delays)
    expected = [[lambertw(-t, 0).real / t for t in row] for row in delays]
    assert curve.shape == delays.shape
    np.testing.assert_allclose(curve, expected, atol=1e-12)


# 3. Convergence in the degree ---------------------------------------------------------

CONVERGENCE_PROBLEMS = {
    "scalar": scalar(3.0, 2.0),
    "star8": consensus(GRAPHS["star8"])(1.0),
    "two-delays": LinearDelaySystem(**TWO_DELAYS),
    "oscillator": LinearDelaySystem([[0, 1], [-4, -0.2]], [0.7], [[[0, 0], [-1.5, -0.8]]]),
}


@pytest.mark.parametrize("name", list(CONVERGENCE_PROBLEMS))
def test_rightmost_roots_converge_in_degree(name):
    system = CONVERGENCE_PROBLEMS[name]
    reference = characteristic_roots(system, degree=120).rightmost(6)

    def error(degree):
        found = characteristic_roots(system, degree=degree, refine=False).rightmost(6)
        return match_error(found, reference)

    errors = [error(d) for d in (16, 18, 20, 24)]
    assert all(later < earlier for earlier, later in zip(errors, errors[1:], strict=False))
    default = characteristic_roots(system, refine=False)
    assert match_error(default.rightmost(6), reference) < 1e-8
    assert match_error(reference, default.rightmost(6)) < 1e-8


def test_default_degree_covers_sigma_min_window():
    # The window Re >= sigma_min widens with exp(-sigma_min T): so does the default degree.
    system = scalar(1.0, 1.0)
    wide = characteristic_roots(system, sigma_min=-3)
    assert wide.degree == 20 + int(np.ceil(np.exp(3.0)))
    exact = lambert_roots(1.0, 1.0)
    exact = exact[exact.real >= -3]
    assert wide.roots.size == exact.size
    assert match_error(wide.roots, exact) < 1e-10
    with pytest.raises(ValueError, match="sigma_min"):
        characteristic_roots(system, sigma_min=-10)


# 4. Two different delays against independent checks -----------------------------------


def winding_number(a0, delays, matrices, corners, samples=4000) -> int:
    """Zeros of det Delta inside a rectangle, by the argument principle."""
    (x0, y0), (x1, y1) = corners
    path = np.concatenate(
        [
            np.linspace(x0 + 1j * y0, x1 + 1j * y0, samples, endpoint=False),
            np.linspace(x1 + 1j * y0, x1 + 1j * y1, samples, endpoint=False),
            np.linspace(x1 + 1j * y1, x0 + 1j * y1, samples, endpoint=False),
            np.linspace(x0 + 1j * y1, x0 + 1j * y0, samples + 1),
        ]
    )
    det = np.array([np.linalg.det(characteristic_matrix(a0, delays, matrices, z)) for z in path])
    phase = np.unwrap(np.angle(det))
    return round((phase[-1] - phase[0]) / (2 * np.pi))


def test_two_delays_independent_checks():
    system = LinearDelaySystem(**TWO_DELAYS)
    spectrum = characteristic_roots(system, sigma_min=-3)
    for lam in spectrum.roots:
        delta = characteristic_matrix(*TWO_DELAYS.values(), lam)
        assert np.linalg.svd(delta, compute_uv=False)[-1] < 1e-12
        assert abs(np.linalg.det(delta)) < 1e-12 * (1 + abs(lam)) ** 2
    high = characteristic_roots(system, degree=100, sigma_min=-3)
    assert high.roots.size == spectrum.roots.size
    np.testing.assert_allclose(spectrum.roots, high.roots, atol=1e-12)
    box = ((-2.5, -12.0), (1.0, 12.0))
    inside = spectrum.roots[(np.abs(spectrum.roots.imag) < 12) & (spectrum.roots.real > -2.5)]
    assert inside.size == winding_number(*TWO_DELAYS.values(), box) > 0


def test_zero_delay_folds_into_a0_and_ode():
    delayed = LinearDelaySystem(
        [[-1.0, 0.0], [0.0, -2.0]], [0.0, 1.0], [[[0, 1], [0, 0]], [[-1, 0], [0, 0.5]]]
    )
    folded = LinearDelaySystem([[-1.0, 1.0], [0.0, -2.0]], [1.0], [[[-1, 0], [0, 0.5]]])
    np.testing.assert_allclose(
        characteristic_roots(delayed).roots, characteristic_roots(folded).roots, atol=1e-12
    )
    ode = LinearDelaySystem([[0.0, 1.0], [-2.0, -3.0]], [0.0], [[[0.0, 0.0], [0.0, 0.0]]])
    spectrum = characteristic_roots(ode)
    assert spectrum.degree == 0
    np.testing.assert_allclose(spectrum.roots, [-1.0, -2.0], atol=1e-14)
    empty = LinearDelaySystem([[-3.0]], [], [])
    np.testing.assert_allclose(characteristic_roots(empty).roots, [-3.0])


def test_sparse_input_and_shift_invert_path():
    # Ring of 200 agents: collocation matrix of size 4400 > 1500 goes to eigs.
    n, delay = 200, 0.1
    ring = scipy.sparse.diags([np.ones(n - 1), np.ones(n - 1)], [1, -1], format="lil")
    ring[0, n - 1] = ring[n - 1, 0] = 1.0
    lap = scipy.sparse.diags(np.full(n, 2.0)) - ring.tocsr()
    system = LinearDelaySystem(scipy.sparse.csr_matrix((n, n)), [delay], [-lap])
    spectrum = characteristic_roots(system, n_roots=5)
    mu = 2 - 2 * np.cos(2 * np.pi * np.array([0, 1, 1, 2, 2]) / n)
    np.testing.assert_allclose(spectrum.roots, lambertw(-mu * delay, 0) / delay, atol=1e-13)
    assert spectrum.zero_count() == 1


@settings(max_examples=25, deadline=None, derandomize=True)
@given(
    st.lists(st.floats(-2, 2), min_size=12, max_size=12),
    st.floats(0.1, 2.0),
    st.floats(0.05, 1.0),
)
def test_random_systems_refined_roots_are_roots(entries, tau1, ratio):
    a = np.reshape(entries, (3, 2, 2))
    system = LinearDelaySystem(a[0], [tau1, ratio * tau1], a[1:])
    spectrum = characteristic_roots(system)
    assert spectrum.roots.size > 0
    assert np.all(np.diff(spectrum.roots.real) <= 1e-12)
    assert np.all(spectrum.residuals < 1e-12)
    np.testing.assert_allclose(
        np.sort_complex(spectrum.roots), np.sort_complex(spectrum.roots.conj()), atol=1e-9
    )


# Spectrum helpers --------------------------------------------------------------------


def test_spectrum_helpers():
    spectrum = Spectrum(
        roots=np.array([1e-12, -0.5 + 1j, -0.5 - 1j, -2.0]), residuals=np.zeros(4), degree=3
    )
    assert spectrum.abscissa() == pytest.approx(1e-12)
    assert spectrum.abscissa(exclude_zero=True) == -0.5
    assert spectrum.zero_count() == 1
    assert spectrum.abscissa(exclude_zero=True, zero_tol=1e-15) == pytest.approx(1e-12)
    np.testing.assert_array_equal(spectrum.rightmost(2), [1e-12, -0.5 + 1j])
    empty = Spectrum(roots=np.array([0.0j]), residuals=np.zeros(1), degree=3)
    assert empty.abscissa(exclude_zero=True) == -np.inf


# 5. Validation ------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        (dict(a0=np.ones((2, 3)), delays=[1.0], matrices=np.ones((1, 2, 2))), ["a0", "(2, 3)"]),
        (dict(a0=[[np.nan]], delays=[1.0], matrices=[[[1.0]]]), ["a0", "nan", "finite"]),
        (
            dict(a0=[[0.0]], delays=[1.0, -0.5], matrices=np.ones((2, 1, 1))),
            ["delays[1]", "-0.5", ">= 0"],
        ),
        (dict(a0=[[0.0]], delays=[np.inf], matrices=[[[1.0]]]), ["delays", "inf", "finite"]),
        (dict(a0=[[0.0]], delays=[[1.0]], matrices=[[[1.0]]]), ["delays", "1-D", "(1, 1)"]),
        (
            dict(a0=np.eye(2), delays=[1.0, 2.0], matrices=np.ones((1, 2, 2))),
            ["matrices", "(2, 2, 2)", "(1, 2, 2)"],
        ),
        (dict(a0=np.eye(2), delays=[1.0], matrices=[np.ones((3, 3))]), ["matrices[0]", "(3, 3)"]),
        (dict(a0=np.eye(1), delays=[1.0], matrices=[[[np.inf]]]), ["matrices", "inf"]),
    ],
)
def test_system_validation_names_argument(kwargs, words):
    with pytest.raises(ValueError) as info:
        LinearDelaySystem(**kwargs)
    for word in words:
        assert word in str(info.value)


def test_option_validation_names_argument():
    system = scalar(1.0, 1.0)
    with pytest.raises(ValueError, match=r"degree .* got 0"):
        characteristic_roots(system, degree=0)
    with pytest.raises(ValueError, match=r"n_roots .* got -1"):
        characteristic_roots(system, n_roots=-1)
    with pytest.raises(TypeError, match="system"):
        characteristic_roots(np.eye(2))
    with pytest.raises(ValueError, match=r"t_max .* got -1"):
        delay_margin(lambda t: system, t_max=-1.0)
    with pytest.raises(ValueError, match=r"n_scan .* got 0"):
        delay_margin(lambda t: system, t_max=1.0, n_scan=0)
    with pytest.raises(TypeError, match="build"):
        delay_margin(lambda t: np.eye(1), t_max=1.0)
