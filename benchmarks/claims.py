"""The paper's claims tested on active-learning results: one verdict table per task and rule.

Reads the ``results.npz`` of :mod:`benchmarks.active_learning` runs -- a run folder, or a folder
of blocks (``--blocks``: ``block0/``, ``block1/``, ... with distinct seeds and test sets) -- and
tests each claim of the paper (Sec. V-B, Figs. 4-6) on the paired repetitions (a repetition's
strategies share their initial demonstrations and test contexts) with the two-sided Wilcoxon
signed-rank test (``scipy.stats.wilcoxon``), per prediction rule of the BGMM strategies and per
subset of the test contexts (all of them; the feasible ones, where the pitcher holds what the
mug should receive). The statistic of a repetition is its task cost averaged over the test
contexts of the subset (or, with ``--metric trajectory_error``, the RMS trajectory error to the
demonstrator, averaged likewise). Beside each p-value: the paired effect, the mean difference
a - b over the repetitions, with its bootstrap 95 % interval (``scipy.stats.bootstrap``, BCa,
9,999 resamples, seeded).

Verdicts, at level ``--alpha`` (0.05), on each block and on the blocks pooled (their
repetitions together):

* a claim at one stage ("Ours at 5 beats Random at 10"): **holds** if a's mean is lower with
  p < alpha, **reversed** if it is higher with p < alpha, else **not shown**;
* a claim over the run ("Ours beats GP"), tested at every poured stage from 3 demonstrations
  on, the p-values Holm-corrected across those stages: **holds** if a is significantly lower
  at half of them or more and significantly higher at none, **reversed** if significantly
  higher at half or more and lower at none, **mixed** if both occur, else **not shown**;
* the entropy claim compares the mean epistemic entropy in the same way (it does not depend on
  the rule or the subset).

The verdict reported is the pooled one where no block contradicts it: pooled **holds** with a
block **reversed** (or pooled reversed with a block holding) is **contested**.

Usage::

    python benchmarks/claims.py benchmarks/results/al_1d_blocks benchmarks/results/al_2d_blocks
    python benchmarks/claims.py RUN ... --json claims.json --metric trajectory_error --tables
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bpromp_jax.results import feasible_mask, feasible_mean, load_results, metric_table, run_arms

#: the subsets of test contexts every claim is tested on
SUBSETS = ("all", "feasible")
#: bootstrap of the paired effect: resamples, interval, seed (fixed: the same table every time)
BOOTSTRAP = {"n_resamples": 9999, "confidence_level": 0.95, "seed": 0}


class Claim(NamedTuple):
    """A claim of the paper: arm ``a`` beats ``b`` (lower task metric, or lower entropy for
    ``kind="entropy"``), at ``a_at`` / ``b_at`` demonstrations, or at every poured stage from 3
    demonstrations on when they are None. ``a`` and ``b`` are strategies as a run names them,
    without the rule (``ours``, ``ours@0.01``, ``random@auto``): under each rule column the arm
    of that rule is tested."""

    text: str
    a: str
    b: str
    a_at: int | None = None
    b_at: int | None = None
    kind: str = "cost"


ENTROPY = Claim("Ours lowers the mean epistemic entropy faster than Random", "ours", "random")
ENTROPY = ENTROPY._replace(kind="entropy")
CLAIMS = {
    "1d": [
        ENTROPY,
        Claim("Ours has a lower task cost than Random at 5 demonstrations", "ours", "random", 5, 5),
        Claim("BGMM strategies beat GP at every stage: Ours", "ours", "gp"),
        Claim("BGMM strategies beat GP at every stage: Random", "random", "gp"),
        Claim("Ours beats Conkey19", "ours", "conkey19"),
    ],
    "2d": [
        ENTROPY,
        Claim("Ours with 5 demonstrations beats Random with 10", "ours", "random", 5, 10),
        Claim("Ours with 10 demonstrations beats Random with 20", "ours", "random", 10, 20),
        Claim("Ours beats GP", "ours", "gp"),
    ],
    "3d": [
        ENTROPY,
        Claim("Ours beats Random by a wide margin", "ours", "random"),
        Claim("Ours beats GP by a wide margin", "ours", "gp"),
        Claim("Ours beats Conkey19 by a wide margin", "ours", "conkey19"),
    ],
}


#: questions beyond the paper, asked of every run that has both strategies (the information-
#: density acquisition, docs/method.md Sec. 11): is it a remedy for Ours' border-seeking?
BEYOND_THE_PAPER = [
    Claim(
        "(beyond the paper) Ours-density has a lower task cost than Ours", "ours_density", "ours"
    ),
    Claim(
        "(beyond the paper) Ours-density has a lower task cost than Random",
        "ours_density",
        "random",
    ),
    Claim(
        "(beyond the paper) Ours-density lowers the mean epistemic entropy faster than Random",
        "ours_density",
        "random",
        kind="entropy",
    ),
    Claim(
        "(beyond the paper) Ours-density lowers the mean epistemic entropy faster than Ours",
        "ours_density",
        "ours",
        kind="entropy",
    ),
]
#: questions of the prior and lookahead arms (docs/method.md Secs. 13-14), asked of runs that
#: have both arms: does the data-chosen or the small prior, or the lookahead, pour better?
PRIOR_QUESTIONS = [
    Claim(
        "(prior) Ours at beta_0 = 0.01 beats Ours at the paper's beta_0 = 1", "ours@0.01", "ours"
    ),
    Claim(
        "(prior) Ours at beta_0 = auto beats Ours at the paper's beta_0 = 1", "ours@auto", "ours"
    ),
    Claim("(prior) Random at beta_0 = auto beats Random at beta_0 = 1", "random@auto", "random"),
    Claim("(prior) Ours at beta_0 = 0.01 beats Random at beta_0 = 1", "ours@0.01", "random"),
    Claim("(prior) Ours beats Random, both at beta_0 = auto", "ours@auto", "random@auto"),
    Claim(
        "(lookahead) Lookahead beats Random, both at beta_0 = auto", "lookahead@auto", "random@auto"
    ),
    Claim("(lookahead) Lookahead beats Ours, both at beta_0 = auto", "lookahead@auto", "ours@auto"),
    Claim(
        "(prior) Ours at auto lowers the mean epistemic entropy (of the BGMM at the run's "
        "beta_0) faster than Random at auto",
        "ours@auto",
        "random@auto",
        kind="entropy",
    ),
]


def fitted_names(results: dict) -> list[str]:
    """Each strategy of the run as claims name it: its spec without the rule (``ours@0.01``)."""
    return [str(s).partition("/")[0] for s in results["strategies"]]


def claims_of(results: dict) -> list[Claim]:
    """The paper's claims of the run's task, then the questions beyond the paper whose two
    arms the run has (the prior questions where the run's own prior is the paper's)."""
    names = set(fitted_names(results))
    prior = results["config"].get("experiment", {}).get("mean_precision_prior")
    questions = BEYOND_THE_PAPER + (PRIOR_QUESTIONS if prior in (None, 1.0) else [])
    extra = [c for c in questions if {c.a, c.b} <= names]
    return CLAIMS[results["config"]["task"]["task"]] + extra


def wilcoxon_p(a: np.ndarray, b: np.ndarray) -> float:
    """Two-sided Wilcoxon signed-rank p-value of paired samples (1.0 when they are equal)."""
    from scipy.stats import wilcoxon

    d = np.asarray(a, float) - np.asarray(b, float)
    if np.allclose(d, 0.0):
        return 1.0
    return float(wilcoxon(a, b, zero_method="wilcox").pvalue)


def effect(a: np.ndarray, b: np.ndarray) -> tuple[float, float, float]:
    """The paired effect: mean of a - b over the repetitions and its bootstrap 95 % interval
    (BCa; the percentile interval where BCa is undefined, e.g. all differences equal)."""
    from scipy.stats import bootstrap

    d = np.asarray(a, float) - np.asarray(b, float)
    mean = float(np.mean(d))
    if len(d) < 2 or np.allclose(d, d[0]):
        return mean, mean, mean
    kw = dict(n_resamples=BOOTSTRAP["n_resamples"], confidence_level=BOOTSTRAP["confidence_level"])
    for method in ("BCa", "percentile"):
        rng = np.random.default_rng(BOOTSTRAP["seed"])
        with np.errstate(all="ignore"):
            ci = bootstrap((d,), np.mean, method=method, rng=rng, **kw).confidence_interval
        if np.isfinite(ci.low) and np.isfinite(ci.high):
            return mean, float(ci.low), float(ci.high)
    return mean, float("nan"), float("nan")


def compare(a: np.ndarray, b: np.ndarray, alpha: float) -> tuple[str, float]:
    """'lower', 'higher' or 'equal' for paired samples a vs b, and the p-value."""
    p = wilcoxon_p(a, b)
    if p >= alpha:
        return "equal", p
    return ("lower" if np.mean(a) < np.mean(b) else "higher"), p


def holm(p_values: list[float]) -> list[float]:
    """Holm's step-down adjusted p-values (family-wise error rate), in the input's order."""
    p = np.asarray(p_values, float)
    order = np.argsort(p)
    adjusted = np.empty_like(p)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (len(p) - rank) * p[i]))
        adjusted[i] = running
    return adjusted.tolist()


def arm_index(results: dict, name: str, rule: int) -> tuple[int, int] | None:
    """(strategy index, rule index) of the arm of ``name`` (a strategy as :func:`fitted_names`
    gives it) under rule index ``rule``, or None when the run does not pour it so."""
    rules = [str(p) for p in results["predictions"]]
    for label, s, p in run_arms(results):
        head, _, arm_rule = label.partition("/")
        if head == name and (not arm_rule or arm_rule == rules[rule]):
            return s, p
    return None


def per_repetition(
    results: dict, strategy: str, rule: int, metric: str, subset: str = "all"
) -> np.ndarray | None:
    """(R, I) the metric of ``strategy``'s arm under rule index ``rule``, averaged over the
    test contexts of ``subset`` ("all" or "feasible"; NaN at stages that were not poured);
    None when the run has no such arm."""
    found = arm_index(results, strategy, rule)
    if found is None:
        return None
    s, p = found
    values = np.asarray(results[metric])[s, :, :, p]  # (R, I, M)
    if subset == "feasible":
        return feasible_mean(values, feasible_mask(results))
    return np.mean(values, axis=-1)


def _verdict(tests: list[dict], single: bool) -> str:
    lower = sum(t["outcome"] == "lower" for t in tests)
    higher = sum(t["outcome"] == "higher" for t in tests)
    if not tests:
        return "not measured"
    if single:
        return {"lower": "holds", "higher": "reversed"}.get(tests[0]["outcome"], "not shown")
    if lower and higher:
        return "mixed"
    if lower * 2 >= len(tests) and lower:
        return "holds"
    if higher * 2 >= len(tests) and higher:
        return "reversed"
    return "not shown"


def judge_claim(
    results: dict, claim: Claim, rule: int, metric: str, alpha: float, subset: str = "all"
) -> dict:
    """One claim under one rule on one subset of the test contexts: the comparisons made
    (means, Holm-adjusted p-values, paired effects with bootstrap intervals), the verdict."""
    text, a, b, stage_a, stage_b, kind = claim
    n_demos = list(np.asarray(results["n_demos"]).tolist())
    names = fitted_names(results)
    if a not in names or b not in names:
        return {"claim": text, "verdict": "not run", "tests": []}
    if kind == "entropy":
        va, vb = (np.asarray(results["mean_entropy"])[names.index(x)] for x in (a, b))
    else:
        va = per_repetition(results, a, rule, metric, subset)
        vb = per_repetition(results, b, rule, metric, subset)
        if va is None or vb is None:
            return {"claim": text, "verdict": "not run", "tests": []}
    if stage_a is not None:
        if stage_a not in n_demos or stage_b not in n_demos:
            return {"claim": text, "verdict": "not measured", "tests": []}
        ea, eb = n_demos.index(stage_a), n_demos.index(stage_b)
        pairs = [(stage_a, stage_b, va[:, ea], vb[:, eb])]
    else:
        pairs = [(n, n, va[:, e], vb[:, e]) for e, n in enumerate(n_demos) if n >= 3]
    # a stage is tested where both arms were measured at the same repetitions (all of them;
    # in the feasible subset those with a feasible test context), at least 2
    pairs = [
        (na, nb, x[ok], y[ok])
        for na, nb, x, y in pairs
        for ok in [np.isfinite(x)]
        if np.array_equal(ok, np.isfinite(y)) and ok.sum() >= 2
    ]
    raw = [wilcoxon_p(x, y) for _, _, x, y in pairs]
    adjusted = holm(raw) if len(raw) > 1 else raw
    tests = []
    for (na, nb, x, y), p_raw, p in zip(pairs, raw, adjusted, strict=True):
        mean, low, high = effect(x, y)
        outcome = "equal" if p >= alpha else ("lower" if mean < 0 else "higher")
        tests.append(
            {
                "at": [na, nb],
                "a": float(np.mean(x)),
                "b": float(np.mean(y)),
                "effect": mean,
                "ci": [low, high],
                "p_raw": p_raw,
                "p": p,
                "n": len(x),
                "outcome": outcome,
            }
        )
    lower = sum(t["outcome"] == "lower" for t in tests)
    higher = sum(t["outcome"] == "higher" for t in tests)
    return {
        "claim": text,
        "verdict": _verdict(tests, stage_a is not None),
        "lower": lower,
        "higher": higher,
        "tests": tests,
    }


#: arrays with a leading (strategy, repetition) pair of axes, and with a leading repetition
#: axis: what pooling blocks concatenates
_STRATEGY_REPETITION = (
    "mean_entropy", "cost", "trajectory_error", "task_metrics", "X", "exclude", "next_context",
    "next_index",
)  # fmt: skip
_REPETITION = ("test_contexts", "reference_cost", "unavoidable_cost")


def pool(blocks: list[dict]) -> dict:
    """The blocks' repetitions together, as one run's results (the arms, rules, stages and
    configurations must agree and the seeds differ; per-repetition arrays concatenated, the
    rest taken from the first block). ValueError otherwise."""
    first = blocks[0]
    for other in blocks[1:]:
        for key in ("strategies", "predictions", "n_demos", "eval_at"):
            if key in first and not np.array_equal(np.asarray(first[key]), np.asarray(other[key])):
                raise ValueError(f"the blocks differ in {key}: they cannot be pooled")
    configs = [dict(b["config"].get("experiment", {})) for b in blocks]
    seeds = [c.pop("seed", None) for c in configs]
    if len(blocks) > 1 and len(set(seeds)) < len(seeds):
        raise ValueError(f"the blocks' seeds {seeds} repeat: the same repetitions twice")
    if any(c != configs[0] for c in configs[1:]):
        raise ValueError("the blocks' configurations differ beyond their seeds")
    out = dict(first)
    for key in _STRATEGY_REPETITION:
        if key in first:
            out[key] = np.concatenate([np.asarray(b[key]) for b in blocks], axis=1)
    for key in _REPETITION:
        if key in first:
            out[key] = np.concatenate([np.asarray(b[key]) for b in blocks], axis=0)
    return out


def combined_verdict(pooled: str, blocks: list[str]) -> str:
    """The pooled verdict, unless a block contradicts it (**contested**)."""
    opposite = {"holds": "reversed", "reversed": "holds"}.get(pooled)
    if opposite is not None and opposite in blocks:
        return "contested"
    return pooled


def evaluate_run(
    results: dict | list[dict],
    metric: str = "cost",
    alpha: float = 0.05,
    subsets: tuple[str, ...] = SUBSETS,
) -> dict:
    """Every claim of the run's task (and question beyond the paper, ``claims_of``) under
    every prediction rule and subset of the test contexts: on each block (``results`` a list
    of blocks' results; one dict is one block), pooled, and the combined verdict."""
    blocks = results if isinstance(results, list) else [results]
    pooled = pool(blocks)
    rules = [str(p) for p in pooled["predictions"]]
    columns = {}
    for p, rule in enumerate(rules):
        for subset in subsets:
            rows = []
            for claim in claims_of(pooled):
                entry = judge_claim(pooled, claim, p, metric, alpha, subset)
                per_block = [judge_claim(b, claim, p, metric, alpha, subset) for b in blocks]
                entry["blocks"] = [
                    {"verdict": b["verdict"], "tests": b["tests"]} for b in per_block
                ]
                entry["pooled_verdict"] = entry["verdict"]
                entry["verdict"] = combined_verdict(
                    entry["verdict"], [b["verdict"] for b in per_block]
                )
                rows.append(entry)
            columns[f"{rule} ({subset})"] = rows
    return {
        "task": pooled["config"]["task"]["task"],
        "metric": metric,
        "alpha": alpha,
        "n_blocks": len(blocks),
        "n_repetitions": int(np.asarray(pooled["cost"]).shape[1]),
        "rules": columns,
    }


def _test_text(t: dict) -> str:
    return (
        f"{t['a']:.2f} vs {t['b']:.2f}, d = {t['effect']:+.2f} "
        f"[{t['ci'][0]:+.2f}, {t['ci'][1]:+.2f}], p = {t['p']:.2g}"
    )


def _cell(result: dict) -> str:
    tests = result["tests"]
    blocks = result.get("blocks", [])
    tail = ""
    if len(blocks) > 1:
        tail = "; blocks: " + ", ".join(b["verdict"] for b in blocks)
    if not tests:
        return result["verdict"] + tail
    if len(tests) == 1:
        return f"**{result['verdict']}**: {_test_text(tests[0])}{tail}"
    n = len(tests)
    return (
        f"**{result['verdict']}**: lower at {result['lower']}/{n} stages, higher at "
        f"{result['higher']}/{n}; at {tests[-1]['at'][0]}: {_test_text(tests[-1])}{tail}"
    )


def markdown(evaluations: list[dict], columns: list[str] | None = None) -> str:
    """One table: a row per (task, claim), a column per (prediction rule, subset), or the
    ``columns`` named ("top_component (feasible)", ...)."""
    columns = columns or list(dict.fromkeys(c for ev in evaluations for c in ev["rules"]))
    lines = ["| task | claim | " + " | ".join(columns) + " |"]
    lines.append("| --- | --- | " + " | ".join("---" for _ in columns) + " |")
    for ev in evaluations:
        claims = next(iter(ev["rules"].values()))
        n, listed = ev.get("n_blocks", 1), ev.get("blocks_listed", ev.get("n_blocks", 1))
        label = ev["task"] + (f" ({n} of {listed} blocks)" if listed > 1 else "")
        for i, c in enumerate(claims):
            cells = [_cell(ev["rules"][r][i]) if r in ev["rules"] else "-" for r in columns]
            lines.append(f"| {label} | {c['claim']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _poured(results: dict) -> list[int]:
    """Evaluation indices at which every arm was poured at every repetition (some rule)."""
    cost = np.asarray(results["cost"], float)
    return [
        e for e in range(cost.shape[2])
        if all(np.isfinite(cost[s, :, e, p]).all() for _, s, p in run_arms(results))
    ]  # fmt: skip


def best_configuration(results: dict, subset: str = "all", alpha: float = 0.05) -> list[dict]:
    """Which arm pours best: per arm, its mean task cost over the poured stages from 3
    demonstrations on (one number per repetition) with a bootstrap 95 % interval, and its
    paired Wilcoxon test against the arm with the lowest mean (Holm across the arms): an arm
    is *as good as the best* where that test does not reject."""
    n_demos = np.asarray(results["n_demos"])
    stages = [e for e in _poured(results) if n_demos[e] >= 3]
    per_arm = {}
    for label, s, p in run_arms(results):
        values = np.asarray(results["cost"], float)[s, :, :, p][:, stages]  # (R, stages, M)
        if subset == "feasible":
            per_arm[label] = np.nanmean(feasible_mean(values, feasible_mask(results)), axis=1)
        else:
            per_arm[label] = values.mean(axis=(1, 2))
    keep = np.all([np.isfinite(v) for v in per_arm.values()], axis=0)
    per_arm = {k: v[keep] for k, v in per_arm.items()}
    best = min(per_arm, key=lambda k: per_arm[k].mean())
    others = [k for k in per_arm if k != best]
    p_values = dict(
        zip(others, holm([wilcoxon_p(per_arm[k], per_arm[best]) for k in others]), strict=True)
    )
    rows = []
    for label, v in per_arm.items():
        _, low, high = effect(v, np.zeros_like(v))
        p = p_values.get(label)
        rows.append(
            {
                "arm": label,
                "mean": float(v.mean()),
                "ci": [low, high],
                "vs_best_p": p,
                "as_good_as_best": label == best or p >= alpha,
                "best": label == best,
            }
        )
    return sorted(rows, key=lambda r: r["mean"])


def best_configuration_markdown(rows: list[dict]) -> str:
    lines = ["| arm | mean cost (95 % CI) | vs the best (Holm p) |", "| --- | --- | --- |"]
    for r in rows:
        name = f"**{r['arm']}**" if r["as_good_as_best"] else r["arm"]
        vs = "best" if r["best"] else f"{r['vs_best_p']:.2g}"
        lines.append(f"| {name} | {r['mean']:.2f} ({r['ci'][0]:.2f}, {r['ci'][1]:.2f}) | {vs} |")
    return "\n".join(lines)


def metric_correlations(results: dict, subset: str = "feasible") -> dict:
    """Spearman's rank correlation of the task cost with each offline metric (the RMS
    trajectory error and the task's metrics) over every (arm, repetition, test context of
    ``subset``, poured stage) sample: which offline metric tells the cost."""
    from scipy.stats import spearmanr

    cost = np.asarray(results["cost"], float)
    mask = feasible_mask(results) if subset == "feasible" else np.ones(cost.shape[1::3], bool)
    metrics = {"trajectory_error": np.asarray(results["trajectory_error"], float)}
    names = [str(n) for n in results.get("task_metric_names", [])]
    for q, name in enumerate(names):
        metrics[name] = np.asarray(results["task_metrics"], float)[..., q]
    out = {}
    for name, values in metrics.items():
        xs, ys = [], []
        for _, s, p in run_arms(results):
            for e in _poured(results):
                xs.append(values[s, :, e, p][mask])
                ys.append(cost[s, :, e, p][mask])
        x, y = np.concatenate(xs), np.concatenate(ys)
        ok = np.isfinite(x) & np.isfinite(y)
        rho = spearmanr(x[ok], y[ok]).statistic if ok.sum() > 2 else float("nan")
        out[name] = {"spearman": float(rho), "samples": int(ok.sum())}
    return out


def border_share(results: dict) -> dict:
    """Per strategy, the share of its requests at the border of the box
    (:func:`bpromp_jax.acquisition.at_border`: a coordinate in the outer tenth of its axis)."""
    from bpromp_jax.acquisition import at_border

    c = np.asarray(results["next_context"][:, :, :-1], float)  # the last one is never used
    near = at_border(c, results["bounds"])  # (S, R, I)
    return {str(name): float(np.mean(near[s])) for s, name in enumerate(results["strategies"])}


def _key_positions(results: dict) -> list[int]:
    """Per strategy of a run, the position its random draws are folded in with: that of the
    first arm of the same strategy (``bpromp_jax.experiment.model_step``)."""
    from bpromp_jax.experiment import parse_strategy

    names = [parse_strategy(str(s)).name for s in results["strategies"]]
    return [names.index(n) for n in names]


def compare_runs(
    a: dict, b: dict, metric: str = "cost", alpha: float = 0.05, versus: str | None = None
) -> list[dict]:
    """Two runs of the same task, seed, test contexts and strategy positions (e.g. requests in
    batches against single requests): per (strategy, rule) of both, at every number of
    demonstrations poured in both, run ``a``'s mean metric against ``b``'s, paired by
    repetition (a repetition starts from the same initial demonstrations and draws the same
    keys in both runs). ``metric``: "cost",
    "trajectory_error" or "mean_entropy" (the same for every rule).

    ``versus``: a strategy of ``b``; every arm of ``a`` is then compared with that strategy's
    arm of the same rule (e.g. a run with another ``--density-weight`` against the Random of a
    run that has it), paired through the initial demonstrations that every strategy of a
    repetition shares; positions do not matter then."""
    if a["config"]["experiment"]["seed"] != b["config"]["experiment"]["seed"]:
        raise ValueError("the runs have different seeds: their repetitions are not paired")
    if not np.array_equal(a["test_contexts"], b["test_contexts"]):
        raise ValueError("the runs have different test contexts")
    arms_a, labels_b = run_arms(a), {label: (s, p) for label, s, p in run_arms(b)}
    if versus is not None:
        names = [str(s) for s in b["strategies"]]
        if versus not in names:
            raise ValueError(f"the other run has no strategy {versus!r}; it has {names}")
    else:
        key_a, key_b = _key_positions(a), _key_positions(b)
        moved = sorted(
            {
                label.split("/")[0]
                for label, s, _ in arms_a
                if label in labels_b and key_a[s] != key_b[labels_b[label][0]]
            }
        )
        if moved:  # a strategy's keys fold in its position (docs/experiments.md)
            raise ValueError(
                f"strategies {moved} stand at other positions in the two runs' strategy lists: "
                "their random draws differ, so their repetitions are not paired"
            )
    n_a, n_b = list(np.asarray(a["n_demos"])), list(np.asarray(b["n_demos"]))
    rows = []
    for label, sa, pa in arms_a:
        other = label
        if versus is not None:  # the same rule's arm, or the strategy's only arm
            rule = label.partition("/")[2]
            other = f"{versus}/{rule}" if f"{versus}/{rule}" in labels_b else versus
        if other not in labels_b:
            continue
        sb, pb = labels_b[other]
        if metric == "mean_entropy":  # (S, R, I): the same for every rule
            va, vb = np.asarray(a[metric])[sa], np.asarray(b[metric])[sb]
        else:
            va = np.mean(np.asarray(a[metric])[sa, :, :, pa], axis=-1)  # (R, I)
            vb = np.mean(np.asarray(b[metric])[sb, :, :, pb], axis=-1)
        for n in sorted(set(n_a) & set(n_b)):
            x, y = va[:, n_a.index(n)], vb[:, n_b.index(n)]
            if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
                continue
            outcome, p_value = compare(x, y, alpha)
            rows.append(
                {
                    "arm": label if versus is None else f"{label} vs {other}",
                    "n_demos": int(n),
                    "a": float(np.mean(x)),
                    "b": float(np.mean(y)),
                    "p": p_value,
                    "outcome": outcome,
                }
            )
    return rows


def compare_runs_markdown(rows: list[dict]) -> str:
    """A row per arm, a column per number of demonstrations: "a vs b (p)"."""
    stages = sorted({r["n_demos"] for r in rows})
    lines = ["| strategy | " + " | ".join(str(n) for n in stages) + " |"]
    lines.append("| --- | " + " | ".join("---" for _ in stages) + " |")
    for arm in dict.fromkeys(r["arm"] for r in rows):
        cells = {r["n_demos"]: r for r in rows if r["arm"] == arm}
        text = [
            f"{cells[n]['a']:.2f} vs {cells[n]['b']:.2f} (p = {cells[n]['p']:.2g})"
            if n in cells
            else "-"
            for n in stages
        ]
        lines.append(f"| {arm} | " + " | ".join(text) + " |")
    return "\n".join(lines)


def load_blocks(run: Path, partial: bool = False) -> tuple[Path, list[dict]]:
    """(path, [results of each block]) of a run folder, a folder of blocks (``blocks.json``
    listing block0/, block1/, ..., each with results.npz) or a results.npz file. SystemExit if
    nothing is complete, or if a listed block is not complete yet, unless ``partial`` (then
    the complete ones, with a warning naming the others)."""
    import json

    from bpromp_jax import experiment

    listing = run / "blocks.json" if run.is_dir() else None
    if listing is not None and listing.is_file():
        folders = [Path(b["out"]) for b in json.loads(listing.read_text())["blocks"]]
        folders = [f if f.is_absolute() and f.exists() else run / f.name for f in folders]
        missing = [f for f in folders if not (f / experiment.RESULTS).is_file()]
        if missing and not partial:
            names = ", ".join(f.name for f in missing)
            raise SystemExit(f"error: {run}: blocks {names} are not complete (--partial: "
                             "judge the complete ones)")  # fmt: skip
        if missing:
            print(f"warning: {run}: blocks {', '.join(f.name for f in missing)} are not "
                  "complete; judging the others", file=sys.stderr)  # fmt: skip
        done = [f for f in folders if f not in missing]
        if not done:
            raise SystemExit(f"error: {run}: no block is complete")
        return run, [load_results(f / experiment.RESULTS) for f in done]
    path = run / experiment.RESULTS if run.is_dir() else run
    if not path.is_file():
        raise SystemExit(f"error: {path} not found (is the run complete?)")
    return path, [load_results(path)]


def _load(run: Path) -> tuple[Path, dict]:
    """(path, results) of a run (a folder of blocks: pooled)."""
    path, blocks = load_blocks(run)
    return path, pool(blocks)


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="run folders (or results.npz files)")
    ap.add_argument("--metric", choices=("cost", "trajectory_error"), default="cost")
    ap.add_argument("--alpha", type=float, default=0.05)
    ap.add_argument("--json", type=Path, default=None, help="also write the tests as JSON")
    ap.add_argument(
        "--columns",
        default=None,
        help="comma-separated columns of the verdict table, e.g. 'mixture_mean (all),"
        "top_component (all),top_component (feasible)' (default: every rule and subset)",
    )
    ap.add_argument(
        "--partial",
        action="store_true",
        help="a folder of blocks some of which are not complete: judge the complete ones",
    )
    ap.add_argument(
        "--tables",
        action="store_true",
        help="also print per-stage tables of the task cost (all, feasible, infeasible, minus "
        "the demonstrator's), of the trajectory error, and the share of border requests",
    )
    ap.add_argument(
        "--against",
        type=Path,
        default=None,
        help="another run of the same task and seed (e.g. single requests against a --batch "
        "run): print each run's metric and mean entropy against it, paired by repetition",
    )
    ap.add_argument(
        "--versus",
        default=None,
        metavar="STRATEGY",
        help="with --against: compare every arm of each run with this strategy of the other "
        "run (the same rule), e.g. random",
    )
    a = ap.parse_args(argv)
    from bpromp_jax import io

    if a.versus is not None and a.against is None:
        ap.error("--versus needs --against")
    if a.against is not None:
        other = _load(a.against)[1]
        for run in a.runs:
            for metric in (a.metric, "mean_entropy"):
                try:
                    rows = compare_runs(_load(run)[1], other, metric, a.alpha, a.versus)
                except ValueError as e:  # runs that are not paired
                    raise SystemExit(f"error: {run} against {a.against}: {e}") from None
                print(f"\n## {run} against {a.against} ({metric})\n")
                print(compare_runs_markdown(rows))

    evaluations = []
    for run in a.runs:
        path, blocks = load_blocks(run, a.partial)
        try:
            evaluations.append(evaluate_run(blocks, a.metric, a.alpha))
        except ValueError as e:  # blocks that cannot be pooled
            raise SystemExit(f"error: {run}: {e}") from None
        listing = run / "blocks.json" if run.is_dir() else None
        if listing is not None and listing.is_file():  # complete or not
            evaluations[-1]["blocks_listed"] = len(io.load_json(listing)["blocks"])
        results = pool(blocks)
        if a.tables:
            for subset in SUBSETS:
                rows = best_configuration(results, subset, a.alpha)
                evaluations[-1][f"best_configuration ({subset})"] = rows
                print(f"\n## {path}: which configuration pours best ({subset} test contexts, "
                      "mean over the poured stages from 3 demonstrations on)\n")  # fmt: skip
                print(best_configuration_markdown(rows))
            correlations = metric_correlations(results)
            evaluations[-1]["metric_correlations"] = correlations
            text = ", ".join(f"{k} {v['spearman']:.2f}" for k, v in correlations.items())
            print(f"\nSpearman correlation with the task cost (feasible test contexts): {text}")
            print(f"\n## {path}\n")
            for metric, subset in (
                ("cost", "all"),
                ("cost", "minus_demonstrator"),
                ("cost", "feasible"),
                ("cost", "infeasible"),
                ("trajectory_error", "all"),
            ):
                table = metric_table(results, metric, subset)
                if table:
                    print(f"{metric} ({subset}):\n\n{table}\n")
            shares = border_share(results)
            print("border requests: " + ", ".join(f"{k} {v:.0%}" for k, v in shares.items()))
            if "reference_cost" in results:
                print(f"demonstrator: {np.mean(results['reference_cost']):.2f} balls\n")
    columns = None if a.columns is None else [c.strip() for c in a.columns.split(",")]
    print(markdown(evaluations, columns))
    if a.json is not None:
        io.save_json(a.json, evaluations)
    return evaluations


if __name__ == "__main__":
    main()
