"""Tests of envs/render.py (matplotlib always; MuJoCo offscreen where GL exists)."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from envs import scene
from envs.pouring import PouringEnv
from envs.render import gl_backend, pitcher_pose_from_qpos, plot_states, render_frames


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
    pos, _ = pitcher_pose_from_qpos(scene.HOME_QPOS, 0.5)
    assert np.abs(pos - scene.PITCHER_HOME_POS).max() < 1e-5


#: MuJoCo's own ``mujoco.Renderer`` in a fresh process with MUJOCO_GL set (it reads the
#: variable at import), same free camera as ``render_frames``: the reference frames.
_REFERENCE = """
import sys, numpy as np, mujoco
xml, states, out = sys.argv[1:4]
m = mujoco.MjModel.from_xml_path(xml)
d = mujoco.MjData(m)
cam = mujoco.MjvCamera()
cam.lookat[:] = [float(v) for v in sys.argv[4:7]]
cam.distance, cam.azimuth, cam.elevation = 0.6, 0.0, -15.0
r = mujoco.Renderer(m, height=48, width=64)
frames = []
for q in np.load(states):
    d.qpos[:] = q
    mujoco.mj_forward(m, d)
    r.update_scene(d, camera=cam)
    frames.append(r.render().copy())
np.save(out, np.stack(frames))
"""


def _reference_frames(tmp_path, xml: str, qpos: np.ndarray, backend: str):
    """Frames from ``mujoco.Renderer`` under MUJOCO_GL=backend, or None if it fails."""
    (tmp_path / "scene.xml").write_text(xml)
    np.save(tmp_path / "states.npy", qpos)
    out = tmp_path / f"frames_{backend}.npy"
    lookat = [scene.MUG_POS[0], -0.02, 0.1]
    cmd = [sys.executable, "-c", _REFERENCE, str(tmp_path / "scene.xml")]
    cmd += [str(tmp_path / "states.npy"), str(out), *map(str, lookat)]
    env = {k: v for k, v in os.environ.items() if k != "PYOPENGL_PLATFORM"}
    env["MUJOCO_GL"] = backend
    run = subprocess.run(cmd, env=env, capture_output=True, timeout=120)
    return np.load(out) if run.returncode == 0 and out.exists() else None


def test_render_frames_match_mujoco_renderer(tmp_path):
    """Offscreen frames of an upright and a tilted pitcher: right shape, not blank,
    different from each other, and equal to MuJoCo's ``Renderer`` under the same OpenGL
    backend. Skips only where neither EGL nor OSMesa (nor MUJOCO_GL's choice) works."""
    env, res = _recorded()
    qpos = res.qpos[0][[0, -1]]
    backend = gl_backend()
    frames = render_frames(env.model, qpos, width=64, height=48)
    ref = _reference_frames(tmp_path, env.xml, qpos, backend)
    if frames is None:
        assert ref is None, f"render_frames made no {backend} context, mujoco.Renderer did"
        others = [b for b in ("egl", "osmesa") if b != backend]
        works = [b for b in others if _reference_frames(tmp_path, env.xml, qpos, b) is not None]
        pytest.skip(f"no {backend} OpenGL context here; working: {works or 'none'}")
    assert frames.shape == (2, 48, 64, 3) and frames.dtype == np.uint8
    assert min(f.std() for f in frames) > 5.0  # not blank
    assert np.abs(frames[0].astype(int) - frames[1]).max() > 50  # the pitcher moved
    assert ref is not None, f"mujoco.Renderer failed under MUJOCO_GL={backend}"
    np.testing.assert_array_equal(frames, ref)
