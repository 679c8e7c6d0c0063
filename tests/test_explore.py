"""flexsync explore without a browser: the setup's checks, the service, the HTTP API
(fuzzed: no request crashes the server or reaches a file it was not given), the CLI."""

import itertools
import json
import threading
import urllib.error
import urllib.request
import warnings

import numpy as np
import pytest

pytest.importorskip("starlette")
pytest.importorskip("uvicorn")
pytest.importorskip("plotly")

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

import flexsync as fs  # noqa: E402
from flexsync import cli, files, metrics  # noqa: E402
from flexsync.explore import launch, setup, views  # noqa: E402
from flexsync.explore.service import Service, Superseded  # noqa: E402

# ---------------------------------------------------------------------------
# the setup


def _paper_document(**changes) -> dict:
    document = setup.open_start(None).document
    return json.loads(json.dumps({**document, **changes}))


def test_paper_start_is_the_paper_experiment():
    run = setup.check(setup.open_start(None).document)
    assert run.scenario == fs.paper_scenario(0.5).replace(name=run.scenario.name)


def test_custom_laws_are_refused_before_anything_is_imported(tmp_path):
    marker = tmp_path / "ran"
    (tmp_path / "law.py").write_text(f"open({str(marker)!r}, 'w').close()\n")
    document = _paper_document(
        controller={"type": "custom", "module": str(tmp_path / "law.py"), "name": "Law"}
    )
    with pytest.raises(files.ScenarioFileError) as err:
        setup.check(document)
    assert err.value.issues[0].path == "controller.type"
    assert not marker.exists()


@pytest.mark.parametrize(
    ("changes", "path"),
    [
        ({"robots": {"n_agents": 401, "plant": {"inertia": 0.03, "gravity": 0.8,
          "motor_inertia": 0.004, "stiffness": 31.0}}, "network": {"generator": "cycle"},
          "initial": {"q1_0": 0.1}, "controller": {"lam2": 3.0, "b1": 0.5}}, "robots.n_agents"),
        ({"simulation": {"t_end": 5e4, "dt": 1e-3, "save_every": 1000}}, "simulation.t_end"),
    ],
)  # fmt: skip
def test_work_beyond_the_limits_is_refused_by_field(changes, path):
    with pytest.raises(files.ScenarioFileError) as err:
        setup.check(_paper_document(**changes))
    assert path in [i.path for i in err.value.issues]


def test_invalid_values_get_the_files_message():
    document = _paper_document(controller={"proposition": 2, "lam1": -1.0})
    with pytest.raises(files.ScenarioFileError) as page:
        setup.check(document)
    with pytest.raises(files.ScenarioFileError) as file:
        files.from_document(document)
    assert [(i.path, i.message) for i in page.value.issues] == [
        (i.path, i.message) for i in file.value.issues
    ]


def test_export_reads_back_as_the_same_scenario():
    document = _paper_document(delays=1.3)
    text = setup.export_toml(document, "paper\nexperiment")
    assert text.startswith("# Exported by flexsync explore")
    assert "explored from: paper experiment." in text
    assert files.loads(text).scenario == setup.check(document).scenario


def test_thin_keeps_the_last_sample_and_the_bound():
    for n in (1, 2, 599, 600, 601, 40001):
        idx = views.thin(n, 600)
        assert idx[0] == 0 and idx[-1] == n - 1
        assert len(idx) <= 601
        assert (idx[1:] > idx[:-1]).all()


# ---------------------------------------------------------------------------
# the service


@pytest.fixture(scope="module")
def service():
    return Service()


def test_simulation_view_has_the_numbers_of_simulate(service):
    document = _paper_document(delays=0.7, simulation={"t_end": 10.0, "dt": 1e-3})
    view = service.simulate(document, client="t", seq=1)
    result = fs.simulate(fs.paper_scenario(0.7), t_end=10.0)
    assert view["final_disagreement"] == float(metrics.disagreement(result)[-1])
    assert view["graph"]["delays"] == [0.7, 0.7, 0.7]
    assert len(view["t"]) <= views.CURVE_POINTS + 1
    roots = service.roots(document, client="t", seq=1)
    from flexsync import stability

    assert roots["rate"] == pytest.approx(stability.analyse(fs.paper_scenario(0.7)).rate, 1e-12)


