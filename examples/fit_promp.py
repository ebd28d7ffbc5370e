"""Fit a Bayesian ProMP on synthetic demonstrations and plot what it knows and what it doesn't.

Demonstrations of a 1-D movement whose amplitude grows with a 1-D context, recorded only for
contexts in [0, 0.5]: the prediction at c = 0.25 is confident (small epistemic std, the
aleatoric std is the demonstrations' own spread); at c = 0.9 the model extrapolates and its
epistemic std is large. That epistemic part is what active learning reduces.

    .venv/bin/python examples/fit_promp.py --out outputs/fit_promp
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from bpromp_jax import BayesianProMP


def demonstrations(n: int, n_steps: int, rng: np.random.Generator):
    """n demonstrations: contexts (n, 1) in [0, 0.5], trajectories (n, T, 1)."""
    c = rng.uniform(0.0, 0.5, size=(n, 1))
    t = np.linspace(0.0, 1.0, n_steps)
    amplitude = 0.5 + 1.5 * c + 0.05 * rng.normal(size=(n, 1))
    return c, (amplitude * np.sin(np.pi * t) ** 2)[..., None]


def main(out_dir: str | Path, n_demos: int = 12, n_steps: int = 100, seed: int = 0) -> dict:
    """Fit, plot mean +- aleatoric / epistemic std at 3 contexts; returns the max stds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from bpromp_jax.plotting import draw_trajectory_band, save_figure

    rng = np.random.default_rng(seed)
    contexts, trajectories = demonstrations(n_demos, n_steps, rng)
    model = BayesianProMP(context_bounds=[[0.0, 1.0]], random_state=seed)
    model.fit(contexts, trajectories)
    query = np.array([[0.05], [0.25], [0.9]])
    dist = model.predict_distribution(query)
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.2), sharey=True)
    for ax, c, mean, al, ep in zip(
        axes, query[:, 0], dist.mean, dist.aleatoric_std, dist.epistemic_std, strict=True
    ):
        t = np.arange(n_steps)
        for tr, cc in zip(trajectories, contexts[:, 0], strict=True):
            if abs(cc - c) < 0.05:
                ax.plot(t, tr[:, 0], color="0.7", lw=0.8)
        draw_trajectory_band(ax, t, mean[:, 0], ep[:, 0], "C3", 0.25, "2 epistemic std")
        draw_trajectory_band(ax, t, mean[:, 0], al[:, 0], "C0", 0.35, "2 aleatoric std")
        ax.plot(t, mean[:, 0], color="k", label="mean")
        ax.set_title(f"c = {c:.2f}")
        ax.set_xlabel("time step")
    axes[0].legend(frameon=False, fontsize=8)
    fig.tight_layout()
    out = Path(out_dir)
    paths = save_figure(fig, out / "fit_promp")
    plt.close(fig)
    result = {
        f"{c:.2f}": {"aleatoric": float(al.max()), "epistemic": float(ep.max())}
        for c, al, ep in zip(query[:, 0], dist.aleatoric_std, dist.epistemic_std, strict=True)
    }
    print(result)
    print(f"figure: {paths[0]}")
    return result


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="outputs/fit_promp")
    main(ap.parse_args().out)
