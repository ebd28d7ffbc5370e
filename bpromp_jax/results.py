"""Results of active-learning runs (:func:`bpromp_jax.experiment.run`): reading and summarising.

An *arm* is one (strategy spec, prediction rule) pair a run pours: a BGMM strategy spec without
a rule of its own (``"ours"``, ``"ours@0.01"``) gives one arm per rule of the run
(``"ours/mixture_mean"``, ``"ours/top_component"``), one with a rule
(``"ours@0.01/top_component"``) that arm alone, and a strategy that predicts without a rule
(``"gp"``, ``"conkey19"``) one arm, rule index 0 (its values are the same under every rule).
The runner pours the arms of :func:`arms`; :func:`summary`, the tables and ``benchmarks/claims.py``
read them back with :func:`run_arms`.

Arrays of a results dict (:func:`load_results`): ``cost``, ``trajectory_error`` (S, R, I, P, M),
``task_metrics`` (S, R, I, P, M, Q), ``mean_entropy`` (S, R, I), ``unavoidable_cost`` and
``reference_cost`` (R, M), for S strategies, R repetitions, I evaluations, P prediction rules,
M test contexts and Q task metrics.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from bpromp_jax import io


class Arm(NamedTuple):
    """One poured (strategy, prediction rule) pair of a run.

    Attributes:
        label: ``spec`` or ``spec/rule`` (``"gp"``, ``"ours/top_component"``,
            ``"ours@0.01/top_component"``): the key of :func:`summary` and the claims.
        strategy: index into the run's strategies (axis S).
        rule: index into the run's prediction rules (axis P).
    """

    label: str
    strategy: int
    rule: int


def strategy_name(spec: str) -> str:
    """The registered strategy of an arm spec ``name[@beta_0][/rule]``
    (``"ours@0.01/top_component"`` -> ``"ours"``)."""
    return spec.partition("/")[0].partition("@")[0]


def has_rules(spec: str) -> bool:
    """Whether the registered strategy of ``spec`` predicts by a selectable rule (the BGMM
    strategies, ``Strategy.predicts_by_rule``); False for a name the registry does not hold."""
    from bpromp_jax.strategies import ALIASES, STRATEGIES

    name = strategy_name(spec)
    cls = STRATEGIES.get(ALIASES.get(name, name))
    return cls is not None and bool(cls.predicts_by_rule)


def arm_labels(spec: str, rules: Sequence[str], with_rules: bool | None = None) -> list[tuple]:
    """(label, rule index) of the arms of strategy spec ``spec`` among the run's ``rules``.

    Args:
        spec: ``name[@beta_0][/rule]``.
        rules: the run's P prediction rules.
        with_rules: whether the strategy predicts by a rule (None: :func:`has_rules`).
    Returns:
        one pair per rule the spec is poured with (``("ours/top_component", 1)``), or
        ``[(spec, 0)]`` for a strategy without rules. ValueError for a rule not in ``rules``.
    """
    if not (has_rules(spec) if with_rules is None else with_rules):
        return [(spec, 0)]
    rules = list(rules)
    rule = spec.partition("/")[2]
    if rule:
        if rule not in rules:
            raise ValueError(f"{spec!r} is poured with {rule!r}, not among the rules {rules}")
        return [(spec, rules.index(rule))]
    return [(f"{spec}/{r}", p) for p, r in enumerate(rules)]


def arms(
    strategies: Sequence[str],
    predictions: Sequence[str],
    with_rules: Sequence[bool] | None = None,
) -> list[Arm]:
    """Every arm of a run, in the order strategy, then rule (the runner's batch order).

    Args:
        strategies: the S strategy specs. predictions: the P prediction rules.
        with_rules: per strategy, whether it predicts by a rule (None: :func:`has_rules`).
    """
    flags = [None] * len(strategies) if with_rules is None else list(with_rules)
    if len(flags) != len(strategies):
        raise ValueError(f"with_rules has {len(flags)} entries for {len(strategies)} strategies")
    return [
        Arm(label, s, p)
        for s, (spec, flag) in enumerate(zip(strategies, flags, strict=True))
        for label, p in arm_labels(str(spec), [str(r) for r in predictions], flag)
    ]


def run_arms(results: Mapping[str, Any]) -> list[Arm]:
    """The arms of a results dict (its ``strategies`` and ``predictions``; which strategies
    predict by a rule from its ``predicts_by_rule``, else by :func:`has_rules`)."""
    with_rules = results.get("predicts_by_rule")
    return arms(
        [str(s) for s in results["strategies"]],
        [str(p) for p in results["predictions"]],
        None if with_rules is None else [bool(r) for r in with_rules],
    )


def load_results(path: str | Path) -> dict:
    """A results (or checkpoint) file: arrays plus ``config`` parsed from JSON.

    Files of runs with one prediction rule and no trajectory metric get the rule axis
    (``cost`` (S, R, I + 1, 1, M), ``predictions`` ["mixture_mean"]) and a NaN
    ``trajectory_error``; files of runs with one shared test set get it per repetition
    (``test_contexts`` (R, M, D_c), ``reference_cost`` and ``unavoidable_cost`` (R, M)), and
    files without further offline metrics an empty ``task_metrics`` (..., 0): every results
    file reads the same way.
    """
    arrays = io.load_npz(path)
    arrays["config"] = json.loads(str(arrays.pop("config_json")))
    if arrays["cost"].ndim == 4:
        arrays["cost"] = arrays["cost"][:, :, :, None]
        arrays.setdefault("predictions", np.array(["mixture_mean"]))
    if "trajectory_error" not in arrays:
        arrays["trajectory_error"] = np.full(arrays["cost"].shape, np.nan)
    if "eval_at" not in arrays and "n_demos" in arrays:
        arrays["eval_at"] = arrays["n_demos"]
    if "task_metrics" not in arrays:
        arrays["task_metrics"] = np.zeros((*arrays["cost"].shape, 0))
    arrays.setdefault("task_metric_names", np.array([], dtype=str))
    # one set of test contexts shared by every repetition: one per repetition
    n_r, tests = arrays["cost"].shape[1], arrays.get("test_contexts")
    if tests is not None and tests.ndim == 2:
        arrays["test_contexts"] = np.broadcast_to(tests, (n_r, *tests.shape))
        for name in ("reference_cost", "unavoidable_cost"):
            if name in arrays:
                arrays[name] = np.broadcast_to(arrays[name], (n_r, tests.shape[0]))
    return arrays


def feasible_mask(results: Mapping[str, Any]) -> np.ndarray:
    """(R, M) whether each repetition's test context is feasible (no unavoidable cost; all
    feasible where the run recorded none)."""
    cost = np.asarray(results["cost"])
    unavoidable = results.get("unavoidable_cost")
    if unavoidable is None:
        return np.ones((cost.shape[1], cost.shape[-1]), bool)
    return np.asarray(unavoidable) == 0


def feasible_mean(values: np.ndarray, feasible: np.ndarray) -> np.ndarray:
    """Mean over the last axis (test contexts, M) of ``values`` (R, ..., M) where ``feasible``
    (R, M) holds (each repetition its own set); NaN for a repetition without any."""
    mask = np.asarray(feasible, bool).reshape(len(feasible), *[1] * (values.ndim - 2), -1)
    count = mask.sum(-1)
    total = np.where(mask, values, 0.0).sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def _curve(values: np.ndarray, digits: int = 3, statistic=np.nanmean) -> list:
    """``statistic`` (the mean; ``np.nanstd``: the standard deviation) over repetitions (axis 0)
    per stage, None where nothing was measured."""
    done = np.any(np.isfinite(values), axis=0)
    curve = np.full(values.shape[1], np.nan)
    curve[done] = statistic(values[:, done], axis=0)
    return [None if not np.isfinite(v) else round(float(v), digits) for v in curve]


def summary(results: Mapping[str, Any]) -> dict:
    """What ``summary.json`` holds: the stages (``n_demos``, ``eval_at``), the test contexts and
    their feasibility, the demonstrator's mean cost (all, feasible, infeasible test contexts)
    and, per arm label (:func:`run_arms`), a list over ``n_demos`` (None where not measured) of
    the means over repetitions of: the mean entropy (``mean_entropy``), the task cost over the
    test contexts (``cost_mean``, its standard deviation over repetitions ``cost_std``), minus
    the demonstrator's (``cost_minus_demonstrator``), over the feasible and the infeasible
    ones apart (``cost_feasible``, ``cost_infeasible``, where both occur), the trajectory error
    and each task metric."""
    ref = results.get("reference_cost")  # (R, M)
    feasible = feasible_mask(results)  # (R, M)
    tests = np.asarray(results["test_contexts"])
    out = {
        "n_demos": np.asarray(results["n_demos"]).tolist(),
        "eval_at": np.asarray(results["eval_at"]).tolist(),
        "test_contexts": tests.round(4).tolist(),
        "feasible": feasible.tolist(),
        "feasible_share": round(float(np.mean(feasible)), 3),
    }
    if ref is not None:
        out["demonstrator_cost"] = {
            "all": round(float(np.mean(ref)), 3),
            "feasible": round(float(np.mean(ref[feasible])), 3) if feasible.any() else None,
            "infeasible": round(float(np.mean(ref[~feasible])), 3) if (~feasible).any() else None,
        }
    names = [str(n) for n in results.get("task_metric_names", [])]
    for label, s, p in run_arms(results):
        cost = results["cost"][s, :, :, p]  # (R, I, M)
        per_rep = np.mean(cost, axis=-1)  # NaN at stages without pours
        entry = {
            "mean_entropy": _curve(results["mean_entropy"][s], 4),
            "cost_mean": _curve(per_rep),
            "cost_std": _curve(per_rep, statistic=np.nanstd),
            "trajectory_error": _curve(np.mean(results["trajectory_error"][s, :, :, p], -1), 5),
        }
        for q, name in enumerate(names):
            entry[name] = _curve(np.mean(results["task_metrics"][s, :, :, p, :, q], -1), 4)
        if ref is not None:
            entry["cost_minus_demonstrator"] = _curve(np.mean(cost - ref[:, None], axis=-1))
        if feasible.any() and not feasible.all():
            entry["cost_feasible"] = _curve(feasible_mean(cost, feasible))
            entry["cost_infeasible"] = _curve(feasible_mean(cost, ~feasible))
        out[label] = entry
    return out


def format_table(info: Mapping[str, Any], max_columns: int = 8) -> str:
    """A :func:`summary` as a text table: an arm per row, a number of demonstrations per
    column (the first, the last and evenly spaced ones between, at most ``max_columns``),
    cells 'task cost / mean entropy' ('-' where not poured), then the demonstrator's cost."""
    stages = list(info["eval_at"])
    if len(stages) > max_columns:  # keep the first, the last and evenly spaced ones
        keep = np.unique(np.linspace(0, len(stages) - 1, max_columns).round().astype(int))
        stages = [stages[i] for i in keep]
    index = [info["n_demos"].index(n) for n in stages]
    rows = [k for k in info if isinstance(info[k], dict) and "cost_mean" in info[k]]
    width = max(len(r) for r in rows) + 2
    lines = ["task cost (balls) / mean epistemic entropy, by number of demonstrations"]
    lines.append(" " * width + "".join(f"{n:>14d}" for n in stages))
    for r in rows:
        e = info[r]
        cells = [
            f"{e['cost_mean'][i]:.2f} / {e['mean_entropy'][i]:.1f}".rjust(14)
            if e["cost_mean"][i] is not None
            else "-".rjust(14)
            for i in index
        ]
        lines.append(r.ljust(width) + "".join(cells))
    if "demonstrator_cost" in info:
        lines.append(f"demonstrator: {info['demonstrator_cost']['all']:.2f} balls")
    return "\n".join(lines)


