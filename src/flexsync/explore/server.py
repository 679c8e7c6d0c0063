"""The explorer's routes: the page, its scripts, and a small JSON API.

``GET /`` the page; ``GET /static/{name}`` its script, style sheet and plotly.js (a
fixed list: no path from a request reaches the file system); ``GET /api/start`` the
starting points and the first document; ``GET /api/status`` warm-up and progress;
``POST /api/simulate``, ``/api/roots`` (``{"document", "client", "seq"}``);
``POST /api/export/scenario`` and ``/api/export/{netcdf,csv}`` (``{"document"}``).

Every answer is JSON but the exports; a bad request is a 400 (malformed), 413 (too
large), 415 (not ``application/json``), 422 (an invalid document: ``issues`` name the
fields) or 409 (superseded), and an unexpected error a 500 with its message: no request
stops the server.
"""

from __future__ import annotations

import json
import logging
from importlib import resources
from pathlib import Path

from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response
from starlette.routing import Route

from flexsync.explore.service import Service, Superseded
from flexsync.explore.setup import LIMITS, Start, bundled_starts, check, export_toml
from flexsync.files.errors import ScenarioFileError

__all__ = ["create_app"]

log = logging.getLogger(__name__)


class BadRequest(Exception):
    """A request that is not what the API takes (status 400, 413 or 415)."""

    def __init__(self, message: str, status: int = 400):
        super().__init__(message)
        self.status = status


def _static_files() -> dict[str, tuple[Path, str]]:
    import plotly

    here = Path(str(resources.files("flexsync.explore") / "static"))
    return {
        "app.js": (here / "app.js", "text/javascript"),
        "app.css": (here / "app.css", "text/css"),
        "plotly.min.js": (
            Path(plotly.__file__).parent / "package_data" / "plotly.min.js",
            "text/javascript",
        ),
    }


async def _body(request: Request) -> dict:
    """The request's JSON object, within :data:`LIMITS` ``body_bytes``.

    Only ``application/json`` bodies are read: a page of another site can post a form or
    ``text/plain`` to this address without asking, but not JSON (the browser asks the
    server first, and this one does not allow other origins).
    """
    kind = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if kind != "application/json":
        raise BadRequest(f"the body must be application/json, got {kind[:60]!r}", 415)
    declared = request.headers.get("content-length")
    if declared is not None and (not declared.isdigit() or int(declared) > LIMITS["body_bytes"]):
        raise BadRequest(f"request body over {LIMITS['body_bytes']} bytes", 413)
    raw = b""
    async for chunk in request.stream():
        raw += chunk
        if len(raw) > LIMITS["body_bytes"]:
            raise BadRequest(f"request body over {LIMITS['body_bytes']} bytes", 413)
    try:
        body = json.loads(raw)
    except (ValueError, RecursionError) as exc:
        raise BadRequest(f"the body must be JSON: {str(exc)[:200]}") from None
    if not isinstance(body, dict):
        raise BadRequest(f"the body must be a JSON object, got {type(body).__name__}")
    if "document" not in body:
        raise BadRequest('the body must have a "document"')
    return body


def _client_seq(body: dict) -> tuple[str, int]:
    client, seq = body.get("client", ""), body.get("seq", 0)
    if not isinstance(client, str) or len(client) > 64:
        raise BadRequest('"client" must be a string of at most 64 characters')
    if type(seq) is not int or not 0 <= seq < 2**53:
        raise BadRequest('"seq" must be an integer in [0, 2^53)')
    return client, seq


def _issues(exc: ScenarioFileError) -> JSONResponse:
    issues = [{"path": i.path, "message": i.message} for i in exc.issues]
    return JSONResponse({"ok": False, "issues": issues}, status_code=422)


def _guarded(handler):
    """``handler`` with every failure answered, none raised to the server."""

    async def endpoint(request: Request) -> Response:
        try:
            return await handler(request)
        except BadRequest as exc:
            return JSONResponse({"ok": False, "error": str(exc)}, status_code=exc.status)
        except ScenarioFileError as exc:
            return _issues(exc)
        except Superseded as exc:
            return JSONResponse({"ok": False, "superseded": True, "error": str(exc)}, 409)
        except Exception as exc:  # a bug, or a run that failed in a way not foreseen
            log.exception("explore: %s failed", request.url.path)
            message = f"{type(exc).__name__}: {str(exc)[:500]}"
            return JSONResponse({"ok": False, "error": message}, status_code=500)

    return endpoint


