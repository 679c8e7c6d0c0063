"""Animations: geometry of the drawn chains, frame choice, and the written file."""

import numpy as np
import pytest
from PIL import Image

import flexsync as fs
from flexsync import animation


def test_chain_points_of_a_two_link_arm_by_hand():
    q = np.array([[[0.3, -0.8]]])  # (T, N, n)
    lengths = np.array([[0.5, 0.4]])
    pts = animation.chain_points(q, lengths, np.array([-np.pi / 2]))
    th1, th2 = -np.pi / 2 + 0.3, -np.pi / 2 + 0.3 - 0.8
    elbow = 0.5 * np.array([np.cos(th1), np.sin(th1)])
    tip = elbow + 0.4 * np.array([np.cos(th2), np.sin(th2)])
    assert pts.shape == (1, 1, 3, 2)
    np.testing.assert_allclose(pts[0, 0], [[0, 0], elbow, tip], atol=1e-15)


def test_pendulum_hangs_down_at_zero_and_link_lengths_are_kept():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(5, 4, 3))
    lengths = rng.uniform(0.2, 1.0, size=(4, 3))
    pts = animation.chain_points(q, lengths, rng.uniform(-3, 3, size=4))
    seg = np.linalg.norm(np.diff(pts, axis=2), axis=-1)
    np.testing.assert_allclose(seg, np.broadcast_to(lengths, seg.shape), rtol=1e-14)
    down = animation.chain_points(np.zeros((1, 1, 1)), np.ones((1, 1)), np.array([-np.pi / 2]))
    np.testing.assert_allclose(down[0, 0, 1], [0.0, -1.0], atol=1e-15)


def test_frame_indices_follow_video_time():
    t = np.arange(0.0, 10.0 + 1e-9, 0.01)
    idx = animation.frame_indices(t, fps=10, speed=2.0)  # a frame every 0.2 s of simulation
    np.testing.assert_allclose(t[idx], np.arange(0.0, 10.0 + 1e-9, 0.2), atol=1e-9)
    assert np.all(np.diff(idx) > 0)
    with pytest.raises(ValueError, match="fps must be > 0"):
        animation.frame_indices(t, fps=0, speed=1.0)


@pytest.fixture(scope="module")
def paper_run():
    return fs.simulate(fs.paper_scenario(0.5), t_end=1.0, dt=1e-3, save_every=20)


def test_gif_of_the_paper_network(paper_run, tmp_path):
    calls = []
    path = animation.animate(paper_run, tmp_path / "run.gif", fps=10, speed=1.0,
                             progress=lambda done, total: calls.append((done, total)))  # fmt: skip
    with Image.open(path) as im:
        assert im.n_frames == 11  # t = 0, 0.1, ..., 1.0 s
    assert calls[-1] == (11, 11) and len(calls) >= 11  # one report per frame drawn
    assert [p.name for p in tmp_path.iterdir()] == ["run.gif"]  # no temporary file left


def test_animation_refuses_what_it_cannot_draw(paper_run, tmp_path):
    with pytest.raises(ValueError, match=r"\.gif or \.mp4"):
        animation.animate(paper_run, tmp_path / "run.avi")
    two = fs.Robots.from_values(
        n_agents=3, n_joints=2, inertia=0.05, gravity=1.0, motor_inertia=0.005, stiffness=40.0
    )
    sc = fs.paper_scenario(0.5).replace(plant=two, model=two)
    res = fs.simulate(sc, t_end=0.01, dt=1e-3)
    with pytest.raises(ValueError, match="2 decoupled joints"):
        animation.animate(res, tmp_path / "b.gif")
    arms = fs.simulate(fs.arm_scenario(), t_end=0.01, dt=1e-3, solver="rk4-reference")
    with pytest.raises(ValueError, match="agents, joints"):
        animation.animate(arms, tmp_path / "a.gif", plant=fs.two_link_arm(n_agents=2))
    assert not list(tmp_path.iterdir())


def test_gif_of_arms_uses_their_geometry(tmp_path):
    sc = fs.arm_scenario()
    res = fs.simulate(sc, t_end=0.05, dt=1e-3, solver="rk4-reference", save_every=10)
    path = animation.animate(res, tmp_path / "arms.gif", fps=100, speed=1.0)
    with Image.open(path) as im:
        assert im.n_frames == 6