def metric_table(results: Mapping[str, Any], metric: str = "cost", subset: str = "all") -> str:
    """A markdown table of ``metric`` ("cost" or "trajectory_error"): an arm per row, a column
    per number of demonstrations at which every arm was measured, cells 'mean (std over
    repetitions)' of the per-repetition mean over the test contexts of ``subset``: "all",
    "feasible" or "infeasible" (by the unavoidable cost; "" when the run has none of them) or
    "minus_demonstrator" (the cost minus the demonstrator's at the same context)."""
    values = np.asarray(results[metric], float)  # (S, R, I, P, M)
    feasible = feasible_mask(results)  # (R, M)
    if subset == "minus_demonstrator":
        per = np.mean(values - np.asarray(results["reference_cost"])[:, None, None], axis=-1)
    elif subset in ("feasible", "infeasible"):
        keep = feasible if subset == "feasible" else ~feasible
        if not keep.any():
            return ""
        per = np.moveaxis(feasible_mean(np.moveaxis(values, 1, 0), keep), 0, 1)
    else:
        per = np.mean(values, axis=-1)  # (S, R, I, P)
    n_demos = np.asarray(results["n_demos"]).tolist()
    arm_list = run_arms(results)
    done = [
        e
        for e in range(len(n_demos))
        if all(np.isfinite(per[s, :, e, p]).any() for _, s, p in arm_list)
    ]
    lines = ["| strategy | " + " | ".join(str(n_demos[e]) for e in done) + " |"]
    lines.append("| --- | " + " | ".join("---" for _ in done) + " |")
    digits = 2 if metric == "cost" else 3
    for label, s, p in arm_list:
        cells = [
            f"{np.nanmean(per[s, :, e, p]):.{digits}f} ({np.nanstd(per[s, :, e, p]):.{digits}f})"
            for e in done
        ]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
