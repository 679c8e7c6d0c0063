"""Result files that rerun themselves, the notebook display, and the references."""

from __future__ import annotations

import datetime
import json
from pathlib import Path

import matplotlib.figure
import numpy as np
import pytest
import xarray as xr

import flexsync as fs
from flexsync import cli, files
from flexsync.citations import REFERENCES, references
from flexsync.result import load_result

EXAMPLES = Path(fs.__file__).parent / "examples"
CUSTOM = Path(__file__).parents[1] / "examples" / "custom_controller.py"


def identical(a, b) -> None:
    """Every recorded array of two results, bit for bit."""
    assert a.recorded == b.recorded
    for name in ("t",) + a.recorded:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def rerun(path: Path, out: Path):
    """``flexsync run PATH --out OUT`` and the result it wrote."""
    assert cli.main(["run", str(path), "--out", str(out), "--quiet"]) == 0
    return load_result(out / "result.nc")


# ---------------------------------------------------------------------------
# Provenance and reruns


def test_a_python_result_file_keeps_its_scenario_settings_and_versions(tmp_path):
    sc = fs.paper_scenario(0.5)
    res = fs.simulate(sc, t_end=3.0, dt=5e-4, save_every=4)
    back = load_result(res.to_netcdf(tmp_path / "r.nc"))
    assert back.scenario == sc and back.scenario is not sc
    assert back.settings == res.settings
    assert back.settings["dt"] == 5e-4 and back.settings["save_every"] == 4
    attrs = back.attrs
    import numba

    assert attrs["flexsync_version"] == fs.__version__
    assert attrs["numba_version"] == numba.__version__
    assert attrs["numpy_version"] == np.__version__
    assert attrs["python_version"].count(".") == 2 and attrs["platform"]
    created = datetime.datetime.fromisoformat(attrs["created"])
    assert abs(datetime.datetime.now(datetime.UTC) - created).total_seconds() < 600
    assert back.stats["wall_s"] == res.stats["wall_s"] > 0
    assert "[paper]" in attrs["references"] and "[kutta1901]" in attrs["references"]
    identical(fs.simulate(back.scenario, **back.settings), res)
    identical(rerun(tmp_path / "r.nc", tmp_path / "again"), res)


def test_the_paper_file_reruns_bit_for_bit_from_its_result(tmp_path):
    first = rerun(EXAMPLES / "paper.toml", tmp_path / "a")
    second = rerun(tmp_path / "a" / "result.nc", tmp_path / "b")
    identical(first, second)
    assert first.scenario == second.scenario
    assert second.attrs["source_file"] == str(tmp_path / "a" / "result.nc")


def test_a_rerun_without_out_goes_beside_the_other_results(tmp_path, monkeypatch):
    first = rerun(EXAMPLES / "paper.toml", tmp_path / "paper")
    monkeypatch.chdir(tmp_path)
    assert cli.main(["run", str(tmp_path / "paper" / "result.nc"), "--quiet"]) == 0
    identical(first, load_result(tmp_path / "results" / "paper-rerun" / "result.nc"))


def test_a_lossy_channel_run_reruns_bit_for_bit(tmp_path):
    first = rerun(EXAMPLES / "lossy.toml", tmp_path / "a")
    assert first.scenario.channels is not None
    identical(first, rerun(tmp_path / "a" / "result.nc", tmp_path / "b"))


def test_an_arm_network_reruns_bit_for_bit(tmp_path):
    sc = fs.arm_scenario(model_error=0.2, lam1=1.5)
    res = fs.simulate(sc, t_end=0.5, dt=2.5e-4)
    res.to_netcdf(tmp_path / "arms.nc")
    again = rerun(tmp_path / "arms.nc", tmp_path / "b")
    assert again.scenario == sc
    identical(again, res)


def test_an_adaptive_run_keeps_its_tolerances(tmp_path):
    res = fs.simulate(fs.paper_scenario(0.5), t_end=2.0, solver="dp54", rtol=1e-8, atol=1e-9)
    back = load_result(res.to_netcdf(tmp_path / "r.nc"))
    assert (back.settings["rtol"], back.settings["atol"]) == (1e-8, 1e-9)
    assert "[dormand1980]" in back.attrs["references"]
    identical(rerun(tmp_path / "r.nc", tmp_path / "b"), res)


