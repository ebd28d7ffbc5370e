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


def test_arms_at_their_own_prior_or_rule_get_colours_of_their_own():
    """A run's arms (``ours`` beside ``ours@0.01/top_component`` and ``random@auto``): every
    curve its own colour and a label naming the arm; an arm poured with one rule only draws no
    cost curve under the other."""
    specs = ["ours", "random", "ours@0.01/top_component", "random@auto", "gp", "lookahead@auto"]
    rng = np.random.default_rng(1)
    n_demos = np.arange(2, 6)
    entropy = rng.normal(size=(len(specs), 3, len(n_demos)))
    cost = rng.uniform(size=(len(specs), 3, len(n_demos), 2, 4))
    cost[2, :, :, 0] = np.nan  # ours@0.01 is poured with top_component only
    fig = plotting.plot_learning_curves(
        n_demos, entropy, cost, specs, predictions=("mixture_mean", "top_component")
    )
    labels = [line.get_label() for line in fig.axes[0].get_lines()]
    assert labels == [
        "Ours", "Random", "Ours@0.01/top_component", "Random@auto", "GP", "Lookahead@auto",
    ]  # fmt: skip
    colours = {to_rgba(line.get_color()) for line in fig.axes[0].get_lines()}
    assert len(colours) == len(specs)
    cost_mixture, cost_top = fig.axes[1], fig.axes[3]  # rows of 2 panels: (a), (b) per rule
    assert "Ours@0.01/top_component" not in [ln.get_label() for ln in cost_mixture.get_lines()]
    assert "Ours@0.01/top_component" in [ln.get_label() for ln in cost_top.get_lines()]