def test_an_older_request_is_superseded(service):
    document = _paper_document(simulation={"t_end": 1.0})
    service.simulate(document, client="s", seq=5)
    with pytest.raises(Superseded):
        service.simulate(_paper_document(simulation={"t_end": 2.0}), client="s", seq=4)
    # another page is not affected
    service.simulate(_paper_document(simulation={"t_end": 2.0}), client="other", seq=1)


def test_status_says_when_kernels_compile():
    import logging

    logger = logging.getLogger("flexsync.compile")
    level = logger.level
    svc = Service()
    svc.watch_compiles()
    try:
        logger.info("compiling the rk4 kernel", extra={"flexsync_compile": "start"})
        assert svc.status()["compiling"] == (
            "compiling kernels (first run only): compiling the rk4 kernel"
        )
        logger.info("compiled", extra={"flexsync_compile": "done"})
        assert svc.status()["compiling"] is None
    finally:
        logger.removeHandler(svc._compile)
        logger.setLevel(level)


def test_roots_say_where_they_do_not_apply(service):
    document = _paper_document(
        channels={"kind": "sampled", "rate": 50.0, "delay": 0.1}, simulation={"t_end": 1.0}
    )
    del document["delays"]
    roots = service.roots(document)
    assert roots == {
        "available": False,
        "message": "roots: constant delays only (these channels vary or drop packets)",
    }


def test_arms_are_drawn_as_chains_and_get_their_roots(service):
    """The six-arm start: each arm drawn as its chain of links (base and two link ends,
    in units of its reach), and its roots those of ``stability.analyse``."""
    from flexsync import stability

    start = next(s for s in setup.bundled_starts() if s.key == "arms")
    document = json.loads(json.dumps(start.document))
    document["simulation"]["t_end"] = 2.0
    view = service.simulate(document, client="arms", seq=1)
    points = view["frames"]["points"]
    assert (len(points), len(points[0][0]), len(points[0][0][0])) == (6, 3, 2)
    run = setup.check(document)
    plant, q0 = run.scenario.plant, run.scenario.q1_0
    for i, frames in enumerate(points):  # at t = 0, by hand: link ends from the base
        (l1, l2), zero = plant.length[i], plant.zero_angle[i]
        a1, a2 = zero + q0[i, 0], zero + q0[i, 0] + q0[i, 1]
        elbow = np.array([l1 * np.cos(a1), l1 * np.sin(a1)])
        tip = elbow + [l2 * np.cos(a2), l2 * np.sin(a2)]
        want = np.array([[0.0, 0.0], elbow, tip]) / (l1 + l2)
        np.testing.assert_allclose(frames[0], want, atol=6e-5)  # sent to 4 decimals
    roots = service.roots(document, client="arms", seq=1)
    assert roots["rate"] == pytest.approx(stability.analyse(run.scenario).rate, rel=1e-12)


def test_export_data_is_a_result_file_that_reruns(service, tmp_path):
    document = _paper_document(simulation={"t_end": 2.0})
    data, name = service.export_data(document, "netcdf")
    assert name == "result.nc"
    path = tmp_path / name
    path.write_bytes(data)
    result = fs.load_result(path)
    shown = service.simulate(document)["final_disagreement"]
    assert float(metrics.disagreement(result)[-1]) == shown
    csv, name = service.export_data(document, "csv")
    assert name == "result.csv" and csv.splitlines()[0].startswith(b"t")


# ---------------------------------------------------------------------------
# the HTTP API, fuzzed


@pytest.fixture(scope="module")
def api():
    import uvicorn

    from flexsync.explore.server import create_app

    app = create_app(setup.open_start(None), Service())
    sock = launch.listen("127.0.0.1", None)
    server = uvicorn.Server(uvicorn.Config(app, log_level="critical"))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    base = f"http://127.0.0.1:{sock.getsockname()[1]}"
    for _ in range(200):
        if server.started:
            break
        threading.Event().wait(0.05)
    yield base
    server.should_exit = True
    thread.join(timeout=10)


