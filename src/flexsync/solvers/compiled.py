"""The compiled drivers: built per variant, cached on disk, announced when they compile.

Each driver (fixed-step RK4, the explicit pairs, the W-method) is written once, as a
Python function inside a factory whose arguments (``parallel``, ``channels``) are
compile-time constants: numba prunes the branches they switch off, so a small network
never compiles or loads parallel code, and a scenario without time-varying channels
never compiles their lookups. A driver is generic over the model: a :class:`Model`
(the one-joint robots of :mod:`flexsync.solvers.kernel`, the arms of
:mod:`flexsync.solvers.armkernel`) gives it the stage function and the node functions
it calls, by name. The drivers are cached, and so are a model's blocks
(:func:`block`): the serial functions that every driver of the model calls rather than
inlines (the arms' physics passes). A block compiles once for all the drivers, and the
first use of another driver then compiles only that driver.

Why the variants are kept apart:

* numba drops the re-initialisation of its parallel runtime from the cache entry of a
  serial function that calls a parallel one whose own entry was loaded from the cache
  (numba issues #4807 and #8578): such an entry crashes every later process. Here only
  the parallel variants contain parallel code, and they are compiled with
  ``parallel=True`` themselves (their ``prange`` loops inlined), so their entries
  always re-launch the threads on load.
* numba's index file has no lock: two processes that add different entries to one
  index at once can pair an entry with the other's code. Every variant has its own
  index (its own name).
* numba's cache sees edits to the driver's own file only. A variant's name carries a
  hash of every module compiled into the drivers (:data:`SOURCE`), so an edit or an
  upgrade of any of them compiles afresh, and :func:`call` removes the old entries.
  A block's name carries it too.
* A block is serial, and typed the same from every driver (one cache entry each), so
  two processes that compile it at once write the same entry.

:func:`call` makes the first call of a driver in a process: it says through
``logging`` (logger ``flexsync.compile``) when the driver is not in the cache and will
compile, and if a cached entry fails to load it removes the files of the driver and of
its model's blocks and compiles once more. :func:`cache_info` and :func:`clear_cache`
are ``flexsync cache info`` and ``flexsync cache clear``.
"""

from __future__ import annotations

import hashlib
import logging
import time
import types
from dataclasses import dataclass
from pathlib import Path

import numba as nb

__all__ = [
    "Model", "driver", "block", "Variants", "rebind", "call", "cache_info", "clear_cache",
    "DRIVERS", "BLOCKS", "SOURCE",
]  # fmt: skip

log = logging.getLogger("flexsync.compile")

#: Parallel variants turn their ``prange`` loops into parallel regions and nothing else
#: (no array expression of a driver becomes a parallel loop).
_PRANGE_ONLY = dict(
    comprehension=False, reduction=False, inplace_binop=False, setitem=False, numpy=False,
    stencil=False, fusion=False, prange=True,
)  # fmt: skip

#: The modules whose code the drivers compile (the physics, the laws, the solvers).
_COMPILED_SOURCES = ("robots.py", "arms.py", "closedloop.py", "armloop.py", "controllers",
                     "solvers")  # fmt: skip


def _source_hash() -> str:
    root = Path(__file__).resolve().parents[1]
    digest = hashlib.sha256(nb.__version__.encode())
    for entry in _COMPILED_SOURCES:
        path = root / entry
        for file in sorted(path.rglob("*.py")) if path.is_dir() else [path]:
            digest.update(file.relative_to(root).as_posix().encode())
            digest.update(file.read_bytes())
    return digest.hexdigest()[:12]


#: Hash of the sources compiled into the drivers (part of each cache entry's name).
SOURCE = _source_hash()

#: Every driver variant, by name (``rk4``, ``rk4-channels``, ``rk4-parallel``, ...).
DRIVERS: dict[str, nb.core.registry.CPUDispatcher] = {}

