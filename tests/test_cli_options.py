"""The command-line options no other test reaches, and the numbers `reproduce` writes."""

from __future__ import annotations

import json
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure
from PIL import Image

import flexsync as fs
from flexsync import cli, files

EXAMPLES = Path(fs.__file__).parent / "examples"
PAPER = EXAMPLES / "paper.toml"
PEER = np.loadtxt(
    Path(__file__).parents[1] / "benchmarks" / "peers" / "paper_reference_q1.csv", delimiter=","
)


@pytest.fixture(scope="module")
def result_file(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("run")
    status = cli.main(["run", str(PAPER), "--out", str(out), "--quiet",
                       "--set", "simulation.t_end=2", "--set", "output.figures=[]"])  # fmt: skip
    assert status == 0
    return out / "result.nc"


def test_version(capsys):
    assert cli.main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == fs.__version__


def test_validate_resolved_prints_a_file_that_loads_to_the_same_scenario(capsys):
    assert cli.main(["validate", str(PAPER), "--resolved", "--set", "delays=0.3"]) == 0
    text = capsys.readouterr().out
    tomllib.loads(text)
    again, direct = files.loads(text), files.load(PAPER, overrides=["delays=0.3"])
    assert np.array_equal(again.scenario.delays, direct.scenario.delays)
    assert again.scenario.name == direct.scenario.name and again.simulation == direct.simulation


def test_schema_indent(capsys):
    cli.main(["schema", "--indent", "4"])
    four = capsys.readouterr().out
    cli.main(["schema"])
    two = capsys.readouterr().out
    assert json.loads(four) == json.loads(two)
    assert four.splitlines()[1].startswith(" " * 4 + '"') and two.splitlines()[1][2] == '"'


def test_plot_radians_labels_radians(result_file, tmp_path, monkeypatch):
    labels = []
    save = Figure.savefig

    def record(fig, *args, **kwargs):
        labels.extend(ax.get_ylabel() for ax in fig.axes)
        return save(fig, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", record)
    for flag, out in ((["--radians"], tmp_path / "rad"), ([], tmp_path / "deg")):
        labels.clear()
        args = ["plot", str(result_file), "--signals", "q1", "--out", str(out), *flag]
        assert cli.main(args) == 0
        assert any(("[rad]" if flag else "[deg]") in label for label in labels), labels


def test_animate_speed_sets_the_frame_count(result_file, tmp_path, capsys):
    frames = {}
    for speed in (1.0, 2.0):
        out = tmp_path / f"x{speed:g}.gif"
        args = ["animate", str(result_file), "--out", str(out), "--fps", "5", "--speed", f"{speed}"]
        assert cli.main(args) == 0
        with Image.open(out) as gif:
            frames[speed] = gif.n_frames
    # 2 s of simulation at 5 frames per second: 10 frames (and the first), then half
    assert frames[1.0] == pytest.approx(2 * frames[2.0], abs=1) and frames[1.0] >= 10


@pytest.mark.skipif(shutil.which("ffmpeg") is None, reason="MP4 needs ffmpeg, not installed")
def test_animate_writes_mp4_with_ffmpeg(result_file, tmp_path):
    out = tmp_path / "run.mp4"
    assert cli.main(["animate", str(result_file), "--out", str(out), "--fps", "5"]) == 0
    assert out.stat().st_size > 1000 and out.read_bytes()[4:8] == b"ftyp"


def test_stability_json_and_n_roots(tmp_path, capsys):
    args = ["stability", str(PAPER), "--delays", "0:0.5:0.5", "--no-gain-map", "--json",
            "--n-roots", "8", "--out", str(tmp_path)]  # fmt: skip
    assert cli.main(args) == 0
    report = json.loads(capsys.readouterr().out)["report"]
    assert len(report["roots"]) == len(report["kind"]) == 8
    # the decay fitted from a long simulation is 1.3932 1/s (docs/stability.md)
    assert report["rate_per_s"] == pytest.approx(1.3932, rel=1e-3)


def test_reproduce_dt_reaches_the_simulation(tmp_path):
    fine, coarse = tmp_path / "fine", tmp_path / "coarse"
    assert cli.main(["reproduce", "--out", str(fine), "--t-end", "4"]) == 0
    assert cli.main(["reproduce", "--out", str(coarse), "--t-end", "4", "--dt", "0.004"]) == 0
    a = json.loads((fine / "summary.json").read_text())["0.5"]["consensus_value_rad"][0]
    b = json.loads((coarse / "summary.json").read_text())["0.5"]["consensus_value_rad"][0]
    assert a != b and abs(a - b) < 1e-6  # RK4's error at 4 ms, not another experiment


def test_reproduce_summary_holds_the_papers_cases(tmp_path):
    assert cli.main(["reproduce", "--out", str(tmp_path)]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert list(summary) == ["0", "0.05", "0.5", "2.5"]
    for k, delay in enumerate(fs.PAPER_DELAYS):
        s = summary[f"{delay:g}"]
        assert s["status"] == "success" and s["t_end_s"] == 40.0
        assert s["initial_disagreement_rad"] == pytest.approx(0.4363 - 0.0873, abs=1e-12)
        peer = PEER[-1, 1 + 3 * k : 4 + 3 * k]
        if delay > 0:  # the independent peer (jitcdde at 1e-11), within 1.2e-10 rad
            assert abs(s["consensus_value_rad"][0] - peer.mean()) < 1e-9
        if delay == 2.5:  # not settled at 40 s: the peer's 0.0163953 rad is left
            assert abs(s["final_disagreement_rad"] - np.ptp(peer)) < 1e-9
            assert np.isnan(s["settling_time_2pct_s"])
        else:
            assert s["final_disagreement_rad"] < 1e-12
    # Without delay the law is Proposition 1 (b1 = 0), which the peer does not run:
    # regression values of this implementation (README).
    assert summary["0"]["consensus_value_rad"][0] == pytest.approx(0.2567290389, abs=1e-9)
    settled = [summary[k]["settling_time_2pct_s"] for k in ("0", "0.05", "0.5")]
    assert settled == pytest.approx([1.84, 3.37, 2.81], abs=0.01)