def test_a_sweep_member_reruns_bit_for_bit(tmp_path):
    from flexsync.sweeps import load_sweep

    plan = load_sweep(EXAMPLES / "monte-carlo.toml")
    member = plan.derive(3)
    res = member.simulate(t_end=2.0)
    res.to_netcdf(tmp_path / "member.nc")
    again = rerun(tmp_path / "member.nc", tmp_path / "b")
    assert again.scenario == member.scenario
    identical(again, res)


def test_a_custom_controller_is_named_and_its_rerun_refused_clearly(tmp_path, capsys):
    import runpy

    law = runpy.run_path(str(CUSTOM))["MyMotorPD"]
    sc = fs.paper_scenario(0.5).replace(controller=law())
    res = fs.simulate(sc, t_end=0.2, solver="rk4-reference")
    res.to_netcdf(tmp_path / "mine.nc")
    back = load_result(tmp_path / "mine.nc")
    assert back.scenario is None
    assert back.attrs["controller_class"] == "MyMotorPD"
    assert "scenario files describe" in back.attrs["scenario_error"]
    assert json.loads(back.attrs["simulation"])["solver"] == "rk4-reference"
    assert cli.main(["run", str(tmp_path / "mine.nc"), "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert "MyMotorPD" in err and "rerun it from Python" in err
    assert not (tmp_path / "b").exists()


def test_a_file_without_a_scenario_is_refused_with_the_reason(tmp_path, capsys):
    res = fs.simulate(fs.paper_scenario(0.5), t_end=0.2)
    ds = res.to_xarray()
    del ds.attrs["scenario"]
    ds.attrs["flexsync_version"] = "0.0.9"
    ds.to_netcdf(tmp_path / "old.nc", engine="netcdf4")
    assert load_result(tmp_path / "old.nc").scenario is None
    assert cli.main(["run", str(tmp_path / "old.nc"), "--out", str(tmp_path / "b")]) == 2
    assert "holds no scenario to rerun (written by flexsync 0.0.9" in capsys.readouterr().err


def test_scenario_equality_is_by_value():
    sc = fs.paper_scenario(0.5)
    assert sc == fs.paper_scenario(0.5)
    exact = sc.replace(model=None)  # the nominal model defaults to the plant
    assert exact == sc.replace(model=sc.plant) and exact != sc
    assert sc != sc.replace(name="other")
    assert sc != fs.paper_scenario(0.4)
    assert sc != sc.replace(controller=fs.proposition2(b1=0.6))
    with pytest.raises(TypeError, match="unhashable"):
        hash(sc)


def test_a_loaded_file_reads_back_its_scenario_text_as_written():
    run = files.load(EXAMPLES / "paper.toml", overrides=["simulation.t_end=0.3"])
    res = run.simulate(record=("q1", "u"))
    doc = files.loads(res.attrs["scenario"]).to_document()
    assert doc["output"]["record"] == ["q1", "u"]
    assert files.loads(res.attrs["scenario"]).simulation == {
        k: v for k, v in res.settings.items() if v is not None
    }


# ---------------------------------------------------------------------------
# The notebook


@pytest.fixture(scope="module")
def paper_result():
    return fs.simulate(fs.paper_scenario(0.5), t_end=10.0)


def test_result_plot_gives_the_standard_figures(paper_result):
    fig = paper_result.plot()
    assert isinstance(fig, matplotlib.figure.Figure) and len(fig.axes) == 4
    fig = paper_result.plot("e1")
    assert len(fig.axes[0].lines) == 3 and "consensus error" in fig.axes[0].get_ylabel()
    assert "[deg]" in paper_result.plot("q1").axes[0].get_ylabel()
    assert "[rad]" in paper_result.plot("q1", degrees=False).axes[0].get_ylabel()
    with pytest.raises(ValueError, match="kind must be 'standard' or one of"):
        paper_result.plot("nothing")
    short = fs.simulate(fs.paper_scenario(0.5), t_end=1.0, record=("q1",))
    with pytest.raises(ValueError, match="the .standard. figure needs e1"):
        short.plot()


def test_result_summary_is_a_series_of_the_metrics(paper_result):
    s = paper_result.summary()
    assert s.name == "paper, delay 0.5 s"
    assert s["status"] == "success"
    assert s["settling_time_2pct_s"] == fs.metrics.settling_time(paper_result)
    assert s["final_disagreement_rad"] == fs.metrics.disagreement(paper_result)[-1]


def test_result_displays_itself_in_html(paper_result):
    html = paper_result._repr_html_()
    for text in ("paper, delay 0.5 s", "success", "3 x 1 joint(s)", "0.5 s on 3 channels",
                 "final disagreement", f"{fs.metrics.settling_time(paper_result):.4g} s",
                 "<svg"):  # fmt: skip
        assert text in html, text


def test_the_glance_of_a_large_result_is_decimated():
    sc = fs.ring_scenario(200, delay=0.1)
    res = fs.simulate(sc, t_end=5.0, dt=1e-3, record=("q1",))
    fig = res._glance()
    left, right = fig.axes
    assert len(left.lines) == 20
    assert all(line.get_xdata().size <= 2 * 400 for line in left.lines + right.lines)
    assert "not settled" in res._repr_html_() or "s</td>" in res._repr_html_()


def test_a_stability_report_plots_summarises_and_displays_itself():
    from flexsync.stability import analyse

    rep = analyse(fs.paper_scenario(0.5))
    s = rep.summary()
    assert s["rate_per_s"] == rep.rate and s["stable"] is True
    assert s["dominant_root"] == rep.dominant_root
    fig = rep.plot()
    assert fig.axes[0].get_xlabel().startswith("Re")
    html = rep._repr_html_()
    assert f"{rep.rate:.6g} 1/s" in html and "<svg" in html and "hidden" in html


# ---------------------------------------------------------------------------
# References


def test_references_follow_the_controller_and_the_solver():
    keys = list(references("MotorPD", "ros34pw2"))
    assert keys == ["flexsync", "spong1987", "tomei1991", "rang2005"]
    assert list(references("RigidConsensus", "bs32"))[2:] == ["nuno2011", "bogacki1989"]
    assert set(references()) == set(REFERENCES)
    assert fs.__version__ in references()["flexsync"]
    with pytest.raises(ValueError, match="solver must be one of"):
        references(solver="euler")


def test_cite_prints_a_results_references_and_the_cli_too(tmp_path, capsys, paper_result):
    text = fs.cite(paper_result)
    assert capsys.readouterr().out.strip() == text
    assert text.splitlines()[0].startswith("[flexsync] flexsync " + fs.__version__)
    assert "[paper]" in text and "[kutta1901]" in text and "[tomei1991]" not in text
    paper_result.to_netcdf(tmp_path / "r.nc")
    assert cli.main(["info", str(tmp_path / "r.nc"), "--cite"]) == 0
    assert capsys.readouterr().out.strip() == text
    assert cli.main(["info", "--cite"]) == 0
    assert "[rang2005]" in capsys.readouterr().out
    assert cli.main(["info"]) == 2


def test_info_names_versions_and_time(tmp_path, capsys, paper_result):
    paper_result.to_netcdf(tmp_path / "r.nc")
    assert cli.main(["info", str(tmp_path / "r.nc"), "--json"]) == 0
    meta = json.loads(capsys.readouterr().out)
    assert meta["versions"]["numpy"] == np.__version__
    assert meta["created"] and meta["platform"]
    assert cli.main(["info", str(tmp_path / "r.nc"), "--scenario"]) == 0
    assert files.loads(capsys.readouterr().out).scenario == paper_result.scenario


def test_xarray_dataset_carries_the_provenance(paper_result):
    ds = paper_result.to_xarray()
    assert isinstance(ds, xr.Dataset)
    assert files.loads(ds.attrs["scenario"]).scenario == paper_result.scenario
    assert json.loads(ds.attrs["simulation"]) == paper_result.settings
