"""benchmarks/claims.py: the verdicts follow the paired Wilcoxon tests of SciPy."""

from pathlib import Path

import numpy as np
import pytest
from scipy.stats import wilcoxon

from benchmarks import claims


@pytest.fixture(autouse=True)
def fewer_resamples(monkeypatch, request):
    """999 bootstrap resamples instead of 9,999 where the intervals are not what is tested."""
    if "bootstrap" not in request.node.name:
        monkeypatch.setitem(claims.BOOTSTRAP, "n_resamples", 999)


def _results(offsets: dict, n_rep=20, seed=0):
    """Fake 1-D results: strategy s's cost at every stage is base + offsets[s] (per rule)."""
    rng = np.random.default_rng(seed)
    names = ["ours", "random", "gp", "conkey19"]
    n_demos = np.arange(2, 23)
    cost = np.full((4, n_rep, len(n_demos), 2, 3), np.nan)
    base = 10 + rng.normal(size=(n_rep, len(n_demos), 1, 3))
    for s, name in enumerate(names):
        cost[s] = base + np.asarray(offsets.get(name, [0.0, 0.0]))[None, None, :, None]
        cost[s] += 0.3 * rng.normal(size=cost[s].shape)
    cost[:, :, 1::2] = np.nan  # poured at every other stage
    entropy = 5 + rng.normal(size=(4, n_rep, len(n_demos)))
    entropy[0] -= 2.0
    return {
        "strategies": np.array(names),
        "predictions": np.array(["mixture_mean", "top_component"]),
        "n_demos": n_demos,
        "cost": cost,
        "trajectory_error": cost / 10,
        "mean_entropy": entropy,
        "config": {"task": {"task": "1d"}, "experiment": {"seed": seed}},
    }


def test_verdicts_and_p_values():
    res = _results({"ours": [2.0, -2.0], "gp": [0.0, 0.0], "conkey19": [0.0, 0.0]})
    ev = claims.evaluate_run(res)
    mm = {c["claim"]: c for c in ev["rules"]["mixture_mean (all)"]}
    top = {c["claim"]: c for c in ev["rules"]["top_component (all)"]}
    assert mm["Ours lowers the mean epistemic entropy faster than Random"]["verdict"] == "holds"
    assert mm["Ours beats Conkey19"]["verdict"] == "reversed"  # Ours is 2 balls worse
    assert top["Ours beats Conkey19"]["verdict"] == "holds"
    assert top["BGMM strategies beat GP at every stage: Random"]["verdict"] == "not shown"
    # stages: only the poured ones from 3 on (4, 6, ..., 22)
    tests = top["Ours beats Conkey19"]["tests"]
    assert [t["at"][0] for t in tests] == list(range(4, 23, 2))
    one = top["Ours has a lower task cost than Random at 5 demonstrations"]
    assert one["tests"] == [] and one["verdict"] == "not measured"  # stage 5 was not poured
    # the p-value is SciPy's on the per-repetition means over the test contexts
    s_ours, s_c = 0, 3
    e = list(res["n_demos"]).index(10)
    a = res["cost"][s_ours, :, e, 1].mean(-1)
    b = res["cost"][s_c, :, e, 1].mean(-1)
    t10 = next(t for t in tests if t["at"][0] == 10)
    assert t10["p_raw"] == pytest.approx(wilcoxon(a, b).pvalue, rel=1e-12)
    # Holm across the claim's 10 stages: the smallest raw p-value is multiplied by 10
    smallest = min(tests, key=lambda t: t["p_raw"])
    assert smallest["p"] == pytest.approx(min(1.0, 10 * smallest["p_raw"]), rel=1e-12)
    assert all(t["p"] >= t["p_raw"] for t in tests)
    table = claims.markdown([ev])
    assert table.count("\n") == 1 + len(claims.CLAIMS["1d"]) and "**reversed**" in table


def test_single_stage_claim_and_cli(tmp_path):
    res = _results({"ours": [-3.0, 3.0]})  # ours cheaper under one rule, dearer under the other
    res["cost"][:, :, 3] = res["cost"][:, :, 2]  # pour stage 5 as well
    ev = claims.evaluate_run(res)
    one = next(c for c in ev["rules"]["mixture_mean (all)"] if "at 5" in c["claim"])
    assert one["verdict"] == "holds" and one["tests"][0]["at"] == [5, 5]
    other = next(c for c in ev["rules"]["top_component (all)"] if "at 5" in c["claim"])
    assert other["verdict"] == "reversed"
    with pytest.raises(SystemExit, match="not found"):
        claims.main([str(tmp_path / "missing")])


