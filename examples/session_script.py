"""Drive a :class:`bpromp_jax.TeachingSession` from Python, as a robot program would.

A synthetic demonstrator stands in for the human: asked for a context ``c = (c1, c2)`` in the
box [0.1, 1]^2 (the real-robot pouring task of paper Sec. V-B), it returns a trajectory of a
random length (the session aligns it), a smooth function of the context plus noise. Each round
the session fits, asks for the context where its epistemic entropy is largest (the script draws
the entropy map it chose from, figures/next_<N>.png), and stores the answer; the mean epistemic
entropy over the box should go down.

    .venv/bin/python examples/session_script.py --out outputs/session_example --rounds 6
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import numpy as np

from bpromp_jax import TeachingSession, plotting
from bpromp_jax.trajectory_files import write_prediction_csv


def demonstrate(context: np.ndarray, rng: np.random.Generator, n_dims: int = 2) -> np.ndarray:
    """The synthetic oracle: a (T_i, n_dims) trajectory for context (2,), T_i in [40, 80)."""
    t = np.linspace(0.0, 1.0, int(rng.integers(40, 80)))[:, None]
    c1, c2 = context
    angle = (1.5 - c1 + 0.8 * c2) * np.sin(np.pi * t) ** 2  # tilt more for a fuller mug
    height = 0.2 * c2 * t + 0.05 * np.sin(2 * np.pi * t * (1 + c1))
    tr = np.concatenate([angle, height], axis=1)[:, :n_dims]
    return tr + 0.01 * rng.normal(size=tr.shape)


def main(
    out_dir: str | Path,
    n_rounds: int = 6,
    n_steps: int = 50,
    n_basis: int = 10,
    n_dims: int = 2,
    n_components: int | None = None,
    grid_size: int = 15,
    seed: int = 0,
) -> list[float]:
    """Run 2 initial demonstrations and ``n_rounds`` of next / add in a fresh session folder
    ``out_dir`` (replaced if it exists); returns the mean epistemic entropy of each round."""
    out_dir = Path(out_dir)
    if out_dir.exists():
        shutil.rmtree(out_dir)
    rng = np.random.default_rng(seed)
    session = TeachingSession.create(
        out_dir,
        context_names=["pitcher", "mug"],
        bounds=[[0.1, 1.0], [0.1, 1.0]],
        dim_names=["angle", "height"][:n_dims],
        n_steps=n_steps,
        n_basis=n_basis,
        n_components=n_components,
        grid_size=grid_size,
        seed=seed,
    )
    for context in rng.uniform(0.1, 1.0, size=(2, 2)):  # 2 initial demonstrations (paper)
        session.add(context, demonstrate(context, rng, n_dims))
    entropies = []
    for round_ in range(n_rounds):
        request = session.request()  # fits, asks and records history.json
        context, mean = request.contexts[0], request.entry["mean_entropy"]
        # the Fig. 7 map the request was chosen from
        fig = plotting.plot_next_request(
            request.model, request.grid, request.entropy, context, session.bounds,
            session.context_names,
        )  # fmt: skip
        plotting.save_figure(fig, out_dir / "figures" / f"next_{len(session):04d}", ("png",))
        entropies.append(mean)
        print(
            f"round {round_ + 1}: {len(session)} demonstrations, mean H_lower {mean:.3f}, "
            f"next context {np.round(context, 3).tolist()}"
        )
        session.add(context, demonstrate(context, rng, n_dims))
    prediction = session.predict([0.5, 0.5])  # (T, D) mean and standard deviations
    csv = out_dir / "predictions" / "predict_0.5_0.5.csv"
    write_prediction_csv(csv, prediction, session.dim_names)
    print(f"max epistemic std at (0.5, 0.5): {prediction.epistemic_std.max():.4f}")
    print(f"session written to {out_dir}")
    return entropies


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("outputs/session_example"))
    parser.add_argument("--rounds", type=int, default=6)
    args = parser.parse_args()
    main(args.out, n_rounds=args.rounds)
