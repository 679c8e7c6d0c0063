"""The explorer's work: simulate a setup, find its roots, export its data.

One simulation runs at a time, and one root search, each kind behind its own lock (a
long root search never holds up the next simulation). Every request carries the page's
sequence number: a request that a newer one of the same kind (from the same page) has
superseded while it waited is dropped before it starts (:class:`Superseded`), and one
superseded while it ran is dropped before its answer is built. A simulation is one
compiled call, so a run that has started finishes; the page ignores its answer.
"""

from __future__ import annotations

import json
import logging
import tempfile
import threading
import time
import warnings
from collections import OrderedDict
from pathlib import Path

from flexsync.explore.setup import check
from flexsync.explore.views import roots_view, simulation_view

__all__ = ["Service", "Superseded"]

#: Answers kept per kind, for going back to a setup seen before.
CACHE_SIZE = 32
#: Robots x joints above which the roots come from the sparse solver: the ``n_roots``
#: rightmost found from 0 (the dense one needs a collocation matrix of at most 2000).
DENSE_STATES = 20
SPARSE_ROOTS = 20


class Superseded(Exception):
    """A newer request of the same kind came from the same page."""


class _CompileWatch(logging.Handler):
    """Keeps the message of a kernel compilation in progress (``flexsync.compile``)."""

    def __init__(self):
        super().__init__(logging.INFO)
        self.message: str | None = None

    def emit(self, record: logging.LogRecord) -> None:
        what = getattr(record, "flexsync_compile", None)
        if what == "start":
            self.message = "compiling kernels (first run only): " + record.getMessage()
        elif what == "done":
            self.message = None


