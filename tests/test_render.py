"""Rendering: frames drawn incrementally (only what changed) are the frames of a fresh draw,
they change with the state, ``render_every`` thins the ``human`` frames, and a ``human``
window without a display says so."""

from __future__ import annotations

import warnings

import gymnasium
import matplotlib
import numpy as np
import pytest

from recon_env import ReconParallelEnv
from recon_env.eval import render as render_module

SHORT = {"episode_steps": 40}


def _frames_at(steps, **kw):
    env = ReconParallelEnv(learners=(), render_mode="rgb_array", **{**SHORT, **kw})
    env.reset(seed=0)
    out = {}
    for k in range(1, max(steps) + 1):
        env.step({})
        if k in steps:
            out[k] = env.render()
    env.close()
    return out


@pytest.mark.parametrize("kw", [{}, {"graph": "knearest", "knn_k": 2}, {"n_uav": 0, "d": ()}])
@pytest.mark.slow
def test_incremental_frames_equal_a_fresh_draw_and_change(kw):
    """Frame after frame on one canvas (background restored, artists updated) is pixel for
    pixel the frame a new renderer draws of the same state: nothing of an earlier frame is
    left; and the frames change as the team moves."""
    every = _frames_at(range(1, 13), **kw)
    fresh = _frames_at({12}, **kw)[12]
    assert every[12].shape == (480, 480, 3) and every[12].dtype == np.uint8
    np.testing.assert_array_equal(every[12], fresh)
    assert not np.array_equal(every[1], every[12])
    changed = [not np.array_equal(every[k], every[k + 1]) for k in range(1, 12)]
    assert all(changed)  # the title's step at least, every frame


def test_gym_view_frames_change():
    env = gymnasium.make("recon_env/UAVOrbit-v0", render_mode="rgb_array", **SHORT)
    env.reset(seed=0)
    a = env.render()
    for _ in range(5):
        env.step(env.action_space.sample() * 0)
    b = env.render()
    assert a.shape == b.shape == (480, 480, 3) and not np.array_equal(a, b)
    env.close()


@pytest.fixture
def headless(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(matplotlib, "get_backend", lambda *a, **k: "agg")


@pytest.mark.slow
def test_human_without_a_display_warns_once_and_still_draws(headless):
    env = ReconParallelEnv(learners=(), render_mode="human", **SHORT)
    env.reset(seed=0)
    with pytest.warns(UserWarning, match=r"no display.*neither DISPLAY nor WAYLAND_DISPLAY"):
        env.step({})
    canvas = env._renderer.fig.canvas
    first = np.asarray(canvas.buffer_rgba()).copy()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # once: not at every frame
        for _ in range(3):
            assert env.render() is None  # human mode returns no frame
            env.step({})
    assert env._renderer.frames == 7  # 4 steps and 3 render() calls
    assert not np.array_equal(first, np.asarray(canvas.buffer_rgba()))
    env.close()


def test_no_display_warning_names_the_backend_with_a_display_variable(monkeypatch):
    monkeypatch.setenv("DISPLAY", ":99")
    monkeypatch.setattr(matplotlib, "get_backend", lambda *a, **k: "agg")
    msg = render_module.display_problem()
    assert msg is not None and "'agg' is not interactive" in msg and "neither" not in msg
    for backend in ("TkAgg", "QtAgg", "module://my_backend"):
        monkeypatch.setattr(matplotlib, "get_backend", lambda *a, b=backend, **k: b)
        assert render_module.display_problem() is None, backend


@pytest.mark.slow
@pytest.mark.parametrize(("every", "drawn"), [(1, 40), (7, 6), (40, 1), (10**30, 1)])
def test_render_every_thins_the_human_frames(headless, every, drawn):
    """Every ``render_every``-th step is drawn, and the last one of the episode."""
    env = ReconParallelEnv(learners=(), render_mode="human", render_every=every, **SHORT)
    env.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for _ in range(40):
            env.step({})
    assert env._renderer.frames == drawn  # 7, 14, ..., 35 and 40
    env.close()


@pytest.mark.parametrize("every", [0, -1, 1.5, "2", True, None, np.float64(2.0)])
def test_render_every_is_validated(every):
    with pytest.raises(ValueError, match=r"^render_every: must be an int >= 1"):
        ReconParallelEnv(render_mode="human", render_every=every)


def test_closing_the_human_window_stops_the_drawing(headless):
    import matplotlib.pyplot as plt

    env = ReconParallelEnv(learners=(), render_mode="human", **SHORT)
    env.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env.step({})
        plt.close(env._renderer.fig)  # as the user closing the window
        for _ in range(3):
            env.step({})
    assert env._renderer.frames == 1
    env.close()
