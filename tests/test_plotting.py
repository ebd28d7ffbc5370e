"""bpromp_jax.plotting: every strategy of the registry is drawn in a colour of its own."""

import matplotlib

matplotlib.use("Agg")

import numpy as np
from matplotlib.colors import to_rgba

from bpromp_jax import plotting
from bpromp_jax.strategies import STRATEGIES


def test_every_registered_strategy_has_its_own_label_and_colour():
    assert set(STRATEGIES) <= set(plotting.COLORS) and set(STRATEGIES) <= set(plotting.LABELS)
    names = sorted(STRATEGIES)
    rng = np.random.default_rng(0)
    n_demos = np.arange(2, 6)
    entropy = rng.normal(size=(len(names), 3, len(n_demos)))
    cost = rng.uniform(size=(len(names), 3, len(n_demos), 2))
    fig = plotting.plot_learning_curves(n_demos, entropy, cost, names)
    lines = [
        line for line in fig.axes[0].get_lines() if line.get_label() in plotting.LABELS.values()
    ]
    assert sorted(line.get_label() for line in lines) == sorted(plotting.LABELS[n] for n in names)
    assert len({to_rgba(line.get_color()) for line in lines}) == len(names)