def _request(base, path, body=None, *, raw=None, method=None, headers=None):
    data = raw if raw is not None else (None if body is None else json.dumps(body).encode())
    req = urllib.request.Request(
        base + path, data=data, method=method, headers={"content-type": "application/json",
                                                        **(headers or {})}
    )  # fmt: skip
    try:
        with urllib.request.urlopen(req, timeout=60) as res:
            return res.status, res.read()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read()
    except urllib.error.URLError as exc:  # the server answered and closed before the upload
        if isinstance(exc.reason, ConnectionError):
            return None, b""
        raise


def test_page_and_static_files_are_served_from_the_packages(api):
    status, page = _request(api, "/")
    assert status == 200 and b"/static/plotly.min.js" in page
    assert b"http" not in page.replace(b'content="width', b"")  # nothing from the internet
    status, script = _request(api, "/static/plotly.min.js")
    assert status == 200 and len(script) > 1_000_000
    status, _ = _request(api, "/static/app.js")
    assert status == 200


@pytest.mark.parametrize(
    "path",
    [
        "/static/../../../../etc/passwd",
        "/static/..%2F..%2F..%2F..%2Fetc%2Fpasswd",
        "/static/%2e%2e/setup.py",
        "/static/index.html/../../setup.py",
        "/static//etc/passwd",
        "/static/app.js%00.png",
        "/api/start?key=../../etc/passwd",
        "/api/start?key=/etc/passwd",
    ],
)
def test_no_path_reaches_the_file_system(api, path):
    status, body = _request(api, path)
    assert status in (400, 404)
    assert b"root:" not in body


def test_simulate_answers_with_the_page_data(api):
    status, body = _request(api, "/api/simulate", {"document": _paper_document(), "seq": 1})
    assert status == 200
    view = json.loads(body)
    assert view["ok"] and view["status"] == "success" and view["n_agents"] == 3


def test_invalid_document_names_the_field(api):
    document = _paper_document(controller={"proposition": 2, "kd1": "fast"})
    status, body = _request(api, "/api/simulate", {"document": document})
    assert status == 422
    issues = json.loads(body)["issues"]
    assert issues[0]["path"] == "controller.kd1" and '"fast"' in issues[0]["message"]


@pytest.mark.parametrize(
    ("raw", "status"),
    [
        (b"", 400),
        (b"not json", 400),
        (b"[1, 2]", 400),
        (b'{"documen": {}}', 400),
        (b'{"document": {}, "seq": -1}', 400),
        (b'{"document": {}, "seq": 1.5}', 400),
        (b'{"document": {}, "client": 5}', 400),
        (b'{"document": ' + b"[" * 100_000 + b"]" * 100_000 + b"}", 400),
        (b'{"document": "' + b"x" * 1_100_000 + b'"}', 413),
        (b'{"document": NaN}', 422),
        (b'{"document": {"delays": 1e999}}', 422),
        (b"\xff\xfe", 400),
    ],
)
def test_malformed_requests_are_refused(api, raw, status):
    paths = ["/api/simulate", "/api/roots"]
    if b"seq" not in raw and b"client" not in raw:  # the exports take neither
        paths += ["/api/export/scenario", "/api/export/csv"]
    for path in paths:
        got, _ = _request(api, path, raw=raw)
        # a body over the limit is refused from its length, before it is read: the client
        # may see the connection closed under its upload
        assert got == status or (status == 413 and got is None), path
    assert _request(api, "/api/status")[0] == 200


def test_only_json_bodies_are_read(api):
    """A form or text/plain post (what another site's page may send unasked) is refused
    before anything is read."""
    body = json.dumps({"document": _paper_document(), "seq": 1}).encode()
    for kind in ("text/plain", "application/x-www-form-urlencoded", "multipart/form-data"):
        status, answer = _request(api, "/api/simulate", raw=body, headers={"content-type": kind})
        assert status == 415 and b"application/json" in answer
    status, _ = _request(api, "/api/simulate", raw=body,
                         headers={"content-type": "application/json; charset=utf-8"})  # fmt: skip
    assert status == 200


