"""bpromp_jax.results: the arms of a run, the summary and the tables, against values computed by
hand on a results dict of 2 strategies, 2 repetitions, 2 evaluations, 2 rules, 2 test contexts."""

import json

import numpy as np
import pytest

from bpromp_jax import experiment, results

nan = np.nan
RULES = ["mixture_mean", "top_component"]


def test_arms_of_specs_with_and_without_rules():
    """A BGMM spec without a rule: one arm per rule; with its own rule: that one; a strategy
    without rules: one arm at rule index 0."""
    specs = ["ours", "ours@0.01/top_component", "gp", "random@auto"]
    assert results.arms(specs, RULES) == [
        ("ours/mixture_mean", 0, 0),
        ("ours/top_component", 0, 1),
        ("ours@0.01/top_component", 1, 1),
        ("gp", 2, 0),
        ("random@auto/mixture_mean", 3, 0),
        ("random@auto/top_component", 3, 1),
    ]
    assert results.arms(["mine"], RULES, with_rules=[True]) == [
        ("mine/mixture_mean", 0, 0),
        ("mine/top_component", 0, 1),
    ]
    assert results.arms(["ours"], RULES, with_rules=[False]) == [("ours", 0, 0)]
    assert [a.label for a in results.arms(["ours", "gp"], ["top_component"])] == [
        "ours/top_component",
        "gp",
    ]
    with pytest.raises(ValueError, match="not among the rules"):
        results.arms(["ours/top_component"], ["mixture_mean"])
    with pytest.raises(ValueError, match="1 entries for 2 strategies"):
        results.arms(["ours", "gp"], RULES, with_rules=[True])


@pytest.mark.parametrize(
    "spec, expected",
    [("ours", True), ("random@auto", True), ("lookahead@auto/top_component", True),
     ("ours_density", True), ("gp", False), ("conkey19", False), ("unregistered", False)],
)  # fmt: skip
def test_which_strategies_predict_by_a_rule(spec, expected):
    assert results.has_rules(spec) is expected


def tiny_results() -> dict:
    """S = 2 (ours, gp), R = 2, I = 2 (n_demos 2, 3; poured at 2 only), P = 2, M = 2."""
    cost = np.full((2, 2, 2, 2, 2), nan)
    cost[0, :, 0, 0] = [[1.0, 3.0], [5.0, 7.0]]  # ours / mixture_mean
    cost[0, :, 0, 1] = [[2.0, 2.0], [2.0, 4.0]]  # ours / top_component
    cost[1, :, 0, :] = [[[4.0, 4.0]] * 2, [[8.0, 6.0]] * 2]  # gp: the same under both rules
    metrics = np.zeros((*cost.shape, 1))
    metrics[..., 0] = 0.25
    return {
        "strategies": np.array(["ours", "gp"]),
        "predictions": np.array(RULES),
        "n_demos": np.array([2, 3]),
        "eval_at": np.array([2]),
        "test_contexts": np.array([[[0.1], [0.9]], [[0.2], [0.8]]]),
        "cost": cost,
        "mean_entropy": np.array([[[10.0, 8.0], [12.0, 6.0]], [[1.0, 1.0], [3.0, 1.0]]]),
        "trajectory_error": np.full(cost.shape, 0.5),
        "task_metrics": metrics,
        "task_metric_names": np.array(["peak_tilt_error"]),
        "reference_cost": np.array([[1.0, 1.0], [1.0, 3.0]]),
        "unavoidable_cost": np.array([[0.0, 1.0], [0.0, 0.0]]),
    }


