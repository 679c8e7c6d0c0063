"""flexsync explore in a real browser: headless Chromium (Debian's) driven by Playwright.

The test starts ``flexsync explore --no-browser`` as a user would, loads the page, moves
the delay slider, waits for the redraw, checks that the numbers the page shows equal
``fs.simulate`` and ``flexsync.stability`` for the same scenario, measures the latency
from the input event to the redrawn plots, exports the scenario and runs it with
``flexsync run``, shows a validation message next to its field, and saves screenshots.

Without Playwright or /usr/bin/chromium it is skipped, except in CI (``CI`` set), where
``.ci/run`` installs both and a skip would hide a broken explorer.
"""

import json
import os
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

import pytest

CHROMIUM = Path("/usr/bin/chromium")
# Without the background-networking flags Chromium waits on refused connections.
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]  # fmt: skip
#: The latency budgets of issue 22 from the input event to the redrawn simulation plots
#: [ms]: the paper experiment and the ring of 100. Measured on the two-core machine
#: without a GPU: 120-146 ms and 408-521 ms quiet, 148-172 ms for the paper with the
#: other core busy (docs/explore.md), so the assertions allow 3x and 2x the budgets:
#: they catch a page that stops being live, not the last tens of milliseconds.
PAPER_BUDGET_MS, RING_BUDGET_MS = 150, 1000


def _require():
    missing = []
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        missing.append("the playwright package")
    if not CHROMIUM.exists():
        missing.append(str(CHROMIUM))
    from flexsync import explore

    try:
        explore.require()
    except explore.MissingExtra as exc:
        missing.append(str(exc))
    if missing:
        message = "browser test needs " + "; ".join(missing)
        if os.environ.get("CI"):
            pytest.fail(message + " (CI must install them: see .ci/run)")
        pytest.skip(message)


