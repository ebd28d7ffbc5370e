"""Look at a pour: matplotlib side views of recorded states, MuJoCo offscreen frames.

``plot_states`` draws particle positions in the (y, z) plane (the pour goes towards -y)
with the mug and the pitcher outlines, one panel per recorded time, and writes a PNG.
``render_frames`` renders recorded states with MuJoCo's offscreen renderer; it needs an
OpenGL context (set ``MUJOCO_GL=egl`` or ``osmesa`` on a headless machine) and returns
None where none can be made.

Recorded states come from ``PouringEnv.rollout(..., record_every=k)``: ``result.qpos``
(B, R, nq) at ``result.record_times``.
"""

from __future__ import annotations

from pathlib import Path

import jax.numpy as jnp
import numpy as np

from envs import kinematics as K
from envs import scene as S


def pitcher_pose_from_qpos(arm_qpos, grasp_height: float) -> tuple[np.ndarray, np.ndarray]:
    """Pitcher frame (pos (3,), mat (3, 3)) of an arm configuration (7,)."""
    p, r = K.fk_tcp(jnp.asarray(arm_qpos, jnp.float32))
    off, r_pt = K.pitcher_in_tcp(grasp_height)
    return np.asarray(p + r @ off, float), np.asarray(r @ r_pt, float)


def _pitcher_outline(pos, mat):
    """(k, 2) (y, z) polyline of the pitcher's section through its axis (walls + bottom)."""
    ri = S.PITCHER_INNER_RADIUS
    h = S.PITCHER_HEIGHT
    notch = h - S.SPOUT_NOTCH_DEPTH
    lip = np.asarray(S.POUR_EDGE_IN_PITCHER)
    # local (x, z) points: back wall top -> bottom -> spout wall -> spout lip
    pts = np.array([[-ri, 0, h], [-ri, 0, 0], [ri, 0, 0], [ri, 0, notch], [lip[0], 0, lip[2]]])
    world = pts @ mat.T + pos
    return world[:, 1:]


def _mug_outline():
    y0 = S.MUG_POS[1]
    r = S.MUG_INNER_RADIUS
    return np.array(
        [
            [y0 - r, S.MUG_RIM_Z],
            [y0 - r, S.MUG_FLOOR_Z],
            [y0 + r, S.MUG_FLOOR_Z],
            [y0 + r, S.MUG_RIM_Z],
        ]
    )


def plot_states(
    qpos,
    times=None,
    *,
    n_active: int | None = None,
    grasp_height: float = 0.5,
    path: str | Path | None = None,
    max_panels: int = 8,
):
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
    n = (q.shape[1] - S.N_ARM) // 3 if n_active is None else int(n_active)
    fig, axes = plt.subplots(1, len(sel), figsize=(2.6 * len(sel), 3.0), squeeze=False)
    mug = _mug_outline()
    for ax, i in zip(axes[0], sel, strict=True):
        pos, mat = pitcher_pose_from_qpos(q[i, : S.N_ARM], grasp_height)
        parts = S.particle_positions(q[i])[:n]
        ax.plot(*_pitcher_outline(pos, mat).T, color="0.3", lw=2)
        ax.plot(mug[:, 0], mug[:, 1], color="tab:brown", lw=2)
        ax.axhline(S.TABLE_TOP_Z, color="0.6", lw=1)
        colors = np.where(S.in_mug(parts), "tab:green", "tab:blue")
        ax.scatter(parts[:, 1], parts[:, 2], s=12, c=colors)
        ax.set_xlim(-0.25, 0.2)
        ax.set_ylim(-0.02, 0.32)
        ax.set_aspect("equal")
        ax.set_xlabel("y (m)")
        title = f"t = {times[i]:.2f} s" if times is not None else f"state {i}"
        ax.set_title(f"{title}\nmug {int(S.in_mug(parts).sum())}", fontsize=9)
    axes[0, 0].set_ylabel("z (m)")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=80)
    return fig


def render_frames(
    model,
    qpos,
    *,
    width: int = 640,
    height: int = 480,
    camera: str | int | None = None,
) -> np.ndarray | None:
    """(R, height, width, 3) uint8 frames of recorded states (R, nq), or None without GL.

    ``model`` is the environment's ``MjModel`` (``env.model_for(grasp_height)``).
    """
    import mujoco

    try:
        renderer = mujoco.Renderer(model, height=height, width=width)
    except Exception:  # no OpenGL context on this machine (set MUJOCO_GL=egl / osmesa)
        return None
    data = mujoco.MjData(model)
    cam = mujoco.MjvCamera()
    cam.lookat[:] = [S.MUG_POS[0], -0.02, 0.1]
    cam.distance, cam.azimuth, cam.elevation = 0.6, 0.0, -15.0
    frames = []
    try:
        for q in np.asarray(qpos):
            data.qpos[:] = q
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera=cam if camera is None else camera)
            frames.append(renderer.render().copy())
    finally:
        renderer.close()
    return np.stack(frames)