#: The blocks the drivers of a model share, by name (``arms-jets``, ...).
BLOCKS: dict[str, nb.core.registry.CPUDispatcher] = {}

#: The model of each driver, by the driver's name.
_MODEL_OF: dict[str, Model] = {}

#: About how long each driver takes to compile with an empty cache on a 2-core machine,
#: its model's blocks already compiled [s] (``benchmarks/cold_start.py``).
COMPILE_SECONDS = {
    "rk4": 15, "rk4-channels": 13, "rk4-parallel": 20, "explicit": 17,
    "explicit-channels": 20, "explicit-parallel": 15, "w-method": 20, "w-method-channels": 24,
    "w-method-parallel": 25, "w-method-two-state": 20, "w-method-two-state-channels": 24,
    "w-method-two-state-parallel": 25, "arms-rk4": 7, "arms-rk4-channels": 10,
    "arms-rk4-parallel": 24, "arms-explicit": 14, "arms-explicit-channels": 17,
    "arms-explicit-parallel": 42, "arms-w-method": 20, "arms-w-method-channels": 25,
    "arms-w-method-parallel": 38,
}  # fmt: skip


@dataclass(frozen=True, eq=False)
class Model:
    """The compiled parts of a model, as the drivers read them.

    Attributes
    ----------
    name : str
        Prefix of its drivers' names (``""`` for the one-joint robots).
    reads : dict
        The stage and node functions (``_stage_block``, ``_stage_parallel``,
        ``_node_block``, ``_node_parallel``, ``_left_rates``) in place of the one-joint
        kernel's, by name; empty for the one-joint robots.
    coupled : bool
        Whether an agent's joints are coupled (the W-method then takes one Jacobian
        block per agent, not per agent-joint).
    parallel_min_rows : int
        Agent-joints from which the parallel build runs by default.
    blocks : tuple
        Its cached blocks (:func:`block`), which its drivers call.
    block_seconds : int
        About how long its blocks take to compile [s], on a 2-core machine (added to
        the driver's announced time when none of them is cached).
    """

    name: str
    reads: dict
    coupled: bool
    parallel_min_rows: int
    blocks: tuple = ()
    block_seconds: int = 0


def driver(pyfunc, name: str, *, parallel: bool, law=None, reads=None, model=None):
    """Compile ``pyfunc`` (a driver variant made by a factory) as the cached driver
    ``name``; ``parallel``: its ``prange`` loops run on numba's threads. With ``law``
    (a :class:`~flexsync.controllers.custom.CompiledLaw`), the driver of that law: its
    stage functions (:func:`flexsync.solvers.kernel.stage_functions`) replace the
    built-in ones, and its name carries the law's key. ``reads``: compiled functions
    the driver reads as module-level names (see :func:`rebind`: a closure holding them
    would make every process miss the cache). ``model``: a :class:`Model` whose parts
    replace the one-joint kernel's, its name the prefix of the driver's."""
    if model is not None and model.name:
        name = f"{model.name}-{name}"
    reads = {**(model.reads if model is not None else {}), **(reads or {})}
    if reads:
        pyfunc = rebind(pyfunc, **reads)
    if law is not None:
        from flexsync.solvers.kernel import stage_functions

        pyfunc = rebind(pyfunc, **stage_functions(law))
        name = f"{name}-law-{law.key}"
    ident = name.replace("-", "_")
    pyfunc.__name__ = pyfunc.__qualname__ = f"run_{ident}_{SOURCE}"
    dispatcher = nb.njit(
        cache=True, error_model="numpy", nogil=True, parallel=_PRANGE_ONLY if parallel else False
    )(pyfunc)
    DRIVERS[name] = dispatcher
    if model is not None:
        _MODEL_OF[name] = model
    return dispatcher