def test_unknown_routes_and_methods(api):
    assert _request(api, "/api/nothing")[0] == 404
    assert _request(api, "/api/simulate", method="GET")[0] == 405
    assert _request(api, "/api/export/xlsx", {"document": {}})[0] == 400
    assert _request(api, "/api/start?key=nope")[0] == 400


_json = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**70), 2**70) | st.floats() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner,
                                                                 max_size=4),
    max_leaves=12,
)  # fmt: skip
_PATHS = [
    "delays", "controller", "controller.type", "controller.lam1", "controller.lam2",
    "controller.proposition", "network", "network.edges", "network.generator", "robots",
    "robots.plant", "robots.plant.inertia", "robots.n_agents", "initial", "initial.q1_0",
    "simulation", "simulation.t_end", "simulation.dt", "simulation.solver", "channels",
    "output", "name", "format_version",
]  # fmt: skip


_CLIENTS = itertools.count()


def _mutate(document: dict, path: str, value):
    node = document
    keys = path.split(".")
    for key in keys[:-1]:
        if not isinstance(node.get(key), dict):
            node[key] = {}
        node = node[key]
    node[keys[-1]] = value
    return document


@settings(
    max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(path=st.sampled_from(_PATHS), value=_json, route=st.sampled_from(["simulate", "roots"]))
def test_fuzzed_documents_never_break_the_server(api, path, value, route):
    document = _mutate(_paper_document(simulation={"t_end": 0.5}), path, value)
    try:
        raw = json.dumps({"document": document, "client": f"fuzz-{next(_CLIENTS)}"}).encode()
    except ValueError:
        return
    status, body = _request(api, f"/api/{route}", raw=raw)
    assert status in (200, 422), body[:300]
    answer = json.loads(body)
    if status == 422:
        assert answer["issues"] and all(isinstance(i["message"], str) for i in answer["issues"])


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(body=_json)
def test_fuzzed_bodies_never_break_the_server(api, body):
    status, _ = _request(api, "/api/simulate", raw=json.dumps(body).encode())
    assert status in (200, 400, 422)
    assert _request(api, "/api/status")[0] == 200


# ---------------------------------------------------------------------------
# launching and the command line


def test_a_host_other_than_loopback_warns():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert launch.check_host("127.0.0.1") == "127.0.0.1"
        assert launch.check_host("localhost") == "localhost"
        assert launch.check_host("::1") == "::1"
    with pytest.warns(UserWarning, match="not only on this machine"):
        launch.check_host("0.0.0.0")


def test_listen_takes_a_free_port_and_says_when_a_port_is_taken():
    sock = launch.listen("127.0.0.1", None)
    try:
        port = sock.getsockname()[1]
        assert port > 0
        with pytest.raises(OSError, match=f"cannot listen on 127.0.0.1 port {port}"):
            taken = launch.listen("127.0.0.1", port)
            taken.close()
    finally:
        sock.close()


def test_cli_missing_extra_is_a_clear_error(monkeypatch, capsys):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "uvicorn" else real(name, *a)
    )
    assert cli.main(["explore", "--no-browser"]) == cli.EXIT_INPUT
    err = capsys.readouterr().err
    assert "needs uvicorn" in err and 'pip install "flexsync[explore]"' in err


def test_cli_bad_file_and_port(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[controller]\nlam1 = -2\n")
    assert cli.main(["explore", str(bad), "--no-browser"]) == cli.EXIT_INPUT
    err = capsys.readouterr().err
    assert "bad.toml" in err and "controller.lam1" in err
    assert cli.main(["explore", "--port", "70000", "--no-browser"]) == cli.EXIT_INPUT
    assert "--port must be in 1..65535" in capsys.readouterr().err


def test_cli_help_lists_explore(capsys):
    with pytest.raises(SystemExit):
        cli.main(["explore", "--help"])
    out = capsys.readouterr().out
    assert "--no-browser" in out and "--host" in out and "--port" in out
