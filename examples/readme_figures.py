"""The README's pictures: a simulated pour and a Fig. 7-style entropy map of the 2-D task.

.venv/bin/python examples/readme_figures.py --out docs/images
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def pour_figure(out: Path, context=(1.0, 0.6), n_frames: int = 4) -> Path:
    """Replay the 2-D database demonstration at ``context`` and show ``n_frames`` states."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from bpromp_jax.plotting import save_figure
    from envs import datasets, render
    from envs.pouring import PouringEnv

    contexts, trajectories = datasets.load("2d")
    i = int(np.argmin(np.linalg.norm(contexts - np.asarray(context), axis=1)))
    env = PouringEnv("2d", "cpu")
    res = env.rollout(contexts[i : i + 1], trajectories[i : i + 1], record_every=25)
    times = res.record_times
    pick = np.linspace(0, len(times) - 1, n_frames).round().astype(int)
    frames = render.render_frames(env.model_for(res.grasp_height[0]), res.qpos[0, pick])
    title = (
        f"pitcher {contexts[i, 0]:.0%}, mug target {int(res.desired[0])}: "
        f"{int(res.in_mug[0])} in the mug"
    )
    if frames is None:  # no OpenGL: matplotlib side views
        fig = render.plot_states(res.qpos[0, pick], times[pick], n_active=int(res.n_poured[0]))
    else:
        fig, axes = plt.subplots(1, n_frames, figsize=(3.2 * n_frames, 2.6))
        for ax, frame, t in zip(axes, frames, times[pick], strict=True):
            ax.imshow(frame)
            ax.set_title(f"t = {t:.1f} s", fontsize=9)
            ax.axis("off")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = save_figure(fig, out / "pour", formats=("png",))[0]
    plt.close(fig)
    return path


def entropy_map_figure(out: Path, n_demos: int = 4, seed: int = 1) -> Path:
    """H_lower over the 2-D database contexts after ``n_demos`` random demonstrations."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from bpromp_jax import PAPER_SETTINGS, BayesianProMP, plotting, predictive
    from envs import datasets

    contexts, trajectories = datasets.load("2d")
    idx = np.random.default_rng(seed).choice(len(contexts), n_demos, replace=False)
    # the paper's model (its Fig. 7)
    model = BayesianProMP(context_bounds=[[0.05, 1.0]] * 2, random_state=seed, **PAPER_SETTINGS)
    model.fit(contexts[idx], trajectories[idx])
    values = model.epistemic_entropy(contexts)
    query = model.next_context(grid=contexts)
    marginal = predictive.context_marginal(model.model_)
    fig, ax = plt.subplots(figsize=(4.6, 3.8))
    im = plotting.draw_entropy_map(
        ax,
        contexts,
        values,
        contexts[idx],
        query,
        np.exp(np.asarray(marginal.log_weights)),
        np.asarray(marginal.locations),
        np.asarray(marginal.scales),
        labels=("pitcher fill", "mug fill"),
    )
    fig.colorbar(im, ax=ax, label="epistemic entropy (H_lower)")
    ax.set_title(f"{n_demos} demonstrations: next query (red)", fontsize=10)
    fig.tight_layout()
    path = plotting.save_figure(fig, out / "entropy_map", formats=("png",))[0]
    plt.close(fig)
    return path


def main(out_dir: str | Path = "docs/images") -> list[Path]:
    out = Path(out_dir)
    paths = [pour_figure(out), entropy_map_figure(out)]
    print("wrote", ", ".join(str(p) for p in paths))
    return paths


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/images")
    main(ap.parse_args().out)