def block(name: str):
    """Decorator: compile the function as the cached block ``name``, a serial function
    that the drivers of a model call rather than inline (``njit(cache=True)``, its name
    carrying :data:`SOURCE`). Every driver must call it with the same argument types,
    so that it has one cache entry: an integer that a driver passes as a constant is
    typed as a literal, so the callers pass ``np.int64(value)``."""

    def compile_block(pyfunc):
        pyfunc.__name__ = pyfunc.__qualname__ = f"{pyfunc.__name__}_{SOURCE}"
        dispatcher = nb.njit(cache=True, error_model="numpy", nogil=True)(pyfunc)
        BLOCKS[name] = dispatcher
        return dispatcher

    return compile_block


#: The ``(parallel, channels)`` keys of a driver's variants made at import; the parallel
#: one takes every channel.
DRIVER_KEYS = ((False, False), (False, True), (True, True))


class Variants:
    """A driver's variants by model and key (``parallel``, ``channels``, ...): those of
    the built-in laws made at import (``keys``: per :class:`Model` its keys), those of a
    user's law on its first use."""

    def __init__(self, factory, keys: dict):
        self._factory = factory
        self._made = {
            (key, None, model.name): factory(*key, model=model)
            for model, model_keys in keys.items()
            for key in model_keys
        }  # fmt: skip

    def __call__(self, *key, model: Model, law=None):
        """The variant ``key`` of ``model`` for ``law`` (``None``: the built-in laws)."""
        entry = (key, None if law is None else law.key, model.name)
        if entry not in self._made:
            self._made[entry] = self._factory(*key, law=law, model=model)
        return self._made[entry]


def rebind(func, **names):
    """``func`` (a Python function or a numba dispatcher, compiled again with the same
    options) reading the module-level ``names`` from the values given instead.

    A law reaches the cached drivers this way, through their globals: numba keys a
    cache entry by the pickled contents of the function's closure, and a dispatcher
    pickles differently in every process."""
    py = getattr(func, "py_func", func)
    out = types.FunctionType(
        py.__code__, {**py.__globals__, **names}, py.__name__, py.__defaults__, py.__closure__
    )
    out.__qualname__ = py.__qualname__
    if py is func:
        return out
    options = {k: v for k, v in func.targetoptions.items() if k != "nopython"}
    return nb.njit(**options)(out)


def _name_of(dispatcher) -> str:
    return next(name for name, d in DRIVERS.items() if d is dispatcher)


def _cache_file(dispatcher):
    """numba's index-and-data file object of ``dispatcher`` (numba internals)."""
    return dispatcher._cache._cache_file


def _entries(dispatcher) -> int | None:
    """Entries of ``dispatcher`` in numba's cache (valid for this source and numba), or
    ``None`` if that cannot be read."""
    try:
        return len(_cache_file(dispatcher)._load_index())
    except Exception:  # numba internals moved: do not announce
        return None


def _files(dispatcher, *, every_source: bool = False) -> list[Path]:
    """The cache files of ``dispatcher`` (with ``every_source``: of the same driver
    compiled from any source, so also stale ones), temporary leftovers included."""
    cache = _cache_file(dispatcher)
    folder = Path(cache._cache_path)
    base = cache._index_name[: -len(".nbi")]
    if every_source:  # rk4.run_rk4_<hash>-<line>.py311: any hash, any line, and the
        # variants of users' laws (rk4.run_rk4_law_<key>_<hash>-<line>.py311)
        stem, _, _ = base.rpartition(f"_{SOURCE}-")
        patterns = [f"{stem}_{'[0-9a-f]' * len(SOURCE)}-*", f"{stem}_law_*"]
    else:
        patterns = [f"{base}.*"]
    if not folder.is_dir():
        return []
    return sorted(p for pattern in patterns for p in folder.glob(pattern) if p.is_file())


def _remove(paths) -> int:
    removed = 0
    for path in paths:
        try:
            removed += path.stat().st_size
            path.unlink()
        except FileNotFoundError:
            pass
    return removed


