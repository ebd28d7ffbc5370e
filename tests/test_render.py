"""Tests of envs/render.py (matplotlib always; MuJoCo offscreen where GL exists)."""

from __future__ import annotations

import numpy as np

from envs import scene as S
from envs.pouring import PouringEnv
from envs.render import pitcher_pose_from_qpos, plot_states, render_frames


def _recorded():
    env = PouringEnv("1d", "cpu", n_particles=4, duration=0.2)
    th = np.linspace(0.0, 0.5, env.n_steps)[None, :, None]
    return env, env.rollout(np.array([[1.0]]), th, record_every=5)


def test_plot_states_writes_png(tmp_path):
    _, res = _recorded()
    path = tmp_path / "pour.png"
    fig = plot_states(res.qpos[0], res.record_times, n_active=4, path=path)
    assert path.exists() and path.stat().st_size > 1000
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(fig.axes) == res.qpos.shape[1]
    pos, _ = pitcher_pose_from_qpos(S.HOME_QPOS, 0.5)
    assert np.abs(pos - S.PITCHER_HOME_POS).max() < 1e-5


def test_render_frames_or_skip():
    env, res = _recorded()
    frames = render_frames(env.model, res.qpos[0][:2], width=64, height=48)
    if frames is None:  # no OpenGL here: graceful
        return
    assert frames.shape == (2, 48, 64, 3) and frames.dtype == np.uint8
