"""Figures of the paper: learning curves (Figs. 4-6) and the context-space map (Fig. 7).

Matplotlib only (Agg-safe: no window is opened); every file is written atomically.
"""

from __future__ import annotations

import io as _io
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from bpromp_jax import io
from bpromp_jax.results import strategy_name

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure
    from matplotlib.image import AxesImage

    from bpromp_jax.bayesian_promp import BayesianProMP
    from bpromp_jax.predictive import Prediction

#: display names and colours of the strategies (one colour each: curves share a figure)
LABELS = {
    "ours": "Ours",
    "ours_density": "Ours-density",
    "random": "Random",
    "gp": "GP",
    "conkey19": "Conkey19",
    "lookahead": "Lookahead",
}
COLORS = {
    "ours": "C3",
    "ours_density": "C4",
    "random": "C0",
    "gp": "C2",
    "conkey19": "C1",
    "lookahead": "C5",
}
#: colours of arms at their own prior or rule ("ours@0.01/top_component"), in order of appearance
ARM_COLORS = ("C6", "C7", "C8", "C9", "tab:olive", "tab:cyan", "navy", "maroon", "teal", "gold")


def arm_styles(strategies: Sequence[str]) -> list[tuple[str, str]]:
    """(label, colour) of each strategy or arm spec: a strategy's own colour, an arm at its
    own prior or rule ("ours@0.01/top_component") the next colour of :data:`ARM_COLORS` with
    the strategy's label and the spec's suffix ("Ours@0.01/top_component")."""
    styles, extra = [], iter(ARM_COLORS * (1 + len(strategies) // len(ARM_COLORS)))
    for spec in strategies:
        name = strategy_name(spec)
        if spec in COLORS:
            styles.append((LABELS[spec], COLORS[spec]))
        else:
            styles.append((LABELS.get(name, name) + spec[len(name) :], next(extra)))
    return styles


def save_figure(
    fig: Figure, stem: str | Path, formats: Sequence[str] = ("png", "pdf")
) -> list[Path]:
    """Write ``fig`` as ``stem.png`` and ``stem.pdf`` (atomically); returns the paths."""
    paths = []
    for fmt in formats:
        buffer = _io.BytesIO()
        fig.savefig(buffer, format=fmt, dpi=150, bbox_inches="tight")
        path = Path(f"{stem}.{fmt}")
        with io.atomic_write(path) as f:
            f.write(buffer.getvalue())
        paths.append(path)
    return paths


def _band(ax, x, values, name, label=None, color=None):
    """Mean over axis 0 with a +- one standard deviation band (stages that are all NaN are
    left out: a run poured only at some numbers of demonstrations)."""
    x = np.asarray(x)
    done = np.any(np.isfinite(values), axis=0)
    if not np.any(done):
        return
    mean = np.nanmean(values[:, done], axis=0)
    std = np.nanstd(values[:, done], axis=0)
    color = color or COLORS.get(name)
    ax.plot(x[done], mean, color=color, label=label or LABELS.get(name, name), lw=1.8, marker=".")
    ax.fill_between(x[done], mean - std, mean + std, color=color, alpha=0.2, lw=0)


def plot_learning_curves(
    n_demos: np.ndarray,
    mean_entropy: np.ndarray,
    cost: np.ndarray,
    strategies: Sequence[str],
    title: str = "",
    *,
    predictions: Sequence[str] = ("mixture_mean",),
    trajectory_error: np.ndarray | None = None,
    reference_cost: np.ndarray | None = None,
) -> Figure:
    """Figs. 4-6: (a) mean epistemic entropy and (b) task cost against the demonstrations,
    with (c) the trajectory error when given; one row per prediction rule.

    Args:
        n_demos: (I,) number of demonstrations at each evaluation.
        mean_entropy: (S, R, I) mean H_lower over the context space.
        cost: (S, R, I, P, M) task cost at each test context (averaged over M per repetition;
            NaN where the run did not pour), P = len(predictions); (S, R, I, M) for P = 1.
        strategies: S names or arm specs (``ours@0.01/top_component``).
        predictions: the P prediction rules (row titles).
        trajectory_error: (S, R, I, P, M) or None: RMS difference to the demonstrator.
        reference_cost: (M,) or (R, M) or None: the demonstrator's cost (a dashed line).
    Returns:
        the matplotlib figure (bands: +- one standard deviation over repetitions).
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    if cost.ndim == 4:
        cost = cost[:, :, :, None]
        trajectory_error = None if trajectory_error is None else trajectory_error[:, :, :, None]
    n_p = cost.shape[3]
    if len(predictions) != n_p:
        raise ValueError(f"{len(predictions)} prediction names for {n_p} rules in cost")
    with_error = trajectory_error is not None and np.isfinite(trajectory_error).any()
    n_col = 3 if with_error else 2
    styles = arm_styles(list(strategies))
    fig, axes = plt.subplots(n_p, n_col, figsize=(5 * n_col, 3.8 * n_p), squeeze=False)
    for p, rule in enumerate(predictions):
        row = axes[p]
        for s, (name, (label, color)) in enumerate(zip(strategies, styles, strict=True)):
            style = dict(label=label, color=color)
            _band(row[0], n_demos, mean_entropy[s], name, **style)
            _band(row[1], n_demos, np.mean(cost[s, :, :, p], axis=-1), name, **style)
            if with_error:
                values = np.mean(trajectory_error[s, :, :, p], axis=-1)
                _band(row[2], n_demos, values, name, **style)
        if reference_cost is not None:
            row[1].axhline(np.mean(reference_cost), color="k", ls="--", lw=1, label="demonstrator")
        row[0].set_ylabel("mean epistemic entropy (H_lower)")
        row[1].set_ylabel("task cost |in mug - desired| (balls)")
        if with_error:
            row[2].set_ylabel("RMS trajectory error to the demonstrator")
        for ax, tag in zip(row, "abc", strict=False):
            ax.set_xlabel("number of demonstrations")
            head = f"({tag}) {title}".strip()
            ax.set_title(f"{head}, {rule}" if n_p > 1 or rule != "mixture_mean" else head)
            ax.grid(alpha=0.3)
        row[1].legend(frameon=False)
    fig.tight_layout()
    return fig


def draw_entropy_map(
    ax: Axes,
    grid: np.ndarray,
    values: np.ndarray,
    demos: np.ndarray,
    query: np.ndarray | None = None,
    marginal_weights: np.ndarray | None = None,
    marginal_means: np.ndarray | None = None,
    marginal_scales: np.ndarray | None = None,
    labels: Sequence[str] = ("c1", "c2"),
    min_weight: float = 1e-3,
) -> AxesImage:
    """Fig. 7 on ``ax``: H_lower over a 2-D context grid, demonstrations (grey stars), the
    next query (red star) and the context marginals (2-sigma ellipses of each Student-t
    component's scale matrix, alpha by weight; components below ``min_weight`` are skipped).

    Args:
        grid: (E, 2) a full tensor grid (any order). values: (E,). demos: (n, 2).
        query: (2,). marginal_*: (K,), (K, 2), (K, 2, 2).
    Returns:
        the image (for a colorbar).
    """
    from matplotlib.patches import Ellipse

    xs, ys = np.unique(grid[:, 0]), np.unique(grid[:, 1])
    image = np.full((len(ys), len(xs)), np.nan)
    image[np.searchsorted(ys, grid[:, 1]), np.searchsorted(xs, grid[:, 0])] = values
    im = ax.imshow(
        image,
        origin="lower",
        extent=(xs[0], xs[-1], ys[0], ys[-1]),
        aspect="auto",
        cmap="viridis",
        interpolation="bilinear",
    )
    if marginal_weights is not None:
        for w, mu, scale in zip(marginal_weights, marginal_means, marginal_scales, strict=True):
            if not np.isfinite(w) or w < min_weight:
                continue
            vals, vecs = np.linalg.eigh(scale)
            angle = np.degrees(np.arctan2(vecs[1, -1], vecs[0, -1]))
            width, height = 4.0 * np.sqrt(np.maximum(vals[::-1], 0.0))
            ax.add_patch(
                Ellipse(mu, width, height, angle=angle, color="white", alpha=0.15 + 0.5 * w)
            )
    ax.plot(demos[:, 0], demos[:, 1], "*", color="0.6", mec="k", mew=0.5, ms=11, clip_on=False)
    if query is not None:
        ax.plot(query[0], query[1], "*", color="red", mec="k", mew=0.5, ms=14, clip_on=False)
    ax.set_xlim(xs[0], xs[-1])
    ax.set_ylim(ys[0], ys[-1])
    ax.set_xlabel(labels[0])
    ax.set_ylabel(labels[1])
    return im


def draw_entropy_curve(
    ax: Axes,
    grid: np.ndarray,
    values: np.ndarray,
    demos: np.ndarray,
    query: np.ndarray | None = None,
    label: str = "c",
) -> None:
    """The 1-D analogue of Fig. 7: H_lower over the context line, demos and the query.

    Args:
        grid: (E, 1) contexts (any order). values: (E,). demos: (n, 1). query: (1,).
    """
    order = np.argsort(grid[:, 0])
    ax.plot(grid[order, 0], values[order], color="C4")
    y0 = np.nanmin(values)
    ax.plot(demos[:, 0], np.full(len(demos), y0), "*", color="0.6", mec="k", mew=0.5, ms=11)
    if query is not None:
        ax.plot([query[0]], [y0], "*", color="red", mec="k", mew=0.5, ms=14)
    ax.set_xlabel(label)
    ax.set_ylabel("H_lower")


def draw_trajectory_band(
    ax: Axes,
    t: np.ndarray,
    mean: np.ndarray,
    std: np.ndarray,
    color: str = "C0",
    alpha: float = 0.25,
    label: str | None = None,
    width: float = 2.0,
) -> None:
    """Shade mean +- ``width`` std of one trajectory dimension over time steps ``t`` (T,);
    ``mean`` and ``std`` are (T,)."""
    ax.fill_between(
        t, mean - width * std, mean + width * std, color=color, alpha=alpha, lw=0, label=label
    )


def describe_context(names: Sequence[str], context: Sequence[float]) -> str:
    """``"name = value, ..."`` for messages and titles."""
    return ", ".join(f"{n} = {v:.4g}" for n, v in zip(names, context, strict=True))


def draw_request(
    fig: Figure,
    ax: Axes,
    grid: np.ndarray,
    values: np.ndarray,
    demos: np.ndarray,
    query: np.ndarray | None,
    names: Sequence[str],
    marginal: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> None:
    """One Fig. 7 panel on ``ax`` of ``fig``: for D_c = 1 the entropy curve
    (:func:`draw_entropy_curve`), for D_c = 2 the map (:func:`draw_entropy_map`) with the
    context marginal's components and a colour bar.

    Args:
        grid: (G, D_c) contexts (D_c = 2: a full tensor grid); values: (G,) H_lower there.
        demos: (n, D_c) the demonstrated contexts; query: (D_c,) the next one, or None.
        names: D_c axis labels.
        marginal: D_c = 2: (weights (K,), locations (K, 2), scales (K, 2, 2)) of the context
            marginal's Student-t components, or None.
    """
    if len(names) == 1:
        draw_entropy_curve(ax, grid, values, demos, query, names[0])
        return
    parts = [None] * 3 if marginal is None else [np.asarray(m, dtype=float) for m in marginal]
    im = draw_entropy_map(ax, grid, values, demos, query, *parts, labels=names)
    fig.colorbar(im, ax=ax, label="H_lower")


def plot_next_request(
    model: BayesianProMP,
    grid: np.ndarray,
    values: np.ndarray,
    query: np.ndarray,
    bounds: ArrayLike,
    names: Sequence[str],
) -> Figure:
    """Fig. 7 of a fitted :class:`bpromp_jax.BayesianProMP`: H_lower over the box (a curve for
    D_c = 1, a map with the context marginal's components for D_c = 2, one slice per axis
    through the query above), the demonstrated contexts and the next query.

    Args:
        model: the fitted estimator (``contexts_``, ``model_``, ``epistemic_entropy``).
        grid: (G, D_c) contexts; values: (G,) H_lower there; query: (D_c,) the next context.
        bounds: (D_c, 2) the box; names: D_c context names.
    Returns:
        the matplotlib figure.
    """
    import jax
    from matplotlib.figure import Figure

    from bpromp_jax.predictive import context_marginal

    demos, dc = model.contexts_, len(names)
    fig = Figure(figsize=(5.2, 4.2) if dc <= 2 else (4.0 * dc, 3.4), layout="constrained")
    if dc <= 2:
        marginal = None
        if dc == 2:
            with jax.enable_x64(model.model_.schur.dtype == np.float64):  # the fit's precision
                found = jax.device_get(context_marginal(model.model_))
            weights = np.exp(np.asarray(found.log_weights, dtype=float))
            marginal = (weights, found.locations, found.scales)
        draw_request(fig, fig.subplots(), grid, values, demos, query, names, marginal)
    else:  # no map for D_c > 2: H_lower along each axis through the query
        axes = fig.subplots(1, dc)
        n = round(len(grid) ** (1 / dc))
        for j, ax in enumerate(axes):
            line = np.repeat(query[None], n, axis=0)
            line[:, j] = np.linspace(*np.asarray(bounds, dtype=float)[j], n)
            draw_entropy_curve(  # x: axis j of the slice; H: the full context
                ax,
                line[:, [j]],
                model.epistemic_entropy(line),
                demos[:, [j]],
                query[[j]],
                names[j],
            )
    fig.suptitle(f"{len(demos)} demonstrations; next: " + describe_context(names, query))
    return fig


def plot_run_requests(
    results: Mapping[str, Any],
    names: Sequence[str],
    strategy: str = "ours",
    n_panels: int = 3,
) -> Figure | None:
    """Fig. 7 of a run (:func:`bpromp_jax.results.load_results`): in repetition 0, the first
    ``n_panels`` requests of ``strategy`` (else the run's first strategy), each a
    :func:`draw_request` panel of the BGMM fitted to the demonstrations before it (the entropy
    maps and context marginals the run keeps). None for D_c > 2 (no map).

    Args:
        results: ``strategies`` (S,), ``n_demos`` (I,), ``entropy_grid`` (E, D_c),
            ``entropy_map`` (S, I, E), ``X`` (S, R, N_max, d), ``next_context`` (S, R, I, D_c),
            ``marginal_weights`` (S, I, K), ``marginal_means`` (S, I, K, D_c),
            ``marginal_scales`` (S, I, K, D_c, D_c).
        names: the D_c axis labels.
    """
    from matplotlib.figure import Figure

    grid = np.asarray(results["entropy_grid"])
    dc = grid.shape[1]
    if dc > 2:
        return None
    strategies = [str(s) for s in results["strategies"]]
    s = strategies.index(strategy) if strategy in strategies else 0
    n_init = int(results["n_demos"][0])
    n_panels = min(n_panels, results["mean_entropy"].shape[-1])
    fig = Figure(figsize=(4.2 * n_panels, 3.6), layout="constrained")
    for i, ax in enumerate(np.atleast_1d(fig.subplots(1, n_panels))):
        n = n_init + i
        marginal = None
        if dc == 2:
            marginal = tuple(results[f"marginal_{k}"][s, i] for k in ("weights", "means", "scales"))
        demos, query = results["X"][s, 0, :n, :dc], results["next_context"][s, 0, i]
        draw_request(fig, ax, grid, results["entropy_map"][s, i], demos, query, names, marginal)
        ax.set_title(f"iteration {i + 1}: {n} demonstrations")
    return fig


def save_run_figures(
    results: Mapping[str, Any], out_dir: str | Path, names: Sequence[str], title: str = ""
) -> list[Path]:
    """A run's figures in ``out_dir``: ``curves.{png,pdf}`` (Figs. 4-6,
    :func:`plot_learning_curves`, titled ``title``) and, for D_c <= 2,
    ``context_map.{png,pdf}`` (Fig. 7, :func:`plot_run_requests` with axis labels ``names``).
    Returns the paths written."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig = plot_learning_curves(
        results["n_demos"],
        results["mean_entropy"],
        results["cost"],
        [str(s) for s in results["strategies"]],
        title=title,
        predictions=[str(p) for p in results["predictions"]],
        trajectory_error=results["trajectory_error"],
        reference_cost=results.get("reference_cost"),
    )
    paths = save_figure(fig, Path(out_dir) / "curves")
    plt.close(fig)
    fig = plot_run_requests(results, names)
    return paths + ([] if fig is None else save_figure(fig, Path(out_dir) / "context_map"))


def plot_prediction(
    pred: Prediction, demos: np.ndarray, dim_names: Sequence[str], title: str = ""
) -> Figure:
    """A predicted trajectory distribution: the mean with +-2 std bands (total and aleatoric)
    over the demonstrations, one panel per dimension.

    Args:
        pred: mean, aleatoric_std, epistemic_std, each (T, D).
        demos: (N, T, D) the demonstrations, resampled to T.
        dim_names: D names.
    Returns:
        the matplotlib figure.
    """
    from matplotlib.figure import Figure

    n_dims = len(dim_names)
    fig = Figure(figsize=(5.0, 2.6 * n_dims))
    axes = np.atleast_1d(fig.subplots(n_dims, 1, sharex=True, squeeze=False)[:, 0])
    t = np.arange(len(pred.mean))
    total = np.hypot(pred.aleatoric_std, pred.epistemic_std)
    for j, ax in enumerate(axes):
        ax.plot(t, demos[:, :, j].T, color="0.75", lw=0.8)
        draw_trajectory_band(ax, t, pred.mean[:, j], total[:, j], alpha=0.15, label="+-2 std total")
        draw_trajectory_band(
            ax, t, pred.mean[:, j], pred.aleatoric_std[:, j], alpha=0.3, label="+-2 std aleatoric"
        )
        ax.plot(t, pred.mean[:, j], color="C0", lw=1.8, label="mean")
        ax.set_ylabel(dim_names[j])
    axes[0].legend(frameon=False, fontsize=8)
    axes[-1].set_xlabel("time step")
    fig.suptitle(title)
    return fig
