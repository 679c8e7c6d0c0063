"""``flexsync explore``: an interactive explorer of scenarios in the browser.

A small ASGI app (Starlette, served by uvicorn) on 127.0.0.1 with a page that draws
with plotly.js, loaded from the ``plotly`` Python package: nothing comes from the
internet. The page holds a scenario document (the plain form of a scenario file)
and sends it whole on every change; the server validates it exactly as a file is
validated (:func:`flexsync.files.from_document`), simulates it, finds its
characteristic roots (:func:`flexsync.stability.analyse`) and answers with what the
views draw.

One module a concept: :mod:`~flexsync.explore.setup` (the document: where it starts,
the explorer's limits, export), :mod:`~flexsync.explore.service` (simulation and
roots, one at a time, newer requests superseding older ones),
:mod:`~flexsync.explore.views` (results as the JSON the views draw),
:mod:`~flexsync.explore.server` (the routes) and :mod:`~flexsync.explore.launch`
(port, browser, kernel warm-up). The dependencies are the ``explore`` extra
(``pip install "flexsync[explore]"``); :func:`require` says so when they are missing.
"""

from __future__ import annotations

import importlib.util

__all__ = ["require", "MissingExtra", "serve"]

#: The packages of the ``explore`` extra, by import name.
REQUIRED = ("starlette", "uvicorn", "plotly")


class MissingExtra(ImportError):
    """The ``explore`` extra is not installed."""


def require() -> None:
    """Raise :class:`MissingExtra`, naming the packages and the install command, when the
    ``explore`` extra is not installed."""
    absent = [name for name in REQUIRED if importlib.util.find_spec(name) is None]
    if absent:
        raise MissingExtra(
            f"flexsync explore needs {', '.join(absent)} (not installed); install the "
            'extra with: pip install "flexsync[explore]" (from a checkout: '
            'pip install ".[explore]")'
        )


def serve(*args, **kwargs):
    """Start the explorer; see :func:`flexsync.explore.launch.serve`."""
    require()
    from flexsync.explore.launch import serve as start

    return start(*args, **kwargs)
