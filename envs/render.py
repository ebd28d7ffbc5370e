"""Look at a pour: matplotlib side views of recorded states, MuJoCo offscreen frames.

``plot_states`` draws particle positions in the (y, z) plane (the pour goes towards -y)
with the mug and the pitcher outlines, one panel per recorded time, and writes a PNG.
``render_frames`` renders recorded states with MuJoCo's offscreen renderer (``mjr_render``
into the offscreen framebuffer) in an OpenGL context of ``gl_backend()``: ``MUJOCO_GL`` if
set (``egl``, ``osmesa``, ``glfw``, ...), else EGL on a Linux machine without a display
(MuJoCo itself would pick GLFW, which fails there and leaves the process unable to try
EGL), else MuJoCo's default. It returns None where no context can be made.

Recorded states come from ``PouringEnv.rollout(..., record_every=k)``: ``result.qpos``
(B, R, nq) at ``result.record_times``.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import jax.numpy as jnp
import numpy as np
from numpy.typing import ArrayLike

from envs import kinematics, particles, scene

if TYPE_CHECKING:
    import mujoco
    from matplotlib.figure import Figure


def pitcher_pose_from_qpos(
    arm_qpos: ArrayLike, grasp_height: float
) -> tuple[np.ndarray, np.ndarray]:
    """Pitcher frame (pos (3,), mat (3, 3)) of an arm configuration (7,)."""
    p, r = kinematics.fk_tcp(jnp.asarray(arm_qpos, jnp.float32))
    off, r_pt = kinematics.pitcher_in_tcp(grasp_height)
    return np.asarray(p + r @ off, float), np.asarray(r @ r_pt, float)


def _pitcher_outline(pos, mat):
    """(k, 2) (y, z) polyline of the pitcher's section through its axis (walls + bottom)."""
    ri = scene.PITCHER_INNER_RADIUS
    h = scene.PITCHER_HEIGHT
    notch = h - scene.SPOUT_NOTCH_DEPTH
    lip = np.asarray(scene.POUR_EDGE_IN_PITCHER)
    # local (x, z) points: back wall top -> bottom -> spout wall -> spout lip
    pts = np.array([[-ri, 0, h], [-ri, 0, 0], [ri, 0, 0], [ri, 0, notch], [lip[0], 0, lip[2]]])
    world = pts @ mat.T + pos
    return world[:, 1:]


def _mug_outline():
    y0 = scene.MUG_POS[1]
    r = scene.MUG_INNER_RADIUS
    return np.array(
        [
            [y0 - r, scene.MUG_RIM_Z],
            [y0 - r, scene.MUG_FLOOR_Z],
            [y0 + r, scene.MUG_FLOOR_Z],
            [y0 + r, scene.MUG_RIM_Z],
        ]
    )