def test_questions_beyond_the_paper_are_asked_of_runs_with_ours_density():
    """A run with Ours-density gets its comparisons with Ours and Random (cost under each rule,
    entropy), judged like the paper's claims; a run without it gets none of them."""
    res = _results({"ours": [2.0, 2.0], "conkey19": [-1.0, 1.0]})
    # the fake run's fourth strategy renamed: Ours-density 2 balls better than Ours
    res["strategies"] = np.array(["ours", "random", "gp", "ours_density"])
    assert not any("beyond" in c.text for c in claims.claims_of(_results({})))
    ev = claims.evaluate_run(res)
    mm = {c["claim"]: c for c in ev["rules"]["mixture_mean (all)"]}
    assert (
        mm["(beyond the paper) Ours-density has a lower task cost than Ours"]["verdict"] == "holds"
    )
    against_random = mm["(beyond the paper) Ours-density has a lower task cost than Random"]
    assert against_random["verdict"] == "holds"  # 1 ball better (base - 1 vs base)
    top = {c["claim"]: c for c in ev["rules"]["top_component (all)"]}
    assert top["(beyond the paper) Ours-density has a lower task cost than Random"]["verdict"] == (
        "reversed"
    )
    # entropy: Ours is 2 nats lower than every other strategy, Ours-density is not
    entropy = "(beyond the paper) Ours-density lowers the mean epistemic entropy faster than Ours"
    assert mm[entropy]["verdict"] == "reversed"
    assert "Ours-density" in claims.markdown([ev])


def test_two_runs_are_compared_paired_by_repetition():
    """``compare_runs`` (``--against``): per arm and shared poured stage, SciPy's paired
    Wilcoxon test of the two runs' per-repetition means; runs that are not paired (another
    seed, other test contexts, a strategy at another position) are refused."""
    a, b = _results({"ours": [1.0, 1.0]}), _results({"ours": [0.0, 0.0]})
    for r in (a, b):
        r["config"]["experiment"] = {"seed": 0}
        r["test_contexts"] = np.linspace(0.2, 0.8, 3)[:, None]
    rows = claims.compare_runs(a, b)
    ours = [r for r in rows if r["arm"] == "ours/mixture_mean"]
    assert [r["n_demos"] for r in ours] == list(range(2, 23, 2))  # the poured stages
    e = list(a["n_demos"]).index(10)
    x, y = a["cost"][0, :, e, 0].mean(-1), b["cost"][0, :, e, 0].mean(-1)
    at10 = next(r for r in ours if r["n_demos"] == 10)
    assert at10["p"] == pytest.approx(wilcoxon(x, y).pvalue, rel=1e-12)
    assert at10["outcome"] == "higher"  # run a's Ours is 1 ball worse
    assert next(r for r in rows if r["arm"] == "gp" and r["n_demos"] == 10)["outcome"] == "equal"
    assert "ours/top_component" in claims.compare_runs_markdown(rows)
    b["mean_entropy"] = b["mean_entropy"].copy()
    b["mean_entropy"][0] -= 1.0 + 0.1 * np.random.default_rng(1).normal(
        size=b["mean_entropy"][0].shape
    )
    entropy = claims.compare_runs(a, b, "mean_entropy")  # rule-free: b's Ours is ~1 nat lower
    ours10 = next(r for r in entropy if r["arm"] == "ours/mixture_mean" and r["n_demos"] == 10)
    x, y = a["mean_entropy"][0, :, e], b["mean_entropy"][0, :, e]
    assert ours10["outcome"] == "higher" and ours10["p"] == pytest.approx(wilcoxon(x, y).pvalue)
    assert next(r for r in entropy if r["arm"] == "gp" and r["n_demos"] == 10)["p"] == 1.0
    moved = dict(b, strategies=b["strategies"][[1, 0, 2, 3]])  # Random before Ours
    with pytest.raises(ValueError, match=r"\['ours', 'random'\] stand at other positions"):
        claims.compare_runs(a, moved)
    b["config"]["experiment"] = {"seed": 1}
    with pytest.raises(ValueError, match="different seeds"):
        claims.compare_runs(a, b)


def test_the_command_line_refuses_runs_that_are_not_paired():
    """``claims.py RUN --against OTHER`` on the shipped 1-D runs: Random stands second in the
    held-out run and third in the density run, so the command stops with that reason."""
    root = Path(__file__).resolve().parents[1] / "benchmarks" / "results"
    args = [str(root / "al_1d_density"), "--against", str(root / "al_1d_heldout")]
    with pytest.raises(SystemExit, match=r"\['random'\] stand at other positions"):
        claims.main(args)