def call(dispatcher, *args):
    """``dispatcher(*args)`` for a driver made by :func:`driver`.

    The first call in a process says, through the ``flexsync.compile`` logger, when the
    driver will compile (its record has ``flexsync_compile = "start"`` and the expected
    ``seconds``; another with ``"done"`` follows). An entry of this driver's cache that
    fails to load is removed and the driver compiled once more."""
    if dispatcher.signatures:  # loaded or compiled in this process already
        return dispatcher(*args)
    name = _name_of(dispatcher)
    blocks = _MODEL_OF[name].blocks if name in _MODEL_OF else ()
    entries = _entries(dispatcher)
    if entries == 0:
        for kernel in (dispatcher, *blocks):
            _remove(p for p in _files(kernel, every_source=True) if SOURCE not in p.name)
        if not any(_entries(b) for b in blocks):
            return _compile(dispatcher, name, args)  # nothing cached takes part
    try:  # load the driver, or compile it on the cached blocks
        return dispatcher(*args) if entries else _compile(dispatcher, name, args)
    except Exception as exc:  # a cached entry that does not load: recompile it
        if dispatcher.signatures:
            raise  # it loaded, and the run itself failed
        log.warning(
            "the cached %s kernel could not be loaded (%s: %s); removing it and compiling "
            "again (`flexsync cache clear` removes every cached kernel)",
            name, type(exc).__name__, exc,
        )  # fmt: skip
        for kernel in (dispatcher, *blocks):
            _remove(_files(kernel))
        return _compile(dispatcher, name, args)


def _compile(dispatcher, name: str, args):
    seconds = COMPILE_SECONDS.get(name.split("-law-")[0], 30)
    model = _MODEL_OF.get(name)
    if model is not None and model.blocks and not any(_entries(b) for b in model.blocks):
        seconds += model.block_seconds  # none cached yet: the first run of the model
    log.info(
        "compiling the %s simulation kernel (first run only, about %d s)", name, seconds,
        extra={"flexsync_compile": "start", "seconds": seconds},
    )  # fmt: skip
    start = time.perf_counter()
    try:
        return dispatcher(*args)
    finally:
        log.info(
            "compiled the %s kernel in %.1f s", name, time.perf_counter() - start,
            extra={"flexsync_compile": "done"},
        )  # fmt: skip


def _all_drivers() -> dict:
    """Every driver, its defining modules imported."""
    from flexsync.solvers import armkernel, explicit, rk4, rosenbrock  # noqa: F401

    return DRIVERS


def _all_kernels() -> dict:
    """Every cached kernel: the drivers and the blocks."""
    return {**_all_drivers(), **BLOCKS}


def cache_info() -> dict:
    """Where the compiled kernels are cached and which are compiled.

    Returns
    -------
    dict
        ``folders`` (the cache folders), ``bytes`` (size of flexsync's cache files in
        them, stale ones included), ``kernels`` (name -> ``compiled``: bool or ``None``
        where it cannot be told), and the ``flexsync`` and ``numba`` versions and the
        ``source`` hash the entries are compiled from."""
    from flexsync import __version__

    cached = _all_kernels()
    folders = sorted({str(Path(_cache_file(d)._cache_path)) for d in cached.values()})
    files = {p for d in cached.values() for p in _files(d, every_source=True)}
    kernels = {}
    for name, d in cached.items():
        n = _entries(d)
        kernels[name] = None if n is None else n > 0
    return dict(
        folders=folders,
        bytes=sum(p.stat().st_size for p in files if p.exists()),
        kernels=kernels,
        flexsync=__version__,
        numba=nb.__version__,
        source=SOURCE,
    )


def clear_cache() -> tuple[int, int]:
    """Remove every cache file of flexsync's kernels (any source, temporary leftovers
    included); returns ``(files, bytes)`` removed. The next run compiles afresh."""
    files = {p for d in _all_kernels().values() for p in _files(d, every_source=True)}
    return len(files), _remove(files)
