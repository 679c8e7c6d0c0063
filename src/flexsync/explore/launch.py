"""Starting the explorer: address and port, the browser, the kernels warmed up."""

from __future__ import annotations

import ipaddress
import socket
import threading
import warnings
import webbrowser

from flexsync.explore.server import create_app
from flexsync.explore.service import Service
from flexsync.explore.setup import bundled_starts, open_start

__all__ = ["serve", "listen", "check_host"]


def check_host(host: str) -> str:
    """``host``, with a warning when it is not a loopback address: the explorer has no
    authentication, and anyone who reaches it can run simulations on this machine."""
    try:
        loopback = ipaddress.ip_address(host).is_loopback
    except ValueError:
        loopback = host == "localhost"
    if not loopback:
        warnings.warn(
            f"flexsync explore is listening on {host}, not only on this machine: anyone who "
            "can reach it can run simulations here (there is no login)",
            UserWarning,
            stacklevel=2,
        )
    return host


def listen(host: str, port: int | None) -> socket.socket:
    """A socket listening on ``host`` and ``port`` (``None``: a free port)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, 0 if port is None else port))
    except OSError as exc:
        sock.close()
        raise OSError(f"cannot listen on {host} port {port}: {exc.strerror}") from None
    sock.listen(128)
    return sock


def serve(
    path: str | None = None,
    *,
    host: str = "127.0.0.1",
    port: int | None = None,
    open_browser: bool = True,
) -> None:
    """Serve the explorer until interrupted.

    Parameters
    ----------
    path : str, optional
        A scenario file to start from (default: the paper experiment, Section V).
    host : str
        Address to listen on; other than a loopback address it warns.
    port : int, optional
        TCP port (default: a free one).
    open_browser : bool
        Open the page in the default browser once the server listens.
    """
    import uvicorn

    start = open_start(path)
    host = check_host(host)
    service = Service()
    service.watch_compiles()
    app = create_app(start, service)
    sock = listen(host, port)
    shown = f"[{host}]" if ":" in host else host
    url = f"http://{shown}:{sock.getsockname()[1]}/"
    others = [s.document for s in bundled_starts() if s.key != start.key]
    threading.Thread(target=service.warm, args=(start.document, others), daemon=True).start()
    print(f"flexsync explore: {url}  (Ctrl+C to stop)", flush=True)
    if open_browser:
        webbrowser.open(url)
    config = uvicorn.Config(app, log_level="warning", access_log=False)
    uvicorn.Server(config).run(sockets=[sock])