def test_versus_compares_every_arm_with_one_strategy_of_the_other_run(capsys):
    """``--versus random``: run a's arms against run b's Random of the same rule, SciPy's
    paired test on the per-repetition means; positions do not matter; an unknown strategy is
    named."""
    a = _results({"ours": [1.0, 1.0]})
    b = _results({"random": [3.0, -1.0]})  # the same base per repetition: paired
    for r in (a, b):
        r["config"]["experiment"] = {"seed": 0}
        r["test_contexts"] = np.linspace(0.2, 0.8, 3)[:, None]
    b["strategies"] = b["strategies"][[1, 0, 2, 3]]  # Random first: allowed with versus
    b["cost"] = b["cost"][[1, 0, 2, 3]]
    rows = claims.compare_runs(a, b, versus="random")
    e = list(a["n_demos"]).index(10)
    top = next(
        r
        for r in rows
        if r["arm"] == "ours/top_component vs random/top_component" and r["n_demos"] == 10
    )
    x, y = a["cost"][0, :, e, 1].mean(-1), b["cost"][0, :, e, 1].mean(-1)
    assert top["p"] == pytest.approx(wilcoxon(x, y).pvalue, rel=1e-12)
    assert top["outcome"] == "higher"  # Ours +1 against Random -1
    mm = next(
        r
        for r in rows
        if r["arm"] == "ours/mixture_mean vs random/mixture_mean" and r["n_demos"] == 10
    )
    assert mm["outcome"] == "lower"  # Ours +1 against Random +3
    assert not any(r["arm"].startswith("gp") for r in rows)  # no rule to match
    with pytest.raises(ValueError, match="no strategy 'ours_density'"):
        claims.compare_runs(a, b, versus="ours_density")
    with pytest.raises(SystemExit) as stop:  # argparse's usage error, before any file is read
        claims.main(["no_such_run", "--versus", "random"])
    assert stop.value.code == 2 and "--versus needs --against" in capsys.readouterr().err


def test_holm_adjustment_by_hand():
    np.testing.assert_allclose(claims.holm([0.01, 0.04, 0.03]), [0.03, 0.06, 0.06])
    np.testing.assert_allclose(claims.holm([0.5, 0.001]), [0.5, 0.002])


def test_the_paired_effect_and_its_bootstrap_interval():
    """The effect is the mean paired difference; its 95 % interval covers a known offset of
    1.0 in at least 34 of 40 draws (expected 38), and shrinks with more repetitions."""
    rng = np.random.default_rng(5)
    covered, widths = 0, {}
    for n in (20, 80):
        for _ in range(40):
            b = rng.normal(size=n)
            a = b + 1.0 + rng.normal(size=n)
            mean, low, high = claims.effect(a, b)
            assert mean == pytest.approx(np.mean(a - b)) and low < mean < high
            covered += n == 20 and low <= 1.0 <= high
            widths.setdefault(n, []).append(high - low)
    assert covered >= 34
    assert np.mean(widths[80]) < 0.7 * np.mean(widths[20])
    assert claims.effect(np.ones(5), np.zeros(5)) == (1.0, 1.0, 1.0)


def test_blocks_pool_and_a_reversing_block_contests_the_verdict():
    """Three blocks: pooled verdicts on their 60 repetitions; each block judged alone; a block
    whose Ours is worse contests a pooled "holds"."""
    good = [_results({"ours": [-3.0, -3.0]}, seed=s) for s in (1, 2)]
    bad = _results({"ours": [2.0, 2.0]}, seed=3)
    ev = claims.evaluate_run([*good, bad])
    assert ev["n_blocks"] == 3 and ev["n_repetitions"] == 60
    row = next(c for c in ev["rules"]["mixture_mean (all)"] if "Conkey19" in c["claim"])
    assert [b["verdict"] for b in row["blocks"]] == ["holds", "holds", "reversed"]
    assert row["verdict"] == "contested" and row["pooled_verdict"] in (
        "holds",
        "mixed",
        "not shown",
    )
    pooled = claims.pool([*good, bad])
    assert pooled["cost"].shape[1] == 60
    np.testing.assert_array_equal(pooled["cost"][:, 40:], bad["cost"])
    ok = claims.evaluate_run(good)
    row = next(c for c in ok["rules"]["top_component (all)"] if "Conkey19" in c["claim"])
    assert row["verdict"] == "holds" == row["pooled_verdict"]
    assert "blocks: holds, holds" in claims.markdown([ok])
    ok["blocks_listed"] = 3  # a folder of 3 blocks, 2 of them complete (--partial)
    table = claims.markdown([ok], ["top_component (all)"])
    assert "| 1d (2 of 3 blocks) |" in table and "mixture_mean" not in table