def _defaults() -> dict:
    """What the page fills in when the law changes, and the solvers it offers."""
    from flexsync.files.schema import ControllerSpec, MotorPDSpec, RigidSpec
    from flexsync.simulate import SOLVERS

    paper = ControllerSpec().model_dump()
    keep = ("lam1", "lam2", "kd1", "kd2", "b1", "b2")
    return {
        "controller": {
            "paper": {"proposition": 2, **{k: paper[k] for k in keep}},
            "rigid": {"type": "rigid", **RigidSpec(type="rigid").model_dump(exclude={"type"})},
            "pd": {"type": "pd", **MotorPDSpec(type="pd").model_dump(exclude={"type"})},
        },
        "solvers": list(SOLVERS),
    }


def create_app(start: Start, service: Service | None = None) -> Starlette:
    """The explorer's ASGI app, starting from ``start``.

    Parameters
    ----------
    start : Start
        The document the page opens with (the file given to ``flexsync explore``, or
        the paper experiment); the bundled examples are offered beside it.
    service : Service, optional
        Where the work is done (default: a new one).
    """
    service = service or Service()
    starts = {start.key: start}
    starts.update((s.key, s) for s in bundled_starts() if s.key != start.key)
    static = _static_files()
    defaults = _defaults()
    page = (Path(str(resources.files("flexsync.explore") / "static")) / "index.html").read_text(
        encoding="utf-8"
    )

    async def index(request: Request) -> Response:
        return Response(page, media_type="text/html")

    async def static_file(request: Request) -> Response:
        entry = static.get(request.path_params["name"])
        if entry is None:
            return JSONResponse({"ok": False, "error": "not found"}, status_code=404)
        return FileResponse(entry[0], media_type=entry[1])

    @_guarded
    async def api_start(request: Request) -> Response:
        key = request.query_params.get("key") or start.key
        if key not in starts:
            raise BadRequest(f"unknown start {key[:60]!r}; known: {sorted(starts)}")
        return JSONResponse(
            {
                "starts": [{"key": s.key, "label": s.label} for s in starts.values()],
                "key": key,
                "label": starts[key].label,
                "document": starts[key].document,
                "defaults": defaults,
            }
        )

    @_guarded
    async def api_status(request: Request) -> Response:
        return JSONResponse(service.status())

    def api_work(work):
        """The route of one kind of work of the service on the page's document."""

        @_guarded
        async def endpoint(request: Request) -> Response:
            body = await _body(request)
            client, seq = _client_seq(body)
            view = await run_in_threadpool(work, body["document"], client=client, seq=seq)
            return JSONResponse({"ok": True, "seq": seq, **view})

        return endpoint

    @_guarded
    async def api_export_scenario(request: Request) -> Response:
        body = await _body(request)
        document = body["document"]
        await run_in_threadpool(check, document)
        label = body.get("start") if isinstance(body.get("start"), str) else start.label
        text = export_toml(document, label[:200])
        return Response(
            text,
            media_type="application/toml",
            headers={"content-disposition": 'attachment; filename="scenario.toml"'},
        )

    @_guarded
    async def api_export_data(request: Request) -> Response:
        fmt = request.path_params["fmt"]
        if fmt not in ("netcdf", "csv"):
            raise BadRequest(f'export format must be "netcdf" or "csv", got {fmt[:20]!r}')
        body = await _body(request)
        data, name = await run_in_threadpool(service.export_data, body["document"], fmt)
        media = "application/x-netcdf" if fmt == "netcdf" else "text/csv"
        return Response(
            data,
            media_type=media,
            headers={"content-disposition": f'attachment; filename="{name}"'},
        )

    routes = [
        Route("/", index),
        Route("/static/{name}", static_file),
        Route("/api/start", api_start),
        Route("/api/status", api_status),
        Route("/api/simulate", api_work(service.simulate), methods=["POST"]),
        Route("/api/roots", api_work(service.roots), methods=["POST"]),
        Route("/api/export/scenario", api_export_scenario, methods=["POST"]),
        Route("/api/export/{fmt}", api_export_data, methods=["POST"]),
    ]
    app = Starlette(routes=routes)
    app.state.service = service
    return app
