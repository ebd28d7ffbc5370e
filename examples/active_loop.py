"""An active-learning loop with a Python oracle, the paper's Algorithm 1 with the estimator.

The "teacher" is a function: asked for a context c in [0, 1]^2, it returns a demonstration
(a trajectory, here a smooth function of c plus noise). Each round the Bayesian ProMP is fitted
to all demonstrations so far and asks for the context of largest epistemic entropy; a random
learner gets as many demonstrations at random contexts. The prediction error at held-out
contexts is printed for both.

    .venv/bin/python examples/active_loop.py --rounds 8
"""

from __future__ import annotations

import argparse

import numpy as np

from bpromp_jax import BayesianProMP

BOUNDS = np.array([[0.0, 1.0], [0.0, 1.0]])


def oracle(context: np.ndarray, rng: np.random.Generator, n_steps: int = 60) -> np.ndarray:
    """A demonstration (T, 1) for context (2,)."""
    t = np.linspace(0.0, 1.0, n_steps)
    c1, c2 = context
    y = (0.3 + c1) * np.sin(np.pi * t * (1.0 + c2)) + 0.5 * c2 * t
    return (y + 0.01 * rng.normal(size=n_steps))[:, None]


def error(model: BayesianProMP, test: np.ndarray, rng: np.random.Generator) -> float:
    """Mean absolute error of the predicted mean trajectory at the test contexts."""
    truth = np.stack([oracle(c, rng) for c in test])
    return float(np.abs(model.predict(test) - truth).mean())


def main(n_rounds: int = 8, grid_size: int = 15, seed: int = 0) -> dict:
    """Run both learners for ``n_rounds`` requests.

    Returns:
        {"errors": final test error per learner, "mean_entropy": the active learner's mean
        H_lower over the grid at each round}.
    """
    rng = np.random.default_rng(seed)
    axes = [np.linspace(lo, hi, grid_size) for lo, hi in BOUNDS]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 2)
    test = rng.uniform(0.0, 1.0, size=(20, 2))
    start = rng.uniform(0.0, 1.0, size=(2, 2))  # 2 initial demonstrations (paper)
    learners = {"active": [list(start), []], "random": [list(start), []]}
    entropies = []
    for data in learners.values():
        data[1] = [oracle(c, rng) for c in data[0]]
    for round_ in range(n_rounds):
        line = []
        for name, (contexts, trajectories) in learners.items():
            model = BayesianProMP(context_bounds=BOUNDS, random_state=seed)
            model.fit(np.array(contexts), np.array(trajectories))
            if name == "active":
                c = model.next_context(grid=grid)  # argmax of H_lower over the grid
                h = float(model.epistemic_entropy(grid).mean())
                entropies.append(h)
                line.append(f"mean H_lower {h:7.2f}")
            else:
                c = rng.uniform(0.0, 1.0, size=2)
            line.append(f"{name} error {error(model, test, rng):.4f}")
            contexts.append(np.asarray(c))
            trajectories.append(oracle(np.asarray(c), rng))
        print(f"round {round_ + 1} ({len(contexts)} demos): " + ", ".join(line))
    final = {}
    for name, (contexts, trajectories) in learners.items():
        model = BayesianProMP(context_bounds=BOUNDS, random_state=seed)
        model.fit(np.array(contexts), np.array(trajectories))
        final[name] = error(model, test, rng)
    print(f"final test errors: {final}")
    return {"errors": final, "mean_entropy": entropies}


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=8)
    main(ap.parse_args().rounds)
