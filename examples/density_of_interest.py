"""Requests where the robot will work: Ours-density with a density of the contexts of interest.

The paper's acquisition asks for the context of largest epistemic entropy, which on the pouring
task is nearly always at the border of the box. When the robot will mostly pour from nearly
full pitchers, a user-given density of those contexts (here N(0.8, 0.05^2) over the pitcher
fill) weighs the entropy: score(c) = H_lower(c) + lambda log rho(c) (docs/method.md, Sec. 11).
Both learners draw their demonstrations from the shipped 1-D database and use the functional
strategy interface (padded data, one compiled step for every number of demonstrations).

    .venv/bin/python examples/density_of_interest.py --rounds 6
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from bpromp_jax import promp, strategies
from bpromp_jax.bayesian_promp import paper_covariance_prior
from envs import datasets

N_BASIS = 20


def main(n_rounds: int = 6, centre: float = 0.8, width: float = 0.05, weight: float = 10.0) -> dict:
    """Run Ours and Ours-density with the user's density for ``n_rounds`` requests each.

    Returns:
        {strategy name: the requested pitcher fills (n_rounds,)}.
    """

    def log_rho(c):  # the contexts of interest, one context (1,) -> ()
        return jax.scipy.stats.norm.logpdf(c[0], centre, width)

    with jax.enable_x64(True):
        contexts, trajectories = datasets.load("1d")  # (100, 1), (100, 300, 1)
        basis = promp.rbf_basis(trajectories.shape[1], N_BASIS, 1, dtype=np.float64)
        weights = np.asarray(promp.fit_weights(basis, jnp.asarray(trajectories)))
        rows = np.concatenate([contexts, weights], axis=1)  # the database as rows [c, w]
        prior = jnp.asarray(paper_covariance_prior(1, N_BASIS))
        learners = {
            "ours": strategies.make_strategy("ours", 1),
            "ours_density": strategies.make_strategy(
                "ours_density", 1, density_weight=weight, log_density=log_rho
            ),
        }
        start = [0, len(rows) - 1]  # an empty and a full pitcher
        out = {}
        for name, strategy in learners.items():
            X = np.full((2 + n_rounds, rows.shape[1]), np.nan)  # padded: one compiled step
            X[:2] = rows[start]
            exclude = np.isin(np.arange(len(rows)), start)
            asked = []
            for n in range(2, 2 + n_rounds):
                key = jax.random.key(n)
                model = strategy.fit(key, jnp.asarray(X), jnp.asarray(n), prior)
                index, _ = strategy.select(key, model, jnp.asarray(contexts), jnp.asarray(exclude))
                i = int(index)
                X[n], exclude[i] = rows[i], True  # the teacher demonstrates it
                asked.append(float(contexts[i, 0]))
            out[name] = np.array(asked)
            print(f"{name:>13}: asked for pitcher fills {np.round(out[name], 2).tolist()}")
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=6)
    main(ap.parse_args().rounds)
