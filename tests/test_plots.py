"""Figures checked by their properties: units in the labels, one curve per robot and
joint, legends inside the figure."""

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import pytest  # noqa: E402

import flexsync as fs  # noqa: E402
from flexsync import plots  # noqa: E402


@pytest.fixture(scope="module")
def paper_run():
    return fs.simulate(fs.paper_scenario(0.5), t_end=4.0, save_every=10)


def inside(fig, artist) -> bool:
    fig.canvas.draw()
    box = artist.get_window_extent(fig.canvas.get_renderer())
    width, height = fig.canvas.get_width_height()
    return box.x0 >= 0 and box.y0 >= 0 and box.x1 <= width and box.y1 <= height


@pytest.mark.parametrize("name", sorted(plots.SIGNALS))
def test_each_signal_has_its_unit_and_a_curve_per_robot(paper_run, name):
    fig, ax = plt.subplots()
    plots.plot_signal(paper_run, name, ax)
    unit = plots.SIGNALS[name][1]
    assert f"[{unit}]" in ax.get_ylabel() and "[s]" in ax.get_xlabel()
    lines = ax.get_lines()
    assert len(lines) == paper_run.q1.shape[1] * paper_run.q1.shape[2]
    assert [line.get_label() for line in lines] == ["robot 1", "robot 2", "robot 3"]
    assert len({line.get_color() for line in lines}) == len(lines)  # no shared style
    plt.close(fig)


def test_panels_have_a_legend_inside_the_figure(paper_run):
    fig = plots.panels([(paper_run, "q1", "a"), (paper_run, "e1", "b")], degrees=True)
    legend = fig.axes[0].get_legend()
    assert legend is not None and len(legend.get_texts()) == 3 and inside(fig, legend)
    plt.close(fig)


def test_degrees_where_asked(paper_run):
    fig, ax = plt.subplots()
    plots.plot_signal(paper_run, "q1", ax, degrees=True)
    assert "[deg]" in ax.get_ylabel()
    lines = ax.get_lines()
    assert lines[0].get_ydata()[0] == pytest.approx(25.0, abs=0.01)  # 0.4363 rad
    plt.close(fig)


def test_standard_figure_labels_every_axis_with_a_unit(paper_run):
    fig = plots.standard_figure(paper_run)
    for ax in fig.axes:
        assert "[" in ax.get_ylabel() and "]" in ax.get_ylabel(), ax.get_ylabel()
    legends = [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
    assert legends and all(inside(fig, legend) for legend in legends)
    plt.close(fig)


def test_many_robots_share_a_colour_map_not_a_legend():
    """Twelve robots: no legend spilling below the axes, no colour used twice (robot 1
    and robot 11 were both blue), a colour bar instead."""
    res = fs.simulate(fs.ring_scenario(12, delay=0.5, seed=0), t_end=1.0, save_every=10)
    fig = plots.panels([(res, "q1", "ring")])
    ax = fig.axes[0]
    colours = [tuple(line.get_color()) for line in ax.get_lines()]
    assert len(colours) == 12 and len(set(colours)) == 12
    assert ax.get_legend() is None
    assert any(other.get_ylabel() == "robot" for other in fig.axes[1:])  # the colour bar
    plt.close(fig)


def test_joints_of_one_robot_differ_in_line_style():
    res = fs.simulate(fs.arm_scenario(model_error=0.2, lam1=1.5), t_end=0.2, save_every=20)
    fig, ax = plt.subplots()
    plots.plot_signal(res, "q1", ax)
    styles = {(line.get_color(), line.get_linestyle()) for line in ax.get_lines()}
    assert len(styles) == len(ax.get_lines()) == res.n_agents * 2
    plt.close(fig)


def test_one_unit_per_quantity(paper_run):
    """Angles may be drawn in degrees (as the paper's Figures 2 and 4); the consensus and
    tracking errors stay in radians in every figure (fig_e1 showed degrees where the
    standard figure showed radians)."""
    for name, unit in (("q1", "[deg]"), ("q2", "[deg]"), ("e1", "[rad]"), ("tracking", "[rad]")):
        fig, ax = plt.subplots()
        plots.plot_signal(paper_run, name, ax, degrees=True)
        assert unit in ax.get_ylabel(), (name, ax.get_ylabel())
        plt.close(fig)
    fig = plots.standard_figure(paper_run, degrees=True)
    assert "[rad]" in fig.axes[1].get_ylabel()  # e1 there as in fig_e1
    plt.close(fig)