def plot_states(
    qpos: ArrayLike,
    times: np.ndarray | None = None,
    *,
    n_active: int | None = None,
    grasp_height: float = 0.5,
    path: str | Path | None = None,
    max_panels: int = 8,
) -> Figure:
    """Side views (y, z) of recorded states of one environment.

    Args:
      qpos: (R, nq) recorded states (arm joints, then particle positions).
      times: (R,) seconds, for the panel titles.
      n_active: particles in play (default: all); parked ones are not drawn.
      grasp_height: of the environment (places the pitcher outline).
      path: write the figure there as PNG (None: only return it).
      max_panels: at most this many evenly spaced states are drawn.

    Returns:
      the matplotlib Figure.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    q = np.asarray(qpos, dtype=float)
    if q.ndim != 2:
        raise ValueError(f"qpos must have shape (R, nq), got {q.shape}")
    sel = np.unique(np.linspace(0, len(q) - 1, min(max_panels, len(q))).round().astype(int))
    n = (q.shape[1] - scene.N_ARM) // 3 if n_active is None else int(n_active)
    fig, axes = plt.subplots(1, len(sel), figsize=(2.6 * len(sel), 3.0), squeeze=False)
    mug = _mug_outline()
    for ax, i in zip(axes[0], sel, strict=True):
        pos, mat = pitcher_pose_from_qpos(q[i, : scene.N_ARM], grasp_height)
        parts = particles.particle_positions(q[i])[:n]
        ax.plot(*_pitcher_outline(pos, mat).T, color="0.3", lw=2)
        ax.plot(mug[:, 0], mug[:, 1], color="tab:brown", lw=2)
        ax.axhline(scene.TABLE_TOP_Z, color="0.6", lw=1)
        colors = np.where(particles.in_mug(parts), "tab:green", "tab:blue")
        ax.scatter(parts[:, 1], parts[:, 2], s=12, c=colors)
        ax.set_xlim(-0.25, 0.2)
        ax.set_ylim(-0.02, 0.32)
        ax.set_aspect("equal")
        ax.set_xlabel("y (m)")
        title = f"t = {times[i]:.2f} s" if times is not None else f"state {i}"
        ax.set_title(f"{title}\nmug {int(particles.in_mug(parts).sum())}", fontsize=9)
    axes[0, 0].set_ylabel("z (m)")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=80)
    return fig


def gl_backend() -> str:
    """OpenGL backend ``render_frames`` uses by default: ``MUJOCO_GL`` if set, else "egl"
    on Linux without a display (``DISPLAY`` / ``WAYLAND_DISPLAY`` unset), else "default"
    (MuJoCo's own choice: GLFW, or CGL on macOS)."""
    env = os.environ.get("MUJOCO_GL", "").strip().lower()
    if env:
        return env
    headless = not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return "egl" if sys.platform.startswith("linux") and headless else "default"


def _gl_context(backend: str, width: int, height: int):
    """A current OpenGL context of ``backend`` (egl, osmesa, else MuJoCo's default)."""
    import mujoco

    if backend == "egl":
        from mujoco.egl import GLContext
    elif backend == "osmesa":
        from mujoco.osmesa import GLContext
    else:
        GLContext = mujoco.GLContext  # what MuJoCo picked from MUJOCO_GL at import
    ctx = GLContext(width, height)
    ctx.make_current()
    return ctx


def render_frames(
    model: mujoco.MjModel,
    qpos: ArrayLike,
    *,
    width: int = 640,
    height: int = 480,
    camera: str | int | None = None,
    backend: str | None = None,
) -> np.ndarray | None:
    """(R, height, width, 3) uint8 frames of recorded states (R, nq), or None without GL.

    Args:
      model: the environment's ``MjModel`` (``env.model_for(grasp_height)``); its offscreen
        buffer (1280 x 960 in the scene) bounds width and height.
      qpos: (R, nq) states.
      width, height: image size in pixels.
      camera: a model camera (name or id); None: a free camera looking at the mug from +x.
      backend: OpenGL backend ("egl", "osmesa", "glfw"); None: ``gl_backend()``.
    """
    import mujoco

    backend = backend or gl_backend()
    if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
        raise ValueError(f"{width} x {height} exceeds the model's offscreen buffer")
    ctx = None
    try:
        ctx = _gl_context(backend, width, height)
        # GLFW without a display makes a "context" and fails only here (FatalError)
        con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
    except Exception:  # no OpenGL context of this backend on this machine
        if ctx is not None:
            ctx.free()
        return None
    try:
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, con)
        mjv_scene = mujoco.MjvScene(model, maxgeom=10000)
        option = mujoco.MjvOption()
        cam = mujoco.MjvCamera()
        if camera is None:
            cam.lookat[:] = [scene.MUG_POS[0], -0.02, 0.1]
            cam.distance, cam.azimuth, cam.elevation = 0.6, 0.0, -15.0
        else:
            cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
            cam.fixedcamid = (
                camera
                if isinstance(camera, int)
                else mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
            )
        rect = mujoco.MjrRect(0, 0, width, height)
        data = mujoco.MjData(model)
        frames = np.empty((len(qpos), height, width, 3), dtype=np.uint8)
        for i, q in enumerate(np.asarray(qpos)):
            data.qpos[:] = q
            mujoco.mj_forward(model, data)
            mujoco.mjv_updateScene(
                model, data, option, None, cam, mujoco.mjtCatBit.mjCAT_ALL, mjv_scene
            )
            mujoco.mjr_render(rect, mjv_scene, con)
            mujoco.mjr_readPixels(frames[i], None, rect, con)
        return frames[:, ::-1].copy()  # OpenGL rows run bottom-up
    finally:
        con.free()
        ctx.free()