class Service:
    """Simulations, roots and exports of the page's setups, one at a time."""

    def __init__(self):
        self._work = {"simulate": threading.Lock(), "roots": threading.Lock()}
        self._state = threading.Lock()
        self._latest: dict[tuple[str, str], int] = {}
        self._cache: dict[str, OrderedDict] = {"simulate": OrderedDict(), "roots": OrderedDict()}
        self._busy: dict[str, tuple[str, float]] = {}
        self.ready = threading.Event()
        self._compile = _CompileWatch()

    def watch_compiles(self) -> None:
        """Show kernel compilations in :meth:`status` (listens to the
        ``flexsync.compile`` logger at level INFO: for the explorer's own process)."""
        logger = logging.getLogger("flexsync.compile")
        if self._compile not in logger.handlers:
            logger.addHandler(self._compile)
        if logger.getEffectiveLevel() > logging.INFO:
            logger.setLevel(logging.INFO)

    # -- bookkeeping ---------------------------------------------------------------

    def status(self) -> dict:
        """What the server is doing: warming up, compiling, and the stage that runs."""
        running = dict(self._busy)
        busy = running.get("simulate") or running.get("roots")
        return {
            "ready": self.ready.is_set(),
            "compiling": self._compile.message,
            "stage": None if busy is None else busy[0],
            "stage_s": None if busy is None else time.monotonic() - busy[1],
        }

    def _announce(self, kind: str, client: str, seq: int) -> None:
        with self._state:
            key = (client, kind)
            self._latest[key] = max(self._latest.get(key, seq), seq)

    def _check_current(self, kind: str, client: str, seq: int) -> None:
        with self._state:
            if self._latest.get((client, kind), seq) > seq:
                raise Superseded(f"{kind} request {seq} superseded")

    def _cached(self, kind: str, key: str, compute):
        cache = self._cache[kind]
        with self._state:
            if key in cache:
                cache.move_to_end(key)
                return cache[key]
        value = compute()
        with self._state:
            cache[key] = value
            while len(cache) > CACHE_SIZE:
                cache.popitem(last=False)
        return value

    def _stage(self, kind: str, name: str, func):
        with self._work[kind]:
            self._busy[kind] = (name, time.monotonic())
            try:
                return func()
            finally:
                del self._busy[kind]

    # -- the work ------------------------------------------------------------------

    def simulate(self, document, *, client: str = "", seq: int = 0) -> dict:
        """Validate ``document`` and simulate it with its own settings.

        Returns :func:`~flexsync.explore.views.simulation_view` of the run (a diverged
        run too: its status says so). Raises ``ScenarioFileError`` for an invalid
        document and :class:`Superseded` when a newer request came.
        """
        self._announce("simulate", client, seq)
        run = check(document)
        key = _key(document)

        def compute():
            self._check_current("simulate", client, seq)

            def go():
                start = time.perf_counter()
                result = _simulate(run)
                return result, time.perf_counter() - start

            result, elapsed = self._stage("simulate", "simulating", go)
            self._check_current("simulate", client, seq)
            return simulation_view(result, elapsed)

        return self._cached("simulate", key, compute)

    def roots(self, document, *, client: str = "", seq: int = 0) -> dict:
        """The characteristic roots of ``document``'s closed loop
        (:func:`~flexsync.explore.views.roots_view`), or ``{"available": False,
        "message": ...}`` where :func:`flexsync.stability.analyse` does not apply."""
        self._announce("roots", client, seq)
        run = check(document)
        physics = {k: v for k, v in document.items() if k not in ("simulation", "output")}
        key = _key(physics)

        def compute():
            self._check_current("roots", client, seq)
            view = self._stage("roots", "finding roots", lambda: _roots(run.scenario))
            self._check_current("roots", client, seq)
            return view

        return self._cached("roots", key, compute)

    def export_data(self, document, fmt: str) -> tuple[bytes, str]:
        """The run of ``document`` with every signal recorded, as the bytes of a
        ``result.nc`` (``fmt="netcdf"``, which ``flexsync run`` reruns) or a long-format
        ``result.csv`` (``fmt="csv"``), and the file name."""
        if fmt not in ("netcdf", "csv"):
            raise ValueError(f'format must be "netcdf" or "csv", got {fmt!r}')
        run = check(document)
        result = self._stage(
            "simulate", "exporting", lambda: run.simulate(record=None, throw=False)
        )
        name = "result.nc" if fmt == "netcdf" else "result.csv"
        with tempfile.TemporaryDirectory(prefix="flexsync-explore-") as tmp:
            path = Path(tmp, name)
            if fmt == "netcdf":
                result.to_netcdf(path)
            else:
                result.to_csv(path)
            return path.read_bytes(), name

    def warm(self, document, others=()) -> None:
        """Run ``document`` and its roots once (compiling the kernels on a first run),
        mark the service ready, then simulate the ``others`` (the kernels their solvers
        and channels need; their answers kept for when the page asks)."""
        log = logging.getLogger(__name__)
        try:
            self.simulate(document, client="warm-up")
            self.roots(document, client="warm-up")
        except Exception:  # the page shows the same problem with the first request
            log.exception("warm-up failed")
        finally:
            self.ready.set()
        for other in others:
            try:
                self.simulate(other, client="warm-up")
            except Exception:
                log.exception("warm-up failed")


def _key(document) -> str:
    return json.dumps(document, sort_keys=True, default=repr)


def _simulate(run):
    """``run`` simulated with the file's settings, as ``flexsync run`` does (the same
    numbers), recording the link angles and torques; a divergence is a result."""
    from flexsync.simulate import simulate

    return simulate(run.scenario, **{**run.simulation, "record": ("q1", "u"), "throw": False})


def _roots(scenario) -> dict:
    from flexsync import stability

    if scenario.channels is not None:
        return {
            "available": False,
            "message": "roots: constant delays only (these channels vary or drop packets)",
        }
    big = scenario.n_agents * scenario.n_joints > DENSE_STATES
    start = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            options = {"n_roots": SPARSE_ROOTS, "solver": "sparse"} if big else {}
            report = stability.analyse(scenario, **options)
        except (ValueError, ArithmeticError, RuntimeError) as exc:
            return {"available": False, "message": f"roots: {exc}"}
    view = roots_view(report, time.perf_counter() - start)
    where = "nearest 0 (sparse solver)" if big else "rightmost (dense solver)"
    view["method"] = f"{view['n_roots']} roots {where}, degree {view['degree']}"
    view["warnings"] = [str(w.message) for w in caught]
    return view
