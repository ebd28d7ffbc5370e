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


def run_results(dc: int, n_panels: int = 3) -> dict:
    """A run's results as ``bpromp_jax.results.load_results`` gives them: 2 strategies, 1
    repetition, 2 + 3 demonstrations, a 4^D_c entropy grid, 2 context-marginal components."""
    rng = np.random.default_rng(2)
    axes = np.meshgrid(*[np.linspace(0.0, 1.0, 4)] * dc, indexing="ij")
    grid = np.stack([a.ravel() for a in axes], axis=1)
    n_i, k = n_panels + 1, 2
    cost = rng.uniform(size=(2, 1, n_i, 1, 3))
    return {
        "strategies": np.array(["random", "ours"]),
        "predictions": np.array(["mixture_mean"]),
        "n_demos": np.arange(2, 2 + n_i),
        "mean_entropy": rng.normal(size=(2, 1, n_i)),
        "cost": cost,
        "trajectory_error": cost / 10,
        "reference_cost": np.ones((1, 3)),
        "entropy_grid": grid,
        "entropy_map": rng.normal(size=(2, n_i, len(grid))),
        "X": rng.uniform(size=(2, 1, 2 + n_i, dc + 3)),
        "next_context": rng.uniform(size=(2, 1, n_i, dc)),
        "marginal_weights": np.full((2, n_i, k), 0.5),
        "marginal_means": rng.uniform(size=(2, n_i, k, dc)),
        "marginal_scales": np.broadcast_to(0.01 * np.eye(dc), (2, n_i, k, dc, dc)),
    }


def test_a_runs_fig7_panels_show_the_requests_of_ours_in_repetition_0():
    """Panel i: the entropy map of Ours (strategy 1 here) after 2 + i demonstrations, those
    demonstrations (grey), the request made then (red), the marginal's ellipses and a colour
    bar; the 1-D run draws curves; a 3-D run has no map."""
    res = run_results(2)
    fig = plotting.plot_run_requests(res, ("pitcher fill", "mug fill"))
    panels = [ax for ax in fig.axes if ax.get_title()]
    assert [ax.get_title() for ax in panels] == [
        f"iteration {i + 1}: {2 + i} demonstrations" for i in range(3)
    ]
    assert len(fig.axes) == 6  # a colour bar beside each map
    for i, ax in enumerate(panels):
        demos, query = ax.lines[0], ax.lines[1]
        np.testing.assert_array_equal(demos.get_xdata(), res["X"][1, 0, : 2 + i, 0])
        np.testing.assert_array_equal(query.get_xdata(), [res["next_context"][1, 0, i, 0]])
        np.testing.assert_array_equal(
            np.sort(ax.images[0].get_array().compressed()), np.sort(res["entropy_map"][1, i])
        )
        assert len(ax.patches) == 2 and ax.get_xlabel() == "pitcher fill"
    line = plotting.plot_run_requests(run_results(1), ("pitcher fill",), strategy="random")
    curve = line.axes[0].lines[0]
    np.testing.assert_array_equal(curve.get_ydata(), run_results(1)["entropy_map"][0, 0])
    assert plotting.plot_run_requests(run_results(3), ("a", "b", "c")) is None


def test_a_runs_figures_are_written(tmp_path):
    paths = plotting.save_run_figures(run_results(2), tmp_path, ("a", "b"), title="2d pouring")
    assert sorted(p.name for p in paths) == [
        "context_map.pdf", "context_map.png", "curves.pdf", "curves.png",
    ]  # fmt: skip
    assert all(p.stat().st_size > 0 for p in paths)
    paths = plotting.save_run_figures(run_results(3), tmp_path / "3d", ("a", "b", "c"))
    assert sorted(p.name for p in paths) == ["curves.pdf", "curves.png"]