def test_summary_by_hand():
    info = json.loads(json.dumps(results.summary(tiny_results())))
    assert info["n_demos"] == [2, 3] and info["eval_at"] == [2]
    assert info["feasible"] == [[True, False], [True, True]] and info["feasible_share"] == 0.75
    # the demonstrator: all (1 + 1 + 1 + 3) / 4, feasible (1 + 1 + 3) / 3, infeasible 1
    assert info["demonstrator_cost"] == {"all": 1.5, "feasible": 1.667, "infeasible": 1.0}
    assert set(info) >= {"ours/mixture_mean", "ours/top_component", "gp"}
    mixture = info["ours/mixture_mean"]
    # per repetition at 2 demonstrations: (1 + 3) / 2 = 2 and (5 + 7) / 2 = 6; not poured at 3
    assert mixture["cost_mean"] == [4.0, None] and mixture["cost_std"] == [2.0, None]
    # minus the demonstrator: ((0 + 2) / 2 + (4 + 4) / 2) / 2 = 2.5
    assert mixture["cost_minus_demonstrator"] == [2.5, None]
    # feasible: repetition 0 its first context only (1), repetition 1 both (6) -> 3.5;
    # infeasible: repetition 0's second context (3), repetition 1 has none
    assert mixture["cost_feasible"] == [3.5, None] and mixture["cost_infeasible"] == [3.0, None]
    assert mixture["mean_entropy"] == [11.0, 7.0]  # the entropy is measured at every stage
    assert mixture["trajectory_error"] == [0.5, 0.5] and mixture["peak_tilt_error"] == [0.25] * 2
    assert info["ours/top_component"]["cost_mean"] == [2.5, None]  # (2 + 3) / 2
    assert info["gp"]["cost_mean"] == [5.5, None] and info["gp"]["mean_entropy"] == [2.0, 1.0]


def test_format_table_by_hand():
    table = results.format_table(results.summary(tiny_results())).splitlines()
    assert table[0].startswith("task cost (balls) / mean epistemic entropy")
    assert table[1].split() == ["2"]  # only the poured stage is a column
    assert table[2].split() == ["ours/mixture_mean", "4.00", "/", "11.0"]
    assert table[4].split() == ["gp", "5.50", "/", "2.0"]
    assert table[-1] == "demonstrator: 1.50 balls"
    info = {"n_demos": list(range(2, 12)), "eval_at": list(range(2, 12))}
    info["a"] = {"cost_mean": [1.0] * 10, "mean_entropy": [2.0] * 10}
    # at most 4 columns: the first, the last and evenly spaced ones between
    header = results.format_table(info, max_columns=4).splitlines()[1]
    assert header.split() == ["2", "5", "8", "11"]


def test_metric_tables_by_hand():
    res = tiny_results()
    rows = results.metric_table(res).splitlines()
    assert rows[0] == "| strategy | 2 |"  # stage 3 was not poured
    assert rows[2] == "| ours/mixture_mean | 4.00 (2.00) |"
    assert rows[4] == "| gp | 5.50 (1.50) |"
    assert results.metric_table(res, subset="feasible").splitlines()[2] == (
        "| ours/mixture_mean | 3.50 (2.50) |"
    )
    assert results.metric_table(res, subset="minus_demonstrator").splitlines()[2] == (
        "| ours/mixture_mean | 2.50 (1.50) |"
    )
    assert results.metric_table(res, "trajectory_error").splitlines()[2] == (
        "| ours/mixture_mean | 0.500 (0.000) | 0.500 (0.000) |"
    )
    res["unavoidable_cost"] = np.zeros((2, 2))
    assert results.metric_table(res, subset="infeasible") == ""


def test_feasible_mean_and_mask_by_hand():
    values = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    feasible = np.array([[True, False, True], [False, False, False]])
    np.testing.assert_array_equal(results.feasible_mean(values, feasible), [2.0, nan])
    res = tiny_results()
    np.testing.assert_array_equal(results.feasible_mask(res), [[True, False], [True, True]])
    del res["unavoidable_cost"]
    assert results.feasible_mask(res).all() and results.feasible_mask(res).shape == (2, 2)


def test_experiment_keeps_load_results():
    assert experiment.load_results is results.load_results