def test_feasible_subset_uses_each_repetitions_own_feasible_contexts():
    """Per-repetition test sets: the feasible mean of a repetition averages its own feasible
    contexts only; a claim tested on the feasible subset sees only those costs."""
    res = _results({"ours": [0.0, 0.0]}, n_rep=20)
    m = res["cost"].shape[-1]
    rng = np.random.default_rng(0)
    unavoidable = (rng.random((20, m)) < 0.4).astype(float)
    unavoidable[:, 0] = 0.0  # every repetition has a feasible context
    res["unavoidable_cost"] = unavoidable
    # Ours is 3 balls worse at the infeasible contexts only
    res["cost"][0] += 3.0 * (unavoidable > 0)[:, None, None, :]
    ev = claims.evaluate_run(res)
    conkey = "Ours beats Conkey19"
    all_ = next(c for c in ev["rules"]["mixture_mean (all)"] if c["claim"] == conkey)
    feasible = next(c for c in ev["rules"]["mixture_mean (feasible)"] if c["claim"] == conkey)
    assert all_["verdict"] == "reversed" and feasible["verdict"] == "not shown"
    got = claims.per_repetition(res, "ours", 0, "cost", "feasible")
    e = 2
    want = [res["cost"][0, r, e, 0][unavoidable[r] == 0].mean() for r in range(20)]
    np.testing.assert_allclose(got[:, e], want)


def test_best_configuration_and_metric_correlations():
    """The best arm is the one of the lowest mean cost; an arm 3 balls worse is not as good as
    it, one equal to it is; the correlation of a metric that is the cost plus noise is high,
    of pure noise about zero."""
    res = _results({"ours": [-3.0, -3.0], "gp": [0.0, 0.0], "conkey19": [-3.0, -3.0]})
    rows = claims.best_configuration(res)
    best = rows[0]
    assert best["best"] and best["arm"].split("/")[0] in ("ours", "conkey19")
    by_arm = {r["arm"]: r for r in rows}
    assert (
        not by_arm["gp"]["as_good_as_best"] and not by_arm["random/mixture_mean"]["as_good_as_best"]
    )
    assert by_arm["conkey19"]["as_good_as_best"] and by_arm["ours/mixture_mean"]["as_good_as_best"]
    rng = np.random.default_rng(1)
    res["trajectory_error"] = res["cost"] + 0.1 * rng.normal(size=res["cost"].shape)
    res["task_metrics"] = rng.normal(size=(*res["cost"].shape, 1))
    res["task_metric_names"] = np.array(["noise"])
    corr = claims.metric_correlations(res, subset="all")
    assert corr["trajectory_error"]["spearman"] > 0.9 and abs(corr["noise"]["spearman"]) < 0.1


def test_blocks_that_repeat_a_seed_or_differ_are_not_pooled(tmp_path):
    """Two copies of one block would count its repetitions twice; blocks of other settings are
    other experiments; a folder of blocks one of which is not complete is refused unless
    --partial (then judged on the complete ones)."""
    a, b = _results({}, seed=1), _results({}, seed=1)
    with pytest.raises(ValueError, match="seeds"):
        claims.pool([a, b])
    c = _results({}, seed=2)
    c["config"]["experiment"]["n_repetitions"] = 7
    with pytest.raises(ValueError, match="configurations differ"):
        claims.pool([a, c])
    import json

    from bpromp_jax import io

    run = tmp_path / "blocks"
    for k in (0, 1):
        (run / f"block{k}").mkdir(parents=True)
    listing = {"blocks": [{"out": str(run / f"block{k}"), "seed": k} for k in (0, 1)]}
    (run / "blocks.json").write_text(json.dumps(listing))
    res = _results({}, seed=0)
    arrays = {k: v for k, v in res.items() if k != "config"}
    io.save_npz(
        run / "block0" / "results.npz", {**arrays, "config_json": json.dumps(res["config"])}
    )
    with pytest.raises(SystemExit, match="block1 are not complete"):
        claims.load_blocks(run)
    _, blocks = claims.load_blocks(run, partial=True)
    assert len(blocks) == 1 and blocks[0]["cost"].shape == res["cost"].shape