@pytest.fixture(scope="module")
def server():
    """``flexsync explore --no-browser`` on a free port; its URL."""
    _require()
    proc = subprocess.Popen(
        [sys.executable, "-m", "flexsync.cli", "explore", "--no-browser"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    line = proc.stdout.readline()
    match = re.search(r"http://127\.0\.0\.1:\d+/", line)
    if match is None:
        proc.kill()
        pytest.fail(f"explore did not announce its URL: {line!r} {proc.stdout.read()}")
    yield match.group(0)
    proc.terminate()
    proc.wait(timeout=10)


@pytest.fixture(scope="module")
def page(server, tmp_path_factory):
    from playwright.sync_api import sync_playwright

    profile = tmp_path_factory.mktemp("chromium-profile")
    with sync_playwright() as p:
        context = p.chromium.launch_persistent_context(
            str(profile),
            executable_path=str(CHROMIUM),
            args=CHROMIUM_ARGS,
            headless=True,
            viewport={"width": 1500, "height": 1180},
            accept_downloads=True,
        )
        pg = context.new_page()
        errors = []
        pg.on("pageerror", lambda exc: errors.append(str(exc)))
        pg.goto(server)
        # the first load may compile the kernels (first run on this machine)
        _wait_settled(pg, timeout=180_000)
        pg.errors = errors
        yield pg
        context.close()


def _wait_settled(pg, timeout=60_000):
    """Until the page drew the simulation and the roots of its newest change."""
    pg.wait_for_function(
        "() => { const s = window.explore; return s && s.seq > 0 && s.drawnSeq === s.seq"
        " && s.rootsSeq === s.seq; }",
        timeout=timeout,
    )


def _value(pg, selector) -> float:
    return float(pg.locator(selector).get_attribute("data-value"))


def _screenshot(pg, tmp_path, name):
    path = tmp_path / name
    pg.screenshot(path=str(path))
    keep = os.environ.get("FLEXSYNC_SCREENSHOTS")  # a folder to keep them in
    if keep:
        Path(keep).mkdir(parents=True, exist_ok=True)
        pg.screenshot(path=str(Path(keep, name)))
    return path


def _latencies(pg, since: int) -> list[dict]:
    return [e for e in pg.evaluate("window.explore.latencies") if e["seq"] > since]


def test_slider_redraws_the_numbers_of_simulate_and_stability(page, tmp_path):
    import flexsync as fs
    from flexsync import metrics, stability

    slider = page.locator("#delay")
    slider.fill("1.25")  # sets the value and fires the input event, as a drag does
    _wait_settled(page)
    from flexsync.explore import setup

    scenario = fs.paper_scenario(1.25)
    settings = setup.check(setup.open_start(None).document).simulation  # dp54 at 1e-10
    result = fs.simulate(scenario, **settings)
    final = float(metrics.disagreement(result)[-1])
    rate = stability.analyse(scenario).rate
    # the same scenario, the same code, the same machine: the same bits
    assert _value(page, "#final-disagreement") == final
    assert _value(page, "#certified-rate") == pytest.approx(rate, rel=1e-12)
    shown = page.locator("#final-disagreement").inner_text()
    assert float(shown.split()[0]) == pytest.approx(final, rel=5e-4)
    assert float(page.locator("#certified-rate").inner_text().split()[0]) == pytest.approx(
        rate, rel=5e-4
    )
    assert page.locator("#delay-value").input_value() == "1.25"
    _screenshot(page, tmp_path, "explore.png")
    assert page.errors == []


def test_latency_from_input_event_to_redraw(page, tmp_path):
    """Arrow keys on the slider: real input events, each a new simulation."""
    page.locator("#delay").fill("0.5")
    _wait_settled(page)
    before = page.evaluate("window.explore.seq")
    page.locator("#delay").focus()
    for _ in range(8):
        page.keyboard.press("ArrowRight")
        _wait_settled(page)
    paper = _latencies(page, before)
    assert len(paper) == 8
    assert page.locator("#delay-value").input_value() == "0.58"
    sim_ms = statistics.median(e["sim_ms"] for e in paper)
    roots_ms = statistics.median(e["roots_ms"] for e in paper)

    page.select_option("#start", "ring100")
    _wait_settled(page, timeout=120_000)
    before = page.evaluate("window.explore.seq")
    page.locator("#delay").fill("0.6")
    _wait_settled(page, timeout=120_000)
    ring = _latencies(page, before)
    _screenshot(page, tmp_path, "explore-ring100.png")
    report = {
        "paper_sim_ms_median": sim_ms,
        "paper_roots_ms_median": roots_ms,
        "paper_server_sim_ms_median": statistics.median(e["server_sim_ms"] for e in paper),
        "paper_received_ms_median": statistics.median(e["received_ms"] for e in paper),
        "ring100_sim_ms": ring[-1]["sim_ms"],
        "ring100_roots_ms": ring[-1]["roots_ms"],
        "ring100_server_sim_ms": ring[-1]["server_sim_ms"],
    }
    print("explore latencies [ms]:", json.dumps(report))
    assert sim_ms < 3 * PAPER_BUDGET_MS, report
    assert ring[-1]["sim_ms"] < 2 * RING_BUDGET_MS, report
    page.select_option("#start", "paper")
    _wait_settled(page)


def test_newer_change_supersedes_older(page):
    """Changes faster than the runs: the page ends on the newest, drawn once settled."""
    slider = page.locator("#delay")
    for value in ("0.9", "1.0", "1.1", "1.2"):
        slider.fill(value)
    _wait_settled(page)
    assert page.evaluate("window.explore.sim.name").startswith("paper")
    graph_delays = page.evaluate("window.explore.sim.graph.delays")
    assert graph_delays == [1.2, 1.2, 1.2]


def test_export_scenario_runs_to_the_same_numbers(page, tmp_path):
    import flexsync as fs
    from flexsync import cli, metrics

    page.locator("#delay").fill("0.8")
    page.locator("input[data-path='controller.lam1']").fill("2")
    _wait_settled(page)
    shown = _value(page, "#final-disagreement")
    with page.expect_download() as download:
        page.click("#export-scenario")
    path = tmp_path / "scenario.toml"
    download.value.save_as(str(path))
    out = tmp_path / "run"
    assert cli.main(["run", str(path), "--out", str(out), "--quiet"]) == 0
    result = fs.load_result(out / "result.nc")
    assert float(metrics.disagreement(result)[-1]) == shown
    summary = json.loads((out / "summary.json").read_text())
    assert summary["final_disagreement_rad"] == shown
    assert result.scenario is None or result.scenario.delays.tolist() == [0.8] * 3
    page.locator("input[data-path='controller.lam1']").fill("1.5")
    _wait_settled(page)


def test_bad_input_is_shown_next_to_its_field(page, tmp_path):
    from flexsync import files

    field = page.locator("input[data-path='controller.kd1']")
    field.fill("-1")
    msg = page.locator(".field.invalid .msg")
    msg.wait_for(timeout=10_000)
    document = json.loads(json.dumps(page.evaluate("window.explore.doc")))
    with pytest.raises(files.ScenarioFileError) as err:
        files.from_document(document)
    expected = err.value.issues[0]
    assert expected.path == "controller.kd1"
    assert msg.inner_text() == f"{expected.path}: {expected.message}"
    assert page.locator("#status").get_attribute("data-state") == "invalid"
    _screenshot(page, tmp_path, "explore-invalid.png")
    field.fill("0.25")
    _wait_settled(page)
    assert page.locator(".field.invalid").count() == 0


def test_controls_switch_law_network_and_pin_b(page, tmp_path):
    page.click("#pin")
    page.select_option("#controller", "pd")
    _wait_settled(page)
    assert page.evaluate("window.explore.doc.controller.type") == "pd"
    traces = page.evaluate("document.getElementById('plot-disagreement').data.map(t => t.name)")
    assert any(name.startswith("B: paper P2") for name in traces)
    _screenshot(page, tmp_path, "explore-ab.png")
    page.select_option("#network", "complete")
    _wait_settled(page)
    assert len(page.evaluate("window.explore.sim.graph.senders")) == 6
    page.select_option("#controller", "paper2")
    page.select_option("#network", "cycle")
    _wait_settled(page)
    start = time.monotonic()
    page.click("#play")
    page.wait_for_function("window.explore.frame > 0", timeout=10_000)
    page.click("#play")
    assert time.monotonic() - start < 10
    assert page.errors == []


def test_per_channel_delays_and_channel_kinds(page):
    page.locator("#delay").fill("0.5")
    page.check("input[name=delay-mode][value=edge]")
    _wait_settled(page)
    rows = page.locator("#delay-edges input")
    assert rows.count() == 3
    rows.nth(1).fill("2")
    _wait_settled(page)
    assert sorted(page.evaluate("window.explore.sim.graph.delays")) == [0.5, 0.5, 2.0]
    page.check("input[name=delay-mode][value=all]")
    _wait_settled(page)
    assert page.evaluate("window.explore.doc.delays") == 2.0  # the largest
    page.select_option("#channels", "sampled")
    _wait_settled(page)
    assert page.evaluate("window.explore.sim.graph.channels") == ["Sampled"] * 3
    assert "constant delays only" in page.locator("#rate-sub").inner_text()
    assert page.locator("#delay-all").is_hidden()
    page.select_option("#channels", "constant")
    _wait_settled(page)
    assert page.evaluate("window.explore.doc.delays") == 2.0
    assert page.locator("#certified-rate").get_attribute("data-value") is not None
    assert page.errors == []
